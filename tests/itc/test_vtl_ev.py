"""The vtl-ev controller, driven step by step with hand-made beacons (no SUMO).

A small harness stands in for the vehicles: each has an approach, an exit, a distance to
the stop line and a constant speed (or it drives the never-early law to its reservation);
it beacons every step (unless unheard), keeps the newest
Reservation addressed to it and reports that revision in its beacons.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec
import pytest

from comms import kinematics as kin
from comms.frames import Beacon, EvAck, Frame, Reservation, StationType
from comms.junction_map import JunctionMap
from comms.radio import Radio
from itc.config import ItcConfig
from itc.controller import Decision
from itc.view import ItcView
from itc.vtl_ev import VtlEvController
from tests import factories as f

S = f.NS_PER_S
STEP = f.STEP_NS
DT = STEP / S
JMAP = f.junction_map()
# Every platoon in the zone is planned at once (no grant horizon): the tests place vehicles
# far out and look at their slots; the horizon has a test of its own.
CFG = ItcConfig(grant_horizon_s=60.0)
VMAX = f.FLEET.max_speed_mps
_MOVEMENT = {(m.from_edge, m.to_edge): m.index for m in JMAP.movements}


def _ns(s: float) -> int:
    return round(s * S)


@dataclass
class Car:
    vid: str
    edge: str
    to: str
    dist: float
    speed: float = 0.0
    station: StationType = "car"
    heard: bool = True  # its beacons reach the ITC
    listens: bool = True  # Reservations reach it
    rev: int = -1
    held: Reservation | None = None
    seq: int = 0
    lane: int = 0  # index on its edge: the test map's movements all start from lane 0
    drives: bool = False  # with a reservation, it drives the never-early law to its time
    late_ns: int = 0  # its late report (Beacon.late_ns)

    def move(self, t_ns: int) -> None:
        r = self.held
        if self.drives and r is not None and self.dist >= 0:
            own = r.arrive_t_ns + r.dest.index(self.vid) * r.headway_ns
            wanted = kin.latest_speed(self.dist, (own - t_ns) / S, f.FLEET.accel_mps2, VMAX)
            self.speed = min(wanted, self.speed + f.FLEET.accel_mps2 * DT)
        self.dist -= self.speed * DT

    @property
    def movement(self) -> int | None:
        return _MOVEMENT.get((self.edge, self.to))

    def beacon(self, t_ns: int) -> Beacon:
        self.seq += 1
        return f.beacon(self.vid, self.seq, t_ns, station=self.station,
                        lane_id=f"{self.edge}_{self.lane}",
                        dist_to_stop_m=self.dist if self.dist >= 0 else -1.0,
                        speed_mps=self.speed, next_edge_id=self.to,
                        reservation_rev=self.rev, late_ns=self.late_ns)


class Junction:
    def __init__(self, *cars: Car, cfg: ItcConfig = CFG, jmap: JunctionMap = JMAP) -> None:
        self.cfg = cfg
        self.ctrl = VtlEvController(jmap, cfg, STEP, f.FLEET)
        self.view = ItcView(view_timeout_ns=_ns(cfg.view_timeout_s))
        self.radio = Radio("itc", "rsu")
        self.cars: dict[str, Car] = {}
        self.k = 0
        # (frame, {vehicle: (dist, speed)} when it was sent)
        self.issued: list[tuple[Reservation, dict[str, tuple[float, float]]]] = []
        self.add(*cars)

    def add(self, *cars: Car) -> None:
        for car in cars:
            self.cars[car.vid] = car

    @property
    def t_ns(self) -> int:
        return self.k * STEP

    def step(self, *extra: Frame, check: bool = True) -> Decision:
        t = self.t_ns
        inbox = tuple(c.beacon(t) for c in self.cars.values() if c.heard) + extra
        self.view.update(t, inbox)
        decision = self.ctrl.step(self.view, self.radio, (0.0, 0.0))
        states = {vid: (c.dist, c.speed) for vid, c in self.cars.items()}
        for frame in decision.frames:
            if isinstance(frame, Reservation):
                self.issued.append((frame, states))
                for vid in frame.dest:
                    car = self.cars.get(vid)
                    if car is not None and car.listens and frame.revision > car.rev:
                        car.rev, car.held = frame.revision, frame
        if check:
            self.check_no_conflicting_holdings()
        for car in self.cars.values():
            car.move(t)
        self.k += 1
        return decision

    def run(self, steps: int, check: bool = True) -> list[Decision]:
        return [self.step(check=check) for _ in range(steps)]

    def reservations(self) -> list[Reservation]:
        return [r for r, _ in self.issued]

    def latest(self, vid: str) -> Reservation:
        """The newest Reservation addressed to a vehicle."""
        mine = [r for r in self.reservations() if vid in r.dest]
        assert mine, f"no reservation for {vid}"
        return max(mine, key=lambda r: r.revision)

    def usable(self, car: Car) -> Reservation | None:
        """The reservation the car would act on now (valid, not missed)."""
        r, t = car.held, self.t_ns
        if r is None or t > r.valid_until_ns:
            return None
        my_t = r.arrive_t_ns + r.dest.index(car.vid) * r.headway_ns
        if car.dist >= 0 and t > my_t + r.late_tolerance_ns:
            return None
        return r

    def check_no_conflicting_holdings(self) -> None:
        """No two vehicles on foe movements hold usable reservations that overlap in time.

        The test map has no path shapes, so a conflict zone is the whole path and a
        platoon occupies the junction within [arrive, clear] of its Reservation.
        """
        buf = _ns(self.cfg.clearance_buffer_s)
        cars = [c for c in self.cars.values() if c.movement is not None]
        for i, a in enumerate(cars):
            ra = self.usable(a)
            if ra is None:
                continue
            for b in cars[i + 1:]:
                rb = self.usable(b)
                if rb is None or b.movement not in JMAP.movements[a.movement].foes:
                    continue
                disjoint = (ra.arrive_t_ns >= rb.clear_t_ns + buf
                            or rb.arrive_t_ns >= ra.clear_t_ns + buf)
                assert disjoint, (f"t={self.t_ns / S:.1f}s: {a.vid} holds {_span(ra)}, "
                                  f"{b.vid} holds {_span(rb)}, foe movements")


def _span(r: Reservation) -> str:
    return (f"{r.platoon_id} rev {r.revision} {list(r.dest)} "
            f"[{r.arrive_t_ns / S:.2f}, {r.clear_t_ns / S:.2f}]s")


def _disjoint(a: Reservation, b: Reservation, cfg: ItcConfig = CFG) -> bool:
    buf = _ns(cfg.clearance_buffer_s)
    return a.arrive_t_ns >= b.clear_t_ns + buf or b.arrive_t_ns >= a.clear_t_ns + buf


def _check_reachable(junction: Junction) -> int:
    """Every first send of a revision: each member can reach its own time."""
    _cfg, seen, checked = junction.cfg, set(), 0
    for r, states in junction.issued:
        if r.revision in seen:
            continue
        seen.add(r.revision)
        for i, vid in enumerate(r.dest):
            dist, speed = states[vid]
            reach = kin.earliest_arrival(dist, speed, f.FLEET.accel_mps2, f.FLEET.max_speed_mps)
            member_t = r.arrive_t_ns + i * r.headway_ns
            assert member_t >= r.send_t_ns + _ns(reach), (
                f"{vid} (member {i} of {_span(r)}) at {dist:.1f} m, {speed:.1f} m/s, sent "
                f"{r.send_t_ns / S:.1f}s: own time {member_t / S:.2f}s < earliest "
                f"{(r.send_t_ns + _ns(reach)) / S:.2f}s")
            checked += 1
    return checked


# -- the light, no vehicles, unknown intentions --------------------------------------------

def test_no_beacons_no_reservation() -> None:
    # 100 % beacon loss: the vehicles are there, the ITC hears nothing.
    cars = [Car("a", "N_in", "S_out", 40.0, 10.0, heard=False),
            Car("b", "E_in", "W_out", 30.0, 0.0, heard=False)]
    junction = Junction(*cars)
    decisions = junction.run(30)
    assert not any(isinstance(x, Reservation) for d in decisions for x in d.frames)
    assert junction.ctrl.platoons_formed == 0


def test_unknown_next_edge_gets_no_reservation() -> None:
    junction = Junction(Car("a", "N_in", "", 40.0, 10.0), Car("b", "E_in", "X_out", 40.0),
                        Car("c", "S_in", "N_out", 40.0, 10.0))
    junction.run(10)
    dests = {v for r in junction.reservations() for v in r.dest}
    assert dests == {"c"}


def test_vehicle_on_a_lane_that_does_not_lead_to_its_exit_waits_for_its_lane_change() -> None:
    car = Car("a", "N_in", "S_out", 60.0, 10.0, lane=1)  # no movement from N_in_1 here
    junction = Junction(car)
    junction.run(5)
    assert junction.reservations() == []
    car.lane = 0  # changed lanes: now it is planned
    junction.step()
    assert junction.latest("a").dest == ("a",)


def test_vehicle_beyond_the_zone_gets_no_reservation() -> None:
    junction = Junction(Car("far", "N_in", "S_out", CFG.zone_radius_m + 5.0, 0.0))
    junction.run(5)
    assert junction.reservations() == []


# -- slots ---------------------------------------------------------------------------------

def test_conflicting_movements_get_disjoint_slots_others_may_share_time() -> None:
    n = Car("n", "N_in", "S_out", 40.0, 10.0)
    e = Car("e", "E_in", "W_out", 40.0, 10.0)
    s = Car("s", "S_in", "N_out", 40.0, 10.0)
    junction = Junction(n, e, s)
    junction.step()
    rn, re, rs = (junction.latest(v) for v in "nes")
    assert _disjoint(rn, re) and _disjoint(rs, re)
    # N and S straight do not conflict: they overlap in time.
    assert rn.arrive_t_ns < rs.clear_t_ns and rs.arrive_t_ns < rn.clear_t_ns
    _check_reachable(junction)


def test_close_followers_form_one_platoon_with_one_reservation_front_first() -> None:
    junction = Junction(Car("b", "N_in", "S_out", 48.0, 10.0),
                        Car("a", "N_in", "S_out", 40.0, 10.0))
    decision = junction.step()
    (r,) = [x for x in decision.frames if isinstance(x, Reservation)]
    assert r.dest == ("a", "b")
    assert r.headway_ns == _ns(CFG.member_headway_s)
    assert r.late_tolerance_ns == _ns(CFG.late_tolerance_s)
    assert r.sender_id == "itc" and r.station_type == "rsu"
    assert r.arrive_t_ns < r.clear_t_ns <= r.valid_until_ns
    assert junction.ctrl.platoons_formed == 1
    _check_reachable(junction)


def test_platoon_size_never_exceeds_the_cap_and_lane_order_holds() -> None:
    cfg = ItcConfig(max_platoon_size=3, grant_horizon_s=60.0)
    cars = [Car(f"v{i}", "N_in", "S_out", 30.0 + 8.0 * i, 8.0) for i in range(8)]
    junction = Junction(*cars, cfg=cfg)
    junction.run(3)
    for late in range(3):  # more arrive behind, within the merge gap of the last one
        junction.add(Car(f"w{late}", "N_in", "S_out", 95.0 + 8.0 * late, 8.0))
        junction.run(3)
    assert all(len(r.dest) <= 3 for r in junction.reservations())
    assert junction.ctrl.platoons_formed >= 4
    # Each vehicle's own time: strictly in lane order, at least a headway apart.
    times = []
    for car in sorted(junction.cars.values(), key=lambda c: c.dist):
        r = junction.latest(car.vid)
        times.append(r.arrive_t_ns + r.dest.index(car.vid) * r.headway_ns)
    h = _ns(cfg.member_headway_s)
    assert all(b - a >= h for a, b in zip(times, times[1:], strict=False)), times
    _check_reachable(junction)


def test_every_issued_slot_is_kinematically_reachable() -> None:
    cars = [
        Car("n0", "N_in", "S_out", 60.0, VMAX),  # at the speed cap
        Car("n1", "N_in", "S_out", 70.0, VMAX),
        Car("e0", "E_in", "W_out", 25.0, 0.0),  # standing
        Car("e1", "E_in", "N_out", 33.0, 0.0),  # right turn behind it
        Car("s0", "S_in", "W_out", 120.0, 6.0),  # left, will reach vmax mid-way
        Car("w0", "W_in", "E_out", 9.0, 3.0),  # close to the line, slow
    ]
    junction = Junction(*cars)
    junction.run(5)
    # Newcomers join the back of platoons with a slot, or form their own.
    junction.add(Car("n2", "N_in", "S_out", 80.0, VMAX), Car("e2", "E_in", "N_out", 45.0, 2.0),
                 Car("s1", "S_in", "W_out", 130.0, 12.0))
    junction.run(10)
    junction.add(Car("w1", "W_in", "E_out", 150.0, VMAX), Car("n3", "N_in", "S_out", 185.0, 13.0))
    junction.run(10)
    assert _check_reachable(junction) >= 12


def test_a_joiner_at_the_merge_gap_gets_a_reachable_member_time() -> None:
    """b joins a's platoon (gap 24.9 m <= merge_gap_m) at the cap speed: its own time,
    a headway after a's, must not be before it can physically reach the line. (a waits
    for a foe first, so that its slot has room for b: see the test below.)"""
    junction = Junction(Car("a", "N_in", "S_out", 60.0, VMAX),
                        Car("f", "W_in", "E_out", 25.0, VMAX))
    junction.run(5)
    junction.add(Car("b", "N_in", "S_out", 83.0, VMAX))
    junction.run(3)
    assert junction.latest("b").dest == ("a", "b")
    _check_reachable(junction)


def test_reservation_is_resent_until_the_beacons_confirm_it() -> None:
    car = Car("a", "N_in", "S_out", 120.0, VMAX, listens=False)
    junction = Junction(car)
    sent_at = []
    for _ in range(12):
        decision = junction.step()
        sent_at += [junction.k - 1 for x in decision.frames if isinstance(x, Reservation)]
    every = round(CFG.reservation_refresh_s * S / STEP)
    assert sent_at == [0, every, 2 * every]
    revisions = {r.revision for r in junction.reservations()}
    assert len(revisions) == 1  # the same slot, repeated
    car.listens = True
    later = []
    for _ in range(20):
        decision = junction.step()
        later += [junction.k - 1 for x in decision.frames if isinstance(x, Reservation)]
    # One more send reaches it (at the next refresh); once its beacon says so, no more.
    assert later == [3 * every]
    assert car.rev == revisions.pop()


def test_changed_platoon_gets_a_new_revision_that_its_members_confirm() -> None:
    a = Car("a", "N_in", "S_out", 60.0, VMAX)
    junction = Junction(a)
    junction.run(3)
    first = junction.latest("a")
    junction.add(Car("b", "N_in", "S_out", 70.0, VMAX))
    junction.run(3)
    joined = junction.latest("b")
    assert joined.dest == ("a", "b") and joined.revision > first.revision
    assert a.rev == joined.revision
    _check_reachable(junction)


# -- EV priority -----------------------------------------------------------------------------

def _ev_scene() -> Junction:
    return Junction(
        Car("e1", "E_in", "W_out", 30.0, 0.0, drives=True),
        Car("w1", "W_in", "E_out", 80.0, 0.0, drives=True),
        Car("s1", "S_in", "N_out", 30.0, 0.0, drives=True),  # no foe of the EV's N straight
        Car("cw", "W_in", "S_out", 55.0, VMAX),  # W right turn, committed when the EV comes
    )


def test_ev_makes_the_table_replan_in_its_favour() -> None:
    junction = _ev_scene()
    junction.run(20)
    before = {v: junction.latest(v) for v in ("e1", "w1", "s1", "cw")}
    ev = Car("x9", "N_in", "S_out", 60.0, VMAX, station="ev")  # an EV by type, not by id
    junction.add(ev)
    first = junction.step()
    assert first.log is not None and first.log["event"] == "ev_priority"
    assert first.log["evs"] == ["x9"]
    junction.run(10)
    rev = junction.latest("x9")
    ev_movement = JMAP.movements[_MOVEMENT[("N_in", "S_out")]]
    after = {v: junction.latest(v) for v in before}
    committed = {"cw"}  # it could not stop any more when the EV came
    cw = junction.cars["cw"]
    assert not kin.can_stop(cw.dist + 11 * DT * cw.speed, cw.speed, CFG.plan_decel_mps2)
    assert after["cw"].revision == before["cw"].revision
    conflicting = [v for v in before if v not in committed
                   and junction.cars[v].movement in ev_movement.foes]
    assert conflicting == ["e1", "w1"]
    in_the_way = [v for v in conflicting if not _disjoint(before[v], rev)]
    assert in_the_way == ["e1"]
    for v in conflicting:
        assert rev.arrive_t_ns <= after[v].arrive_t_ns
        assert _disjoint(after[v], rev)
    for v in in_the_way:
        assert after[v].revision > before[v].revision  # moved, with a new revision
    assert after["s1"].revision == before["s1"].revision  # not in the way: left alone
    _check_reachable(junction)


def test_ev_request_is_acknowledged_to_the_ev() -> None:
    junction = Junction(Car("x9", "N_in", "S_out", 140.0, VMAX, station="ev"))
    decision = junction.step(f.ev_request("x9", seq=4, t_ns=0))
    (ack,) = [x for x in decision.frames if isinstance(x, EvAck)]
    assert ack.dest == ("x9",) and ack.ev_id == "x9" and ack.request_seq == 4
    # The same request again (a duplicate) is not acknowledged twice; a newer one is.
    again = junction.step(f.ev_request("x9", seq=4, t_ns=0))
    assert not any(isinstance(x, EvAck) for x in again.frames)
    newer = junction.step(f.ev_request("x9", seq=5, t_ns=junction.t_ns))
    assert [x.request_seq for x in newer.frames if isinstance(x, EvAck)] == [5]


def test_ev_clear_ends_the_priority() -> None:
    ev = Car("x9", "N_in", "S_out", 140.0, VMAX, station="car", heard=False)
    junction = Junction(ev)
    d = junction.step(f.ev_request("x9", seq=0, t_ns=0))
    assert d.log is not None and d.log["evs"] == ["x9"]
    # While active, a repeated request does not start a new priority.
    assert junction.step(f.ev_request("x9", seq=1, t_ns=junction.t_ns)).log is None
    assert junction.step(f.ev_clear("x9", seq=2, t_ns=junction.t_ns)).log is None
    assert all(d.log is None for d in junction.run(5))
    # After the clear, a new request is a new priority.
    d = junction.step(f.ev_request("x9", seq=3, t_ns=junction.t_ns))
    assert d.log is not None and d.log["evs"] == ["x9"]


def test_ev_leaving_ends_the_priority() -> None:
    """The EV crossed and its EvClear frames were all lost: the priority still ends."""
    ev = Car("x9", "N_in", "S_out", 20.0, VMAX, station="ev")
    junction = Junction(ev)
    d = junction.step(f.ev_request("x9", seq=0, t_ns=0))
    assert d.log is not None and d.log["evs"] == ["x9"]
    logs = [d.log for d in junction.run(40)]  # it crosses after ~1.5 s and beacons on
    assert ev.dist < 0
    assert all(log is None for log in logs), logs


def test_an_ev_still_on_its_approach_keeps_its_priority_past_the_timeout() -> None:
    """The timeout is for an EV that is gone unseen (its clear lost); one queued on its
    approach longer than that keeps its priority, without a gap. (Seen on `short` seed 2:
    the priority lapsed for one step at the timeout, the EV's platoon was re-planned as an
    ordinary one, behind the whole table, and the EV waited 17 s 44 m before the line.)"""
    cfg = msgspec.structs.replace(CFG, ev_timeout_s=1.0)
    ev = Car("x9", "N_in", "S_out", 150.0, 0.0, station="ev")  # held up in a queue
    junction = Junction(ev, cfg=cfg)
    active, logs = [], []
    for _ in range(40):  # 4 s
        logs.append(junction.step().log)
        active.append(junction.ctrl._evs.keys() == {"x9"})  # type: ignore[attr-defined]
    assert all(active), active
    assert logs[0] is not None and logs[1:] == [None] * 39  # one priority, never renewed
    ev.heard = False  # gone unseen: no clear, no beacon
    junction.run(5)
    assert "x9" in junction.ctrl._evs  # type: ignore[attr-defined]
    junction.run(25)  # the view forgets it after 1 s (view_timeout_s), 1 s later it ends
    assert "x9" not in junction.ctrl._evs  # type: ignore[attr-defined]


# -- safety: what a vehicle holds keeps binding ------------------------------------------------

def test_unheard_platoon_member_keeps_its_slot_binding() -> None:
    """A member whose beacons are lost still drives on the reservation it holds: the time it
    was given must keep blocking conflicting movements until it confirms a newer one."""
    a = Car("a", "N_in", "S_out", 60.0, 10.0)
    b = Car("b", "N_in", "S_out", 70.0, 10.0)
    junction = Junction(a, b)
    junction.run(2)
    assert junction.latest("b").dest == ("a", "b") and b.rev == a.rev
    b.heard = False  # burst loss on b's beacons; b keeps driving on its reservation
    junction.run(13)
    assert junction.usable(b) is not None  # b can still make its own time
    junction.add(Car("x", "E_in", "W_out", 10.0, 0.0))  # a foe of N straight
    junction.run(5)  # the harness checks every step that no foe holdings overlap


def test_a_platoon_is_first_planned_within_the_grant_horizon() -> None:
    # 150 m out at 13.89 m/s is ~10.8 s from the line: beyond a 5 s horizon, no slot yet.
    car = Car("h1", "N_in", "S_out", dist=150.0, speed=13.89)
    junction = Junction(car, cfg=ItcConfig(grant_horizon_s=5.0))
    junction.run(3)
    assert not any("h1" in r.dest for r in junction.reservations())
    car.dist = 60.0  # ~4.3 s from the line: now it is planned
    junction.run(2)
    assert junction.latest("h1").dest == ("h1",)


# -- members that fall late -------------------------------------------------------------

def test_a_follower_that_will_be_late_is_detached_while_it_can_still_stop() -> None:
    a = Car("a", "N_in", "S_out", 40.0, 10.0)
    b = Car("b", "N_in", "S_out", 48.0, 10.0)
    junction = Junction(a, b)
    junction.step()
    r = junction.latest("b")
    assert r.dest == ("a", "b")
    due_b = r.arrive_t_ns + r.headway_ns
    b.speed = 0.0  # held up (say, by a car cutting in): it stands, and could stop anyway
    detached_at = None
    while junction.t_ns < due_b:
        junction.step()
        if junction.latest("b").dest == ("b",):
            detached_at = junction.t_ns
            break
    # Detached before its own time passed: from rest it could not have made it.
    assert detached_at is not None and detached_at < due_b
    assert junction.latest("a").dest == ("a",)


def test_a_leader_that_will_be_late_is_replanned_while_it_can_still_stop() -> None:
    a = Car("a", "N_in", "S_out", 120.0, VMAX)
    junction = Junction(a)
    junction.step()
    first = junction.latest("a")
    a.speed = 3.0  # held up by a queue ahead: it will miss its time, and it can stop
    while junction.t_ns < first.arrive_t_ns and junction.latest("a") == first:
        junction.step()
    again = junction.latest("a")
    # Re-planned before its time came, while it could still stop: not once it had passed.
    assert again.revision > first.revision and again.arrive_t_ns > first.arrive_t_ns
    assert junction.t_ns < first.arrive_t_ns
    assert kin.can_stop(a.dist, a.speed, CFG.plan_decel_mps2)


def test_a_platoon_driving_to_its_time_keeps_it_when_a_car_joins() -> None:
    """A leader on the never-early law is due about when it could arrive at the soonest:
    a joiner does not make the platoon give up that time (no planning slack asked of it)."""
    a = Car("a", "N_in", "S_out", 60.0, VMAX, drives=True)
    junction = Junction(a)
    junction.run(20)
    before = junction.latest("a")
    reach_s = kin.time_to_cover(a.dist, a.speed, f.FLEET.accel_mps2, VMAX)
    assert reach_s + CFG.plan_slack_s > (before.arrive_t_ns - junction.t_ns) / S  # on time
    junction.add(Car("b", "N_in", "S_out", a.dist + 10.0, VMAX))
    junction.step()
    after = junction.latest("a")
    assert after.dest == ("a", "b") and after.revision > before.revision
    assert after.arrive_t_ns == before.arrive_t_ns
    b = junction.cars["b"]
    reach_b = kin.time_to_cover(b.dist + b.speed * DT, b.speed, f.FLEET.accel_mps2, VMAX)
    assert after.arrive_t_ns + after.headway_ns >= after.send_t_ns + _ns(
        reach_b + CFG.plan_slack_s)  # the joiner is asked the slack


def test_a_late_member_that_cannot_stop_grows_its_block_and_foes_move_away() -> None:
    a = Car("a", "W_in", "E_out", 30.0, 10.0)
    b = Car("b", "W_in", "E_out", 38.0, 10.0)
    c = Car("c", "N_in", "S_out", 80.0, 10.0)  # a foe of W straight
    junction = Junction(a, b, c)
    junction.step()
    r = junction.latest("b")
    assert r.dest == ("a", "b")
    due_b = r.arrive_t_ns + r.headway_ns
    for i, car in enumerate((a, b)):  # each drives to be at the line at its own time
        car.speed = car.dist / ((r.arrive_t_ns + i * r.headway_ns - junction.t_ns) / S)
    ctrl = junction.ctrl
    (pid,) = [p for p, s in ctrl.table.current.items() if "b" in s.members]
    granted = ctrl.table.current[pid]
    while junction.t_ns < due_b:
        junction.step(check=False)
    b.dist, b.speed = 12.0, 11.0  # held back, now late: 12 m before the line at 11 m/s
    assert not kin.can_stop(b.dist, b.speed, CFG.plan_decel_mps2)
    junction.step(check=False)
    grown = ctrl.table.current[pid]
    at_line = junction.t_ns - STEP + _ns(kin.earliest_arrival(12.0, 11.0, f.FLEET.accel_mps2,
                                                             VMAX))
    assert grown.last_arrive_ns >= at_line > granted.last_arrive_ns
    assert grown.clear_ns > granted.clear_ns
    assert grown.revision == granted.revision  # nothing to tell a and b: they just go
    # c's slot, now and after, clears the grown block.
    junction.run(3, check=False)
    c_slot = [s for s in ctrl.table.current.values() if "c" in s.members][0]
    assert ctrl.table.shift_needed(c_slot, ctrl.table.current[pid]) == 0
    assert junction.latest("c").arrive_t_ns >= grown.clear_ns



def test_a_turn_is_planned_at_its_lower_speed_with_a_longer_headway() -> None:
    """Right turns at 6.5 m/s: members further apart in time (their length and gap take
    longer at that speed), and every member's time allows for braking to it."""
    right = {m.index for m in JMAP.movements if m.turn == "r"}
    jmap = msgspec.structs.replace(JMAP, movements=tuple(
        msgspec.structs.replace(m, speed_mps=6.5 if m.index in right else VMAX)
        for m in JMAP.movements))
    cars = [Car(vid, edge, to, dist, VMAX) for vid, edge, to, dist in (
        ("a", "N_in", "W_out", 40.0), ("b", "N_in", "W_out", 58.0),  # right turn
        ("c", "S_in", "N_out", 40.0), ("d", "S_in", "N_out", 58.0))]  # straight, no foe of it
    junction = Junction(*cars, jmap=jmap)
    junction.run(2)
    turn, straight = junction.latest("a"), junction.latest("c")
    assert turn.dest == ("a", "b") and straight.dest == ("c", "d")
    assert straight.headway_ns == _ns(CFG.member_headway_s)
    assert turn.headway_ns == _ns(CFG.member_headway_s + 7.5 * (1 / 6.5 - 1 / VMAX))
    for r in (turn, straight):
        line = 6.5 if r is turn else VMAX
        for i, vid in enumerate(r.dest):
            car = junction.cars[vid]
            dist0 = car.dist + car.speed * DT * (junction.k - 1)  # where it was at the grant
            soonest = kin.time_to_line(dist0, VMAX, f.FLEET.accel_mps2, VMAX, line,
                                       f.FLEET.decel_mps2)
            assert r.arrive_t_ns + i * r.headway_ns >= r.send_t_ns + _ns(soonest), (vid, r)
    # Braking for the turn costs the leader time: its slot is later than the straight one's.
    assert turn.arrive_t_ns > straight.arrive_t_ns


