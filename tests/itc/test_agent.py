"""The ITC agent: view in, controller decision, frames and light out."""

from __future__ import annotations

from comms.agent import StepInput, StepOutput
from comms.frames import Frame, SignalState
from comms.radio import Radio
from comms.wire import SetLight
from itc.agent import ItcAgent
from itc.config import FixedTimeConfig, ItcConfig
from itc.controller import Decision
from itc.fixed import FixedTimeController
from itc.view import ItcView
from tests import factories as f

S = f.NS_PER_S
STEP = f.STEP_NS
CONFIG = ItcConfig(view_timeout_s=1.0, spat_interval_s=1.0,
                   fixed=FixedTimeConfig(green_s=3.0, yellow_s=1.0, all_red_s=0.5))
CENTER = (10.0, -5.0)


def _itc() -> ItcAgent:
    jmap = f.junction_map(center_xy=CENTER)
    return ItcAgent(jmap, FixedTimeController(jmap, CONFIG, STEP), CONFIG)


def _step(itc: ItcAgent, k: int, inbox: tuple[Frame, ...] = ()) -> StepOutput:
    return itc.step(StepInput(k, k * STEP, None, inbox))


def test_set_light_only_when_the_state_changes() -> None:
    itc = _itc()
    lights = []
    for k in range(100):  # 0 .. 9.9 s
        out = _step(itc, k)
        for cmd in out.commands:
            assert isinstance(cmd, SetLight) and cmd.tls_id == "C"
            lights.append((k, cmd.state))
        for frame in out.frames:
            assert isinstance(frame, SignalState)
            assert (frame.pos_x_m, frame.pos_y_m) == CENTER
    assert lights == [(0, f.NS_GREEN), (30, f.NS_YELLOW), (40, f.ALL_RED), (45, f.EW_GREEN),
                      (75, f.EW_YELLOW), (85, f.ALL_RED), (90, f.NS_GREEN)]


def test_decisions_are_logged() -> None:
    itc = _itc()
    out = _step(itc, 0)
    decisions = [x for x in out.logs if x.topic == "decision"]
    assert [(x.agent_id, x.data["state"]) for x in decisions] == [("itc", f.NS_GREEN)]
    assert not [x for x in _step(itc, 1).logs if x.topic == "decision"]


def test_logs_the_view_size_when_it_changes() -> None:
    itc = _itc()
    views = {}
    inbox_at = {
        1: (f.beacon("v1", seq=0, t_ns=STEP),),
        2: (f.beacon("v1", seq=1, t_ns=2 * STEP),),
        3: (f.beacon("ev9", seq=0, t_ns=3 * STEP, station="ev"),
            f.beacon("v1", seq=2, t_ns=3 * STEP)),
        5: (f.beacon("ev9", seq=1, t_ns=5 * STEP, station="ev"),),
    }
    for k in range(20):
        out = _step(itc, k, inbox_at.get(k, ()))
        for entry in out.logs:
            if entry.topic == "view":
                views[k] = entry.data
    # v1 last heard at 0.3 s is forgotten after 1.3 s, ev9 (0.5 s) after 1.5 s.
    assert views == {
        0: {"vehicles": 0, "evs": 0},
        1: {"vehicles": 1, "evs": 0},
        3: {"vehicles": 2, "evs": 1},
        14: {"vehicles": 1, "evs": 1},
        16: {"vehicles": 0, "evs": 0},
    }


class _RepeatingController:
    name = "stub"

    def step(self, view: ItcView, radio: Radio, xy: tuple[float, float]) -> Decision:
        return Decision(light_state=f.NS_GREEN)


def test_no_light_command_at_a_junction_without_a_light() -> None:
    itc = ItcAgent(f.junction_map(tls_id=""), _RepeatingController(), CONFIG)
    assert _step(itc, 0).commands == []
