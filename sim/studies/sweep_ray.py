"""The Ray backend of a sweep: one Ray task per run, on a local Ray instance or a cluster.

A task makes its run exactly as a thread of the local backend does (`Workers.execute`:
the run in its own process `python -m sim.studies.runs OUT_DIR` with its own libsumo and Zenoh
prefix, its log in OUT_DIR/logs/, retried once), on whichever node Ray places it. This
process, the driver, only submits the tasks, reports their outcomes and writes the
results tables; so every node must see OUT_DIR at the same path (a shared filesystem)
and have vtl installed in the Python its Ray workers run.
"""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from sim.studies.runs import (
    LOG_DIR,
    Outcomes,
    PlannedRun,
    RunOutcome,
    Started,
    SweepError,
    Workers,
    default_workers,
    worker_command,
)

INSTALL_HINT = "pip install 'vtl[cluster]'"
RUN_CPUS = 1  # what a run asks of Ray: one core, as one worker of the local backend
CANCEL_WAIT_S = 10.0  # on an interrupt, how long cancelled tasks get to end their runs
POLL_S = 0.5  # waits are made in slices: an interrupt is seen only between them


def require_ray() -> None:
    """A SweepError (one line, how to install it) when Ray is not installed."""
    try:
        import ray  # noqa: F401
    except ImportError:
        raise SweepError(f"--backend ray needs Ray, which is not installed: {INSTALL_HINT}"
                         ) from None


def make_run(run: PlannedRun, out_dir: Path, command: Sequence[str] | None) -> RunOutcome:
    """The body of a run's Ray task: the run made the way a local worker makes it."""
    # The worker command is resolved on the node: its own Python, not the driver's.
    pool = Workers(command or worker_command(), out_dir)
    # ray.cancel interrupts the task's main thread without a signal, which a blocking wait
    # for the run's process would not see until the run ends: the run is waited for in a
    # thread, and here in slices. The interrupt may come at any point of this, the start of
    # the run's thread included: whenever it comes, the run is stopped (or never started)
    # before the task ends, and the task never waits for a run left going.
    executor = ThreadPoolExecutor(max_workers=1)
    try:
        made = executor.submit(pool.execute, run)
        while True:
            try:
                return made.result(timeout=POLL_S)
            except TimeoutError:
                continue
    except BaseException:  # the task was cancelled (KeyboardInterrupt): end the run too
        pool.stop()
        raise
    finally:
        executor.shutdown(wait=True)


def _hear_interrupts() -> None:
    """SIGINT heard in this process, so that the local Ray instance's processes hear it.

    Ray cancels a running task by interrupting its worker (SIGINT, as KeyboardInterrupt).
    A process started where SIGINT is ignored (a sweep started with `&` or `nohup` from
    a script: the shell ignores SIGINT for it) passes that on to every process it starts,
    and there a cancel does nothing: an interrupted sweep's running tasks went on to the
    end of its wait (found by the suite run in the background). A handler of this
    process's own is reset for its children at exec, so they hear SIGINT again."""
    if (threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGINT) == signal.SIG_IGN):
        signal.signal(signal.SIGINT, signal.default_int_handler)


def _connect(address: str | None, workers: int | None) -> tuple[int, bool]:
    """Start a local Ray instance (no address) or join a cluster: the runs at a time, and
    whether this connected (and so disconnects at the end). No address in a process that
    is connected to Ray already (ray.init by its caller: a notebook, a test session): that
    connection, left as it is."""
    import ray

    if address is None and ray.is_initialized():
        return workers or max(1, int(ray.cluster_resources().get("CPU", 1))), False
    # The runs' output is in their logs; Ray's notices (token authentication) are noise.
    quiet: dict[str, Any] = {"log_to_driver": False, "logging_level": logging.ERROR}
    if address is None:
        n_cpus = max(1, workers or default_workers())
        _hear_interrupts()
        ray.init(address="local", num_cpus=n_cpus, include_dashboard=False, **quiet)
        return n_cpus, True
    try:
        ray.init(address=address, **quiet)
    except ConnectionError as exc:  # no cluster there: say so in one line
        first = next((ln for ln in str(exc).splitlines() if ln.strip()), "")
        raise SweepError(f"cannot join the Ray cluster at {address}: {first}") from None
    return workers or max(1, int(ray.cluster_resources().get("CPU", 1))), True


def _outcome(ref: Any, run: PlannedRun, out_dir: Path) -> RunOutcome:
    import ray

    try:
        outcome = ray.get(ref)
    except ray.exceptions.RayError as exc:  # the task itself died (its worker, its node)
        first = next((ln for ln in str(exc).splitlines() if ln.strip()), type(exc).__name__)
        log_path = out_dir / LOG_DIR / f"{run.name}.log"
        return RunOutcome(run, False, attempts=1, log_path=log_path,
                          error=f"its Ray task failed: {first}; log {log_path}")
    assert isinstance(outcome, RunOutcome)
    return outcome


def ray_backend(todo: Sequence[PlannedRun], out_dir: Path, command: Sequence[str] | None,
                workers: int | None, started: Started,
                address: str | None = None) -> Outcomes:
    """Each run a Ray task, `workers` in flight (default: the CPUs of the Ray instance).

    No address: a local Ray instance of `workers` CPUs (default: the machine's cores),
    shut down at the end; or, when this process is connected to Ray already, that
    instance, which stays connected. An address (`HOST:PORT` of a head node, `auto`, or
    `ray://HOST:PORT`): that cluster, which stays up.
    """
    import ray

    out_dir = out_dir.resolve()  # the tasks' working directory is not the driver's
    n_running, connected = _connect(address, workers)
    task = ray.remote(num_cpus=RUN_CPUS, max_retries=0)(make_run)  # make_run retries
    queue = list(todo)
    pending: dict[Any, PlannedRun] = {}
    try:
        started(n_running)
        while queue or pending:
            while queue and len(pending) < n_running:
                run = queue.pop(0)
                pending[task.remote(run, out_dir, command)] = run
            ready: list[Any] = []
            while not ready:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_S)
            yield _outcome(ready[0], pending.pop(ready[0]), out_dir)
    except BaseException:  # an interrupt, here or in the caller (GeneratorExit)
        for ref in pending:
            ray.cancel(ref)
        if pending:
            ray.wait(list(pending), num_returns=len(pending), timeout=CANCEL_WAIT_S)
        raise
    finally:
        if connected:
            ray.shutdown()