def test_a_slot_counts_on_the_slowest_members_floor_at_the_line() -> None:
    """The lowest speed at the line a slot counts on is its slowest member's floor (a car
    queued near the line crosses slowly), and it is sent to the members; a faster floor
    clears the junction sooner."""
    queued = Junction(Car("a", "N_in", "S_out", 6.0, 0.0), Car("b", "N_in", "S_out", 14.0, 0.0))
    moving = Junction(Car("a", "N_in", "S_out", 60.0, VMAX))
    queued.step()
    moving.step()
    rq, rm = queued.latest("a"), moving.latest("a")
    a, b = f.FLEET.accel_mps2, f.FLEET.decel_mps2
    assert rq.min_line_speed_mps == kin.line_speed_floor(6.0, 0.0, a, b, VMAX)  # a's, not b's
    assert rm.min_line_speed_mps == kin.line_speed_floor(60.0, VMAX, a, b, VMAX) == VMAX
    path_m = JMAP.movements[_MOVEMENT[("N_in", "S_out")]].length_m + 5.0
    crossing_s = (rq.clear_t_ns - (rq.arrive_t_ns + rq.headway_ns)) / S - CFG.window_late_s
    assert crossing_s == pytest.approx(kin.time_to_cover(
        path_m, rq.min_line_speed_mps, a, VMAX), abs=1e-6)
    assert (rm.clear_t_ns - rm.arrive_t_ns) / S - CFG.window_late_s == pytest.approx(
        path_m / VMAX, abs=1e-6)


