"""The vehicle agent at an unsignalled junction: cross on a reservation, else stop before."""

from __future__ import annotations

import math

from agents.junction import JunctionKnowledge
from agents.vehicle import VehicleAgent, VehicleAgentConfig
from comms import kinematics as kin
from comms.agent import StepInput, StepOutput
from comms.frames import Beacon, Frame, Reservation
from comms.wire import SetLaneChangeMode, SetSpeed, SetSpeedMode
from tests import factories as f

S = f.NS_PER_S
STEP = f.STEP_NS
DT = STEP / S
TURNS = f.turns_of(f.junction_map())
JUNCTION = JunctionKnowledge(turns=TURNS)
CFG = VehicleAgentConfig()
LATE = S // 2
H = round(1.6 * S)


def _agent(vid: str = "v1") -> VehicleAgent:
    return VehicleAgent(f.spawn(vid, route=("N_in", "S_out")), VehicleAgentConfig(), STEP, 0,
                        JUNCTION, "reservation")


def _bound(d: float) -> float:
    """Highest speed from which the fail-safe deceleration stops before the stop margin."""
    return math.sqrt(2.0 * CFG.failsafe_decel_mps2 * max(d - CFG.stop_margin_m, 0.0))


class Drive:
    """One vehicle: its agent, and a point-mass that follows the speed commands."""

    def __init__(self, agent: VehicleAgent, d: float, v: float, line_speed: float = 0.0) -> None:
        """line_speed > 0: a turn's lower limit, to which the mass brakes at 4.5 m/s^2 before
        the line whatever it was told (SUMO's car following does so)."""
        self.agent, self.d, self.v = agent, d, v
        self.line_speed = line_speed
        self.k = 0
        self.commanded = -1.0
        self.outs: list[StepOutput] = []
        self.crossed_t_ns: int | None = None
        self.lane = "N_in_0"

    @property
    def t_ns(self) -> int:
        return self.k * STEP

    def step(self, *inbox: Frame, move: bool = True) -> StepOutput:
        state = f.state(self.agent.agent_id, dist_to_stop_m=self.d if self.d >= 0 else -1.0,
                        speed_mps=self.v, lane_id=self.lane)
        out = self.agent.step(StepInput(self.k, self.t_ns, state, inbox))
        for cmd in out.commands:
            if isinstance(cmd, SetSpeed):
                self.commanded = cmd.speed_mps
        self.outs.append(out)
        if move:
            target = self.v if self.commanded < 0 else self.commanded
            if self.line_speed > 0 and self.d >= 0:
                target = min(target, math.sqrt(self.line_speed**2 + 2.0 * 4.5 * self.d))
            self.v = max(min(target, self.v + 2.6 * DT), self.v - 4.5 * DT, 0.0)
            before = self.d
            self.d -= self.v * DT
            if before >= 0 > self.d and self.crossed_t_ns is None:
                # Interpolated time at the line.
                self.crossed_t_ns = self.t_ns + round(before / self.v * S)
        self.k += 1
        return out

    def beacon(self) -> Beacon:
        (b,) = [x for x in self.outs[-1].frames if isinstance(x, Beacon)]
        return b

    def logs(self, topic: str) -> list:
        return [log for out in self.outs for log in out.logs if log.topic == topic]


def _res(dest: tuple[str, ...] = ("v1",), revision: int = 1, arrive_s: float = 4.0,
         valid_s: float | None = None, t_ns: int = 0) -> Reservation:
    arrive = round(arrive_s * S)
    clear = arrive + (len(dest) - 1) * H + 3 * S
    return f.reservation(dest, t_ns=t_ns, arrive_t_ns=arrive, clear_t_ns=clear,
                         valid_until_ns=clear + LATE if valid_s is None else round(valid_s * S),
                         revision=revision, headway_ns=H, late_tolerance_ns=LATE)


def test_speed_mode_is_sent_once() -> None:
    drive = Drive(_agent(), 80.0, 10.0)
    for _ in range(10):
        drive.step()
    modes = [c for out in drive.outs for c in out.commands
             if isinstance(c, SetSpeedMode | SetLaneChangeMode)]
    assert modes == [SetSpeedMode(vehicle_id="v1", speed_mode=CFG.junction_speed_mode),
                     SetLaneChangeMode(vehicle_id="v1",
                                       lane_change_mode=CFG.junction_lane_change_mode)]
    assert modes[0].speed_mode == 55


