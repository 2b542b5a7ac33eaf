"""The time-space diagrams' data from hand-made records: trajectories past the line,
slots, fail-safe stops and the light's bands."""

from __future__ import annotations

import pytest

from comms.wire import AgentLog
from logs import records as rec
from logs.time_space import PAST_LINE_SHOWN_M, TimeSpace, TimeSpaceData
from tests import factories
from tests.logs import hand_made_run as run


def fed(records: list[run.Record]) -> TimeSpaceData:
    space = TimeSpace()
    for topic, record, t_ns in records:
        space(topic, record, t_ns)
    return space.data()


def test_a_trajectory_goes_on_past_the_line_as_the_distance_driven() -> None:
    data = fed(run.records())
    v1 = next(t for t in data.trajectories if t.vehicle_id == "v1")
    assert v1.approach == "N_in" and not v1.is_ev
    assert v1.t_s == pytest.approx([0.1, 0.2, 0.3])
    # 1 m before the line, then a step at 10 m/s: 1 m driven past it.
    assert v1.dist_m == pytest.approx([2.0, 1.0, -(10.0 * 0.1 - 1.0)])
    e1 = next(t for t in data.trajectories if t.vehicle_id == "e1")
    assert e1.is_ev and e1.approach == "S_in" and len(e1.t_s) == 4
    assert data.approaches == ["N_in", "E_in", "S_in", "W_in"]
    assert data.controller == "vtl-ev" and data.zone_radius_m == run.ZONE_M


def test_a_trajectory_stops_some_way_past_the_line() -> None:
    records: list[run.Record] = [("/run/setup", run.setup(), 0),
                                 ("/map/junction", run.junction(), 0)]
    for k in range(1, 70):  # 10 m/s, 5 m before the line at k = 1
        dist = 5.0 - (k - 1) * 1.0
        lane = "N_in_0" if dist >= 0 else ":C_1_0"
        records.append(("/sim/ground_truth", run.truth(k, [
            ("v1", 0.0, 0.0, 180.0, 10.0, lane, dist if dist >= 0 else -1.0)]),
            k * run.STEP_NS))
    (v1,) = fed(records).trajectories
    past = [d for d in v1.dist_m if d < 0]
    assert past[0] == pytest.approx(-1.0)
    assert min(past) >= -PAST_LINE_SHOWN_M and min(past) < -PAST_LINE_SHOWN_M + 1.01
    assert all(b < a for a, b in zip(v1.dist_m, v1.dist_m[1:], strict=False))


def test_slots_are_each_member_s_own_time_the_newest_revision_final() -> None:
    older = factories.reservation(dest=("v1", "v2"), seq=0, t_ns=run.STEP_NS,
                                  platoon_id="p1", arrive_t_ns=2 * run.NS_PER_S,
                                  headway_ns=run.NS_PER_S // 2, revision=1)
    newer = factories.reservation(dest=("v1",), seq=1, t_ns=2 * run.STEP_NS,
                                  platoon_id="p1", arrive_t_ns=3 * run.NS_PER_S, revision=2)
    rows = [("v1", 0.0, 50.0, 180.0, 10.0, "N_in_0", 40.0),
            ("v2", 0.0, 60.0, 180.0, 10.0, "N_in_0", 50.0)]
    data = fed([("/run/setup", run.setup(), 0), ("/map/junction", run.junction(), 0),
                ("/sim/ground_truth", run.truth(1, rows), run.STEP_NS),
                ("/v2x/tx", rec.Transmitted(frames=[older]), run.STEP_NS),
                ("/v2x/tx", rec.Transmitted(frames=[newer]), 2 * run.STEP_NS)])
    by_key = {(s.vehicle_id, s.revision): s for s in data.slots}
    assert by_key[("v1", 1)].t_s == 2.0 and not by_key[("v1", 1)].final
    assert by_key[("v2", 1)].t_s == 2.5 and by_key[("v2", 1)].final  # second in line
    assert by_key[("v1", 2)].t_s == 3.0 and by_key[("v1", 2)].final
    assert {s.approach for s in data.slots} == {"N_in"}


def test_a_fail_safe_stop_is_marked_where_the_vehicle_stopped() -> None:
    records = run.records()
    records.append(("/agents/log", rec.AgentLogs(logs=[
        AgentLog(agent_id="e1", topic="failsafe", data={"dist_m": 85.0}),
        AgentLog(agent_id="e1", topic="decision", data={})]), 4 * run.STEP_NS))
    (stop,) = fed(records).stops
    assert (stop.vehicle_id, stop.approach, stop.t_s, stop.dist_m) == ("e1", "S_in", 0.4, 85.0)


def test_the_light_is_a_band_per_movement_until_its_next_state() -> None:
    records = run.records(light=True)
    records.insert(-1, ("/sim/light", rec.LightState(tls_id="other", state="r" * 12),
                        4 * run.STEP_NS))  # another junction's light is not drawn
    bands = fed(records).bands
    north_straight = [b for b in bands if b.approach == "N_in" and b.movement == "N_in_0 s"]
    assert [(b.state, b.start_s, b.end_s) for b in north_straight] == [
        ("G", 0.1, 0.2), ("y", 0.2, 0.4)]  # the last state up to the last step
    assert len(bands) == 2 * 12  # two states of 12 links
    east_left = [b.state for b in bands if b.approach == "E_in" and b.movement == "E_in_0 l"]
    assert east_left == [factories.NS_GREEN[5], factories.NS_YELLOW[5]]


def test_no_light_no_bands() -> None:
    assert fed(run.records()).bands == []
