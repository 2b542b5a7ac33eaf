"""vtl-pic, the junction's side: a monitor that logs the newest SignalState it heard."""

from __future__ import annotations

import pytest

from comms.agent import StepInput
from comms.frames import SignalState
from itc.vtl_pic import VirtualLightMonitor
from tests import factories as f

STEP = f.STEP_NS


def _light(sender: str, t_ns: int, state: str, seq: int = 0) -> SignalState:
    return SignalState(sender_id=sender, station_type="car", seq=seq, send_t_ns=t_ns,
                       pos_x_m=0.0, pos_y_m=50.0, tls_id="C", state=state, phase=0,
                       next_change_t_ns=-1, leader_id=sender)


def _heard(monitor: VirtualLightMonitor, k: int, *frames: SignalState) -> list[str]:
    out = monitor.step(StepInput(k, k * STEP, None, frames))
    assert out.commands == [] and out.frames == []  # it drives nothing, sends nothing
    return [str(log.data["state"]) for log in out.logs if log.topic == "light_heard"]


def test_the_monitor_logs_each_change_of_the_newest_light_heard() -> None:
    monitor = VirtualLightMonitor(f.junction_map())
    assert monitor.listens == ("SignalState",)
    assert _heard(monitor, 1) == []  # nothing heard: nothing logged
    assert _heard(monitor, 2, _light("v1", STEP, f.NS_GREEN)) == [f.NS_GREEN]
    assert _heard(monitor, 3, _light("v1", 2 * STEP, f.NS_GREEN, 1)) == []  # no change
    assert _heard(monitor, 4, _light("v1", 3 * STEP, f.NS_YELLOW, 2)) == [f.NS_YELLOW]
    # A late frame (sent before what was heard) does not override it.
    assert _heard(monitor, 5, _light("v2", 2 * STEP, f.EW_GREEN)) == []


def test_of_two_sent_at_once_the_smaller_sender_id_counts() -> None:
    monitor = VirtualLightMonitor(f.junction_map())
    both = (_light("v9", STEP, f.EW_GREEN), _light("v10", STEP, f.NS_GREEN))
    assert _heard(monitor, 2, *both) == [f.NS_GREEN]  # "v10" < "v9"


def test_vtl_pic_needs_a_signal_head() -> None:
    with pytest.raises(ValueError, match="signal head"):
        VirtualLightMonitor(f.junction_map(tls_id=""))