def test_an_old_beacon_is_taken_where_the_vehicle_is_now() -> None:
    """Beacons lost since: the newest one heard is 0.5 s old. The ITC plans with the
    vehicle where that beacon's speed has taken it since (26 m out at 12 m/s: 20 m out
    now, too close to stop at plan_decel_mps2 any more), not where it was."""
    ctrl = VtlEvController(JMAP, CFG, STEP, f.FLEET)
    view = ItcView(view_timeout_ns=_ns(CFG.view_timeout_s))
    view.update(0, (f.beacon("a", 0, 0, dist_to_stop_m=26.0, speed_mps=12.0),))
    view.update(_ns(0.5), ())
    track = ctrl._tracks(view)["a"]  # type: ignore[attr-defined]
    assert track.dist_m == pytest.approx(20.0)
    assert kin.can_stop(26.0, 12.0, CFG.plan_decel_mps2)
    assert not kin.can_stop(track.dist_m, 12.0, CFG.plan_decel_mps2)


def test_a_platoon_holding_a_slot_takes_a_joiner_only_if_the_slot_can_take_it() -> None:
    """A leader stopped at the line keeps its time: a car queueing behind it that the
    slot cannot take (a foe is due right after) gets a platoon of its own, instead of
    sending the leader behind the foe."""
    a = Car("a", "N_in", "S_out", 5.0, 0.0)
    b = Car("b", "W_in", "E_out", 80.0, VMAX)  # a foe, planned right after a's block
    junction = Junction(a, b)
    junction.step()
    before = junction.latest("a")
    assert junction.latest("b").arrive_t_ns >= before.clear_t_ns  # b comes right after
    junction.add(Car("c", "N_in", "S_out", a.dist + 8.0, 0.0))  # within the merge gap
    junction.run(3)
    assert junction.latest("a") == before  # a keeps its slot and its time
    assert "a" not in junction.latest("c").dest  # c has a platoon and a slot of its own


