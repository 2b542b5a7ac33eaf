"""The fuzzing suite's case count, summed over its tests and printed at the session's end
(tests/conftest.py)."""

from __future__ import annotations

import time
from collections import Counter

CASES: Counter[str] = Counter()  # test -> cases run
WALL_S: Counter[str] = Counter()  # test -> wall time, s
_started: dict[str, float] = {}


def count(test: str, n: int = 1) -> None:
    CASES[test] += n


def start(test: str) -> None:
    _started[test] = time.perf_counter()


def stop(test: str) -> None:
    WALL_S[test] += time.perf_counter() - _started.pop(test, time.perf_counter())
