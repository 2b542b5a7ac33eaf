"""The metrics accumulator fed with hand-made records: time loss next to waiting time."""

from __future__ import annotations

import msgspec
import pytest

from logs import records as rec
from logs.metrics import Metrics
from tests import factories

STEP_NS = 100_000_000
NS_PER_S = 1_000_000_000


def _set_up(segments_s: tuple[float, ...], step_ns: int = STEP_NS, inbound_lanes: int = 8,
            controller: str = "fixed") -> Metrics:
    """A Metrics that has seen the RunSetup of a run of these segments (400 pcu/lane/h
    each; a car and an EV count 1 pcu)."""
    m = Metrics()
    m("/run/setup", rec.RunSetup(
        run_name="t", controller=controller, seed=1, step_ns=step_ns, segments_s=segments_s,
        segments_pcu_per_lane_h=(400.0,) * len(segments_s), zone_radius_m=200.0,
        inbound_lanes=inbound_lanes, pcu_by_type={"car": 1.0, "ev": 1.0}), 0)
    return m


def _fed(losses: list[list[float]] | None, delays: list[float] | None = None,
         outside: list[int] | None = None) -> Metrics:
    """Two vehicles (a car and an EV) for three steps; the car halts in the last two.
    delays: their depart delays; outside: vehicles waiting to enter, at each step (steps of
    1 s here, so each is a queue sample)."""
    m = _set_up((10.0,), controller="vtl-ev")
    m("/sim/departed", rec.Departed(vehicles=[factories.spawn("c1"),
                                              factories.spawn("e1", station="ev")],
                                    depart_delay_s=delays or []), STEP_NS)
    for k, speeds in enumerate(([5.0, 10.0], [0.0, 10.0], [0.0, 13.0]), start=1):
        m("/sim/ground_truth", rec.GroundTruth(
            k=k, ids=["c1", "e1"], x_m=[0.0, 3.0], y_m=[50.0, 90.0], speed_mps=speeds,
            accel_mps2=[0.0, 0.0], heading_deg=[180.0, 180.0], lane_id=["N_in_0", "N_in_1"],
            lane_pos_m=[150.0, 110.0], dist_to_stop_m=[40.0, 80.0],
            time_loss_s=[] if losses is None else losses[k - 1],
            waiting_to_enter=None if outside is None else outside[k - 1]),
          k * (10 * STEP_NS if outside is not None else STEP_NS))
    return m


def test_time_loss_is_each_vehicles_last_value_averaged_like_the_wait() -> None:
    s = _fed([[0.05, 0.03], [0.15, 0.05], [0.25, 0.06]]).summary()
    assert s["mean_time_loss_s_nonev"] == pytest.approx(0.25)  # the last value, not a sum
    assert s["mean_time_loss_s_ev"] == pytest.approx(0.06)
    assert s["mean_wait_s_nonev"] == pytest.approx(0.2)  # two halted steps
    assert s["segments"][0]["mean_time_loss_s_nonev"] == pytest.approx(0.25)


def test_a_ground_truth_recorded_before_time_loss_decodes_without_it() -> None:
    old = (b'{"k": 1, "ids": ["v1"], "x_m": [0.0], "y_m": [1.0], "speed_mps": [2.0], '
           b'"accel_mps2": [0.0], "heading_deg": [180.0], "lane_id": ["N_in_0"], '
           b'"lane_pos_m": [5.0], "dist_to_stop_m": [90.0]}')
    assert msgspec.json.decode(old, type=rec.GroundTruth).time_loss_s == []


def test_a_log_without_time_loss_has_none_not_zero() -> None:
    s = _fed(None).summary()
    assert s["mean_time_loss_s_nonev"] is None and s["mean_time_loss_s_ev"] is None
    assert s["mean_wait_s_nonev"] == pytest.approx(0.2)


def test_a_time_loss_column_of_the_wrong_length_is_an_error() -> None:
    with pytest.raises(ValueError, match="ground truth of step 1: 1 time losses for 2 vehicles"):
        _fed([[0.1], [0.1], [0.1]])