def test_without_reservation_it_stops_before_the_line() -> None:
    drive = Drive(_agent(), 60.0, 13.89)
    for _ in range(150):
        drive.step()
        assert drive.commanded >= 0
    for out_d, out in zip(_distances(drive), drive.outs, strict=True):
        for cmd in out.commands:
            if isinstance(cmd, SetSpeed):
                assert cmd.speed_mps <= _bound(out_d) + 1e-9, (out_d, cmd)
    assert drive.d >= 0 and drive.v == 0.0 and drive.commanded == 0.0
    assert drive.crossed_t_ns is None
    (log,) = drive.logs("failsafe")
    assert log.agent_id == "v1" and log.data["had_reservation"] is False
    assert log.data["dist_m"] <= CFG.stop_margin_m + 0.5


def _distances(drive: Drive) -> list[float]:
    """Distance to the line at each step of a Drive, replayed from its beacons."""
    out = []
    for o in drive.outs:
        (b,) = [x for x in o.frames if isinstance(x, Beacon)]
        out.append(b.dist_to_stop_m)
    return out


def test_commanded_speed_never_exceeds_the_stopping_bound_while_creeping_up() -> None:
    """Held up behind others, the vehicle moves slower than commanded: the command must still
    respect the bound at every distance (the deadband must not keep a stale, higher one)."""
    agent = _agent()
    commanded, d = -1.0, 30.0
    for k in range(600):
        state = f.state("v1", dist_to_stop_m=d, speed_mps=0.5)
        out = agent.step(StepInput(k, k * STEP, state, ()))
        for cmd in out.commands:
            if isinstance(cmd, SetSpeed):
                commanded = cmd.speed_mps
        assert commanded <= _bound(d) + 1e-9, (d, commanded, _bound(d))
        d = max(d - 0.05, 0.0)


def test_zero_near_the_line_and_one_failsafe_log_per_halt() -> None:
    drive = Drive(_agent(), CFG.stop_margin_m + 0.01, 0.0)
    for _ in range(20):
        drive.step(move=False)
    assert drive.commanded == 0.0
    assert len(drive.logs("failsafe")) == 1


def test_with_a_reservation_it_arrives_at_its_own_member_time() -> None:
    for index, dest in ((0, ("v1", "v0")), (1, ("v0", "v1")), (2, ("v0", "vx", "v1"))):
        drive = Drive(_agent(), 80.0, 10.0)
        res = _res(dest, arrive_s=10.0)
        drive.step(res)
        for _ in range(300):
            drive.step()
            if drive.crossed_t_ns is not None:
                break
        own = res.arrive_t_ns + index * H
        assert drive.crossed_t_ns is not None, index
        # Not before its own time (a step of integration error aside), not after the tolerance.
        assert own - STEP <= drive.crossed_t_ns <= own + LATE, (
            index, drive.crossed_t_ns / S, own / S)
        assert drive.logs("failsafe") == []


def test_reservation_for_others_is_ignored() -> None:
    drive = Drive(_agent(), 30.0, 10.0)
    drive.step(_res(("v7",), arrive_s=3.0))
    assert drive.agent.reservation is None
    assert drive.beacon().reservation_rev == -1


def _failsafe_after(res: Reservation, t_s: float, d: float = 20.0) -> tuple[float, float]:
    """(command with the reservation at t_s, bound) for a vehicle at d, 10 m/s."""
    agent = _agent()
    first = agent.step(StepInput(0, 0, f.state("v1", dist_to_stop_m=60.0), (res,)))
    k = round(t_s * S / STEP)
    out = agent.step(StepInput(k, k * STEP, f.state("v1", dist_to_stop_m=d, speed_mps=10.0), ()))
    commanded = [c.speed_mps for o in (first, out) for c in o.commands if isinstance(c, SetSpeed)]
    return commanded[-1], _bound(d)


def test_expired_reservation_means_stop_before_the_line() -> None:
    # Arrive at 4 s with 0.5 s tolerance, but void from 3 s on.
    res = _res(arrive_s=4.0, valid_s=3.0)
    go, _ = _failsafe_after(res, 2.9)
    assert go == f.CAR.max_speed_mps  # still valid: it is late, it goes
    stop, bound = _failsafe_after(res, 3.1)
    assert stop <= bound < f.CAR.max_speed_mps


