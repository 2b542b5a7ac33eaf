"""The runs of a sweep: each one planned, made in its own worker process, its outcome.

libsumo is a process-wide singleton, so each run is its own worker process (`python -m
sim.studies.runs OUT_DIR`, the resolved config on stdin): a crash or a kill is a failed
process, reported with its log, retried once, and never stops the other runs. A run
whose summary.json is present and names it is done. The backends (sim.studies.sweep:
local threads; sim.studies.sweep_ray: Ray tasks) start runs through `Workers.execute`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim.config import ConfigError, RunConfig, build_config
from sim.pipeline.run import SUMMARY_FILE
from sim.termination import end_with_parent, sigterm_as_interrupt

LOG_DIR = "logs"  # worker logs: <out>/logs/<run name>.log
ATTEMPTS = 2  # a run that fails is retried once
STOP_GRACE_S = 5.0  # a stopped worker has this long to finish its files before SIGKILL
LOG_TAIL_LINES = 5  # lines of a failed run's log shown in the report line


class SweepError(ConfigError):
    """The sweep file is wrong; one line says where and why."""


@dataclass(frozen=True)
class PlannedRun:
    """One combination of the grid, resolved."""

    cfg: RunConfig
    point: dict[str, Any]  # the grid values of this run

    @property
    def name(self) -> str:
        return self.cfg.run_name()


def finished_summary(out_dir: Path, run: PlannedRun) -> dict | None:
    """The run's summary when it is done: summary.json present, naming this run."""
    path = out_dir / run.name / SUMMARY_FILE
    try:
        summary = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or summary.get("run_name") != run.name:
        return None
    return summary if isinstance(summary.get("segments"), list) else None


# -- workers ----------------------------------------------------------------------------

def worker_command() -> list[str]:
    """The command that runs one run: the resolved config as JSON on stdin."""
    return [sys.executable, "-m", "sim.studies.runs"]


@dataclass(frozen=True)
class RunOutcome:
    run: PlannedRun
    ok: bool
    skipped: bool = False
    attempts: int = 0
    wall_s: float = 0.0
    log_path: Path | None = None
    error: str = ""  # for a failed run: why, with the end of its log


def _exit_reason(code: int) -> str:
    if code < 0:
        try:
            import signal

            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def _log_tail(path: Path) -> str:
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return " | ".join(lines[-LOG_TAIL_LINES:])


class Workers:
    """Runs worker processes; remembers the live ones so an interrupt can end them."""

    def __init__(self, command: Sequence[str], out_dir: Path) -> None:
        self.command = list(command)
        self.out_dir = out_dir
        self._live: set[subprocess.Popen[bytes]] = set()
        self._lock = threading.Lock()
        self.stopping = False

    def execute(self, run: PlannedRun) -> RunOutcome:
        """Make one run: its process, then once more if it failed; its log in logs/."""
        log_path = self.out_dir / LOG_DIR / f"{run.name}.log"
        start = time.perf_counter()
        reason = ""
        for attempt in range(1, ATTEMPTS + 1):
            if self.stopping:
                break
            code = self._attempt(run, log_path, attempt)
            if code == 0 and finished_summary(self.out_dir, run) is not None:
                return RunOutcome(run, True, attempts=attempt, log_path=log_path,
                                  wall_s=time.perf_counter() - start)
            reason = _exit_reason(code) if code != 0 else "it wrote no summary.json"
        tail = _log_tail(log_path)
        return RunOutcome(run, False, attempts=ATTEMPTS, log_path=log_path,
                          wall_s=time.perf_counter() - start,
                          error=f"{reason}; log {log_path}" + (f": {tail}" if tail else ""))

    def _attempt(self, run: PlannedRun, log_path: Path, attempt: int) -> int:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        with log_path.open("a") as log:
            log.write(f"== {run.name}: attempt {attempt} of {ATTEMPTS}\n")
            log.flush()
            proc = subprocess.Popen([*self.command, str(self.out_dir)], stdin=subprocess.PIPE,
                                    stdout=log, stderr=subprocess.STDOUT)
            with self._lock:
                if self.stopping:  # stop() came while the process was starting
                    proc.kill()
                self._live.add(proc)
            try:
                proc.communicate(json.dumps(run.cfg.to_dict()).encode())
            finally:
                with self._lock:
                    self._live.discard(proc)
            return proc.returncode

    def stop(self) -> None:
        """End the live workers: SIGTERM (each closes its run.mcap), SIGKILL after a grace."""
        self.stopping = True
        with self._lock:
            live = list(self._live)
        for proc in live:
            proc.terminate()
        deadline = time.monotonic() + STOP_GRACE_S
        for proc in live:
            try:
                proc.wait(timeout=max(deadline - time.monotonic(), 0.0))
            except subprocess.TimeoutExpired:
                proc.kill()


def worker_main(argv: list[str]) -> int:
    """`python -m sim.studies.sweep OUT_DIR` with the config JSON on stdin: one run, its summary."""
    import logging

    from sim.pipeline.run import run

    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    (out_dir,) = argv
    try:
        with sigterm_as_interrupt():
            end_with_parent()
            cfg = build_config(json.loads(sys.stdin.read()))
            result = run(cfg, Path(out_dir))
    except KeyboardInterrupt as exc:
        print(f"interrupted: {exc}", file=sys.stderr)
        return 130
    print(f"done: {result.out_dir}")
    return 0


def default_workers() -> int:
    return os.cpu_count() or 1


# The backends: each makes the runs it is given and yields their outcomes as they finish,
# after telling `started` how many it makes at a time (Ray learns that on connecting).
Started = Callable[[int], None]
Outcomes = Generator[RunOutcome, None, None]
Backend = Callable[[Sequence[PlannedRun], Path, Sequence[str] | None, int | None, Started],
                   Outcomes]



if __name__ == "__main__":
    sys.exit(worker_main(sys.argv[1:]))