@pytest.mark.parametrize(("window_late_s", "moves"), [(0.5, 1), (0.2, 4)])
def test_a_platoon_moved_out_of_a_waiting_ev_paths_way_is_moved_once(
        window_late_s: float, moves: int) -> None:
    """The EV's lane is led by a stopped car: its ideal slides with the clock. The foe
    moved out of its way is moved past it once, and the lane gets its ideal. With the
    windows' late budget at 0.2 s (the default) the foe sits closer to the ideal and the
    slide reaches it 3 more times (0.1 s later each) before the lane's leader, which in
    this test never moves, is re-planned: a known cost, see docs/vtl-ev.md."""
    f1 = Car("f1", "W_in", "E_out", 70.0, VMAX)
    junction = Junction(f1, cfg=msgspec.structs.replace(CFG, window_late_s=window_late_s))
    junction.step()
    junction.add(Car("a", "N_in", "S_out", 15.0, 0.0))  # stopped: waits for its slot
    junction.step()
    before = junction.latest("a")
    assert before.arrive_t_ns >= junction.latest("f1").clear_t_ns  # behind the foe
    junction.add(Car("x9", "N_in", "S_out", 60.0, 0.0, station="ev"))
    junction.run(20)
    moved = sorted({r.revision for r in junction.reservations() if "f1" in r.dest})
    assert len(moved) == 1 + moves  # its first slot, then the moves out of the EV's way
    first_move = [r for r in junction.reservations() if r.revision == moved[1]][0]
    # Any later moves are small: the slide of a second at most.
    assert junction.latest("f1").arrive_t_ns - first_move.arrive_t_ns <= _ns(1.0)
    now = junction.latest("a")
    assert now.arrive_t_ns < before.arrive_t_ns  # the EV's lane goes first
    _check_reachable(junction)


