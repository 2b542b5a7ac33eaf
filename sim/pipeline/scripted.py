"""A scripted truth source: vehicles that move as a script says, no simulator.

For tests and tools that drive the real pipeline (sim.pipeline.step) without SUMO:
each vehicle departs at a given step and is wherever its script puts it until the
script says it has arrived. Commands are kept, step by step, for the caller to read;
they do not move anything.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from comms.frames import StationType
from comms.kinematics import VehicleLimits
from comms.wire import AnyCommand, Spawn, VehicleState
from sim.pipeline.truth import Backlog, StepTruth

Motion = Callable[[int], VehicleState | None]  # its state at step k; None: it has arrived


@dataclass(frozen=True)
class ScriptedVehicle:
    vehicle_id: str
    depart_k: int  # the step in which it enters
    motion: Motion
    station_type: StationType = "car"
    route: tuple[str, ...] = ()
    length_m: float = 5.0
    # SUMO's passenger car (accel, decel) under the generated junction's 50 km/h.
    limits: VehicleLimits = VehicleLimits(accel_mps2=2.6, decel_mps2=4.5, max_speed_mps=13.89)

    def spawn(self) -> Spawn:
        return Spawn(vehicle_id=self.vehicle_id, type_id=self.station_type,
                     station_type=self.station_type, route=self.route,
                     length_m=self.length_m, limits=self.limits)


class ScriptedTruth:
    """A sim.pipeline.truth.TruthSource that plays a script."""

    def __init__(self, vehicles: Sequence[ScriptedVehicle], step_ns: int) -> None:
        self.vehicles = sorted(vehicles, key=lambda v: (v.depart_k, v.vehicle_id))
        self.step_ns = step_ns
        self.k = 0
        self.commands: dict[int, list[AnyCommand]] = {}  # by the step they were sent in
        self._active: list[ScriptedVehicle] = []
        self._waiting = list(self.vehicles)

    def start(self) -> None:
        return None

    def step(self) -> StepTruth:
        self.k += 1
        k = self.k
        departed = [v for v in self._waiting if v.depart_k <= k]
        self._waiting = [v for v in self._waiting if v.depart_k > k]
        self._active += departed
        states, arrived, still = [], [], []
        for vehicle in self._active:
            state = vehicle.motion(k)
            if state is None:
                arrived.append(vehicle.vehicle_id)
            else:
                states.append(state)
                still.append(vehicle)
        self._active = still
        states.sort(key=lambda s: s.vehicle_id)
        return StepTruth(k=k, t_ns=k * self.step_ns, departed=[v.spawn() for v in departed],
                         arrived=arrived, states=states, collisions=[],
                         time_loss_s=[0.0] * len(states), depart_delay_s=[0.0] * len(departed),
                         waiting_to_enter=0)

    def apply(self, commands: Sequence[AnyCommand]) -> None:
        self.commands[self.k] = list(commands)

    @property
    def vehicles_expected(self) -> int:
        return len(self._active) + len(self._waiting)

    def backlog(self) -> Backlog:
        return Backlog([], [], [])

    def close(self) -> None:
        return None