def test_missed_reservation_means_stop_before_the_line() -> None:
    res = _res(arrive_s=4.0)  # valid until well after
    go, _ = _failsafe_after(res, 4.5)  # exactly at the end of the tolerance
    assert go == f.CAR.max_speed_mps
    stop, bound = _failsafe_after(res, 4.6)
    assert stop <= bound < f.CAR.max_speed_mps
    # For the second member the window is a headway later.
    go, _ = _failsafe_after(_res(("v0", "v1"), arrive_s=4.0), 5.9)
    assert go == f.CAR.max_speed_mps
    stop, bound = _failsafe_after(_res(("v0", "v1"), arrive_s=4.0), 6.3)
    assert stop <= bound


def test_missed_reservation_halt_is_logged_as_failsafe_with_a_reservation() -> None:
    drive = Drive(_agent(), 20.0, 0.0)
    drive.step(_res(arrive_s=0.5), move=False)
    for _ in range(200):
        drive.step()
    assert drive.crossed_t_ns is None and drive.d >= 0
    (log,) = drive.logs("failsafe")
    assert log.data["had_reservation"] is True


def test_newer_revision_replaces_an_older_one_which_is_then_ignored() -> None:
    drive = Drive(_agent(), 60.0, 10.0)
    drive.step(_res(revision=5, arrive_s=20.0), move=False)
    assert drive.beacon().reservation_rev == 5
    drive.step(_res(revision=3, arrive_s=5.0), move=False)  # older: ignored
    assert drive.agent.reservation is not None and drive.agent.reservation.revision == 5
    assert drive.beacon().reservation_rev == 5
    slow = drive.commanded
    drive.step(_res(revision=7, arrive_s=5.0), move=False)  # newer: replaces
    assert drive.beacon().reservation_rev == 7
    assert drive.commanded > slow  # it now heads for the earlier time


def test_beacon_carries_the_revision_of_the_valid_reservation_only() -> None:
    drive = Drive(_agent(), 60.0, 0.0)
    drive.step(move=False)
    assert drive.beacon().reservation_rev == -1
    drive.step(_res(revision=9, arrive_s=3.0, valid_s=1.0), move=False)
    assert drive.beacon().reservation_rev == 9
    while drive.t_ns <= S:
        drive.step(move=False)
    assert drive.beacon().reservation_rev == 9  # at t = valid_until: still valid
    drive.step(move=False)
    assert drive.beacon().reservation_rev == -1  # expired


def test_after_crossing_it_gives_control_back() -> None:
    drive = Drive(_agent(), 3.0, 5.0)
    drive.step(_res(arrive_s=0.5))
    assert drive.commanded > 0
    while drive.d >= 0:
        drive.step()
    out = drive.step()  # the first step past the line
    assert SetSpeed(vehicle_id="v1", speed_mps=-1.0) in out.commands
    assert drive.commanded == -1.0
    out = drive.step()
    assert not any(isinstance(c, SetSpeed) for c in out.commands)  # once


def test_late_on_its_plan_and_unable_to_stop_it_crosses_at_speed() -> None:
    # On its plan until the tolerance ran out, held back (a slow leader, here: frozen
    # speed), 8 m before the line at 10 m/s: no fail-safe braking could stop it there.
    drive = Drive(_agent(), 28.0, 10.0)
    drive.step(_res(arrive_s=1.5), move=False)
    assert drive.commanded > 0
    while drive.t_ns <= round(1.5 * S) + LATE:
        drive.step(move=False)
        drive.d -= 10.0 * DT  # held at 10 m/s whatever it was told
    assert _bound(drive.d) < drive.v  # it cannot stop before the line any more
    drive.step()
    assert drive.commanded == f.CAR.max_speed_mps  # not a crawl into the junction
    assert not drive.logs("failsafe")
    while drive.d >= 0:
        drive.step()
        assert drive.commanded == f.CAR.max_speed_mps  # and it stays committed to cross


