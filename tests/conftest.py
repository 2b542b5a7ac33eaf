"""Session-wide hooks: the fuzzing suite's case count at the end of the run, and the
suite's `short` runs started in the background (tests/sim/short_sweep.py)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from tests.sim.short_sweep import ShortSweep


def _reads_short_runs(item: pytest.Item) -> bool:
    return "short_runs" in getattr(item, "fixturenames", ())


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The tests that read the sweep of `short` runs last (in their order), so that the
    sweep has the whole session to run in."""
    items.sort(key=_reads_short_runs)  # stable: the others keep their order


@pytest.fixture(scope="session", autouse=True)
def short_sweep(request: pytest.FixtureRequest,
                tmp_path_factory: pytest.TempPathFactory) -> Iterator[ShortSweep | None]:
    """The sweep of `short` runs, started at the session's first test when a test of the
    session reads it (the `short_runs` fixture); None when none does."""
    if not any(map(_reads_short_runs, request.session.items)):
        yield None
        return
    from tests.sim.short_sweep import ShortSweep

    sweep = ShortSweep.start(tmp_path_factory.mktemp("short"))
    yield sweep
    sweep.stop()


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    from tests.fuzz.cases import CASES, WALL_S

    total = sum(CASES.values())
    if not total:
        return
    wall = sum(WALL_S.values())
    terminalreporter.write_sep("-", f"fuzzing: {total} cases in {wall:.1f} s")
    for test in sorted(CASES):
        terminalreporter.write_line(f"  {test}: {CASES[test]} cases, {WALL_S[test]:.1f} s")
