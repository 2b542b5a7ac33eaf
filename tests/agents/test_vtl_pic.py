"""vtl-pic, the vehicles' side: election, hand-over, and the EvRequest/EvAck/EvClear sequence."""

from __future__ import annotations

from agents.ev import EvAgent
from agents.host import AgentHost
from agents.junction import JunctionKnowledge
from agents.vehicle import VehicleAgentConfig
from agents.virtual_light import LightPlan, VirtualLight, VtlPicConfig
from agents.vtl_pic import (
    ANSWER,
    END_GREEN,
    KEEP,
    YIELD,
    Candidate,
    VtlPicRole,
    VtlPicVehicle,
    elect,
    settle,
    successor,
)
from comms.agent import StepInput
from comms.frames import EvAck, Frame, SignalState
from comms.radio import Radio
from comms.wire import AgentLog, Tick, VehicleState
from tests import factories as f

STEP = f.STEP_NS
S = f.NS_PER_S
CFG = VtlPicConfig(green_s=10.0, yellow_s=3.0, all_red_s=2.0, light_timeout_s=3.0,
                   election_grace_s=1.0, ev_hold_max_s=60.0)
JMAP = f.junction_map()
PLAN = LightPlan(JMAP, CFG)
XY = {"N_in": (0.0, 1.0), "S_in": (0.0, -1.0), "E_in": (1.0, 0.0), "W_in": (-1.0, 0.0)}


def _state(vid: str, edge: str, dist_m: float) -> VehicleState:
    dx, dy = XY[edge]
    return f.state(vid, lane_id=f"{edge}_0", dist_to_stop_m=dist_m,
                   xy=(dx * (dist_m + 10), dy * (dist_m + 10)))


def _beacon(vid: str, edge: str, dist_m: float, t_ns: int, seq: int = 0) -> Frame:
    return f.beacon(vid, seq=seq, t_ns=t_ns, lane_id=f"{edge}_0", dist_to_stop_m=dist_m)


class Car:
    """A role with its radio and a fixed position, stepped by hand."""

    def __init__(self, vid: str, edge: str, dist_m: float, start_t_ns: int = 0) -> None:
        self.role = VtlPicRole(vid, JMAP, CFG, start_t_ns)
        self.radio = Radio(vid, "car")
        self.state = _state(vid, edge, dist_m)
        self.logs: list[AgentLog] = []

    def step(self, t_ns: int, *inbox: Frame) -> list[Frame]:
        for frame in inbox:
            self.role.receive(frame)
        return self.role.step(t_ns, self.state, self.radio, self.logs)

    def events(self) -> list[str]:
        return [str(log.data["event"]) for log in self.logs]


def _signals(frames: list[Frame]) -> list[SignalState]:
    return [x for x in frames if isinstance(x, SignalState)]


# -- election ----------------------------------------------------------------------


def test_the_front_vehicles_axis_gets_green_and_a_red_approachs_front_leads() -> None:
    cands = [Candidate(30.0, "a", "N_in"), Candidate(50.0, "b", "E_in"),
             Candidate(40.0, "c", "W_in"), Candidate(60.0, "d", "S_in")]
    assert elect(PLAN, cands) == ("NS", "c")


def test_election_ties_go_by_distance_then_id() -> None:
    cands = [Candidate(30.0, "z", "N_in"), Candidate(40.0, "y", "E_in"),
             Candidate(40.0, "x", "W_in")]
    assert elect(PLAN, cands) == ("NS", "x")
    # A tie for the front: the smaller id's axis gets green.
    assert elect(PLAN, [Candidate(30.0, "b", "N_in"), Candidate(30.0, "a", "E_in")]) == (
        "EW", "b")


def test_a_lone_vehicle_leads_itself_and_nobody_means_no_election() -> None:
    assert elect(PLAN, [Candidate(80.0, "a", "E_in")]) == ("EW", "a")
    assert elect(PLAN, []) is None


