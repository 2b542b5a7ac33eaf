"""Shared end-to-end runs for the sim tests.

A run is costly (SUMO plus the agent hosts), so the reference runs are made once per
session and reused. libsumo is a process-wide singleton: runs in this process are made
one after the other, never at the same time.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from logs.reader import RunLog, iter_records
from sim.cli import main
from tests.sim.short_sweep import ShortSweep

# The 50 s smoke ramp, ending with the profile (no drain): a few seconds of wall time.
SMOKE = ("--profile", "smoke", "--set", "drain_s=0")
WALL_KEYS = ("wall_s", "rtf")


@pytest.fixture(scope="session", autouse=True)
def ray_reports_nothing() -> Iterator[None]:
    """The local Ray instances of the tests (test_sweep_ray*.py) report nothing anywhere
    (CI has no network)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RAY_USAGE_STATS_ENABLED", "0")
        yield


@dataclass(frozen=True)
class CliRun:
    out_root: Path  # what was given as --out
    run_dir: Path  # runs/<name>/ inside it
    summary: dict  # summary.json

    @property
    def mcap(self) -> Path:
        return self.run_dir / "run.mcap"

    def as_it_is(self) -> dict[str, int]:
        """Per packed topic, its records the recorder wrote as they are (not packed)."""
        log = RunLog(self.mcap)
        for _ in iter_records(self.mcap, log, only={"/run/setup"}):
            pass
        return log.as_it_is


def cli_run(out_root: Path, *args: str) -> CliRun:
    """`vtl run --profile smoke --set drain_s=0 ARGS --out OUT_ROOT -q` through sim.cli.main."""
    code = main(["run", *SMOKE, *args, "--out", str(out_root), "-q"])
    assert code == 0, f"vtl run {' '.join(args)} returned {code}"
    run_dirs = [p for p in out_root.iterdir() if p.is_dir()]
    assert len(run_dirs) == 1, f"expected one run directory in {out_root}, got {run_dirs}"
    summary = json.loads((run_dirs[0] / "summary.json").read_text())
    return CliRun(out_root, run_dirs[0], summary)


def comparable(summary: dict) -> dict:
    """A summary without what may differ between equal runs: wall-clock fields, the name and
    the configuration (whose layout, say, differs)."""
    out = copy.deepcopy({k: v for k, v in summary.items()
                         if k not in (*WALL_KEYS, "run_name", "config")})
    out["segments"] = [{k: v for k, v in seg.items() if k not in WALL_KEYS}
                       for seg in summary["segments"]]
    return out


@pytest.fixture(scope="session")
def reference_procs(smoke_run: Callable[..., CliRun]) -> CliRun:
    """The reference's configuration with ITC and vehicle hosts as separate processes."""
    return smoke_run("--seed", "1", "--layout", "procs")


@pytest.fixture(scope="session")
def short_runs(short_sweep: ShortSweep | None,
               tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, int], dict]:
    """The summaries of the session's sweep of `short` runs (tests/sim/short_sweep.py), by
    (case name, seed): the one tests/conftest.py started at the session's first test, or,
    should there be none, one made now."""
    sweep = short_sweep or ShortSweep.start(tmp_path_factory.mktemp("short"))
    return sweep.summaries()
