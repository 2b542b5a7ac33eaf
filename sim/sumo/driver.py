"""The one owner of libsumo: starts SUMO, steps it, reads ground truth, applies actuation.

It is the run's truth source (sim.pipeline.truth.TruthSource) and the only module
that imports libsumo.

Ground truth is read in one batch per step through vehicle subscriptions.
SUMO's collision check runs on lanes and on the junction; collisions are only
warned about (vehicles are not removed or teleported), so each one is counted
once per vehicle pair and nothing is hidden.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import libsumo
import sumolib

from comms.junction_map import JunctionMap
from comms.kinematics import VehicleLimits
from comms.units import s_to_ns
from comms.wire import (
    AnyCommand,
    SetDisplay,
    SetLaneChangeMode,
    SetLight,
    SetSpeed,
    SetSpeedMode,
    Spawn,
    VehicleState,
)
from logs.records import Collision
from sim.pipeline.truth import Backlog, StepTruth

_VARS = (
    libsumo.VAR_POSITION,
    libsumo.VAR_SPEED,
    libsumo.VAR_ACCELERATION,
    libsumo.VAR_ANGLE,
    libsumo.VAR_LANE_ID,
    libsumo.VAR_LANEPOSITION,
    libsumo.VAR_TIMELOSS,  # for the metrics only: no agent is told it
)
NOT_ON_APPROACH = -1.0


class SumoError(RuntimeError):
    """SUMO could not start or failed during the run."""


class SumoDriver:
    def __init__(
        self,
        net_file: Path,
        routes_file: Path,
        jmap: JunctionMap,
        step_s: float,
        seed: int,
        collision_mingap_factor: float = 0.0,
        additional_files: tuple[Path, ...] = (),
        tls_program: str = "",
        static_light: str = "",
        displays: bool = False,
    ) -> None:
        """static_light: what the light shows for the whole run; displays: the light shows,
        link by link, the in-vehicle display of the vehicle nearest the line on each
        approach lane (a virtual light: each car stops at the red it heard itself)."""
        self.command = [
            sumolib.checkBinary("sumo"),
            "--net-file", str(net_file),
            "--route-files", str(routes_file),
            "--step-length", repr(step_s),
            "--seed", str(seed),
            "--collision.check-junctions", "true",
            "--collision.action", "warn",
            "--collision.mingap-factor", repr(collision_mingap_factor),
            "--time-to-teleport", "-1",  # teleports would hide gridlock
            "--no-step-log", "true",
            "--no-warnings", "true",  # collisions are read through the API instead
            "--duration-log.disable", "true",
        ]
        if additional_files:
            self.command += ["--additional-files", ",".join(str(p) for p in additional_files)]
        self._tls_program = (jmap.tls_id, tls_program) if tls_program else None
        self._static_light = (jmap.tls_id, static_light) if static_light else None
        self._tls_id = jmap.tls_id
        self._displays: dict[str, str] | None = {} if displays and jmap.tls_id else None
        self._links_of_lane: dict[str, list[int]] = {}
        for m in jmap.movements:
            if m.tls_link_index >= 0:
                self._links_of_lane.setdefault(m.from_lane, []).append(m.tls_link_index)
        self._link_count = 1 + max((m.tls_link_index for m in jmap.movements), default=-1)
        self._front: dict[str, str] = {}  # approach lane -> its vehicle nearest the line
        self._head_shown = ""
        self._light_seen = ""
        self.step_ns = s_to_ns(step_s)
        self._station_type_of: dict[str, str] = {}  # SUMO type id -> station type
        self._limits_of: dict[str, VehicleLimits] = {}  # SUMO type id -> its limits
        self._lane_length_m = {
            lane: a.length_m for a in jmap.approaches for lane in a.lane_ids
        }
        self._seen_pairs: set[tuple[str, str]] = set()
        self._present: set[str] = set()  # the vehicles of the last step
        self._k = 0
        self._started = False
        self.sumo_ns = 0  # wall time in SUMO's step (vtl bench)
        self.read_ns = 0  # ... reading its truth after the step

    def start(self) -> None:
        try:
            libsumo.start(self.command)
        except Exception as exc:  # libsumo raises its own TraCIException or a plain error
            raise SumoError(f"SUMO did not start: {exc}") from None
        self._started = True
        if self._tls_program is not None:
            libsumo.trafficlight.setProgram(*self._tls_program)
        if self._static_light is not None:  # the light shows this and nothing else
            libsumo.trafficlight.setRedYellowGreenState(*self._static_light)
        if self._displays is not None:
            self._render_displays()

    def time_bare_steps(self, steps: int) -> float:
        """Wall seconds SUMO takes for `steps` steps of this network and routes with
        nothing subscribed or read (vtl bench's bare libsumo); starts and closes it."""
        try:
            libsumo.start(self.command)
        except Exception as exc:
            raise SumoError(f"SUMO did not start: {exc}") from None
        try:
            start = time.perf_counter()
            for _ in range(steps):
                libsumo.simulationStep()
            return time.perf_counter() - start
        finally:
            libsumo.close()

    def close(self) -> None:
        if self._started:
            self._started = False
            libsumo.close()

    def step(self) -> StepTruth:
        start = time.perf_counter_ns()
        libsumo.simulationStep()
        stepped = time.perf_counter_ns()
        self.sumo_ns += stepped - start
        try:
            return self._read_truth()
        finally:
            self.read_ns += time.perf_counter_ns() - stepped

    def _read_truth(self) -> StepTruth:
        self._k += 1
        t_ns = self._k * self.step_ns
        departed_ids = libsumo.simulation.getDepartedIDList()
        for vid in departed_ids:
            libsumo.vehicle.subscribe(vid, _VARS)
        departed = [self._spawn(vid) for vid in departed_ids]
        # For the metrics only, like the time loss: the queue beyond the network's edge.
        delays = [round(libsumo.vehicle.getDepartDelay(vid), 3) for vid in departed_ids]
        arrived = list(libsumo.simulation.getArrivedIDList())
        results = libsumo.vehicle.getAllSubscriptionResults()
        ids = sorted(results)
        self._present = set(ids)
        states = [self._state(vid, results[vid]) for vid in ids]
        if self._displays is not None:
            for vid in arrived:
                self._displays.pop(vid, None)
            self._front = _front_vehicles(states, self._links_of_lane)
        # To the millisecond: finer says nothing, and each digit goes into every step's record.
        losses = [round(float(results[vid][libsumo.VAR_TIMELOSS]), 3) for vid in ids]
        return StepTruth(self._k, t_ns, departed, arrived, states, self._new_collisions(),
                         losses, delays, len(libsumo.simulation.getPendingVehicles()),
                         self._light_change())

    def _light_change(self) -> str:
        """The signal head's state when it changed since the last step ("": it did not, or
        the junction has none): ground truth of the light, for the log."""
        if not self._tls_id:
            return ""
        shown = libsumo.trafficlight.getRedYellowGreenState(self._tls_id)
        if shown == self._light_seen:
            return ""
        self._light_seen = shown
        return str(shown)

    def _spawn(self, vid: str) -> Spawn:
        type_id = libsumo.vehicle.getTypeID(vid)
        return Spawn(
            vehicle_id=vid,
            type_id=type_id,
            station_type=self._station_type(type_id),  # type: ignore[arg-type]
            route=tuple(libsumo.vehicle.getRoute(vid)),
            length_m=libsumo.vehicle.getLength(vid),
            limits=self._limits(type_id),
        )

    def _limits(self, type_id: str) -> VehicleLimits:
        """A type's own specification: what its vehicles are told of themselves."""
        if type_id not in self._limits_of:
            self._limits_of[type_id] = VehicleLimits(
                accel_mps2=libsumo.vehicletype.getAccel(type_id),
                decel_mps2=libsumo.vehicletype.getDecel(type_id),
                max_speed_mps=libsumo.vehicletype.getMaxSpeed(type_id))
        return self._limits_of[type_id]

    def _station_type(self, type_id: str) -> str:
        """An EV is a vehicle of SUMO vClass `emergency`, whatever its ids say."""
        if type_id not in self._station_type_of:
            vclass = libsumo.vehicletype.getVehicleClass(type_id)
            self._station_type_of[type_id] = "ev" if vclass == "emergency" else "car"
        return self._station_type_of[type_id]

    def _state(self, vid: str, values: dict[int, Any]) -> VehicleState:
        """One vehicle's subscription results (libsumo's values are untyped)."""
        x, y = values[libsumo.VAR_POSITION]
        lane: str = values[libsumo.VAR_LANE_ID]
        lane_pos: float = values[libsumo.VAR_LANEPOSITION]
        length = self._lane_length_m.get(lane)
        return VehicleState(
            vid, x, y,
            values[libsumo.VAR_SPEED],
            values[libsumo.VAR_ACCELERATION],
            values[libsumo.VAR_ANGLE],
            lane,
            lane_pos,
            NOT_ON_APPROACH if length is None else max(0.0, length - lane_pos),
        )

    def _new_collisions(self) -> list[Collision]:
        new = []
        for c in libsumo.simulation.getCollisions():
            pair = (c.collider, c.victim)
            if pair in self._seen_pairs:
                continue
            self._seen_pairs.add(pair)
            new.append(Collision(
                collider=c.collider, victim=c.victim, kind=c.type, lane_id=c.lane, pos_m=c.pos,
                collider_speed_mps=c.colliderSpeed, victim_speed_mps=c.victimSpeed,
            ))
        return new

    def apply(self, commands: Sequence[AnyCommand]) -> None:
        """Apply actuation; commands for vehicles that already left are ignored."""
        present = self._present
        for cmd in commands:
            if isinstance(cmd, SetLight):
                libsumo.trafficlight.setRedYellowGreenState(cmd.tls_id, cmd.state)
            elif cmd.vehicle_id not in present:
                continue
            elif isinstance(cmd, SetSpeed):
                libsumo.vehicle.setSpeed(cmd.vehicle_id, cmd.speed_mps)
            elif isinstance(cmd, SetSpeedMode):
                libsumo.vehicle.setSpeedMode(cmd.vehicle_id, cmd.speed_mode)
            elif isinstance(cmd, SetLaneChangeMode):
                libsumo.vehicle.setLaneChangeMode(cmd.vehicle_id, cmd.lane_change_mode)
            elif isinstance(cmd, SetDisplay) and self._displays is not None:
                self._displays[cmd.vehicle_id] = cmd.state
        if self._displays is not None:
            self._render_displays()

    def _render_displays(self) -> None:
        """The signal head shows, for each approach lane's links, what the display of the
        lane's front vehicle shows; red where a lane is empty or its front vehicle has no
        live light."""
        assert self._displays is not None
        chars = ["r"] * self._link_count
        for lane, vid in self._front.items():
            shown = self._displays.get(vid, "")
            if len(shown) != self._link_count:
                continue  # no live light (or not this junction's): red
            for link in self._links_of_lane[lane]:
                chars[link] = shown[link]
        state = "".join(chars)
        if state != self._head_shown:
            self._head_shown = state
            libsumo.trafficlight.setRedYellowGreenState(self._tls_id, state)

    @property
    def vehicles_in_network(self) -> int:
        return libsumo.vehicle.getIDCount()

    def backlog(self) -> Backlog:
        """The vehicles due that SUMO could not insert yet: ids, station types, and how
        long each has waited (for the metrics only)."""
        ids = list(libsumo.simulation.getPendingVehicles())
        types = [self._station_type(libsumo.vehicle.getTypeID(vid)) for vid in ids]
        waited = [round(libsumo.vehicle.getDepartDelay(vid), 3) for vid in ids]
        return Backlog(ids, types, waited)

    @property
    def vehicles_expected(self) -> int:
        return libsumo.simulation.getMinExpectedNumber()

    @staticmethod
    def version() -> str:
        """SUMO's version, as libsumo says it."""
        return str(libsumo.getVersion()[1])


def _front_vehicles(states: list[VehicleState],
                    links_of_lane: dict[str, list[int]]) -> dict[str, str]:
    """Per signalled approach lane, the vehicle on it nearest the stop line."""
    front: dict[str, VehicleState] = {}
    for s in states:
        if s.lane_id in links_of_lane:
            known = front.get(s.lane_id)
            if known is None or s.lane_pos_m > known.lane_pos_m:
                front[s.lane_id] = s
    return {lane: s.vehicle_id for lane, s in front.items()}
