"""Session-wide hooks: the fuzzing suite's case count at the end of the run."""

from __future__ import annotations

import pytest


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    from tests.fuzz.cases import CASES, WALL_S

    total = sum(CASES.values())
    if not total:
        return
    wall = sum(WALL_S.values())
    terminalreporter.write_sep("-", f"fuzzing: {total} cases in {wall:.1f} s")
    for test in sorted(CASES):
        terminalreporter.write_line(f"  {test}: {CASES[test]} cases, {WALL_S[test]:.1f} s")
