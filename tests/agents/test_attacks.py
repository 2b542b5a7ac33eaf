"""Attackers (agents.attacks): in its window an attacker's beacons lie as its kind says,
outside it they are the honest agent's; its draws follow from the key; it logs when it
starts and ends; who attacks is a keyed choice, the same in every process."""

from __future__ import annotations

import math

import msgspec
import pytest

from agents import attacks as at
from agents.ev import EvAgent
from agents.vehicle import VehicleAgentConfig
from comms.agent import Agent, StepInput, StepOutput
from comms.frames import Beacon, EvRequest, Frame, Reservation, SignalState
from comms.security.authority import Authority
from comms.security.layer import SecurityLayer
from comms.security.policy import SecurityConfig
from comms.wire import Delivery, Spawn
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
