"""Attackers (agents.attacks): in its window an attacker's beacons lie as its kind says,
outside it they are the honest agent's; its draws follow from the key; it logs when it
starts and ends; who attacks is a keyed choice, the same in every process."""

from __future__ import annotations

import math

import msgspec
import pytest

from agents import attacks as at
from agents.ev import EvAgent
from agents.host import AgentHost
from agents.vehicle import VehicleAgentConfig
from comms.agent import Agent, StepInput, StepOutput
from comms.frames import Beacon, EvRequest, Frame, Reservation, SignalState
from comms.security.authority import Authority
from comms.security.layer import SecurityLayer
from comms.security.policy import SecurityConfig
from comms.wire import Delivery, Spawn, Tick, unpack_frames
from sim.controllers import VehicleContext, controller_spec
from tests import factories as f

STEP = f.STEP_NS
S = f.NS_PER_S
JMAP = f.junction_map()
CENTER = (JMAP.center_x_m, JMAP.center_y_m)
WINDOW = {"t0_s": 1.0, "t1_s": 3.0}  # steps 10-29
STEPS = 40
KEY = at.attack_key(1)


def _honest(spawn: Spawn, k: int) -> Agent:
    ctx = VehicleContext(JMAP, VehicleAgentConfig(), STEP)
    return controller_spec("vtl-ev").vehicle_factory(ctx)(spawn, k)


def _drive(attack: at.AnyAttack | None, key: int = KEY, spawn: Spawn | None = None,
           heard: bool = False) -> tuple[list[StepOutput], Agent]:
    """A car on N_in at 10 m/s, 40 steps; with `heard`, it hears v7's beacons (another
    car on W_in, standing)."""
    spawn = spawn or f.spawn("v1")
    make = _honest if attack is None else at.with_attackers(_honest, (attack,), key, JMAP,
                                                           STEP)
    agent = make(spawn, 0)
    outs = []
    for k in range(STEPS):
        state = f.state(spawn.vehicle_id, dist_to_stop_m=150.0 - k, xy=(0.0, 150.0 - k))
        inbox: tuple[Frame, ...] = ()
        if heard:
            inbox = (f.beacon("v7", seq=k, t_ns=k * STEP, xy=(-40.0, 0.0), lane_id="W_in_0",
                              speed_mps=0.0, heading_deg=90.0),)
        outs.append(agent.step(StepInput(k, k * STEP, state, inbox)))
    return outs, agent


def _beacons(outs: list[StepOutput], sender: str = "v1") -> dict[int, list[Beacon]]:
    """Each step's beacons of the sender."""
    return {k: [b for b in out.frames if isinstance(b, Beacon) and b.sender_id == sender]
            for k, out in enumerate(outs)}


HONEST = _beacons(_drive(None)[0])
IN = range(10, 30)


def _outside_honest(lying: dict[int, list[Beacon]]) -> None:
    for k in (*range(10), *range(30, STEPS)):
        assert lying[k] == HONEST[k], k


def _only(lying: dict[int, list[Beacon]], k: int) -> Beacon:
    (beacon,) = lying[k]
    return beacon


def test_the_honest_car_beacons_every_step() -> None:
    assert all(len(HONEST[k]) == 1 for k in range(STEPS))


def test_const_pos_claims_one_position() -> None:
    lying = _beacons(_drive(at.ConstPos(x_m=12.0, y_m=-34.0, **WINDOW))[0])
    _outside_honest(lying)
    for k in IN:
        b = _only(lying, k)
        assert (b.pos_x_m, b.pos_y_m) == (12.0, -34.0)
        assert b == msgspec.structs.replace(HONEST[k][0], pos_x_m=12.0, pos_y_m=-34.0)
    unset = _beacons(_drive(at.ConstPos(**WINDOW))[0])  # where it was when it began
    assert {(_only(unset, k).pos_x_m, _only(unset, k).pos_y_m) for k in IN} == {(0.0, 140.0)}


def test_const_pos_offset_moves_every_claim_alike() -> None:
    lying = _beacons(_drive(at.ConstPosOffset(dx_m=70.0, dy_m=-5.0, **WINDOW))[0])
    _outside_honest(lying)
    for k in IN:
        b, true = _only(lying, k), HONEST[k][0]
        assert (b.pos_x_m - true.pos_x_m, b.pos_y_m - true.pos_y_m) == (70.0, -5.0)


