"""Sweeps on Ray (--backend ray) with no Ray instance before them in this process: the
local instance a sweep starts and shuts down, Ctrl-C on it, and the CLI's one-line errors.
(test_sweep_ray.py's tests share one instance; these need none up, so they are a module
of their own, run when that one's instance is down.)
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from sim.cli import main
from sim.studies import sweep_ray
from sim.studies.sweep import LOG_DIR, RunOutcome, SweepProgress, parse_sweep, plan, run_sweep
from tests.sim.test_sweep import write
from tests.sim.test_sweep_ray import TWO

# A worker for seed 2 that runs until it is stopped; seed 1 fails once seed 2 runs.
SLEEPER = """\
import json, os, sys, time
from pathlib import Path

out = Path(sys.argv[-1])
pid_file = out / "sleeper.pid"
if json.loads(sys.stdin.read())["seed"] == 2:
    pid_file.write_text(str(os.getpid()))
    time.sleep(600)
deadline = time.monotonic() + 600  # as long as seed 2 sleeps: however long Ray takes to start it
while not pid_file.exists() and time.monotonic() < deadline:
    time.sleep(0.05)
sys.exit(3)
"""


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


def test_a_sweep_started_where_sigint_is_ignored_hears_it_for_its_ray_instance() -> None:
    """A job started with & from a script ignores SIGINT, and so would every Ray process
    it starts, where a cancel (an interrupt) then does nothing."""
    code = ("import signal; signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
            "from sim.studies.sweep_ray import _hear_interrupts\n"
            "_hear_interrupts()\n"
            "assert signal.getsignal(signal.SIGINT) is signal.default_int_handler\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
