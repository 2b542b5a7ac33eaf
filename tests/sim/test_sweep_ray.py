"""Sweeps on Ray (--backend ray): the local backend's runs, tables and skips, as Ray tasks.

These start a real local Ray instance (ray comes with the `cluster` extra, which
`make test` installs); the runs are those of the mini sweep of test_sweep, so their
rows must be the local backend's, value for value.
"""

from __future__ import annotations

import io
import sys
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from sim.cli import main
from sim.studies import sweep_ray
from sim.studies.sweep import (
    LOG_DIR,
    RESULTS_CSV,
    RESULTS_PARQUET,
    ProgressDisplay,
    RunOutcome,
    SweepProgress,
    SweepResult,
    parse_sweep,
    plan,
    run_sweep,
)
from tests.sim.conftest import WALL_KEYS
from tests.sim.test_sweep import mini_sweep, write

# Two of the mini sweep's four runs.
TWO = """\
name = "two"
[base]
profile = "smoke"
drain_s = 0
[grid]
controller = ["vtl-ev"]
seed = [1, 2]
"""

# A worker that notes the process that started it (a Ray worker is titled ray::<task>),
# and is killed in the middle of its run: seed 2 always, seed 3 on its first attempt.
KILLER = """\
import io, json, os, signal, sys, threading, time
from pathlib import Path

from sim.studies.sweep import worker_main

out = Path(sys.argv[-1])
parent = Path(f"/proc/{os.getppid()}/cmdline").read_bytes().replace(b"\\0", b" ")
(out / f"parent-{os.getpid()}").write_bytes(parent)
text = sys.stdin.read()
cfg = json.loads(text)
marker = out / f"killed-seed{cfg['seed']}"
if cfg["seed"] == 2 or not marker.exists():
    marker.write_text("")
    threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGKILL)).start()
    time.sleep(60)  # killed in the middle of its work, however fast a run would be
sys.stdin = io.StringIO(text)
sys.exit(worker_main(sys.argv[1:]))
"""


# A worker for seed 2 that runs until it is stopped; seed 1 fails once seed 2 runs.
SLEEPER = """\
import json, os, sys, time
from pathlib import Path

out = Path(sys.argv[-1])
pid_file = out / "sleeper.pid"
if json.loads(sys.stdin.read())["seed"] == 2:
    pid_file.write_text(str(os.getpid()))
    time.sleep(600)
deadline = time.monotonic() + 60
while not pid_file.exists() and time.monotonic() < deadline:
    time.sleep(0.05)
sys.exit(3)
"""