def test_random_pos_draws_anew_in_the_disk_and_follows_the_key() -> None:
    attack = at.RandomPos(radius_m=100.0, **WINDOW)
    lying = _beacons(_drive(attack)[0])
    _outside_honest(lying)
    claims = [(_only(lying, k).pos_x_m, _only(lying, k).pos_y_m) for k in IN]
    assert len(set(claims)) == len(claims)  # a new one each beacon
    assert all(math.hypot(x - CENTER[0], y - CENTER[1]) <= 100.0 for x, y in claims)
    assert _beacons(_drive(attack)[0]) == lying  # the same key: the same lies
    assert _beacons(_drive(attack, key=at.attack_key(2))[0]) != lying


def test_random_pos_offset_stays_within_its_bound() -> None:
    lying = _beacons(_drive(at.RandomPosOffset(max_offset_m=70.0, **WINDOW))[0])
    _outside_honest(lying)
    offsets = [(_only(lying, k).pos_x_m - HONEST[k][0].pos_x_m,
                _only(lying, k).pos_y_m - HONEST[k][0].pos_y_m) for k in IN]
    assert all(abs(dx) <= 70.0 and abs(dy) <= 70.0 for dx, dy in offsets)
    assert len(set(offsets)) == len(offsets) and max(abs(dx) for dx, _ in offsets) > 20.0


def test_const_speed_claims_one_speed() -> None:
    lying = _beacons(_drive(at.ConstSpeed(speed_mps=40.0, **WINDOW))[0])
    _outside_honest(lying)
    for k in IN:
        assert _only(lying, k) == msgspec.structs.replace(HONEST[k][0], speed_mps=40.0)


def test_eventual_stop_claims_it_stopped_where_it_was() -> None:
    lying = _beacons(_drive(at.EventualStop(**WINDOW))[0])
    _outside_honest(lying)
    first = HONEST[10][0]
    for k in IN:
        b = _only(lying, k)
        assert (b.pos_x_m, b.pos_y_m, b.dist_to_stop_m) == (
            first.pos_x_m, first.pos_y_m, first.dist_to_stop_m)
        assert b.speed_mps == 0.0 and b.accel_mps2 == 0.0 and b.send_t_ns == k * STEP


def test_data_replay_sends_its_targets_state_under_its_own_name() -> None:
    outs, agent = _drive(at.DataReplay(**WINDOW), heard=True)
    assert "Beacon" in agent.listens  # it listens to what it replays
    lying = _beacons(outs)
    _outside_honest(lying)
    for k in IN:
        b = _only(lying, k)
        assert (b.sender_id, b.seq, b.send_t_ns) == ("v1", HONEST[k][0].seq, k * STEP)
        assert (b.pos_x_m, b.pos_y_m, b.lane_id, b.speed_mps) == (-40.0, 0.0, "W_in_0", 0.0)


def test_delayed_messages_go_out_late_as_they_were() -> None:
    lying = _beacons(_drive(at.DelayedMessages(delay_s=0.5, **WINDOW))[0])
    _outside_honest(lying)
    for k in IN:
        # Held from step 10: each goes out five steps after it was made, as it was then;
        # those made in the window's last five steps are never sent.
        assert lying[k] == ([HONEST[k - 5][0]] if k >= 15 else [])


def test_dos_floods_with_sequence_numbers_of_their_own() -> None:
    lying = _beacons(_drive(at.DenialOfService(rate_factor=4, **WINDOW))[0])
    for k in range(10):
        assert lying[k] == HONEST[k]
    seqs = [b.seq for k in range(STEPS) for b in lying[k]]
    assert seqs == sorted(set(seqs))  # each its own, increasing
    for k in IN:
        assert len(lying[k]) == 4
        assert {msgspec.structs.replace(b, seq=0) for b in lying[k]} == {
            msgspec.structs.replace(HONEST[k][0], seq=0)}
    assert all(len(lying[k]) == 1 for k in range(30, STEPS))


def test_grid_sybil_sends_ghosts_in_a_column_behind_it() -> None:
    outs, _ = _drive(at.GridSybil(ghosts=3, spacing_m=8.0, **WINDOW))
    _outside_honest(_beacons(outs))
    ghosts = at.ghosts_of((at.GridSybil(ghosts=3),), KEY, f.spawn("v1"))
    assert ghosts == ("v1~1", "v1~2", "v1~3")
    for k in IN:
        true = HONEST[k][0]
        for j, ghost in enumerate(ghosts, start=1):
            b = _only(_beacons(outs, ghost), k)
            # heading 180: it drives south, so behind it is north
            assert (b.pos_x_m, b.pos_y_m) == pytest.approx((true.pos_x_m, true.pos_y_m + 8 * j))
            assert b.dist_to_stop_m == true.dist_to_stop_m + 8 * j
            assert b.speed_mps == true.speed_mps
    assert all(not _beacons(outs, "v1~1")[k] for k in range(30, STEPS))


