"""vtl-pic, the junction's side: the signal head shows the newest SignalState heard."""

from __future__ import annotations

from comms.agent import StepInput
from comms.frames import SignalState
from comms.wire import SetLight
from itc.vtl_pic import VirtualLightDisplay
from tests import factories as f

STEP = f.STEP_NS


def _light(sender: str, t_ns: int, state: str, seq: int = 0) -> SignalState:
    return SignalState(sender_id=sender, station_type="car", seq=seq, send_t_ns=t_ns,
                       pos_x_m=0.0, pos_y_m=50.0, tls_id="C", state=state, phase=0,
                       next_change_t_ns=-1, leader_id=sender)


def _shown(display: VirtualLightDisplay, k: int, *frames: SignalState) -> list[str]:
    out = display.step(StepInput(k, k * STEP, None, frames))
    return [c.state for c in out.commands if isinstance(c, SetLight)]


def test_display_shows_the_newest_broadcast_once() -> None:
    display = VirtualLightDisplay(f.junction_map())
    assert display.listens == ("SignalState",)
    assert _shown(display, 1) == []  # nothing heard: nothing shown
    assert _shown(display, 2, _light("v1", STEP, f.NS_GREEN)) == [f.NS_GREEN]
    assert _shown(display, 3, _light("v1", 2 * STEP, f.NS_GREEN, 1)) == []  # no change
    assert _shown(display, 4, _light("v1", 3 * STEP, f.NS_YELLOW, 2)) == [f.NS_YELLOW]
    # A late frame (sent before what is shown) does not override it.
    assert _shown(display, 5, _light("v2", 2 * STEP, f.EW_GREEN)) == []


def test_of_two_sent_at_once_the_smaller_sender_id_is_shown() -> None:
    display = VirtualLightDisplay(f.junction_map())
    both = (_light("v9", STEP, f.EW_GREEN), _light("v10", STEP, f.NS_GREEN))
    assert _shown(display, 2, *both) == [f.NS_GREEN]  # "v10" < "v9"
