"""Where a run's wall time goes: the stages of the step, summed over the run.

Always on (a clock read between stages, well under a microsecond a step); `vtl bench`
prints them. Nothing here is part of a run's results.
"""

from __future__ import annotations

import bisect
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


# Bins of "vehicles in the network" for the cost per vehicle-step as the network fills
# (vtl bench's scaling table): [edge_i, edge_i+1).
CROWD_EDGES: tuple[int, ...] = (0, 50, 150, 250, 400, 750, 1250, 1750, 2250, 2750)


class StageTimes:
    """Nanoseconds of wall time per stage, summed over the steps taken; and the whole
    step's, binned by the vehicles in the network (CROWD_EDGES)."""

    def __init__(self) -> None:
        self.ns: dict[str, int] = dict.fromkeys(STAGES, 0)
        self.steps = 0
        self.vehicle_steps = 0  # vehicles in the network, summed over the steps
        # per bin of CROWD_EDGES: [steps, vehicle-steps, wall ns of those steps]
        self.by_crowd: list[list[int]] = [[0, 0, 0] for _ in CROWD_EDGES]
        self._last = 0
        self._step_start = 0

    def start(self) -> None:
        self._last = self._step_start = time.perf_counter_ns()

    def end_step(self, vehicles: int) -> None:
        """A step with `vehicles` in the network is over (after its last lap)."""
        self.steps += 1
        self.vehicle_steps += vehicles
        bin_ = self.by_crowd[bisect.bisect_right(CROWD_EDGES, vehicles) - 1]
        bin_[0] += 1
        bin_[1] += vehicles
        bin_[2] += self._last - self._step_start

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