def _ev_beyond_the_zone(cfg: ItcConfig) -> tuple[Junction, Reservation]:
    """A foe holds the first slot; the EV's lane is led by a stopped car planned behind
    it and queued up to the zone's edge; the EV is heard 50 m beyond."""
    junction = Junction(Car("f1", "W_in", "E_out", 70.0, VMAX), cfg=cfg)
    junction.step()
    junction.add(Car("a", "N_in", "S_out", 15.0, 0.0),  # the head of the EV's lane
                 Car("q", "N_in", "S_out", CFG.zone_radius_m - 10.0, 0.0))  # its tail
    junction.step()
    before = junction.latest("a")
    assert before.arrive_t_ns >= junction.latest("f1").clear_t_ns  # behind the foe
    junction.add(Car("x9", "N_in", "S_out", CFG.zone_radius_m + 50.0, 0.0, station="ev"))
    junction.run(11)
    assert not [r for r in junction.reservations() if "x9" in r.dest]  # no slot out there
    _check_reachable(junction)
    return junction, before


def test_an_ev_heard_beyond_the_zone_has_its_lane_served_first() -> None:
    """At high volumes the queue ahead of an EV reaches out of the zone: an EV heard there
    (within ev_lane_priority_m) already has the platoons of its lane go first."""
    junction, before = _ev_beyond_the_zone(
        msgspec.structs.replace(CFG, ev_lane_priority_m=300.0))
    assert junction.latest("a").arrive_t_ns < before.arrive_t_ns  # its lane goes first