def test_depart_delays_and_the_vehicles_outside_are_averaged() -> None:
    s = _fed([[0.0, 0.0]] * 3, delays=[4.5, 1.5], outside=[2, 6, 3]).summary()
    assert (s["mean_depart_delay_s_nonev"], s["mean_depart_delay_s_ev"]) == (4.5, 1.5)
    assert s["segments"][0]["mean_depart_delay_s_nonev"] == 4.5
    assert s["mean_waiting_to_enter_veh"] == pytest.approx(11 / 3)  # sampled each second
    assert s["waiting_to_enter_at_end"] == 3  # the last step's, not the mean


def test_a_log_without_depart_delays_has_none_not_zero() -> None:
    s = _fed(None).summary()
    assert s["mean_depart_delay_s_nonev"] is None and s["mean_depart_delay_s_ev"] is None
    assert s["mean_waiting_to_enter_veh"] is None and s["waiting_to_enter_at_end"] is None
    old = b'{"vehicles": []}'  # a departure record written before the delays
    assert msgspec.json.decode(old, type=rec.Departed).depart_delay_s == []
    assert msgspec.json.decode(b'{"k": 1, "ids": [], "x_m": [], "y_m": [], "speed_mps": [], '
                               b'"accel_mps2": [], "heading_deg": [], "lane_id": [], '
                               b'"lane_pos_m": [], "dist_to_stop_m": []}',
                               type=rec.GroundTruth).waiting_to_enter is None


def test_a_depart_delay_column_of_the_wrong_length_is_an_error() -> None:
    with pytest.raises(ValueError, match="departures at 0.1 s: 1 depart delays for 2 vehicles"):
        _fed(None, delays=[1.0])


def test_a_vehicle_belongs_to_the_segment_of_its_departure_time_not_its_entry() -> None:
    m = _set_up((10.0, 10.0))
    # Due at 7 s and at 10 s, both inserted in the step from 12 s (recorded at its end,
    # 12.1 s); one due at 5 s inserted in the drain; one due at 9.9 s, in its own time.
    m("/sim/departed", rec.Departed(vehicles=[factories.spawn("a"), factories.spawn("b")],
                                    depart_delay_s=[5.0, 2.0]), 12 * NS_PER_S + STEP_NS)
    m("/sim/departed", rec.Departed(vehicles=[factories.spawn("c")], depart_delay_s=[20.0]),
      25 * NS_PER_S + STEP_NS)
    m("/sim/departed", rec.Departed(vehicles=[factories.spawn("d")], depart_delay_s=[0.0]),
      10 * NS_PER_S)
    s = m.summary()
    assert [seg["departed"] for seg in s["segments"]] == [3, 1]
    assert s["segments"][0]["mean_depart_delay_s_nonev"] == pytest.approx(25 / 3)
    assert s["segments"][1]["mean_depart_delay_s_nonev"] == pytest.approx(2.0)
    assert s["departed"] == 4


def _three_segments(end_s: float, ended: bool) -> dict:
    """A car crossing the line at 4 s and one at 12 s, in a profile of three 10 s
    segments, recorded up to `end_s`; `ended`: the run's end was recorded."""
    m = _set_up((10.0,) * 3, step_ns=NS_PER_S, inbound_lanes=1)
    m("/sim/departed", rec.Departed(vehicles=[factories.spawn("a"), factories.spawn("b")],
                                    depart_delay_s=[0.0, 0.0]), NS_PER_S)
    for k in range(1, int(end_s) + 1):
        dists = [50.0 if k < 4 else -1.0, 50.0 if k < 12 else -1.0]
        m("/sim/ground_truth", rec.GroundTruth(
            k=k, ids=["a", "b"], x_m=[0.0] * 2, y_m=[0.0] * 2, speed_mps=[10.0] * 2,
            accel_mps2=[0.0] * 2, heading_deg=[0.0] * 2, lane_id=["N_in_0"] * 2,
            lane_pos_m=[0.0] * 2, dist_to_stop_m=dists), k * NS_PER_S)
    if ended:
        m("/run/progress", rec.Progress(segment=-1, wall_s=1.0), int(end_s) * NS_PER_S)
    return m.summary()