def test_a_rogue_rsu_forges_a_green_light_and_slots_for_whom_it_hears() -> None:
    outs, agent = _drive(at.RogueRsu(lead_s=2.0, **WINDOW), heard=True)
    assert "Beacon" in agent.listens
    own = _beacons(outs)
    assert all(own[k] == HONEST[k] for k in range(10))
    for k in range(10, STEPS):  # its own beacons tell the truth, numbered past its forgeries
        assert [msgspec.structs.replace(b, seq=0) for b in own[k]] == [
            msgspec.structs.replace(b, seq=0) for b in HONEST[k]]
    assert all(isinstance(x, Beacon) for k in range(30, STEPS) for x in outs[k].frames)
    mine = [x for out in outs for x in out.frames]
    seqs = [x.seq for x in mine]
    assert seqs == sorted(set(seqs))  # its forgeries numbered among its own frames
    for k in IN:
        forged = [x for x in outs[k].frames if not isinstance(x, Beacon)]
        light, grant = forged
        assert isinstance(light, SignalState) and isinstance(grant, Reservation)
        assert (light.sender_id, light.station_type, light.state) == ("v1", "rsu", "G" * 12)
        assert grant.dest == ("v7",) and grant.arrive_t_ns == k * STEP + 2 * S
        assert grant.revision >= at.FORGED_REVISION
    victim = _honest(f.spawn("v7", route=("W_in", "E_out")), 0)
    victim.step(StepInput(12, 12 * STEP, f.state("v7", lane_id="W_in_0"), tuple(
        x for x in outs[12].frames if not isinstance(x, Beacon))))
    assert victim.valid_reservation(12 * STEP).sender_id == "v1"  # type: ignore[attr-defined]
    # Unsecured, a car takes the forged slot; secured, the forgery never reaches it.
    authority = Authority(SecurityConfig(mode="signed"), 1)
    rogue, screen = (SecurityLayer(authority.host(vehicles=True)) for _ in range(2))
    rogue.enrol("v1", "car", 0)
    signed = rogue.sign("v1", list(outs[12].frames))
    box = f.by_index(Delivery(arrival_t_ns=12 * STEP + 10**6, to=("v7",), frame=x)  # type: ignore[arg-type]
                     for x in signed)
    screen.screen(box.receivers, box.items, {}, {"v7"})
    assert screen.report().verdicts == {"accepted": 1, "no_permission": 2}


def test_a_fake_ev_runs_an_evs_agent_on_a_cars_spawn() -> None:
    attack = at.FakeEv(**WINDOW)
    early, _ = _drive(attack)  # departs at step 0: before its window, it stays a car
    assert all(b.station_type == "car" for bs in _beacons(early).values() for b in bs)
    make = at.with_attackers(_honest, (attack,), KEY, JMAP, STEP)
    agent = make(f.spawn("v1"), 15)
    assert isinstance(agent.inner, EvAgent)  # type: ignore[attr-defined]
    out = agent.step(StepInput(15, 15 * STEP, f.state("v1", dist_to_stop_m=100.0), ()))
    assert {type(x) for x in out.frames} == {Beacon, EvRequest}
    assert all(x.station_type == "ev" for x in out.frames)


def test_each_attacker_logs_its_start_and_end() -> None:
    outs, _ = _drive(at.GridSybil(name="sybil", ghosts=2, **WINDOW))
    logs = [(k, log.data) for k, out in enumerate(outs) for log in out.logs
            if log.topic == at.LOG_TOPIC]
    assert logs == [
        (10, {"attack": "sybil", "kind": "grid_sybil", "event": "start", "t_ns": 10 * STEP,
              "ghosts": ["v1~1", "v1~2"]}),
        (30, {"attack": "sybil", "kind": "grid_sybil", "event": "end", "t_ns": 30 * STEP,
              "ghosts": ["v1~1", "v1~2"]})]


