"""A flagged sender gets no EV priority from an ITC with misbehaviour detection on, and
the ITC records its verdicts (docs/detection.md)."""

from __future__ import annotations

import msgspec
import pytest

from comms.agent import StepInput
from comms.frames import EvAck, Frame
from itc.agent import ItcAgent
from itc.config import ItcConfig
from itc.misbehaviour import DetectionConfig
from sim.controllers import controller_spec
from tests import factories as f

STEP = f.STEP_NS
CONTROLLERS = ("etlsa", "vtl-ev")


def _ev_traffic(k: int, speed_mps: float) -> list[Frame]:
    """An EV (or what claims to be one) standing on W_in 50 m from the line, claiming
    `speed_mps`; from 1 s on an EvRequest each 0.5 s."""
    t = k * STEP
    out: list[Frame] = [f.beacon("x9", seq=2 * k, t_ns=t, xy=(-60.0, -1.6), station="ev",
                                 lane_id="W_in_0", heading_deg=90.0, next_edge_id="E_out",
                                 speed_mps=speed_mps, dist_to_stop_m=50.0)]
    if k >= 10 and k % 5 == 0:
        out.append(msgspec.structs.replace(f.ev_request("x9", seq=2 * k + 1, t_ns=t),
                                           lane_id="W_in_0", dist_to_stop_m=50.0))
    return out


def _run(controller: str, mode: str, speed_mps: float) -> tuple[ItcAgent, list[EvAck],
                                                                   list[dict[str, object]]]:
    cfg = ItcConfig(detection=DetectionConfig(mode=mode))  # type: ignore[arg-type]
    agent = controller_spec(controller).itc_agent(f.junction_map(), cfg, STEP, f.FLEET)
    assert isinstance(agent, ItcAgent)
    acks, logs = [], []
    for k in range(30):
        out = agent.step(StepInput(k + 1, (k + 1) * STEP, None, tuple(_ev_traffic(k, speed_mps))))
        acks += [x for x in out.frames if isinstance(x, EvAck)]
        logs += [entry.data for entry in out.logs if entry.topic == "detection"]
    return agent, acks, logs


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("mode", ["ignore", "obstacle"])
def test_a_flagged_sender_gets_no_ack_and_no_priority(controller: str, mode: str) -> None:
    agent, acks, logs = _run(controller, mode, speed_mps=50.0)  # faster than any car
    assert acks == []
    view = agent.view
    assert not view.ev_requests and not any(v.is_ev for v in view.vehicles.values())
    assert ("x9" in view.vehicles) == (mode == "obstacle")  # kept as an obstacle
    assert logs[0] == {"event": "on", "mode": mode}
    assert logs[1:3] == [{"event": "heard", "sender": "x9", "t_ns": STEP},
                         {"event": "flagged", "sender": "x9", "t_ns": STEP,
                          "checks": ["speed"]}]


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_record_flags_it_and_changes_nothing(controller: str) -> None:
    agent, acks, logs = _run(controller, "record", speed_mps=50.0)
    assert acks and agent.view.ev_requests
    assert {"event": "flagged", "sender": "x9", "t_ns": STEP, "checks": ["speed"]} in logs


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("mode", ["ignore", "obstacle"])
def test_a_plausible_ev_keeps_its_priority(controller: str, mode: str) -> None:
    agent, acks, logs = _run(controller, mode, speed_mps=0.0)
    assert acks and any(v.is_ev for v in agent.view.vehicles.values())
    assert [e for e in logs if e["event"] == "flagged"] == []


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_detection_off_records_nothing(controller: str) -> None:
    agent, acks, logs = _run(controller, "off", speed_mps=50.0)
    assert acks and logs == [] and agent.detector is None