def test_successor_is_the_front_of_a_red_approach_or_anyone_when_leaving() -> None:
    cands = [Candidate(5.0, "me", "N_in"), Candidate(20.0, "s", "S_in"),
             Candidate(70.0, "e", "E_in"), Candidate(50.0, "w", "W_in")]
    assert successor(PLAN, cands, "NS", "me", any_approach=False) == "w"
    only_green = [c for c in cands if c.edge in ("N_in", "S_in")]
    assert successor(PLAN, only_green, "NS", "me", any_approach=False) is None
    assert successor(PLAN, only_green, "NS", "me", any_approach=True) == "s"


def test_a_car_in_the_zone_that_hears_no_light_starts_one_after_the_timeout() -> None:
    car = Car("a", "E_in", 100.0)
    assert car.step(29 * STEP) == []  # 2.9 s without a light: not yet
    (sig,) = _signals(car.step(30 * STEP))
    assert sig.sender_id == "a" and sig.leader_id == "a"
    assert sig.state == "y" * 12  # what the junction showed is unknown: all yellow first
    assert PLAN.keys[sig.phase // 3] == "EW"
    assert car.events() == ["elected"]


def test_a_car_outside_the_zone_or_hearing_a_light_does_not_start_one() -> None:
    far = Car("a", "E_in", 180.0)  # the zone is 140 m
    assert far.step(50 * STEP) == []
    near = Car("b", "E_in", 100.0)
    light = SignalState(sender_id="x", station_type="car", seq=0, send_t_ns=20 * STEP,
                        pos_x_m=0.0, pos_y_m=50.0, tls_id="C", state=f.NS_GREEN, phase=0,
                        next_change_t_ns=60 * STEP, leader_id="x")
    near.role.receive(light)
    assert near.step(40 * STEP) == []  # the light was heard 2 s ago: it is alive


def test_a_car_whose_leader_still_beacons_waits_longer_before_it_elects() -> None:
    """The light's frames are lost, its leader's beacons are not: no second light yet."""
    car = Car("a", "E_in", 30.0)  # the front car: it would lead itself
    light = SignalState(sender_id="x", station_type="car", seq=0, send_t_ns=0, pos_x_m=0.0,
                        pos_y_m=50.0, tls_id="C", state=f.NS_GREEN, phase=0,
                        next_change_t_ns=60 * STEP, leader_id="x")
    car.role.receive(light)
    k = 1
    while k < 200 and not _signals(car.step(k * STEP)):
        car.role.receive(_beacon("x", "N_in", 40.0, k * STEP, seq=k))
        k += 1
    assert k == 90  # light_timeout_s 3 + election_hold_s 6
    # x's beacons stop too (it is gone): the usual 3 s.
    other = Car("b", "E_in", 30.0)
    other.role.receive(light)
    other.role.receive(_beacon("x", "N_in", 40.0, 0))
    assert not _signals(other.step(29 * STEP)) and _signals(other.step(30 * STEP))


def test_a_car_that_sees_another_as_leader_waits_the_grace_then_starts() -> None:
    car = Car("a", "N_in", 30.0)  # front of N-S: N-S gets green, the E-W car should lead
    car.role.receive(_beacon("b", "E_in", 60.0, 29 * STEP))
    assert car.step(30 * STEP) == []
    car.role.receive(_beacon("b", "E_in", 60.0, 39 * STEP, seq=1))
    assert _signals(car.step(40 * STEP))  # 3 s + 1 s grace: it starts the light itself


def test_hand_over_when_the_leaders_approach_turns_green() -> None:
    # E_in's car is nearest the line: E-W gets green first and the N_in car (red) leads.
    leader = Car("b", "N_in", 20.0)
    follower = Car("a", "E_in", 10.0)
    sent: list[Frame] = []
    k = 30
    while leader.role.successor is None and k < 400:  # until N-S turns green
        leader.role.receive(_beacon("a", "E_in", 10.0, (k - 1) * STEP, seq=k))
        sent = leader.step(k * STEP)
        if k == 30:
            assert leader.role.light is not None and leader.role.light.target == "EW"
        k += 1
    # 3 s yellow + 2 s all-red + 10 s E-W green + 3 s yellow + 2 s all-red after t = 3 s.
    assert k - 1 == 30 + 200
    (handing,) = _signals(sent)
    assert handing.state == f.NS_GREEN and handing.leader_id == "a"
    assert leader.events() == ["elected", "hand_over"]
    (taken,) = _signals(follower.step(k * STEP, handing))
    assert taken.sender_id == "a" and taken.leader_id == "a"
    assert taken.state == f.NS_GREEN and taken.next_change_t_ns == handing.next_change_t_ns
    assert follower.events() == ["take_over"]
    assert leader.role.light is not None  # it runs the light until the successor is heard
    leader.step((k + 1) * STEP, taken)
    assert leader.role.light is None and leader.role.successor is None


def test_a_leader_that_leaves_with_nobody_in_the_zone_lets_go() -> None:
    car = Car("a", "E_in", 10.0)
    car.step(30 * STEP)
    car.state = _state("a", "E_in", -1.0)  # past the stop line
    assert car.step(31 * STEP) == []
    assert car.role.light is None and car.events() == ["elected", "let_go"]


def test_of_two_lights_the_smaller_id_stays() -> None:
    a, b = Car("a", "E_in", 50.0), Car("b", "N_in", 50.0)
    (sa,) = _signals(a.step(30 * STEP))
    (sb,) = _signals(b.step(30 * STEP))
    a.step(31 * STEP, sb)
    b.step(31 * STEP, sa)
    assert a.role.light is not None and b.role.light is None


def _frame(sender: str, t_ns: int, state: str, leader: str | None = None) -> SignalState:
    return SignalState(sender_id=sender, station_type="car", seq=t_ns // STEP, send_t_ns=t_ns,
                       pos_x_m=0.0, pos_y_m=30.0, tls_id="C", state=state, phase=0,
                       next_change_t_ns=t_ns + 20 * S, leader_id=leader or sender)


def test_settle_two_lights() -> None:
    green, start_up = f.NS_GREEN, "y" * 12
    # A light in its start-up has let nothing go: it yields to any established light,
    # even one between its greens; of two start-ups the smaller sender's stays.
    assert settle("b", True, start_up, _frame("z", 0, f.ALL_RED)) == YIELD
    assert settle("b", True, start_up, _frame("a", 0, start_up)) == YIELD
    assert settle("b", True, start_up, _frame("c", 0, start_up)) == KEEP
    # An established light never yields to a start-up, whatever the ids: it answers.
    assert settle("b", False, green, _frame("a", 0, start_up)) == ANSWER
    assert settle("b", False, f.ALL_RED, _frame("a", 0, start_up)) == ANSWER
    # One that lets nothing go yields to one that does, whatever the ids, and not back.
    assert settle("a", False, f.ALL_RED, _frame("z", 0, f.EW_GREEN)) == YIELD
    assert settle("z", False, f.EW_GREEN, _frame("a", 0, f.ALL_RED)) == KEEP
    # Both green: the smaller sender's stays; a larger one with a conflicting green
    # ends it first, one with the same light (a copy) goes at once.
    assert settle("a", False, green, _frame("b", 0, f.EW_GREEN)) == KEEP
    assert settle("b", False, green, _frame("a", 0, f.EW_GREEN)) == END_GREEN
    assert settle("b", False, green, _frame("a", 0, green)) == YIELD
    assert settle("b", False, f.ALL_RED, _frame("a", 0, f.NS_YELLOW)) == YIELD


def test_an_established_leader_answers_a_start_up_which_then_yields() -> None:
    old = Car("b", "N_in", 20.0)
    old.role.light = VirtualLight(PLAN, f.EW_GREEN, "G", "EW", 200 * STEP)
    old.step(100 * STEP)  # its broadcast of the second
    newcomer = Car("a", "E_in", 50.0)
    (start_up,) = _signals(newcomer.step(101 * STEP))  # it heard no light for 3 s
    assert start_up.state == "y" * 12
    (answer,) = _signals(old.step(102 * STEP, start_up))  # at once, not at 110
    assert answer.state == f.EW_GREEN and old.role.light is not None
    assert newcomer.step(103 * STEP, answer) == []
    assert newcomer.role.light is None and newcomer.events() == ["elected", "yield"]


def test_a_leader_that_loses_with_a_conflicting_green_ends_it_then_yields() -> None:
    loser = Car("b", "N_in", 20.0)
    loser.role.light = VirtualLight(PLAN, f.NS_GREEN, "G", "NS", 300 * STEP)
    winner = _frame("a", 99 * STEP, f.EW_GREEN)
    (sig,) = _signals(loser.step(100 * STEP, winner))
    assert sig.state == f.NS_YELLOW and loser.role.light is not None
    assert loser.events() == ["end_green"]
    for k in range(101, 131):  # 3 s of yellow, then all red
        loser.step(k * STEP)
    assert loser.role.light.shown == f.ALL_RED
    loser.step(131 * STEP, _frame("a", 130 * STEP, f.EW_GREEN))
    assert loser.role.light is None and loser.events() == ["end_green", "yield"]


# -- EV priority -----------------------------------------------------------------------


def _leader_with_light(target: str = "NS") -> tuple[Car, int]:
    """A leader on E_in whose light has just turned `target` green, and the time."""
    car = Car("a", "E_in", 60.0)
    plan_light = VirtualLight(PLAN, f.NS_GREEN, "G", target, 200 * STEP)
    car.role.light = plan_light
    return car, 100 * STEP


def _request(seq: int, t_ns: int, lane: str = "E_in_0") -> Frame:
    req = f.ev_request("ev1", seq=seq, t_ns=t_ns)
    return type(req)(**{**{k: getattr(req, k) for k in req.__struct_fields__}, "lane_id": lane})


def test_each_ev_request_is_acked_and_a_conflicting_green_ends_through_yellow() -> None:
    car, t = _leader_with_light("NS")
    out = car.step(t, _request(0, t - STEP))
    (ack,) = [x for x in out if isinstance(x, EvAck)]
    assert ack.dest == ("ev1",) and ack.ev_id == "ev1" and ack.request_seq == 0
    (sig,) = _signals(out)
    assert sig.state == f.NS_YELLOW  # N-S green ends at once
    assert PLAN.keys[sig.phase // 3] == "E_in"
    # The ack was lost: the EV repeats; the retry is acked again.
    out = car.step(t + 5 * STEP, _request(1, t + 4 * STEP))
    assert [x.request_seq for x in out if isinstance(x, EvAck)] == [1]
    states = {}
    for k in range(6, 80):
        for sig in _signals(car.step(t + k * STEP)):
            states.setdefault(sig.state, k)
    assert states[f.ALL_RED] == 30  # 3 s of yellow
    assert states["rrrGGGrrrrrr"] == 50  # 2 s all-red, then E_in alone, every movement


def test_the_evs_green_is_held_until_ev_clear_then_the_cycle_resumes() -> None:
    car, t = _leader_with_light("NS")
    car.step(t, _request(0, t - STEP))
    for k in range(1, 600):  # 60 s: far beyond a normal green
        car.step(t + k * STEP)
    assert car.role.light is not None
    assert car.role.light.shown == "rrrGGGrrrrrr" and car.role.light.color == "G"
    t_clear = t + 600 * STEP
    (sig,) = _signals(car.step(t_clear, f.ev_clear("ev1", seq=5, t_ns=t_clear - STEP)))
    assert sig.state == "rrryyyrrrrrr"  # E_in's green ends; the cross axis N-S is next
    assert PLAN.keys[sig.phase // 3] == "NS"


def test_the_evs_green_ends_at_the_timeout_without_ev_clear() -> None:
    car, t = _leader_with_light("NS")
    car.step(t, _request(0, t))
    ends = None
    for k in range(1, 700):
        sig = _signals(car.step(t + k * STEP))
        if sig and sig[0].state == "rrryyyrrrrrr":
            ends = k
            break
    assert ends == 601  # ev_hold_max_s = 60 s after the request was sent


def test_ev_repeats_requests_until_the_leaders_ack_arrives() -> None:
    ev = EvAgent(f.spawn("ev1", station="ev", route=("E_in", "W_out")),
                 VehicleAgentConfig(ev_request_interval_s=0.5), STEP, 0,
                 JunctionKnowledge.from_map(JMAP), "virtual-light")
    leader, t0 = _leader_with_light("NS")
    requests_at, in_flight = [], []
    for k in range(0, 40):
        t = t0 + k * STEP
        state = _state("ev1", "E_in", 150.0 - k)
        out = ev.step(StepInput(k, t, state, tuple(in_flight)))
        reqs = [x for x in out.frames if type(x).__name__ == "EvRequest"]
        requests_at += [k for _ in reqs]
        lost = k < 12  # the first requests (and so their acks) are lost
        in_flight = [] if lost else [a for a in leader.step(t, *reqs) if isinstance(a, EvAck)]
    assert requests_at == [0, 5, 10, 15]  # the request at 15 is acked, then silence
    assert ev.acked


# -- listening ---------------------------------------------------------------------


def _vehicle(vid: str = "a") -> VtlPicVehicle:
    return VtlPicVehicle(f.spawn(vid, route=("E_in", "W_out")), VehicleAgentConfig(), STEP, 0,
                         JunctionKnowledge.from_map(JMAP), JMAP, CFG)


def test_a_car_listens_to_beacons_only_near_the_zone_before_its_line_or_while_leading() -> None:
    car = _vehicle()
    listens = {}
    # zone 140 m + 20 m margin: from 160 m to the line; past it (-1) for 2 s more.
    for k, dist in [(1, 300.0), (2, 161.0), (3, 160.0), (4, 100.0), (5, 0.0), (6, -1.0),
                    (25, -1.0), (26, -1.0)]:
        car.step(StepInput(k, k * STEP, _state("a", "E_in", dist), ()))
        listens[k] = "Beacon" in car.listens
        # always: the light, the EVs' requests and clears, and the EVs' beacons
        assert {"SignalState", "EvRequest", "EvClear"} <= set(car.listens)
        assert listens[k] or "Beacon:ev" in car.listens
    assert listens == {1: False, 2: False, 3: True, 4: True, 5: True, 6: True, 25: True,
                       26: False}
    # A leader past the line keeps listening until its successor takes over.
    car.role.light = VirtualLight.fresh(PLAN, 0, "NS")
    car.step(StepInput(40, 40 * STEP, _state("a", "E_in", -1.0),
                       (_beacon("b", "N_in", 50.0, 39 * STEP),)))
    assert car.role.successor == "b" and "Beacon" in car.listens


def test_a_fast_car_listens_from_farther_out() -> None:
    car = _vehicle()
    fast = f.state("a", lane_id="E_in_0", dist_to_stop_m=165.0, speed_mps=15.0)
    car.step(StepInput(1, STEP, fast, ()))
    assert "Beacon" in car.listens  # 2 x 1 s x 15 m/s = 30 m ahead of the zone


def test_a_far_car_still_ends_an_evs_service_on_its_beacon() -> None:
    car = _vehicle()
    car.step(StepInput(1, STEP, _state("a", "E_in", 300.0), ()))
    assert "Beacon" not in car.listens
    assert "Beacon:ev" in car.listens
    car.step(StepInput(2, 2 * STEP, _state("a", "E_in", 299.0), (f.ev_request("ev1", t_ns=STEP),)))
    assert "ev1" in car.role.evs
    past = f.beacon("ev1", seq=5, t_ns=2 * STEP, station="ev", dist_to_stop_m=-1.0)
    car.step(StepInput(3, 3 * STEP, _state("a", "E_in", 298.0), (past,)))
    assert "ev1" not in car.role.evs


def test_the_host_reports_a_changed_listen_set_once() -> None:
    car = _vehicle()
    host = AgentHost("h1", lambda spawn, k: car)
    far, near = _state("a", "E_in", 250.0), _state("a", "E_in", 150.0)
    first = host.handle(Tick(k=1, t_ns=STEP, spawned=(f.spawn("a"),), states=(far,)))
    assert [(c.agent_id, c.listens) for c in first.listening] == [("a", VtlPicVehicle.FAR)]
    assert host.handle(Tick(k=2, t_ns=2 * STEP, states=(far,))).listening == ()
    third = host.handle(Tick(k=3, t_ns=3 * STEP, states=(near,)))
    assert [(c.agent_id, c.listens) for c in third.listening] == [("a", VtlPicVehicle.NEAR)]
    assert host.handle(Tick(k=4, t_ns=4 * STEP, states=(near,))).listening == ()