def test_who_attacks_is_a_keyed_share_of_the_named_vehicles() -> None:
    attacks: tuple[at.AnyAttack, ...] = (at.ConstSpeed(share=0.3), at.FakeEv(),
                                         at.ConstPos(agents=("v3",)))
    ids = [f"v{i:04d}" for i in range(1000)]
    takes = [at.attacks_of(attacks, KEY, v, "car") for v in ids]
    share = sum(0 in t for t in takes) / len(ids)
    assert 0.25 < share < 0.35
    assert all(1 in t for t in takes)  # fake_ev takes every car...
    assert 1 not in at.attacks_of(attacks, KEY, "e1", "ev")  # ...and no EV
    assert at.attacks_of(attacks, KEY, "v3", "car")[-1] == 2
    assert takes == [at.attacks_of(attacks, KEY, v, "car") for v in ids]  # stable
    assert takes != [at.attacks_of(attacks, at.attack_key(2), v, "car") for v in ids]


def test_attack_names_are_unique() -> None:
    assert at.attack_names((at.DataReplay(), at.DataReplay())) == (
        "data_replay#0", "data_replay#1")
    with pytest.raises(ValueError, match="named 'x'"):
        at.attack_names((at.DataReplay(name="x"), at.EventualStop(name="x")))


# -- the speed lies, disruptive, the DoS and Sybil variants, stolen and replayed credentials

def test_const_speed_offset_adds_its_offset_and_never_claims_below_zero() -> None:
    lying = _beacons(_drive(at.ConstSpeedOffset(dv_mps=5.0, **WINDOW))[0])
    _outside_honest(lying)
    for k in IN:
        assert _only(lying, k) == msgspec.structs.replace(
            HONEST[k][0], speed_mps=HONEST[k][0].speed_mps + 5.0)
    slower = _beacons(_drive(at.ConstSpeedOffset(dv_mps=-50.0, **WINDOW))[0])
    assert {_only(slower, k).speed_mps for k in IN} == {0.0}


def test_random_speeds_are_drawn_anew_within_their_bounds() -> None:
    lying = _beacons(_drive(at.RandomSpeed(max_speed_mps=40.0, **WINDOW))[0])
    _outside_honest(lying)
    speeds = [_only(lying, k).speed_mps for k in IN]
    assert all(0.0 <= v <= 40.0 for v in speeds) and len(set(speeds)) == len(speeds)
    assert max(speeds) - min(speeds) > 10.0
    offset = _beacons(_drive(at.RandomSpeedOffset(max_offset_mps=3.0, **WINDOW))[0])
    _outside_honest(offset)
    deltas = [_only(offset, k).speed_mps - HONEST[k][0].speed_mps for k in IN]
    assert all(abs(d) <= 3.0 for d in deltas) and len(set(deltas)) == len(deltas)
    for k in IN:  # only its speed lies
        assert _only(offset, k) == msgspec.structs.replace(
            HONEST[k][0], speed_mps=_only(offset, k).speed_mps)


def _drive_among(attack: at.AnyAttack) -> tuple[list[StepOutput], Agent]:
    """As _drive, hearing two neighbours: v7 standing on W_in, v8 moving on E_in."""
    make = at.with_attackers(_honest, (attack,), KEY, JMAP, STEP)
    agent = make(f.spawn("v1"), 0)
    outs = []
    for k in range(STEPS):
        state = f.state("v1", dist_to_stop_m=150.0 - k, xy=(0.0, 150.0 - k))
        inbox = (f.beacon("v7", seq=k, t_ns=k * STEP, xy=(-40.0, 0.0), lane_id="W_in_0",
                          speed_mps=0.0, heading_deg=90.0),
                 f.beacon("v8", seq=k, t_ns=k * STEP, xy=(60.0 + k, 0.0), lane_id="E_in_0",
                          speed_mps=12.0, heading_deg=270.0))
        outs.append(agent.step(StepInput(k, k * STEP, state, inbox)))
    return outs, agent


def _whose(b: Beacon) -> str:
    """Which neighbour's claim a beacon repeats (v7 stands at x = -40, v8 is east)."""
    return "v7" if b.pos_x_m == -40.0 else "v8" if b.pos_x_m > 0 else "own"


def test_disruptive_claims_a_neighbour_drawn_anew() -> None:
    outs, agent = _drive_among(at.Disruptive(**WINDOW))
    assert "Beacon" in agent.listens
    lying = _beacons(outs)
    _outside_honest(lying)
    picked = [_whose(_only(lying, k)) for k in IN]
    assert set(picked) == {"v7", "v8"}  # both, drawn anew
    for k in IN:
        b = _only(lying, k)
        assert (b.sender_id, b.seq) == ("v1", HONEST[k][0].seq)
        assert b.lane_id == ("W_in_0" if _whose(b) == "v7" else "E_in_0")
    assert _beacons(_drive_among(at.Disruptive(**WINDOW))[0]) == lying  # keyed


