"""Sweeps on Ray (--backend ray): the local backend's runs, tables and skips, as Ray tasks.

These share one real local Ray instance, started by this module as `--backend ray` starts
one (ray comes with the `cluster` extra, which `make test` installs): a sweep in a process
connected to Ray already runs there. The instance a sweep starts and shuts down itself,
and Ctrl-C, are test_sweep_ray_alone.py's. The runs are those of the mini sweep of
test_sweep, so their rows must be the local backend's, value for value.
"""

from __future__ import annotations

import io
import sys
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest

from sim.cli import main
from sim.studies import sweep_ray
from sim.studies.sweep import (
    LOG_DIR,
    RESULTS_CSV,
    RESULTS_PARQUET,
    ProgressDisplay,
    SweepResult,
    parse_sweep,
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


@pytest.fixture(scope="module", autouse=True)
def one_ray_instance() -> Iterator[None]:
    """The local Ray instance of this module's sweeps: two CPUs, as `--workers 2` starts it."""
    import ray

    n_cpus, connected = sweep_ray._connect(None, 2)
    assert (n_cpus, connected) == (2, True)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def on_ray(tmp_path_factory: pytest.TempPathFactory) -> SweepResult:
    spec = parse_sweep(tomllib.loads(TWO), "two.toml", "two")
    return run_sweep(spec, tmp_path_factory.mktemp("ray") / "two", workers=2, backend="ray")


@pytest.mark.slow
def test_ray_sweep_rows_are_the_local_backends(
        on_ray: SweepResult, tmp_path_factory: pytest.TempPathFactory) -> None:
    import ray

    assert ray.is_initialized()  # the module's instance: a sweep leaves a connection it found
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