def test_a_log_that_stops_early_gives_figures_over_the_time_it_covers() -> None:
    s = _three_segments(15.0, ended=False)
    assert s["complete"] is False
    first, second, third = s["segments"]
    assert first["throughput_pcu_ln_h"] == pytest.approx(360.0)  # 1 pcu in 10 s
    assert second["throughput_pcu_ln_h"] == pytest.approx(720.0)  # 1 pcu in the 5 s seen
    assert second["sim_time_s"] == pytest.approx(5.0)
    assert all(v is None for k, v in third.items() if k not in ("segment", "pcu_per_lane_h"))
    assert s["throughput_pcu_ln_h"] == pytest.approx(480.0)  # 2 pcu in 15 s, not in 30


def test_a_run_that_ended_counts_its_whole_profile() -> None:
    s = _three_segments(30.0, ended=True)
    assert s["complete"] is True
    assert s["throughput_pcu_ln_h"] == pytest.approx(240.0)  # 2 pcu in 30 s
    assert s["segments"][2]["throughput_pcu_ln_h"] == 0.0  # reached, and nobody crossed


def test_a_log_that_stops_at_a_segments_first_step_has_that_segment() -> None:
    s = _three_segments(20.0, ended=False)
    third = s["segments"][2]
    assert third["departed"] == 0 and third["mean_queue_veh"] == 0.0  # one sample, not null
    assert third["throughput_pcu_ln_h"] is None  # over no time: unknown


def test_the_total_delay_counts_the_vehicles_that_never_entered() -> None:
    m = _fed([[0.0, 0.0], [0.1, 0.0], [0.25, 0.06]], delays=[4.5, 1.5])
    # At the end (0.3 s), two vehicles never got in: a car that had waited 0.2 s, an EV 0.1 s.
    m("/sim/not_entered", rec.NotEntered(ids=["c2", "e2"], station_type=["car", "ev"],
                                         waited_s=[0.2, 0.1]), 3 * STEP_NS)
    s = m.summary()
    assert s["never_entered"] == 2 and s["segments"][0]["never_entered"] == 2
    assert s["mean_total_delay_s_nonev"] == pytest.approx((0.25 + 4.5 + 0.2) / 2)
    assert s["mean_total_delay_s_ev"] == pytest.approx((0.06 + 1.5 + 0.1) / 2)
    assert s["mean_depart_delay_s_nonev"] == 4.5  # of those that got in, as before


def test_without_the_end_record_the_total_delay_is_unknown() -> None:
    s = _fed([[0.0, 0.0]] * 3, delays=[4.5, 1.5]).summary()  # an interrupted run, say
    assert s["mean_total_delay_s_nonev"] is None and s["never_entered"] is None


def test_a_second_summary_is_the_same() -> None:
    m = _fed([[0.0, 0.0], [0.1, 0.0], [0.25, 0.06]], delays=[4.5, 1.5])
    m("/sim/not_entered", rec.NotEntered(ids=["c2"], station_type=["car"], waited_s=[0.2]),
      3 * STEP_NS)
    assert m.summary() == m.summary()


def test_a_vehicle_that_never_entered_counts_in_the_segment_it_was_due_in() -> None:
    m = _set_up((10.0, 10.0), step_ns=NS_PER_S, inbound_lanes=1)
    # At the end (25 s, in the drain): due at 7 s, 12 s and 19 s; none got in.
    m("/sim/not_entered", rec.NotEntered(ids=["a", "b", "c"], station_type=["car"] * 3,
                                         waited_s=[18.0, 13.0, 6.0]), 25 * NS_PER_S)
    s = m.summary()
    assert [seg["never_entered"] for seg in s["segments"]] == [1, 2]
    assert s["segments"][0]["mean_total_delay_s_nonev"] == pytest.approx(18.0)
    assert s["segments"][1]["mean_total_delay_s_nonev"] == pytest.approx(9.5)
    assert s["never_entered"] == 3 and s["mean_total_delay_s_nonev"] == pytest.approx(37 / 3)