@pytest.fixture(scope="module", autouse=True)
def no_usage_stats() -> Iterator[None]:
    """The local Ray instances of these tests report nothing anywhere (CI has no network)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RAY_USAGE_STATS_ENABLED", "0")
        yield


@pytest.fixture(scope="module")
def on_ray(tmp_path_factory: pytest.TempPathFactory) -> SweepResult:
    spec = parse_sweep(tomllib.loads(TWO), "two.toml", "two")
    return run_sweep(spec, tmp_path_factory.mktemp("ray") / "two", workers=2, backend="ray")


@pytest.mark.slow
def test_ray_sweep_rows_are_the_local_backends(
        on_ray: SweepResult, tmp_path_factory: pytest.TempPathFactory) -> None:
    assert not on_ray.failed
    assert [o.skipped for o in on_ray.outcomes] == [False, False]
    assert not list(on_ray.out_dir.glob(".*.tmp"))
    table = pd.read_parquet(on_ray.out_dir / RESULTS_PARQUET)
    csv = pd.read_csv(on_ray.out_dir / RESULTS_CSV)
    assert len(table) == len(csv) == 2 * 5
    for outcome in on_ray.outcomes:  # the local backend's layout: a directory and a log
        assert (on_ray.out_dir / outcome.run.name / "run.mcap").is_file()
        assert (on_ray.out_dir / LOG_DIR / f"{outcome.run.name}.log").is_file()
    local = mini_sweep(tmp_path_factory.mktemp("sweep"))[0].results
    names = [o.run.name for o in on_ray.outcomes]
    assert set(table.run_name) == set(names) <= set(local.run_name)
    columns = [c for c in table.columns if c not in WALL_KEYS]
    local_rows = local[local.run_name.isin(names)][columns].reset_index(drop=True)
    pd.testing.assert_frame_equal(table[columns], local_rows, check_dtype=False)


@pytest.mark.slow
def test_ray_sweep_run_again_skips_everything(on_ray: SweepResult,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    logs = {p: p.stat().st_mtime_ns for p in (on_ray.out_dir / LOG_DIR).iterdir()}
    before = pd.read_parquet(on_ray.out_dir / RESULTS_PARQUET)
    sweep_file = write(on_ray.out_dir.parent, TWO, "again.toml")
    code = main(["sweep", str(sweep_file), "--backend", "ray", "--out", str(on_ray.out_dir),
                 "-q"])
    assert code == 0
    assert "2 runs (0 made, 2 skipped, 0 failed); 10 result rows" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in (on_ray.out_dir / LOG_DIR).iterdir()} == logs
    pd.testing.assert_frame_equal(pd.read_parquet(on_ray.out_dir / RESULTS_PARQUET), before)


@pytest.mark.slow
def test_ray_task_retries_a_killed_run_once_and_reports_its_log(tmp_path: Path) -> None:
    killer = write(tmp_path, KILLER, "killer.py")
    spec = parse_sweep({"base": {"profile": "smoke", "drain_s": 0},
                        "grid": {"seed": [2, 3]}}, "kill.toml", "kill")
    out = tmp_path / "kill"
    stream = io.StringIO()
    result = run_sweep(spec, out, workers=2, progress=ProgressDisplay("kill", stream),
                       command=[sys.executable, str(killer)], backend="ray")
    by_seed = {o.run.cfg.seed: o for o in result.outcomes}
    assert by_seed[3].ok and by_seed[3].attempts == 2  # killed once, then made
    failed = by_seed[2]
    assert not failed.ok and failed.attempts == 2
    assert "killed by SIGKILL" in failed.error and str(failed.log_path) in failed.error
    assert failed.log_path is not None and failed.log_path.read_text().count("attempt") == 2
    assert f"run {failed.run.name} failed after 2 attempts" in stream.getvalue()
    assert sorted(set(pd.read_parquet(out / RESULTS_PARQUET).seed)) == [3]
    parents = [p.read_text() for p in out.glob("parent-*")]
    assert len(parents) == 4 and all("ray::make_run" in p for p in parents), parents


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
def test_ray_interrupt_cancels_the_tasks_and_ends_their_runs(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import ray

    # Whether the cancelled tasks ended, or the wait for them timed out, is read from the
    # wait itself (on a loaded machine the wall clock says little).
    monkeypatch.setattr(sweep_ray, "CANCEL_WAIT_S", 120.0)
    waits: list[tuple[int, int]] = []  # (ended, still running) at the cancel wait's return
    real_wait = ray.wait

    def spy_wait(refs: list[Any], **kwargs: Any) -> Any:
        ready, not_ready = real_wait(refs, **kwargs)
        if kwargs.get("timeout") == 120.0:
            waits.append((len(ready), len(not_ready)))
        return ready, not_ready

    monkeypatch.setattr(ray, "wait", spy_wait)
    sleeper = write(tmp_path, SLEEPER, "sleeper.py")
    spec = parse_sweep({"base": {"profile": "smoke"}, "grid": {"seed": [1, 2]}},
                       "stop.toml", "stop")
    out = tmp_path / "stop"

    def ctrl_c(state: SweepProgress, outcome: RunOutcome | None) -> None:
        if outcome is not None:  # seed 1 has failed, seed 2 runs
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, workers=2, progress=ctrl_c, command=[sys.executable, str(sleeper)],
                  backend="ray")
    assert waits == [(1, 0)]  # the running task ended on its cancel, not left to time out
    assert not _alive(int((out / "sleeper.pid").read_text()))
    running = plan(spec)[1]
    assert (out / LOG_DIR / f"{running.name}.log").read_text().count("attempt") == 1
    assert not ray.is_initialized()


def test_cli_ray_address_without_a_cluster_is_one_line(
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        tmp_path: Path) -> None:
    monkeypatch.delenv("RAY_ADDRESS", raising=False)  # `auto`: only a cluster of `ray start`
    code = main(["sweep", str(write(tmp_path, TWO)), "--backend", "ray", "--ray-address", "auto",
                 "--out", str(tmp_path / "out"), "-q"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "cannot join the Ray cluster at auto: Could not find any running Ray" in err


def test_cli_unknown_backend_is_one_line(capsys: pytest.CaptureFixture[str],
                                         tmp_path: Path) -> None:
    out = tmp_path / "out"
    code = main(["sweep", str(write(tmp_path, TWO)), "--backend", "slurm", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.strip() == "vtl: error: unknown backend 'slurm'; choose one of local, ray"
    assert not out.exists()


def test_cli_ray_address_needs_the_ray_backend(capsys: pytest.CaptureFixture[str],
                                               tmp_path: Path) -> None:
    code = main(["sweep", str(write(tmp_path, TWO)), "--ray-address", "auto"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "--ray-address is for --backend ray" in err


def test_cli_ray_backend_without_ray_says_how_to_install_it(
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    out = tmp_path / "out"
    code = main(["sweep", str(write(tmp_path, TWO)), "--backend", "ray", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "pip install 'vtl[cluster]'" in err
    assert not out.exists()
