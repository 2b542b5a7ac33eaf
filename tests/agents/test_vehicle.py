"""The ordinary vehicle agent: beacons and obeying reservations."""

from __future__ import annotations

import re

import pytest

from agents.junction import JunctionKnowledge
from agents.vehicle import VehicleAgent, VehicleAgentConfig
from comms.agent import StepInput, StepOutput
from comms.frames import Beacon, Frame, SignalState
from comms.wire import SetSpeed, VehicleState
from tests import factories as f

STEP = f.STEP_NS


def _agent(beacon_hz: float = 10.0, spawn_k: int = 3, vid: str = "v1") -> VehicleAgent:
    return VehicleAgent(f.spawn(vid, route=("N_in", "E_out")), VehicleAgentConfig(
        beacon_hz=beacon_hz), STEP, spawn_k, JunctionKnowledge.from_map(f.junction_map()))


def _step(agent: VehicleAgent, k: int, inbox: tuple[Frame, ...] = (),
          state: VehicleState | None = None) -> StepOutput:
    if state is None:
        state = f.state(agent.agent_id)
    return agent.step(StepInput(k, k * STEP, state, inbox))


def _beacon_steps(agent: VehicleAgent, ks: range) -> list[int]:
    return [k for k in ks if any(isinstance(x, Beacon) for x in _step(agent, k).frames)]


def test_beacons_every_step_at_10_hz() -> None:
    agent = _agent(10.0, spawn_k=3)
    assert _beacon_steps(agent, range(3, 23)) == list(range(3, 23))


@pytest.mark.parametrize("spawn_k", [3, 4])
def test_beacons_every_other_step_at_5_hz_from_its_spawn_step(spawn_k: int) -> None:
    agent = _agent(5.0, spawn_k=spawn_k)
    assert _beacon_steps(agent, range(spawn_k, spawn_k + 20)) == list(
        range(spawn_k, spawn_k + 20, 2))


def test_beacon_carries_own_state_next_edge_and_turn() -> None:
    agent = _agent()
    state = VehicleState(vehicle_id="v1", x_m=1.5, y_m=80.25, speed_mps=12.5, accel_mps2=-0.75,
                         heading_deg=181.0, lane_id="N_in_0", lane_pos_m=120.0,
                         dist_to_stop_m=72.5)
    out = _step(agent, 3, state=state)
    (beacon,) = [x for x in out.frames if isinstance(x, Beacon)]
    assert beacon.sender_id == "v1" and beacon.station_type == "car"
    assert (beacon.seq, beacon.send_t_ns) == (0, 3 * STEP)
    assert (beacon.pos_x_m, beacon.pos_y_m) == (1.5, 80.25)
    assert (beacon.speed_mps, beacon.accel_mps2, beacon.heading_deg) == (12.5, -0.75, 181.0)
    assert (beacon.lane_id, beacon.dist_to_stop_m, beacon.length_m) == ("N_in_0", 72.5, 5.0)
    assert (beacon.next_edge_id, beacon.turn) == ("E_out", "l")  # N_in -> E_out is a left
    assert beacon.dest == ()
    # On the outbound edge there is no next edge and no turn; sequence numbers go on.
    out = _step(agent, 4, state=f.state("v1", lane_id="E_out_0", dist_to_stop_m=-1.0))
    (later,) = out.frames
    assert isinstance(later, Beacon)
    assert (later.seq, later.next_edge_id, later.turn) == (1, "", "")


def _speeds(out: StepOutput) -> list[float]:
    assert all(isinstance(c, SetSpeed) and c.vehicle_id == "v1" for c in out.commands)
    return [c.speed_mps for c in out.commands]  # type: ignore[union-attr]


def test_valid_reservation_sets_its_target_speed_until_it_expires() -> None:
    agent = _agent()
    _step(agent, 3)
    res = f.reservation(dest=("v1",), t_ns=4 * STEP, target_speed_mps=8.5,
                        valid_until_ns=10 * STEP)
    assert _speeds(_step(agent, 4, (res,))) == [8.5]
    assert _speeds(_step(agent, 5)) == []  # held, not repeated every step
    assert _speeds(_step(agent, 10)) == []  # still valid at valid_until_ns
    assert _speeds(_step(agent, 11)) == [-1.0]  # expired: control back to SUMO
    assert _speeds(_step(agent, 12)) == []


def test_newer_revision_replaces_the_speed() -> None:
    agent = _agent()
    r0 = f.reservation(dest=("v1",), seq=0, t_ns=3 * STEP, target_speed_mps=8.0)
    r1 = f.reservation(dest=("v1",), seq=1, t_ns=4 * STEP, target_speed_mps=6.0, revision=1)
    assert _speeds(_step(agent, 3, (r0,))) == [8.0]
    assert _speeds(_step(agent, 4, (r1,))) == [6.0]
    assert _speeds(_step(agent, 5, (r0,))) == []  # an older revision arriving late is ignored


def test_reservation_for_another_vehicle_is_ignored() -> None:
    agent = _agent()
    others = (
        f.reservation(dest=("v2",), t_ns=3 * STEP, target_speed_mps=8.5),
        f.reservation(dest=("v10", "v11"), seq=1, t_ns=3 * STEP, target_speed_mps=7.0),
        f.reservation(dest=(), seq=2, t_ns=3 * STEP, target_speed_mps=6.0),  # broadcast
    )
    speeds = _speeds(_step(agent, 3, others)) + _speeds(_step(agent, 4))
    assert all(s < 0 for s in speeds)
    assert agent.reservation is None


def test_the_newest_signal_state_of_its_junction_is_kept() -> None:
    agent = _agent()
    spat = f.signal_state(t_ns=2 * STEP, state=f.EW_GREEN)
    _step(agent, 3, (spat,))
    assert agent.signal == spat
    older = f.signal_state(seq=1, t_ns=STEP, state=f.NS_GREEN)  # reordered: sent before
    other = SignalState(**{**_fields(f.signal_state(seq=2, t_ns=3 * STEP)), "tls_id": "X"})
    _step(agent, 4, (older, other))
    assert agent.signal == spat


def _fields(frame: Frame) -> dict[str, object]:
    return {name: getattr(frame, name) for name in frame.__struct_fields__}


@pytest.mark.parametrize(
    ("field", "value"),
    [("beacon_hz", 0.0), ("beacon_hz", 101.0), ("ev_request_interval_s", 0.0),
     ("ev_request_dist_m", -1.0), ("ev_clear_repeats", 0), ("min_glide_mps", 0.0)],
)
def test_config_validation_names_the_field(field: str, value: float) -> None:
    message = f.config_error(f"agents.{field}={value}")
    assert re.match(rf"^agents\.{field} must be [<>]=? \S+, got {value}$", message), message
