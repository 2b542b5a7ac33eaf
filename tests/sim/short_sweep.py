"""The suite's `short` runs: one `vtl sweep`, started in the background at the session's
first test (tests/conftest.py) and read by the tests that need it (the `short_runs`
fixture of tests/sim/conftest.py).

A `short` run costs about 50 s of CPU, and nine of them are needed: the issue's check of
vtl-ev (test_vtl_ev_issue.py: vtl-ev and fixed on seeds 1 and 2, vtl-ev with 20 % loss,
vtl-ev with a peak of 1000) and ETLSA's EV priority (test_baselines.py: etlsa and fixed on
seed 1). They are made as `vtl run` makes them (its defaults: a 120 s drain), by `vtl
sweep` two at a time, as a user would make them; in the background, at a lower priority
than the tests, so that the sweep uses the cores the rest of the suite leaves idle (pytest
runs one test at a time, and most runs are on one core); the tests that read it run last
(tests/conftest.py). Under pytest-xdist (`make test`'s `-n 2`) the first worker starts it
and every worker reads its files.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from sim.studies.sweep import load_sweep, plan

# A case each: (its name, its seed, its config values as TOML lines).
SHORT_CASES: tuple[tuple[str, int, str], ...] = (
    *((name, seed, values) for seed in (1, 2) for name, values in (
        ("vtl-ev", 'controller = "vtl-ev"'),
        ("fixed", 'controller = "fixed"'),
        ("lossy", 'controller = "vtl-ev"\n"channel.loss" = 0.2'),
        ("peak1000", 'controller = "vtl-ev"\n'
                     "volumes_pcu_per_lane_h = [400, 800, 1000, 800, 400]"))),
    ("etlsa", 1, 'controller = "etlsa"'),
)
NICENESS = 10  # added to the tests' own: the sweep takes what CPU the tests leave
SWEEP_TIMEOUT_S = 3600.0  # a sweep that takes longer than this has hung
STOP_GRACE_S = 30.0  # a sweep stopped (the session ended early) gets this long to end
EXIT_FILE = "sweep-exit.json"  # beside the sweep's spec: its exit code and output, once ended
POLL_S = 1.0  # how often a process that did not start the sweep looks for EXIT_FILE

# `vtl sweep ARGS`, ended (SIGTERM, as Ctrl-C) should the tests' process die before it ends
_SWEEP_ENDING_WITH_US = ("import sys; from sim.termination import end_with_parent; "
                         "end_with_parent(); from sim.cli import main; "
                         "sys.exit(main(sys.argv[1:]))")


def sweep_file() -> str:
    """The sweep: every run a case; the grid only names the profile (a sweep needs one)."""
    cases = "".join(f'[[cases]]\nname = "{name}-s{seed}"\n[cases.set]\nseed = {seed}\n{values}\n'
                    for name, seed, values in SHORT_CASES)
    return f'name = "short"\n[grid]\nprofile = ["short"]\n{cases}'


@dataclass
class ShortSweep:
    """`vtl sweep` of SHORT_CASES with 2 workers, running in the background. A thread
    waits for it and writes its exit code and output to EXIT_FILE beside it, so that the
    sweep can be read by another process as well (pytest-xdist's workers: follow())."""

    spec: Path
    out: Path
    proc: subprocess.Popen[str] | None = None
    _waiter: threading.Thread | None = None

    @classmethod
    def start(cls, root: Path) -> ShortSweep:
        spec, out = root / "short.toml", root / "short"
        spec.write_text(sweep_file())
        proc = subprocess.Popen(
            ["nice", "-n", str(NICENESS), sys.executable, "-c", _SWEEP_ENDING_WITH_US,
             "sweep", str(spec), "--out", str(out), "--workers", "2", "-q"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            cwd=Path(__file__).parents[2])
        sweep = cls(spec, out, proc)
        sweep._waiter = threading.Thread(target=sweep._wait, daemon=True)
        sweep._waiter.start()
        return sweep

    @classmethod
    def follow(cls, root: Path) -> ShortSweep:
        """The sweep another process started in `root` (start()), to read when it ends."""
        return cls(root / "short.toml", root / "short")

    def _wait(self) -> None:
        assert self.proc is not None
        try:
            output, _ = self.proc.communicate(timeout=SWEEP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            output, _ = self.proc.communicate()
            output += f"\n(the sweep was killed: still running after {SWEEP_TIMEOUT_S:g} s)"
        ended = self.spec.parent / (EXIT_FILE + ".part")
        ended.write_text(json.dumps({"returncode": self.proc.returncode, "output": output}))
        ended.rename(self.spec.parent / EXIT_FILE)

    def _ended(self) -> dict:
        exit_file = self.spec.parent / EXIT_FILE
        deadline = time.monotonic() + SWEEP_TIMEOUT_S + STOP_GRACE_S
        while not exit_file.exists():
            assert time.monotonic() < deadline, f"the sweep in {self.out} did not end"
            time.sleep(POLL_S)
        return dict(json.loads(exit_file.read_text()))

    def summaries(self) -> dict[tuple[str, int], dict]:
        """Wait for the sweep; its summaries by (case name, seed)."""
        ended = self._ended()
        assert ended["returncode"] == 0, (f"vtl sweep exited {ended['returncode']}: "
                                          f"{ended['output']}")
        runs = {}
        for run in plan(load_sweep(self.spec)):
            name, seed = run.point["case"].rsplit("-s", 1)
            summary = json.loads((self.out / run.name / "summary.json").read_text())
            assert (summary["controller"], summary["seed"]) == (run.cfg.controller, int(seed))
            runs[(name, int(seed))] = summary
        assert len(runs) == len(SHORT_CASES)
        return runs

    def finish(self, timeout_s: float = SWEEP_TIMEOUT_S) -> None:
        """Let the sweep end (other processes may read it yet), up to timeout_s."""
        if self._waiter is not None:
            self._waiter.join(timeout_s)

    def stop(self) -> None:
        """End the sweep if it still runs (SIGTERM: it stops its runs)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._waiter is not None:
            self._waiter.join(STOP_GRACE_S)
