"""The emergency-vehicle agent: EvRequest until acknowledged, EvClear after crossing."""

from __future__ import annotations

from agents.ev import EvAgent
from agents.junction import JunctionKnowledge
from agents.vehicle import VehicleAgentConfig
from comms.agent import StepInput, StepOutput
from comms.frames import Beacon, EvClear, EvRequest, Frame
from tests import factories as f

STEP = f.STEP_NS
CONFIG = VehicleAgentConfig(ev_request_dist_m=200.0, ev_request_interval_s=0.5,
                            ev_clear_repeats=3)
EVERY = 5  # 0.5 s at 0.1 s per step


def _ev(spawn_k: int = 0) -> EvAgent:
    return EvAgent(f.spawn("ev1", station="ev", route=("N_in", "S_out")), CONFIG, STEP, spawn_k,
                   JunctionKnowledge.from_map(f.junction_map()))


def _step(ev: EvAgent, k: int, dist_m: float, inbox: tuple[Frame, ...] = (),
          lane: str = "N_in_0", speed_mps: float = 10.0) -> StepOutput:
    state = f.state("ev1", lane_id=lane, dist_to_stop_m=dist_m, xy=(0.0, dist_m + 10),
                    speed_mps=speed_mps)
    return ev.step(StepInput(k, k * STEP, state, inbox))


def _of(out: StepOutput, kind: type) -> list:
    return [x for x in out.frames if isinstance(x, kind)]


def _dist(k: int) -> float:
    """Approaching at 10 m per step from 300 m: inside 200 m from step 10 on."""
    return 300.0 - 10.0 * k


def test_requests_within_distance_and_repeats_at_the_interval() -> None:
    ev = _ev()
    sent = {k: _of(_step(ev, k, _dist(k)), EvRequest) for k in range(0, 25)}
    request_steps = [k for k, frames in sent.items() if frames]
    assert request_steps == [10, 15, 20]
    first = sent[10][0]
    assert first.sender_id == "ev1" and first.station_type == "ev"
    assert (first.lane_id, first.dist_to_stop_m, first.next_edge_id) == ("N_in_0", 200.0, "S_out")
    assert first.eta_ns == 10 * STEP + 20 * 10**9  # 200 m at 10 m/s
    assert first.dest == ()


def test_requests_stop_after_an_ack_for_it_but_not_for_another_ev() -> None:
    ev = _ev()
    steps = []
    for k in range(10, 40):
        inbox: tuple[Frame, ...] = ()
        if k == 16:
            inbox = (f.ev_ack("ev2", request_seq=0),)  # someone else's ack
        if k == 22:
            inbox = (f.ev_ack("ev1", request_seq=2),)
        if _of(_step(ev, k, _dist(k) + 50, inbox), EvRequest):
            steps.append(k)
    assert steps == [15, 20]  # 200 m is reached at step 15 here; acked at step 22
    assert ev.acked


def test_clears_several_times_after_leaving_the_approach() -> None:
    ev = _ev()
    for k in range(10, 22):
        _step(ev, k, _dist(k), (f.ev_ack("ev1"),) if k == 12 else ())
    clears = {}
    for k in range(22, 45):  # crossing and beyond: not on an approach any more
        lane = ":C_1_0" if k < 24 else "S_out_0"
        out = _step(ev, k, -1.0, lane=lane)
        assert not _of(out, EvRequest)
        if _of(out, EvClear):
            clears[k] = _of(out, EvClear)[0]
    assert list(clears) == [22, 22 + EVERY, 22 + 2 * EVERY]
    assert all(c.lane_id == "N_in_0" for c in clears.values())  # the approach it used
    assert all(c.sender_id == "ev1" and c.station_type == "ev" for c in clears.values())


def test_ev_beacons_as_an_ev_and_still_beacons_while_requesting() -> None:
    ev = _ev()
    out = _step(ev, 10, 200.0)
    (beacon,) = _of(out, Beacon)
    (request,) = _of(out, EvRequest)
    assert beacon.station_type == "ev"
    assert beacon.seq != request.seq  # one radio numbers both
