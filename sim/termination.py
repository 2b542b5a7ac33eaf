"""How a `vtl` process ends when it is told to: as on Ctrl-C, and never orphaned.

A SIGTERM (a cluster's scheduler, `kill`, a sweep stopping its workers) is turned into
KeyboardInterrupt, so the same clean-up runs as on Ctrl-C: a run closes its MCAP file
(readable up to the last step written), a sweep ends its worker processes. A sweep's
worker also asks the kernel for a SIGTERM when the process that started it dies, even
by SIGKILL, so no run goes on writing into a sweep directory nobody watches.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
from collections.abc import Iterator
from types import FrameType

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _interrupt(signum: int, _frame: FrameType | None) -> None:
    raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises KeyboardInterrupt in the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield  # only the main thread may set handlers; the caller's own stays
        return
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def end_with_parent() -> None:
    """Get SIGTERM when the parent process dies (Linux; elsewhere nothing happens).

    If the parent is already gone (this process was re-parented before the request
    took effect), end now.
    """
    if not sys.platform.startswith("linux"):
        return
    parent = os.getppid()
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
        return  # not permitted here: the sweep's own stop() still ends this process
    if parent == 1 or os.getppid() != parent:
        raise KeyboardInterrupt("the sweep that started this worker is gone")