def test_by_default_ev_priority_starts_in_the_zone() -> None:
    junction, before = _ev_beyond_the_zone(CFG)
    assert CFG.ev_lane_priority_m == 0.0
    assert junction.latest("a") == before  # the lane keeps its turn


def test_a_car_at_the_edge_of_the_frames_domain_is_planned_and_the_plan_goes_out() -> None:
    """A beacon of a car 1e308 m long used to decode and crash the planner (an infinite
    crossing time: OverflowError); such a frame no longer decodes (comms.frames'
    domain), and a car at the domain's edge, 10^6 m long, gets a slot that goes out."""
    from comms import wire
    from comms.agent import StepInput
    from comms.frames import MAX_ABS_QUANTITY
    from sim.controllers import controller_spec

    itc = controller_spec("vtl-ev").itc_agent(JMAP, ItcConfig(), STEP, f.FLEET)
    sent: list[Frame] = []
    for k in range(30):
        t = k * STEP
        beacon = f.beacon("v1", seq=k, t_ns=t, dist_to_stop_m=60.0 - k,
                          length_m=MAX_ABS_QUANTITY)
        sent += itc.step(StepInput(k, t, None, (beacon,))).frames
    grants = [x for x in sent if isinstance(x, Reservation)]
    assert grants and grants[0].dest == ("v1",)
    assert wire.unpack_frames(wire.encode_frames(sent)) == sent