def test_data_replay_sybil_replays_its_target_under_rotating_pseudonyms() -> None:
    attack = at.DataReplaySybil(pseudonyms=3, pseudonym_s=0.5, **WINDOW)
    outs, _ = _drive(attack, heard=True)
    assert at.ghosts_of((attack,), KEY, f.spawn("v1")) == ("v1~1", "v1~2", "v1~3")
    own = _beacons(outs)
    assert all(not own[k] for k in IN)  # silent under its own name
    assert all(own[k] == HONEST[k] for k in (*range(10), *range(30, STEPS)))
    names = []
    for k in IN:
        (b,) = [x for x in outs[k].frames if isinstance(x, Beacon)]
        assert b.sender_id == f"v1~{1 + (k // 5) % 3}"  # the next every 0.5 s
        assert (b.pos_x_m, b.pos_y_m, b.lane_id, b.speed_mps) == (-40.0, 0.0, "W_in_0", 0.0)
        names.append(b.sender_id)
    assert set(names) == {"v1~1", "v1~2", "v1~3"}


def test_dos_random_floods_with_random_claims() -> None:
    lying = _beacons(_drive(at.DosRandom(rate_factor=3, radius_m=100.0, **WINDOW))[0])
    assert all(lying[k] == HONEST[k] for k in range(10))
    seqs = [b.seq for k in range(STEPS) for b in lying[k]]
    assert seqs == sorted(set(seqs))
    claims = [(b.pos_x_m, b.pos_y_m, b.speed_mps) for k in IN for b in lying[k]]
    assert len(claims) == 3 * len(IN) and len(set(claims)) == len(claims)
    assert all(math.hypot(x - CENTER[0], y - CENTER[1]) <= 100.0 and 0 <= v <= 40.0
               for x, y, v in claims)


def test_dos_disruptive_floods_with_its_neighbours_claims() -> None:
    outs, _ = _drive_among(at.DosDisruptive(rate_factor=4, **WINDOW))
    lying = _beacons(outs)
    picked = [_whose(b) for k in IN for b in lying[k]]
    assert len(picked) == 4 * len(IN) and set(picked) == {"v7", "v8"}


def test_the_sybil_dos_kinds_send_their_extra_copies_under_ghost_names() -> None:
    for attack in (at.DosRandomSybil(rate_factor=3, **WINDOW),
                   at.DosDisruptiveSybil(rate_factor=3, **WINDOW)):
        outs, _ = _drive_among(attack)
        assert at.ghosts_of((attack,), KEY, f.spawn("v1")) == ("v1~1", "v1~2")
        own = _beacons(outs)
        assert [b.seq for k in range(STEPS) for b in own[k]] == [
            b.seq for k in range(STEPS) for b in HONEST[k]]  # its own numbering unchanged
        for k in IN:
            assert [b.sender_id for b in outs[k].frames if isinstance(b, Beacon)] == [
                "v1", "v1~1", "v1~2"]


def _host(attack: at.AnyAttack, authority: Authority) -> AgentHost:
    return AgentHost("vehicles", make_agent=at.with_attackers(_honest, (attack,), KEY, JMAP,
                                                              STEP),
                     security=SecurityLayer(authority.host(vehicles=True)))


def _verdicts(authority: Authority, frames: list[Frame], t_ns: int,
              to: str = "itc") -> dict[str, int]:
    screen = SecurityLayer(authority.host(road_side_units=("itc",)))
    screen.screen((to,), [Delivery(arrival_t_ns=t_ns + 10**6, to=(0,), frame=x)  # type: ignore[arg-type]
                          for x in frames], {}, {to})
    return screen.report().verdicts


def test_a_stolen_ev_credential_verifies_where_a_fake_ev_is_refused() -> None:
    authority = Authority(SecurityConfig(mode="signed"), 1)
    t_ns = 15 * STEP
    tick = Tick(k=15, t_ns=t_ns, spawned=(f.spawn("v1"),),
                states=(f.state("v1", dist_to_stop_m=100.0),))
    stolen = unpack_frames(_host(at.StolenEv(**WINDOW), authority).handle(tick).frames)
    fake = unpack_frames(_host(at.FakeEv(**WINDOW), authority).handle(tick).frames)
    assert {type(x) for x in stolen} == {type(x) for x in fake} == {Beacon, EvRequest}
    assert all(x.station_type == "ev" and x.sender_id == "v1" for x in stolen + fake)
    # The stolen credential is an EV's certificate: the screen takes its EV claims.
    assert _verdicts(authority, list(stolen), t_ns) == {"accepted": len(stolen)}
    # A car's: its EV claims are refused (its beacon goes on as a car's, its request not).
    assert _verdicts(authority, list(fake), t_ns) == {"role_refused": 1, "no_permission": 1}


