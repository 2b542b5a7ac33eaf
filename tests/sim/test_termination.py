"""A SIGTERM ends a run as Ctrl-C does (its MCAP stays readable); a sweep's worker
never outlives the sweep that started it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from logs.reader import read_log
from sim.termination import sigterm_as_interrupt


def _gone(pid: int) -> bool:
    """The process has ended (a zombie nobody reaped counts as ended)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


def _wait_until(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


def test_sigterm_becomes_keyboard_interrupt_only_within_the_block() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt, match="SIGTERM"), sigterm_as_interrupt():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1.0)  # the handler runs here
    assert signal.getsignal(signal.SIGTERM) is before


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_worker_ends_when_its_parent_is_killed(tmp_path: Path) -> None:
    # parent: starts a child that asks to end with it, prints the child's pid, then waits.
    child = "from sim.termination import end_with_parent; import time; end_with_parent(); " \
            "print('ready', flush=True); time.sleep(60)"
    parent = textwrap.dedent(f"""\
        import subprocess, sys, time
        c = subprocess.Popen([sys.executable, "-c", {child!r}], stdout=subprocess.PIPE)
        assert c.stdout.readline() == b"ready\\n"
        print(c.pid, flush=True)
        time.sleep(60)
        """)
    proc = subprocess.Popen([sys.executable, "-c", parent], stdout=subprocess.PIPE,
                            cwd=Path(__file__).parents[2])
    assert proc.stdout is not None
    child_pid = int(proc.stdout.readline())
    assert not _gone(child_pid)
    proc.kill()  # SIGKILL: the parent can clean nothing up
    proc.wait()
    assert _wait_until(lambda: _gone(child_pid), 10.0), "the worker outlived its parent"


@pytest.mark.slow
def test_sigterm_mid_run_exits_130_and_leaves_a_readable_mcap(tmp_path: Path) -> None:
    out = tmp_path / "runs"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim.cli", "run", "--profile", "short", "--out", str(out), "-q"],
        cwd=Path(__file__).parents[2], stderr=subprocess.PIPE, text=True)
    mcaps = lambda: list(out.glob("*/run.mcap"))  # noqa: E731
    assert _wait_until(lambda: bool(mcaps()) and mcaps()[0].stat().st_size > 200_000, 120.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    log, records = read_log(mcaps()[0])
    assert records, "the records written before the signal are readable"
