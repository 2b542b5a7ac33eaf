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
(tests/conftest.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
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
    """`vtl sweep` of SHORT_CASES with 2 workers, running in the background."""

    spec: Path
    out: Path
    proc: subprocess.Popen[str]

    @classmethod
    def start(cls, root: Path) -> ShortSweep:
        spec, out = root / "short.toml", root / "short"
        spec.write_text(sweep_file())
        proc = subprocess.Popen(
            ["nice", "-n", str(NICENESS), sys.executable, "-c", _SWEEP_ENDING_WITH_US,
             "sweep", str(spec), "--out", str(out), "--workers", "2", "-q"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            cwd=Path(__file__).parents[2])
        return cls(spec, out, proc)

    def summaries(self) -> dict[tuple[str, int], dict]:
        """Wait for the sweep; its summaries by (case name, seed)."""
        output, _ = self.proc.communicate(timeout=SWEEP_TIMEOUT_S)
        assert self.proc.returncode == 0, f"vtl sweep exited {self.proc.returncode}: {output}"
        runs = {}
        for run in plan(load_sweep(self.spec)):
            name, seed = run.point["case"].rsplit("-s", 1)
            summary = json.loads((self.out / run.name / "summary.json").read_text())
            assert (summary["controller"], summary["seed"]) == (run.cfg.controller, int(seed))
            runs[(name, int(seed))] = summary
        assert len(runs) == len(SHORT_CASES)
        return runs

    def stop(self) -> None:
        """End the sweep if it still runs (SIGTERM: it stops its runs)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