def test_a_committed_car_that_was_held_to_a_halt_stops_and_stays() -> None:
    # Committed (late, unable to stop), then SUMO holds it back to a halt before the line
    # (a lane change it must make first): it does not cross late on its own, it waits.
    drive = Drive(_agent(), 28.0, 10.0)
    drive.step(_res(arrive_s=1.5, valid_s=10.0), move=False)
    while drive.t_ns <= round(1.5 * S) + LATE:
        drive.step(move=False)
        drive.d -= 10.0 * DT
    drive.step()
    assert drive.commanded == f.CAR.max_speed_mps  # committed
    drive.d, drive.v = 0.5, 0.0  # held to a halt just before the line
    for _ in range(30):
        drive.step(move=False)
    assert drive.commanded == 0.0 and drive.crossed_t_ns is None


def test_moved_to_a_lane_that_does_not_lead_to_its_exit_it_gives_its_slot_up() -> None:
    # Only N_in_0 leads to S_out. SUMO moves the car to N_in_1 (then back): the slot was
    # for the lane it left, so it gives it up and stops; only a newer one lets it go.
    junction = JunctionKnowledge(turns=TURNS, turn_lanes=frozenset({("N_in_0", "S_out")}))
    agent = VehicleAgent(f.spawn("v1", route=("N_in", "S_out")), CFG, STEP, 0, junction,
                         "reservation")
    drive = Drive(agent, 60.0, 10.0)
    drive.step(_res(revision=3, arrive_s=8.0))
    drive.step()
    assert drive.beacon().reservation_rev == 3
    drive.lane = "N_in_1"
    for _ in range(150):
        drive.step()
    assert drive.beacon().reservation_rev == -1
    assert drive.crossed_t_ns is None and drive.v == 0.0 and drive.commanded == 0.0
    drive.lane = "N_in_0"  # back on its lane: the old slot stays given up
    drive.step(_res(revision=3, arrive_s=20.0))  # a late copy of it changes nothing
    assert drive.beacon().reservation_rev == -1 and drive.commanded == 0.0
    drive.step(_res(revision=4, arrive_s=25.0))
    assert drive.beacon().reservation_rev == 4


def test_late_but_able_to_stop_it_stops_before_the_line() -> None:
    drive = Drive(_agent(), 60.0, 10.0)
    drive.step(_res(arrive_s=1.0), move=False)  # far too soon: it cannot make it
    for _ in range(300):
        drive.step()
    assert drive.crossed_t_ns is None and drive.d >= 0
    assert drive.commanded == 0.0


def test_a_turning_vehicle_times_its_arrival_with_the_braking_for_the_turn() -> None:
    """SUMO brakes a right-turner to its turn's 6.5 m/s before the line. Timed as if it could
    go on at the cap, such a car is late; knowing the turn's speed, it arrives on time."""
    route, line_speed = ("N_in", "W_out"), 6.5
    cap = f.CAR.max_speed_mps
    # Coming at the cap 60 m out, due 0.3 s after the soonest it can make with the braking.
    soonest_s = kin.time_to_line(60.0, cap, f.CAR.accel_mps2, cap, line_speed, 4.5)
    due_ns = round((soonest_s + 0.3) * S)
    errors = {}
    for knows in (True, False):
        junction = JunctionKnowledge(turns=TURNS,
                                     line_speeds={route: line_speed} if knows else {})
        agent = VehicleAgent(f.spawn("v1", route=route), CFG, STEP, 0, junction, "reservation")
        drive = Drive(agent, 60.0, cap, line_speed=line_speed)
        drive.step(_res(arrive_s=due_ns / S))
        for _ in range(200):
            drive.step()
        assert drive.crossed_t_ns is not None
        errors[knows] = (drive.crossed_t_ns - due_ns) / S
    assert -DT <= errors[True] <= 0.15, errors
    assert errors[False] > errors[True] + 0.1, errors  # without it, late by the braking


def test_an_early_vehicle_glides_to_its_time_without_stopping() -> None:
    """Due 4 s after its soonest arrival, 80 m out: it slows to a glide, accelerates at the
    end and crosses at the cap at its time. Waiting instead (a glide floor above any glide)
    it comes to a halt first; both are on time."""
    cap = f.CAR.max_speed_mps
    soonest_s = kin.time_to_cover(80.0, 10.0, f.CAR.accel_mps2, cap)
    due_ns = round((soonest_s + 4.0) * S)
    lowest = {}
    for min_glide in (CFG.min_glide_mps, cap):
        config = VehicleAgentConfig(min_glide_mps=min_glide)
        agent = VehicleAgent(f.spawn("v1", route=("N_in", "S_out")), config, STEP, 0,
                             JUNCTION, "reservation")
        drive = Drive(agent, 80.0, 10.0)
        drive.step(_res(arrive_s=due_ns / S))
        lowest[min_glide] = drive.v
        while drive.crossed_t_ns is None and drive.k < 400:
            drive.step()
            lowest[min_glide] = min(lowest[min_glide], drive.v)
        assert drive.crossed_t_ns is not None
        assert due_ns - STEP <= drive.crossed_t_ns <= due_ns + LATE
        assert drive.v > cap - 0.3  # at speed
    assert lowest[CFG.min_glide_mps] >= CFG.min_glide_mps - 0.1, lowest  # never stopped
    assert lowest[cap] < 0.1, lowest  # waiting instead: a halt


