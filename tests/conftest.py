"""Session-wide hooks: the fuzzing suite's case count at the end of the run, the
suite's `short` runs started in the background (tests/sim/short_sweep.py), and the smoke
runs the tests share (smoke_run, shared_run, reference: here, so that tests/logs shares
them with tests/sim; their helpers are in tests/sim/conftest.py)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import pytest

from tests.sim.conftest import CliRun, cli_run

if TYPE_CHECKING:
    from tests.sim.short_sweep import ShortSweep


def _reads_short_runs(item: pytest.Item) -> bool:
    return "short_runs" in getattr(item, "fixturenames", ())


# pytest-xdist's groups (`make test`: -n 2 --dist loadgroup): a file's tests go to one
# worker (its module's runs are made once), the Ray sweeps' files to one worker (one
# local Ray instance at a time, and the mini sweep of test_sweep.py made once for them and
# test_report.py), the readers of the `short` runs to one worker, last.
SWEEP_FILES = ("test_sweep.py", "test_report.py", "test_sweep_ray.py", "test_sweep_ray_alone.py")
SHORT_GROUP = "short-runs"


def _group(item: pytest.Item) -> str:
    if _reads_short_runs(item):
        return SHORT_GROUP
    if item.path.name in SWEEP_FILES:
        return "sweeps"
    return str(item.path)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The tests that read the sweep of `short` runs last (in their order), so that the
    sweep has the whole session to run in; each test in its xdist group."""
    items.sort(key=_reads_short_runs)  # stable: the others keep their order
    for item in items:
        item.add_marker(pytest.mark.xdist_group(_group(item)))


@pytest.fixture(scope="session", autouse=True)
def short_sweep(request: pytest.FixtureRequest,
                tmp_path_factory: pytest.TempPathFactory) -> Iterator[ShortSweep | None]:
    """The sweep of `short` runs, started at the session's first test when a test of the
    session reads it (the `short_runs` fixture); None when none does. Under xdist, the
    first worker starts it in the workers' common temporary directory and the others
    follow it; the one that started it lets it end before it ends itself."""
    if not any(map(_reads_short_runs, request.session.items)):
        yield None
        return
    from tests.sim.short_sweep import ShortSweep

    if not hasattr(request.config, "workerinput"):  # one process
        sweep = ShortSweep.start(tmp_path_factory.mktemp("short"))
        yield sweep
        sweep.stop()
        return
    root = tmp_path_factory.getbasetemp().parent / "short"
    try:
        root.mkdir()
    except FileExistsError:  # another worker's
        yield ShortSweep.follow(root)
        return
    sweep = ShortSweep.start(root)
    yield sweep
    if not (request.session.shouldstop or request.session.shouldfail):
        sweep.finish()
    sweep.stop()


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node: object, error: object) -> None:
    """Under xdist: a worker's fuzzing case counts (pytest_sessionfinish), for the summary."""
    from tests.fuzz.cases import CASES, WALL_S

    output = getattr(node, "workeroutput", {})
    CASES.update(output.get("fuzz_cases", {}))
    WALL_S.update(output.get("fuzz_wall_s", {}))


def pytest_sessionfinish(session: pytest.Session) -> None:
    """An xdist worker hands its fuzzing case counts to the controller."""
    output = getattr(session.config, "workeroutput", None)
    if output is not None:
        from tests.fuzz.cases import CASES, WALL_S

        output["fuzz_cases"], output["fuzz_wall_s"] = dict(CASES), dict(WALL_S)


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    from tests.fuzz.cases import CASES, WALL_S

    total = sum(CASES.values())
    if not total:
        return
    wall = sum(WALL_S.values())
    terminalreporter.write_sep("-", f"fuzzing: {total} cases in {wall:.1f} s")
    for test in sorted(CASES):
        terminalreporter.write_line(f"  {test}: {CASES[test]} cases, {WALL_S[test]:.1f} s")


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., CliRun]:
    """Make a smoke run with extra CLI arguments into a fresh directory."""

    def make(*args: str) -> CliRun:
        return cli_run(tmp_path_factory.mktemp("run"), *args)

    return make


@pytest.fixture(scope="session")
def shared_run(smoke_run: Callable[..., CliRun]) -> Callable[..., CliRun]:
    """Like smoke_run, but one run per set of arguments for the whole session: for tests
    that only read a run (never for a test of determinism, which needs a fresh one)."""
    made: dict[tuple[str, ...], CliRun] = {}

    def get(*args: str) -> CliRun:
        if args not in made:
            made[args] = smoke_run(*args)
        return made[args]

    return get


@pytest.fixture(scope="session")
def reference(shared_run: Callable[..., CliRun]) -> CliRun:
    """The reference: smoke profile, seed 1, in one process. Its controller, fixed, is the
    default, and so is seed 1: the run of shared_run("--controller", "fixed") too."""
    return shared_run("--controller", "fixed")
