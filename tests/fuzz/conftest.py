"""Each fuzz test's wall time, for the session's summary line (tests/conftest.py)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.fuzz import cases


@pytest.fixture(autouse=True)
def _timed(request: pytest.FixtureRequest) -> Iterator[None]:
    name = request.node.originalname
    cases.start(name)
    yield
    cases.stop(name)
