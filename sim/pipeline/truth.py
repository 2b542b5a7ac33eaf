"""The truth source of a co-simulation: what really happened in one step, and the edge
where the agents' commands are applied.

The SUMO driver (sim.sumo.driver) is one; `ScriptedTruth` (sim.pipeline.scripted), a
scripted one for tests and tools; a recorded one replays a log. A truth source is the
only part of a run that knows where the vehicles are: the air takes their positions
from it, each host gets its own vehicles' states from it, and the recorder writes it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from comms.wire import AnyCommand, Spawn, VehicleState
from logs.records import Collision, GroundTruth


@dataclass(frozen=True)
class StepTruth:
    """What the simulator says after one step."""

    k: int
    t_ns: int
    departed: list[Spawn]
    arrived: list[str]
    states: list[VehicleState]
    collisions: list[Collision]  # new vehicle pairs only
    time_loss_s: list[float]  # the simulator's time loss of each vehicle in `states` so far
    depart_delay_s: list[float]  # how late each vehicle of `departed` was let in
    waiting_to_enter: int  # vehicles due to depart that could not be inserted yet
    light: str = ""  # what the junction's signal head shows now, when it changed ("": not)

    def positions(self) -> dict[str, tuple[float, float]]:
        return {s.vehicle_id: (s.x_m, s.y_m) for s in self.states}

    def ground_truth(self) -> GroundTruth:
        s = self.states
        return GroundTruth(
            k=self.k,
            ids=[v.vehicle_id for v in s],
            x_m=[v.x_m for v in s],
            y_m=[v.y_m for v in s],
            speed_mps=[v.speed_mps for v in s],
            accel_mps2=[v.accel_mps2 for v in s],
            heading_deg=[v.heading_deg for v in s],
            lane_id=[v.lane_id for v in s],
            lane_pos_m=[v.lane_pos_m for v in s],
            dist_to_stop_m=[v.dist_to_stop_m for v in s],
            time_loss_s=self.time_loss_s,
            waiting_to_enter=self.waiting_to_enter,
        )


@dataclass(frozen=True)
class Backlog:
    """The vehicles due that never got in, at the run's end (for the metrics only)."""

    ids: list[str]
    station_types: list[str]
    waited_s: list[float]


class TruthSource(Protocol):
    def start(self) -> None: ...

    def step(self) -> StepTruth:
        """Advance one step and say what happened in it."""
        ...

    def apply(self, commands: Sequence[AnyCommand]) -> None:
        """Actuation for the next step; commands for vehicles no longer there are ignored."""
        ...

    @property
    def vehicles_expected(self) -> int:
        """Vehicles in the network or still to come: 0 once everything has left."""
        ...

    def backlog(self) -> Backlog: ...

    def close(self) -> None: ...