def test_a_member_later_than_its_window_but_within_the_tolerance_grows_its_block() -> None:
    """The windows budget `window_late_s` of lateness, less than the late tolerance: a
    member that will be later than that, but not so late that it is re-planned, has its
    platoon's block grown to its real arrival (not detached: it may still go)."""
    cfg = msgspec.structs.replace(CFG, window_late_s=0.2)
    assert cfg.window_late_s < cfg.late_tolerance_s
    a = Car("a", "W_in", "E_out", 60.0, 10.0)
    b = Car("b", "W_in", "E_out", 68.0, 6.0)
    junction = Junction(a, b, cfg=cfg)
    junction.step()
    r = junction.latest("b")
    assert r.dest == ("a", "b")
    due_b = r.arrive_t_ns + r.headway_ns
    ctrl = junction.ctrl
    (pid,) = [p for p, s in ctrl.table.current.items() if "b" in s.members]
    granted = ctrl.table.current[pid]
    # b, slowed to 5 m/s, is where the soonest it can reach the line is 0.35 s after its
    # own time (one step from now): past the window's budget, within the tolerance; and
    # it can stop.
    to_go_s = (due_b - junction.t_ns - STEP) / S + 0.35
    lo, hi = 0.0, 200.0
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = ((mid, hi) if kin.time_to_line(mid, 5.0, f.FLEET.accel_mps2, VMAX, VMAX,
                                                f.FLEET.decel_mps2) < to_go_s else (lo, mid))
    assert lo > a.dist  # still behind a
    b.dist, b.speed = lo, 5.0
    assert kin.can_stop(b.dist, b.speed, cfg.plan_decel_mps2)
    junction.step(check=False)
    grown = ctrl.table.current[pid]
    assert grown.members == ("a", "b")  # still one platoon: within the tolerance
    assert grown.last_arrive_ns >= due_b + _ns(cfg.window_late_s) > granted.last_arrive_ns
    assert grown.revision == granted.revision


