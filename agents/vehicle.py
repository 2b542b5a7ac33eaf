"""The agent of an ordinary connected, autonomous vehicle.

It beacons its own state, keeps what the channel delivered (signal states,
its reservation) and drives by how its junction is crossed (agents.junction.Crossing):
under a physical light SUMO makes it obey the signal head; at an unsignalled junction
it turns a valid reservation into a speed command, or stops before the line; under a
virtual light it obeys the newest light it has heard itself (its in-vehicle display),
and stops before the line when it has heard none. It knows only its own ground truth,
its own type's limits, the junction's map and its inbox.
"""

from __future__ import annotations

from typing import Annotated

import msgspec

from agents.heard_lights import HeardLights, is_newer
from agents.junction import Crossing, JunctionKnowledge
from agents.virtual_light import VtlPicConfig
from comms.agent import StepInput, StepOutput
from comms.frames import LATE_REPORT_MAX_NS, Beacon, Frame, Reservation, SignalState, StationType
from comms.kinematics import (
    glide_speed,
    latest_arrival,
    latest_speed_to_line,
    stop_speed,
    time_to_line,
)
from comms.quantities import NonNegative, Positive, PositiveInt
from comms.radio import Radio
from comms.units import NS_PER_S, s_to_ns
from comms.wire import (
    AgentLog,
    SetDisplay,
    SetLaneChangeMode,
    SetSpeed,
    SetSpeedMode,
    Spawn,
    VehicleState,
)

_SPEED_DEADBAND_MPS = 0.1  # a new speed command only for a change at least this big
_MIN_TO_GO_S = 0.1  # time-to-arrival floor when deriving a speed
_CREEP_MPS = 0.3  # below this a fail-safe approach becomes a stop
_HALT_MPS = 0.1  # SUMO's halting threshold
# A vehicle halted this close to its stop line is the one the light holds, not a follower
# in a queue (SUMO stops at a red light within a metre or so of the line).
_STOPPED_AT_LINE_M = 5.0
BeaconHz = Annotated[float, msgspec.Meta(gt=0.0, le=100.0)]


class VehicleAgentConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Vehicle-side radio behaviour."""

    beacon_hz: BeaconHz = 10.0  # ETSI CAM / SAE BSM nominal rate
    ev_request_interval_s: Positive = 0.5  # an EV repeats EvRequest this often until acknowledged
    ev_request_dist_m: Positive = 200.0  # an EV asks for priority within this distance of the line
    ev_clear_repeats: PositiveInt = 3  # EvClear is sent this many times (it may be lost)
    # -- at a reservation-controlled (unsignalled) junction ---------------------------
    # Braking to stop before the line without a reservation (or, under a virtual light,
    # at its red, or at a yellow it can still stop for at this rate).
    failsafe_decel_mps2: Positive = 3.0
    stop_margin_m: NonNegative = 1.0  # a fail-safe stop ends this far before the stop line
    # A vehicle times its arrival with its own type's limits (Spawn.limits): it accelerates
    # to the line at its accel, SUMO brakes it for a turn's lower speed limit at its decel,
    # and it drives at most at the lower of its top speed and its approach's speed limit.
    # An early vehicle glides: it keeps the constant speed that brings it to the line at its
    # time, changing to the line's speed at the last moment (it crosses at speed, without
    # stopping). A glide slower than this is not driven: the vehicle waits instead.
    min_glide_mps: Positive = 3.0
    # SUMO speed mode while approaching it: 55 = 31 (safe speed, accel/decel limits, red
    # light) without bit 3 (right of way at intersections) and with bit 5 (disregard right
    # of way inside the junction): SUMO arbitrates nothing, collisions show.
    junction_speed_mode: int = 55
    # SUMO lane change mode there: 513 = strategic changes only (bits 0-1 = 1), respecting
    # others (bits 8-9 = 2): no cooperative, speed-gain or keep-right changes, so a car
    # stays on the lane of the movement its slot is for (seen without: a car moved to the
    # next lane 12 m before the line, onto another path, and was hit there).
    junction_lane_change_mode: int = 513
    # -- at a vtl-pic junction: the virtual light the vehicles run themselves ---------
    vtl_pic: VtlPicConfig = VtlPicConfig()


def every_n_steps(interval_s: float, step_ns: int) -> int:
    return max(1, round(interval_s * NS_PER_S / step_ns))


class VehicleAgent:
    listens: tuple[str, ...] = ("Reservation", "SignalState", "EvAck")
    station_type: StationType = "car"

    def __init__(
        self,
        spawn: Spawn,
        config: VehicleAgentConfig,
        step_ns: int,
        spawn_k: int,
        junction: JunctionKnowledge,
        crossing: Crossing = "light",
    ) -> None:
        """junction: the junction's map, as the vehicle knows it; crossing: how it crosses."""
        self.agent_id = spawn.vehicle_id
        self.spawn = spawn
        self.config = config
        self.limits = spawn.limits
        self.crossing: Crossing = crossing
        self.radio = Radio(spawn.vehicle_id, self.station_type)
        self.junction = junction
        self._step_ns = step_ns
        self._beacon_every = every_n_steps(1.0 / config.beacon_hz, step_ns)
        self._beacon_phase = spawn_k % self._beacon_every
        self.signal: SignalState | None = None  # the newest light heard (by send time)
        self.reservation: Reservation | None = None
        self._commanded_speed_mps = -1.0  # -1: SUMO drives (its default)
        self._intent_lane = ""
        self._intent_value = ("", "")
        self._line_speed_mps = 0.0  # of the movement ahead (0: the approach's limit)
        self._lane_leads_on = True  # the lane it is on leads to its next edge
        self._void_rev = -1  # reservations up to this revision were given up
        self.reservation_required = crossing == "reservation"
        self._light_timeout_ns = s_to_ns(config.vtl_pic.light_timeout_s)
        self.lights = HeardLights(junction.tls_id, self._light_timeout_ns)
        self._vetoed: frozenset[int] = frozenset()  # links held yellow: two lights disagree
        self._displayed: str | None = None  # what it last said its display shows
        self._modes_sent = False
        self._in_failsafe = False
        self._failsafe_counted = False
        self._committed = False  # late on its plan and unable to stop: crosses at speed
        self._late_ns = 0  # its late report (Beacon.late_ns) for the reservation it holds
        self._report_now = False  # it has just fallen late: a beacon goes at once

    def step(self, step: StepInput) -> StepOutput:
        out = StepOutput()
        for frame in step.inbox:
            self.receive(frame, step.state, step.t_ns)
        state = step.state
        if state is None:  # not in the network this step (should not happen)
            return out
        self.obey(step, state, out)
        due = step.k % self._beacon_every == self._beacon_phase or self._report_now
        if not step.event and due:
            self._report_now = False
            out.frames.append(self.beacon(step.t_ns, state))
        return out

    def receive(self, frame: Frame, state: VehicleState | None = None, t_ns: int = 0) -> None:
        if isinstance(frame, SignalState):
            if frame.tls_id == self.junction.tls_id and is_newer(frame, self.signal):
                self.signal = frame
            self.lights.heard(frame)
        elif (
            isinstance(frame, Reservation)
            and self.agent_id in frame.dest
            and (self.reservation is None or frame.revision > self.reservation.revision)
            and (state is None or self._can_wait_for(frame, state, t_ns))
        ):
            self.reservation = frame  # revisions are unique and increasing per ITC

    def _can_wait_for(self, frame: Reservation, state: VehicleState, t_ns: int) -> bool:
        """Whether the vehicle can still be as late as a newer reservation asks.

        One that can no longer stop before the line, braking as hard as it can
        (its type's decel), and is asked to be later than that braking
        leaves it would only crawl into the junction: it keeps the reservation it drives,
        and its beacons go on reporting that one, so that the ITC keeps it binding. (The
        ITC refuses such a change itself, but it decides on beacons that may be old.)
        """
        d = state.dist_to_stop_m
        held = self.valid_reservation(t_ns)
        if not self.reservation_required or held is None or d < 0:
            return True
        latest_s = latest_arrival(d, state.speed_mps, self.limits.decel_mps2)
        return self._own_time_ns(frame) <= t_ns + latest_s * NS_PER_S

    def _own_time_ns(self, res: Reservation) -> int:
        """Its own time at the line in a platoon's reservation: the leader's plus a headway
        per member ahead of it."""
        return res.arrive_t_ns + res.dest.index(self.agent_id) * res.headway_ns

    def valid_reservation(self, t_ns: int) -> Reservation | None:
        res = self.reservation
        return res if (res is not None and t_ns <= res.valid_until_ns
                       and res.revision > self._void_rev) else None

    def obey(self, step: StepInput, state: VehicleState, out: StepOutput) -> None:
        if self.crossing == "reservation":
            wanted = self._reserved_speed(step, state, out)
        elif self.crossing == "virtual-light":
            self._show(step, state, out)
            return
        else:
            res = self.valid_reservation(step.t_ns)
            wanted = res.target_speed_mps if res is not None else -1.0
        last = self._commanded_speed_mps
        # Every decrease is sent (a held higher speed could break a stopping bound); an
        # increase only when it is worth a command.
        if wanted != last and (
            wanted < 0 or last < 0 or wanted < last or wanted - last >= _SPEED_DEADBAND_MPS
        ):
            self._commanded_speed_mps = wanted
            out.commands.append(SetSpeed(vehicle_id=self.agent_id, speed_mps=wanted))

    def _reserved_speed(self, step: StepInput, state: VehicleState, out: StepOutput) -> float:
        """At an unsignalled junction: arrive at the reserved time, or stop before the line."""
        cfg = self.config
        if not self._modes_sent:
            self._modes_sent = True
            out.commands.append(SetSpeedMode(vehicle_id=self.agent_id,
                                             speed_mode=cfg.junction_speed_mode))
            out.commands.append(SetLaneChangeMode(
                vehicle_id=self.agent_id, lane_change_mode=cfg.junction_lane_change_mode))
        d = state.dist_to_stop_m
        if d < 0:  # crossing or past the junction: SUMO drives
            self._report(0)
            self._in_failsafe = False
            self._committed = False
            return -1.0
        if not self._lane_leads_to_exit(state.lane_id):
            # SUMO moved it to a lane that does not lead to its exit: its slot was for the
            # lane it left, and to get back SUMO may brake it hard (it would cross late and
            # slow). It gives the slot up and stops; the ITC plans it again from its lane.
            if self.reservation is not None:
                self._void_rev = max(self._void_rev, self.reservation.revision)
            self._committed = False
            self._report(0)
            return self._failsafe_speed(step, state, d, out)
        res = self.valid_reservation(step.t_ns)
        if res is None:
            self._report(0)
        else:
            my_t = self._own_time_ns(res)
            cap = self._cap(state.lane_id)
            line_speed = self._line_speed(state.lane_id)
            at_line = line_speed if 0 < line_speed < cap else cap
            soonest_s = time_to_line(d, state.speed_mps, self.limits.accel_mps2, cap, at_line,
                                     self.limits.decel_mps2)
            self._report(step.t_ns + round(soonest_s * NS_PER_S) - my_t)
            if step.t_ns <= my_t + res.late_tolerance_ns:
                self._in_failsafe = False
                self._failsafe_counted = False
                return self._arrival_speed(d, (my_t - step.t_ns) / NS_PER_S, at_line, cap,
                                           soonest_s)
            cannot_stop = stop_speed(d - cfg.stop_margin_m,
                                     cfg.failsafe_decel_mps2) < state.speed_mps
            if cannot_stop and (self._committed or not self._in_failsafe):
                # Fell late while on the plan, and can no longer stop before the line:
                # braking would only crawl into the junction. It crosses at speed, in the
                # shortest time; the ITC sees it in the beacons and keeps the junction
                # clear for it. (A car already braking for the line keeps braking.)
                self._committed = True
                return self._cap(state.lane_id)
            # Able to stop again (SUMO held it back: a car ahead, a lane change), it does:
            # a late car that has come to a halt is not let into the junction on its own.
            self._committed = False
        return self._failsafe_speed(step, state, d, out)

    def _report(self, late_ns: int) -> None:
        """Its late report (Beacon.late_ns): how late it will be at the soonest, 0 when on
        time. Falling later than a step's worth of it sends a beacon at once, whatever the
        beacon rate: the ITC re-plans (or keeps the junction clear for) a late vehicle."""
        late_ns = min(max(late_ns, 0), LATE_REPORT_MAX_NS)  # a hostile slot's times too
        if late_ns > self._step_ns >= self._late_ns:
            self._report_now = True
        self._late_ns = late_ns

    def _arrival_speed(self, d: float, to_go_s: float, at_line: float, cap: float,
                       soonest_s: float) -> float:
        """Speed now so as to reach the line at the reserved time, never before it.

        An early vehicle glides (kinematics.glide_speed): the constant speed from which
        changing to the line's speed at the last moment (its accel up to the cap, or SUMO's
        braking for a turn's lower speed `at_line`) reaches the line at the reserved time, so
        it crosses at speed without stopping. When that glide would be slower than
        `min_glide_mps` it waits instead: the highest speed from which even full
        acceleration does not reach the line before its time (it slows down, to a halt if
        need be, then accelerates). A late one (`soonest_s`, going all out, is no earlier
        than its time) goes at the cap.
        """
        cfg = self.config
        a, b = self.limits.accel_mps2, self.limits.decel_mps2
        if to_go_s <= soonest_s:  # due, or late: all out
            return cap
        glide = glide_speed(d, to_go_s, a, cap, at_line, b, cfg.min_glide_mps)
        if glide is not None:
            return glide
        return latest_speed_to_line(d, to_go_s, a, cap, at_line, b)

    def _failsafe_speed(self, step: StepInput, state: VehicleState, d: float,
                        out: StepOutput) -> float:
        """No valid reservation (never received, lost, expired, missed): stop before the
        line, counted once per episode."""
        wanted = self._stop_speed(state, d)
        self._in_failsafe = True
        if wanted == 0.0 and state.speed_mps < _HALT_MPS and not self._failsafe_counted:
            self._failsafe_counted = True  # one stop per episode without a reservation
            out.logs.append(AgentLog(agent_id=self.agent_id, topic="failsafe",
                                     data={"dist_m": d, "had_reservation":
                                           self.reservation is not None}))
        return wanted

    def _stop_speed(self, state: VehicleState, d: float) -> float:
        """The speed now from which braking at failsafe_decel ends before the line."""
        cfg = self.config
        wanted = min(self._cap(state.lane_id),
                     stop_speed(d - cfg.stop_margin_m, cfg.failsafe_decel_mps2))
        return 0.0 if wanted < _CREEP_MPS else wanted

    def _cap(self, lane_id: str) -> float:
        """The highest speed it drives on this lane: its top speed, under the lane's limit."""
        return self.limits.cap_mps(self.junction.lane_speeds_mps.get(lane_id, 0.0))

    # -- under a virtual light (vtl-pic) ---------------------------------------------
    def own_light(self, t_ns: int) -> str | None:
        """The states of the light it runs itself (vtl-pic, while it leads); None here."""
        return None

    def display(self, t_ns: int) -> str:
        """What its in-vehicle display shows now (agents.heard_lights): the newest live
        light it heard, or the one it runs; a green held yellow where two live lights
        disagree on it, or whose announced end has passed; "" when it has no live light."""
        shown, self._vetoed = self.lights.display(t_ns, self.own_light(t_ns))
        return shown

    def without_light(self, t_ns: int, shown: str) -> bool:
        """Whether it is held for want of a light (a halt then is a fail-safe stop)."""
        return not shown

    def _show(self, step: StepInput, state: VehicleState, out: StepOutput) -> None:
        """Under a virtual light: say what its display shows when that changes (the run
        makes SUMO's signal head show each lane's front vehicle's display: it stops at its
        red, as at a light), and count a halt before the line with no live light, or with
        its own link held because two live lights disagree on it."""
        shown = self.display(step.t_ns)
        if shown != self._displayed:
            self._displayed = shown
            out.commands.append(SetDisplay(vehicle_id=self.agent_id, state=shown))
        d = state.dist_to_stop_m
        held = self._vetoed and self.junction.link_of(
            state.lane_id, self.next_edge(state)) in self._vetoed
        if d < 0 or not (held or self.without_light(step.t_ns, shown)):
            self._failsafe_counted = False
        elif (state.speed_mps < _HALT_MPS and d <= _STOPPED_AT_LINE_M
              and not self._failsafe_counted):
            self._failsafe_counted = True  # one stop per episode without a live light
            data: dict[str, object] = {"dist_m": d, "had_light": self.signal is not None}
            if held:
                data["lights_disagree"] = True
            out.logs.append(AgentLog(agent_id=self.agent_id, topic="failsafe", data=data))

    def next_edge(self, state: VehicleState) -> str:
        return self._intent(state.lane_id)[0]

    def _lane_leads_to_exit(self, lane_id: str) -> bool:
        """The lane it is on has a movement to its next edge (or the map does not say)."""
        self._intent(lane_id)  # the cache holds it with the intent
        return self._lane_leads_on

    def _line_speed(self, lane_id: str) -> float:
        """Speed limit of the path ahead through the junction, seen from a lane (0: the
        approach's own)."""
        self._intent(lane_id)  # the cache holds it with the intent
        return self._line_speed_mps

    def _intent(self, lane_id: str) -> tuple[str, str]:
        """(next edge, turn at the junction) seen from a lane; cached, lanes change rarely."""
        if lane_id != self._intent_lane:
            edge = lane_id.rsplit("_", 1)[0]
            route = self.spawn.route
            next_edge = ""
            if edge in route and route.index(edge) + 1 < len(route):
                next_edge = route[route.index(edge) + 1]
            junction = self.junction
            self._intent_lane = lane_id
            self._intent_value = (next_edge, junction.turns.get((edge, next_edge), ""))
            self._line_speed_mps = junction.line_speeds.get((edge, next_edge), 0.0)
            self._lane_leads_on = (junction.turn_lanes is None
                                   or (edge, next_edge) not in junction.turns
                                   or (lane_id, next_edge) in junction.turn_lanes)
        return self._intent_value

    def beacon(self, t_ns: int, state: VehicleState) -> Beacon:
        next_edge, turn = self._intent(state.lane_id)
        return self.radio.frame(
            Beacon,
            t_ns,
            (state.x_m, state.y_m),
            heading_deg=state.heading_deg,
            speed_mps=state.speed_mps,
            accel_mps2=state.accel_mps2,
            lane_id=state.lane_id,
            dist_to_stop_m=state.dist_to_stop_m,
            next_edge_id=next_edge,
            turn=turn,
            length_m=self.spawn.length_m,
            reservation_rev=res.revision if (res := self.valid_reservation(t_ns)) else -1,
            late_ns=self._late_ns if res is not None else 0,
        )