def test_a_vehicle_that_cannot_stop_keeps_its_slot_against_a_later_one() -> None:
    """8 m out at 12 m/s, due in 0.7 s: it can no longer stop before the line. A newer
    reservation 30 s later (the ITC decided on an old beacon) would have it brake into the
    junction: it keeps the one it drives, reports that revision, and crosses on time. The
    same newer reservation reaches a vehicle that can still stop: it takes it."""
    drive = Drive(_agent(), 8.0, 12.0)
    drive.step(_res(revision=1, arrive_s=0.7), move=False)
    drive.step(_res(revision=2, arrive_s=30.0, t_ns=drive.t_ns))
    assert drive.agent.reservation is not None and drive.agent.reservation.revision == 1
    assert drive.beacon().reservation_rev == 1
    while drive.crossed_t_ns is None and drive.k < 30:
        drive.step()
    assert drive.crossed_t_ns is not None and drive.crossed_t_ns <= round(0.7 * S) + LATE
    far = Drive(_agent(), 60.0, 12.0)
    far.step(_res(revision=1, arrive_s=5.0), move=False)
    far.step(_res(revision=2, arrive_s=30.0, t_ns=far.t_ns))
    assert far.agent.reservation is not None and far.agent.reservation.revision == 2


# -- its late report (Beacon.late_ns) --------------------------------------------------------

def test_on_its_plan_it_reports_itself_on_time_and_held_up_it_reports_how_late() -> None:
    drive = Drive(_agent(), 80.0, 10.0)
    res = _res(arrive_s=10.0)
    drive.step(res)
    while drive.t_ns < 5 * S:  # gliding to its time
        drive.step()
        assert drive.beacon().late_ns == 0
    drive.v = 0.0  # held to a halt (a car cutting in): even all out it cannot make it
    drive.step(move=False)
    soonest_s = kin.time_to_line(drive.d, 0.0, f.CAR.accel_mps2, f.CAR.max_speed_mps,
                                 f.CAR.max_speed_mps, f.CAR.decel_mps2)
    late_ns = drive.t_ns - STEP + round(soonest_s * S) - res.arrive_t_ns
    assert late_ns > 0
    assert drive.beacon().late_ns == late_ns
    assert drive.beacon().reservation_rev == res.revision  # late for that reservation


def test_without_a_reservation_its_beacons_report_no_lateness() -> None:
    drive = Drive(_agent(), 30.0, 0.0)
    for _ in range(10):
        drive.step()
        assert drive.beacon().late_ns == 0 and drive.beacon().reservation_rev == -1


def test_falling_late_it_beacons_at_once_whatever_its_beacon_rate() -> None:
    config = VehicleAgentConfig(beacon_hz=2.0)  # a beacon every 5th step
    agent = VehicleAgent(f.spawn("v1", route=("N_in", "S_out")), config, STEP, 0, JUNCTION,
                         "reservation")
    drive = Drive(agent, 80.0, 10.0)
    drive.step(_res(arrive_s=6.5))
    for _ in range(6):  # k = 1..6: the beacon of k = 5 only
        drive.step()
    assert [k for k, out in enumerate(drive.outs)
            if any(isinstance(x, Beacon) for x in out.frames)] == [0, 5]
    drive.v = 0.0  # k = 7: held up, late by seconds
    out = drive.step(move=False)
    (beacon,) = [x for x in out.frames if isinstance(x, Beacon)]
    assert beacon.late_ns > STEP
    out = drive.step(move=False)  # k = 8: still late, nothing new to say
    assert not [x for x in out.frames if isinstance(x, Beacon)]
