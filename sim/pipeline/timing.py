"""Where a run's wall time goes: the stages of the step, summed over the run.

Always on (a clock read between stages, well under a microsecond a step); `vtl bench`
prints them. Nothing here is part of a run's results.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

# The stages of CoSimulation.step, in order (docs/design.md §4), and what they hold.
STAGES: dict[str, str] = {
    "truth": "the truth source's step (SUMO's step and the read of its truth), the "
             "roster's and the air's membership",
    "air": "the copies due from the air, the node faults",
    "ticks": "each host's tick built (its vehicles' states, its deliveries)",
    "hosts": "the hosts' answers waited for: encoding, the transport, the hosts' work "
             "(in parallel with each other), decoding",
    "answers": "the answers checked",
    "transmit": "the frames sent entering the air (the channel's decisions)",
    "events": "sub-step event rounds (ticks, answers and frames within the step)",
    "actuation": "the commands applied to the truth source",
    "record": "the step recorded (the log, the live metrics)",
}


class StageTimes:
    """Nanoseconds of wall time per stage, summed over the steps taken."""

    def __init__(self) -> None:
        self.ns: dict[str, int] = dict.fromkeys(STAGES, 0)
        self.steps = 0
        self.vehicle_steps = 0  # vehicles in the network, summed over the steps
        self._last = 0

    def start(self) -> None:
        self._last = time.perf_counter_ns()

    def lap(self, stage: str) -> None:
        """The time since the last lap (or start) goes to `stage`."""
        now = time.perf_counter_ns()
        self.ns[stage] += now - self._last
        self._last = now

    @contextmanager
    def timed(self, stage: str) -> Iterator[None]:
        start = time.perf_counter_ns()
        try:
            yield
        finally:
            self.ns[stage] += time.perf_counter_ns() - start

    def seconds(self) -> dict[str, float]:
        return {stage: ns / 1e9 for stage, ns in self.ns.items()}