def test_the_windows_late_budget_cannot_exceed_the_tolerance() -> None:
    with pytest.raises(ValueError, match=r"window_late_s \(0.6\) must be <= late_tolerance_s"):
        ItcConfig(window_late_s=0.6)
    tight = Junction(Car("a", "N_in", "S_out", 60.0, VMAX),
                     cfg=msgspec.structs.replace(CFG, window_late_s=0.2))
    loose = Junction(Car("a", "N_in", "S_out", 60.0, VMAX),
                     cfg=msgspec.structs.replace(CFG, window_late_s=CFG.late_tolerance_s))
    tight.step()
    loose.step()
    # The same slot, cleared 0.3 s sooner: what its windows budget for lateness.
    t, lo = tight.latest("a"), loose.latest("a")
    assert t.arrive_t_ns == lo.arrive_t_ns
    assert lo.clear_t_ns - t.clear_t_ns == _ns(0.3)


# -- lateness: judged from the beacon's state when sent, and the vehicle's late report ------

def test_a_car_going_all_out_to_its_time_is_not_taken_for_late_from_old_beacons() -> None:
    """Predicted to now at its beacon's speed, a car accelerating from a halt to its time
    looks late by up to the beacon's age; with a window budget of 0.2 s and beacons 0.3 s
    old (lost ones), its block was grown and its foes moved (a chain of moves at 20 % loss).
    From the beacon's own state it is on time, as it is."""
    cfg = msgspec.structs.replace(CFG, window_late_s=0.2)
    a = Car("a", "N_in", "S_out", 30.0, 0.0, drives=True)
    junction = Junction(a, cfg=cfg)
    junction.step()
    (pid,) = junction.ctrl.table.current
    granted = junction.ctrl.table.current[pid]
    while a.dist >= 0:
        a.heard = junction.k % 3 == 0  # two beacons of three lost: 0.2-0.3 s old
        junction.step()
        assert junction.ctrl.table.current.get(pid, granted) == granted
    assert junction.latest("a").revision == granted.revision  # never re-planned either
    own_s = granted.arrive_ns / S
    assert junction.t_ns / S - DT <= own_s + cfg.window_late_s  # it was on time


def test_a_leader_that_reports_itself_late_is_replanned_at_once() -> None:
    a = Car("a", "N_in", "S_out", 120.0, VMAX)
    junction = Junction(a)
    junction.step()
    first = junction.latest("a")
    junction.run(5)
    assert junction.latest("a") == first  # on time, by its state and by its word
    a.late_ns = _ns(2.0)  # it says it will be 2 s late (its state does not show it yet)
    junction.step()
    again = junction.latest("a")
    assert again.revision > first.revision
    assert again.arrive_t_ns >= first.arrive_t_ns + _ns(2.0 - CFG.late_tolerance_s)
    assert kin.can_stop(a.dist, a.speed, CFG.plan_decel_mps2)


def test_a_late_report_beyond_any_vehicles_lateness_is_not_taken() -> None:
    """A radio that says a car will be decades late (the fuzzing's 2^62 ns) does not move
    its slot out of the frames' domain: the report is not taken, its state is."""
    a = Car("a", "N_in", "S_out", 120.0, VMAX)
    junction = Junction(a)
    junction.step()
    first = junction.latest("a")
    a.late_ns = 2**62
    junction.run(5)
    assert junction.latest("a") == first  # on time by its state, the report not taken


def test_a_late_report_for_an_older_slot_counts_only_against_later_times() -> None:
    """A report is of the reservation the vehicle holds: its time there plus the lateness
    is when it can be at the line at the soonest; a report of 0 never hides what its state
    shows."""
    a = Car("a", "N_in", "S_out", 40.0, 10.0)
    junction = Junction(a)
    junction.step()
    junction.step()
    a.speed = 0.0  # held up: from its state it is late, whatever it says
    a.late_ns = 0
    first = junction.latest("a")
    for _ in range(20):
        junction.step()
        if junction.latest("a").revision != first.revision:
            break
    assert junction.latest("a").arrive_t_ns > first.arrive_t_ns