def _ev_frames(authority: Authority, k: int) -> list[Frame]:
    """An EV's signed beacon and EvRequest of step k."""
    ev = SecurityLayer(authority.host(vehicles=True))
    ev.enrol("e1", "ev", 0)
    return ev.sign("e1", [f.beacon("e1", seq=2 * k, t_ns=k * STEP, station="ev"),
                          f.ev_request("e1", seq=2 * k + 1, t_ns=k * STEP)])


def test_ev_replay_sends_what_it_heard_again_as_it_was_delay_s_later() -> None:
    authority = Authority(SecurityConfig(mode="signed"), 1)
    make = at.with_attackers(_honest, (at.EvReplay(delay_s=0.5, **WINDOW),), KEY, JMAP, STEP)
    agent = make(f.spawn("v1"), 0)
    assert {"Beacon", "EvRequest", "EvClear"} <= set(agent.listens)
    heard: dict[int, list[Frame]] = {}
    outs = []
    for k in range(STEPS):
        heard[k] = _ev_frames(authority, k)
        inbox = tuple(heard[k]) + tuple(outs[k - 1].relayed if k else ())  # its own echo too
        outs.append(agent.step(StepInput(k, k * STEP, f.state("v1"), inbox)))
    assert all([type(x) for x in out.frames] == [Beacon] for out in outs)  # its own, as ever
    for k in range(STEPS):
        # Heard from step 10 (its window), each goes out 5 steps later, envelope and all;
        # what it hears of its own replays it does not record again.
        want = heard[k - 5] if 15 <= k < 30 else []
        assert outs[k].relayed == want, k
    assert all(x.security is not msgspec.UNSET for out in outs for x in out.relayed)


def test_a_replayed_ev_frame_is_refused_by_whoever_took_it_and_when_stale() -> None:
    authority = Authority(SecurityConfig(mode="signed", time_tolerance_s=2.0), 1)
    frames = _ev_frames(authority, 10)
    screen = SecurityLayer(authority.host(road_side_units=("itc",)))

    def take(t_ns: int, to: str) -> dict[str, int]:
        screen.screen((to,), [Delivery(arrival_t_ns=t_ns, to=(0,), frame=x)  # type: ignore[arg-type]
                              for x in frames], {}, {to})
        return screen.report().verdicts

    assert take(10 * STEP, "itc") == {"accepted": 2}  # the original
    assert take(10 * STEP + S, "itc") == {"replay": 2}  # its replay, 1 s later
    # Whoever missed the original takes its replay within the tolerance (the screen has
    # no generation location), and nobody after it: stale.
    assert take(10 * STEP + S, "v9") == {"accepted": 2}
    assert take(10 * STEP + 5 * S, "v10") == {"stale": 2}


def _pic(spawn: Spawn, k: int) -> Agent:
    ctx = VehicleContext(JMAP, VehicleAgentConfig(), STEP)
    return controller_spec("vtl-pic").vehicle_factory(ctx)(spawn, k)


def test_a_vtl_pic_attacker_reads_its_hosts_beacon_table_unless_it_overhears() -> None:
    """The attacker wrapper passes the host's beacon table on to vtl-pic's car inside
    (agents.ldm); an attacker that overhears beacons itself gets them one by one."""
    attacks: tuple[at.AnyAttack, ...] = (at.ConstSpeed(agents=("v1",)),
                                         at.DataReplay(agents=("v2",)))
    host = AgentHost("vehicles", make_agent=at.with_attackers(_pic, attacks, KEY, JMAP, STEP))
    host.handle(Tick(k=1, t_ns=STEP, spawned=(f.spawn("v1"), f.spawn("v2"), f.spawn("v3"))))
    assert isinstance(host.agents["v1"], at.Attacker) and isinstance(host.agents["v2"],
                                                                      at.Attacker)
    table = host._table
    assert table is not None and {"v1", "v3"} <= set(table.members)
    assert "v2" not in table.members