def _backlog_run(cross_every_s: int) -> dict:
    """One lane, two 20 s segments; a car (1 pcu) due each second from 0 to 39 s, entering at
    once, 30 m before the line; from 1 s on, one crosses every `cross_every_s` seconds,
    oldest first."""
    m = _set_up((20.0, 20.0), step_ns=NS_PER_S, inbound_lanes=1)
    ids = [f"c{i}" for i in range(40)]
    for k in range(1, 41):  # the step ending at k s, inserted at its start (k - 1 s)
        m("/sim/departed", rec.Departed(vehicles=[factories.spawn(ids[k - 1])],
                                        depart_delay_s=[0.0]), k * NS_PER_S)
        crossed = (k - 1) // cross_every_s
        present = ids[:k]
        m("/sim/ground_truth", rec.GroundTruth(
            k=k, ids=present, x_m=[0.0] * k, y_m=[0.0] * k, speed_mps=[5.0] * k,
            accel_mps2=[0.0] * k, heading_deg=[0.0] * k, lane_id=["N_in_0"] * k,
            lane_pos_m=[0.0] * k, dist_to_stop_m=[-1.0 if i < crossed else 30.0
                                                  for i in range(k)],
            waiting_to_enter=0), k * NS_PER_S)
    m("/sim/not_entered", rec.NotEntered(ids=[], station_type=[], waited_s=[]), 40 * NS_PER_S)
    m("/run/progress", rec.Progress(segment=-1, wall_s=1.0), 40 * NS_PER_S)
    return m.summary()


def test_a_segments_demand_is_what_was_due_and_its_backlog_growth_the_rest() -> None:
    # Crossing as fast as they come, each a second after it entered: served.
    served = _backlog_run(cross_every_s=1)["segments"]
    assert [s["demand_pcu_ln_h"] for s in served] == [pytest.approx(3600.0)] * 2
    assert served[1]["throughput_pcu_ln_h"] == pytest.approx(3600.0)
    assert served[1]["backlog_growth_veh_ln_h"] == pytest.approx(0.0)
    # Half as fast: the backlog grows by 1 vehicle every 2 s, 1800 per lane-hour.
    half = _backlog_run(cross_every_s=2)["segments"]
    assert half[1]["throughput_pcu_ln_h"] == pytest.approx(1800.0)
    assert half[1]["backlog_growth_veh_ln_h"] == pytest.approx(1800.0, rel=0.05)
    assert half[1]["mean_backlog_veh"] > half[0]["mean_backlog_veh"]


def test_without_the_runs_end_the_demand_is_unknown() -> None:
    s = _fed([[0.0, 0.0]] * 3, delays=[0.0, 0.0], outside=[0, 1, 2]).summary()
    assert s["segments"][0]["demand_pcu_ln_h"] is None
    assert s["segments"][0]["mean_backlog_veh"] == pytest.approx(3.0)  # 2 in + 1 outside


def test_the_second_halfs_throughput_counts_its_own_crossings() -> None:
    # One crossing every 2 s, in the steps ending at 3, 5, ..., 19 s: 9 in the 20 s
    # segment, 5 of them after its middle.
    seg = _backlog_run(cross_every_s=2)["segments"][0]
    assert seg["throughput_pcu_ln_h"] == pytest.approx(9 * 3600.0 / 20)
    assert seg["throughput_2nd_half_pcu_ln_h"] == pytest.approx(5 * 3600.0 / 10)


def test_tripinfos_wait_counts_only_the_vehicles_that_arrived() -> None:
    """SUMO's tripinfo, which the paper's scripts read, has a line for an arrived vehicle
    only: the car still halted at the end is in the project's wait, not in tripinfo's."""
    m = _fed(None)
    assert m.summary()["mean_wait_s_nonev_arrived"] is None  # nobody arrived yet
    m("/sim/arrived", rec.Arrived(ids=["e1"]), 4 * STEP_NS)
    s = m.summary()
    assert s["mean_wait_s_ev_arrived"] == 0.0 and s["mean_wait_s_nonev_arrived"] is None
    assert s["mean_wait_s_nonev"] == pytest.approx(0.2)  # the car, not arrived, still counts
    m("/sim/arrived", rec.Arrived(ids=["c1"]), 5 * STEP_NS)
    assert m.summary()["segments"][0]["mean_wait_s_nonev_arrived"] == pytest.approx(0.2)
