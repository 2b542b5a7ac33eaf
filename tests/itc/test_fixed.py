"""The fixed-time controller and the link-state strings of the two signal groups."""

from __future__ import annotations

import pytest

from comms.frames import SignalState
from comms.radio import Radio
from comms.signal_groups import axis_state, link_count
from itc.config import FixedTimeConfig, ItcConfig
from itc.fixed import FixedTimeController
from itc.view import ItcView
from tests import factories as f

S = f.NS_PER_S
STEP = f.STEP_NS
PLAN = FixedTimeConfig(green_s=3.0, yellow_s=1.0, all_red_s=0.5)
CONFIG = ItcConfig(spat_interval_s=1.0, fixed=PLAN)
# (start s, state) in one 9 s cycle, written out by hand.
CYCLE = [(0.0, f.NS_GREEN), (3.0, f.NS_YELLOW), (4.0, f.ALL_RED), (4.5, f.EW_GREEN),
         (7.5, f.EW_YELLOW), (8.5, f.ALL_RED)]
CYCLE_S = 9.0


def _expected_state(t_s: float) -> str:
    offset = round(t_s % CYCLE_S, 6)
    return [state for start, state in CYCLE if start <= offset][-1]


def _run(controller: FixedTimeController, steps: int) -> list[tuple[int, str | None, list]]:
    view, radio = ItcView(view_timeout_ns=S), Radio("itc", "rsu")
    out = []
    for k in range(steps):
        view.update(k * STEP, ())
        decision = controller.step(view, radio, (0.0, 0.0))
        out.append((k * STEP, decision.light_state, decision.frames))
    return out


def test_axis_states_left_turns_yield_on_green() -> None:
    jmap = f.junction_map()
    assert link_count(jmap) == 12
    assert axis_state(jmap, "NS", "G") == f.NS_GREEN
    assert axis_state(jmap, "EW", "G") == f.EW_GREEN
    assert axis_state(jmap, "NS", "y") == f.NS_YELLOW
    assert axis_state(jmap, None, "r") == f.ALL_RED


def test_cycle_order_and_durations() -> None:
    controller = FixedTimeController(f.junction_map(), CONFIG, STEP)
    assert controller.cycle_ns == round(CYCLE_S * S)
    shown = None
    changes = []
    for t_ns, light, _ in _run(controller, 201):  # 0 .. 20 s
        if light is not None:
            assert light != shown
            shown = light
            changes.append((t_ns / S, light))
        assert shown == _expected_state(t_ns / S), t_ns
    starts = [round(t, 6) for t, _ in changes]
    assert starts == [0.0, 3.0, 4.0, 4.5, 7.5, 8.5, 9.0, 12.0, 13.0, 13.5, 16.5, 17.5, 18.0]
    assert [s for _, s in changes[:7]] == [s for _, s in CYCLE] + [f.NS_GREEN]


def test_all_red_is_left_out_when_zero() -> None:
    config = ItcConfig(fixed=FixedTimeConfig(green_s=2.0, yellow_s=1.0, all_red_s=0.0))
    controller = FixedTimeController(f.junction_map(), config, STEP)
    lights = [light for _, light, _ in _run(controller, 121) if light is not None]
    assert lights == [f.NS_GREEN, f.NS_YELLOW, f.EW_GREEN, f.EW_YELLOW] * 2 + [f.NS_GREEN]


def test_signal_state_on_every_change_and_every_spat_interval() -> None:
    controller = FixedTimeController(f.junction_map(), CONFIG, STEP)
    sent: list[tuple[float, SignalState]] = []
    for t_ns, _, frames in _run(controller, 201):
        assert all(isinstance(x, SignalState) for x in frames) and len(frames) <= 1
        sent += [(round(t_ns / S, 6), x) for x in frames]
    times = [t for t, _ in sent]
    assert times == [0.0, 1.0, 2.0, 3.0, 4.0, 4.5, 5.5, 6.5, 7.5, 8.5, 9.0, 10.0, 11.0, 12.0,
                     13.0, 13.5, 14.5, 15.5, 16.5, 17.5, 18.0, 19.0, 20.0]
    for t, spat in sent:
        assert spat.tls_id == "C" and spat.sender_id == "itc" and spat.station_type == "rsu"
        assert spat.send_t_ns == round(t * S)
        assert spat.state == _expected_state(t)
        # It announces when the current interval ends.
        offset = t % CYCLE_S
        ends = [start for start, _ in CYCLE[1:] if start > offset + 1e-9] or [CYCLE_S]
        assert spat.next_change_t_ns == round((t - offset + ends[0]) * S)
    assert [x.seq for _, x in sent] == list(range(len(sent)))


def test_fixed_needs_a_traffic_light() -> None:
    with pytest.raises(ValueError, match="traffic light"):
        FixedTimeController(f.junction_map(tls_id=""), CONFIG, STEP)


@pytest.mark.parametrize(("field", "value"),
                         [("green_s", 0.0), ("yellow_s", -1.0), ("all_red_s", -0.5)])
def test_plan_validation_names_the_field(field: str, value: float) -> None:
    message = f.config_error(f"itc.fixed.{field}={value}")
    assert message.startswith(f"itc.fixed.{field} must be ") and message.endswith(f"{value}")
