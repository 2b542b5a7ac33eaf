"""Safety measures from ground truth (logs.safety) on hand-made records, and on a real run.

The junction: two straight movements whose paths cross at right angles at (0, 0), 20 m
long from their stop lines: 0 from N_in_0 south to S_out, 1 from E_in_0 west to W_out (2,
beside 0 from N_in_1, is only there to be changed to). Their centre lines are closer than
2.5 m from 7.5 m to 12.5 m along each path: the conflict zones. Vehicles are 5 m long and
drive at constant speeds, so their positions are linear in time and every time the sink
interpolates is exact: the hand-computed figures hold to the float precision.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
import pytest

from comms.frames import AnyFrame
from comms.junction_map import Approach, JunctionMap, Movement
from logs import records as rec
from logs.reader import iter_records
from logs.recorder import Recorder
from logs.safety import HARD_BRAKE_MPS2, SUMMARY_KEYS, PathProjector, Safety, segment_ends_ns
from tests import factories
from tests.sim.conftest import CliRun

NS_PER_S = 1_000_000_000
STEP_NS = NS_PER_S // 10
LENGTH_M = 5.0
PATH_M = 20.0
ZONE_M = (7.5, 12.5)  # on both paths
APPROACH_M = 200.0
# movement -> (approach lane, internal lane, exit edge, start of its path, direction)
PATHS = {
    0: ("N_in_0", ":C_0_0", "S_out", (0.0, 10.0), (0.0, -1.0)),
    1: ("E_in_0", ":C_1_0", "W_out", (10.0, 0.0), (-1.0, 0.0)),
    2: ("N_in_1", ":C_2_0", "S_out", (3.2, 10.0), (0.0, -1.0)),
}

Record = tuple[str, msgspec.Struct, int]


def junction_map() -> JunctionMap:
    movements = tuple(
        Movement(index=i, tls_link_index=i, from_edge=lane[:-2], from_lane=lane,
                 to_edge=to_edge, to_lane=f"{to_edge}_0", via_lane=via, turn="s",
                 length_m=PATH_M, foes=(1,) if i != 1 else (0, 2),
                 shape=(start, (start[0] + PATH_M * d[0], start[1] + PATH_M * d[1])))
        for i, (lane, via, to_edge, start, d) in PATHS.items())
    return JunctionMap(
        junction_id="C", tls_id="C", center_x_m=0.0, center_y_m=0.0,
        approaches=(
            Approach(edge_id="N_in", lane_ids=("N_in_0", "N_in_1"), length_m=APPROACH_M,
                     heading_deg=180.0, axis="NS"),
            Approach(edge_id="E_in", lane_ids=("E_in_0",), length_m=APPROACH_M,
                     heading_deg=270.0, axis="EW")),
        movements=movements, outbound_edges=("S_out", "W_out"))


def junction_record() -> rec.JunctionRecord:
    zones = [rec.ConflictZone(movement=i, foe=j, from_m=ZONE_M[0], to_m=ZONE_M[1])
             for i, j in ((0, 1), (1, 0))]
    return rec.JunctionRecord(junction=junction_map(), conflict_zones=zones, lanes=[])


@dataclass
class Trip:
    """A vehicle on `movement` at a constant speed, its front at the stop line at cross_s;
    from change_at_m on the path on, on movement 2's parallel path instead."""

    vehicle_id: str
    movement: int
    cross_s: float
    speed_mps: float = 10.0
    accel_by_step: dict[int, float] = field(default_factory=dict)
    change_at_m: float | None = None

    def route(self) -> tuple[str, ...]:
        lane, _, to_edge, _, _ = PATHS[self.movement]
        return (lane[:-2], to_edge)

    def row(self, k: int) -> tuple[str, float, float, float, float, str, float, float]:
        """(id, x, y, speed, accel, lane, lane position, distance to the stop line)."""
        s_m = self.speed_mps * (k * STEP_NS / NS_PER_S - self.cross_s)
        moved = self.change_at_m is not None and s_m >= self.change_at_m
        lane, via, to_edge, (x0, y0), (dx, dy) = PATHS[2 if moved else self.movement]
        x, y = x0 + s_m * dx, y0 + s_m * dy
        accel = self.accel_by_step.get(k, 0.0)
        if s_m < 0:
            return (self.vehicle_id, x, y, self.speed_mps, accel, lane, APPROACH_M + s_m, -s_m)
        if s_m <= PATH_M:
            return (self.vehicle_id, x, y, self.speed_mps, accel, via, s_m, -1.0)
        return (self.vehicle_id, x, y, self.speed_mps, accel, f"{to_edge}_0", s_m - PATH_M,
                -1.0)


def truth(k: int, trips: list[Trip]) -> rec.GroundTruth:
    rows = [t.row(k) for t in trips]
    return rec.GroundTruth(
        k=k, ids=[r[0] for r in rows], x_m=[r[1] for r in rows], y_m=[r[2] for r in rows],
        speed_mps=[r[3] for r in rows], accel_mps2=[r[4] for r in rows],
        heading_deg=[180.0] * len(rows), lane_id=[r[5] for r in rows],
        lane_pos_m=[r[6] for r in rows], dist_to_stop_m=[r[7] for r in rows])


def records(trips: list[Trip], end_s: float, after_truth: dict[int, list[Record]] | None = None,
            ) -> list[Record]:
    """A run of these trips to end_s in the recorder's order: the map, the departures,
    then each step's ground truth and what `after_truth` adds to step k (lights, frames)."""
    out: list[Record] = [
        ("/run/setup", rec.RunSetup(run_name="t", controller="vtl-ev", seed=1, step_ns=STEP_NS,
                                    segments_s=(2.0, 2.0), segments_pcu_per_lane_h=(400.0, 800.0),
                                    zone_radius_m=150.0, inbound_lanes=3,
                                    pcu_by_type={"car": 1.0}), 0),
        ("/map/junction", junction_record(), 0),
    ]
    spawns = [factories.spawn(t.vehicle_id, route=t.route()) for t in trips]
    assert all(s.length_m == LENGTH_M for s in spawns)
    out.append(("/sim/departed", rec.Departed(vehicles=spawns), STEP_NS))
    for k in range(1, round(end_s * NS_PER_S / STEP_NS) + 1):
        out.append(("/sim/ground_truth", truth(k, trips), k * STEP_NS))
        out += (after_truth or {}).get(k, [])
    return out


def fed(records_: list[Record], sink: Safety | None = None) -> Safety:
    safety = sink if sink is not None else Safety()
    for topic, record, t_ns in records_:
        safety(topic, record, t_ns)
    return safety


def run_summary(trips: list[Trip], end_s: float, after_truth: dict[int, list[Record]] | None
                = None) -> dict:
    return fed(records(trips, end_s, after_truth)).summary([])[0]


def light(k: int, state: str) -> dict[int, list[Record]]:
    return {k: [("/sim/light", rec.LightState(tls_id="C", state=state), k * STEP_NS)]}


# -- hard braking -----------------------------------------------------------------------
def test_a_hard_braking_episode_counts_once_with_its_peak() -> None:
    car = Trip("a", 0, 9.0, accel_by_step={3: -2.0, 4: -4.5, 5: -6.0, 6: -4.2, 7: -1.0})
    s = run_summary([car], 1.0)
    assert s["hard_brakes"] == 1
    assert s["max_decel_mps2"] == 6.0


def test_braking_at_the_threshold_is_not_hard_and_a_new_episode_counts_again() -> None:
    at_threshold = Trip("a", 0, 9.0, accel_by_step={2: -HARD_BRAKE_MPS2})
    twice = Trip("b", 1, 9.0, accel_by_step={2: -5.0, 4: -5.0})  # a step between
    assert run_summary([at_threshold], 1.0)["hard_brakes"] == 0
    assert run_summary([twice], 1.0)["hard_brakes"] == 2
    strict = fed(records([twice], 1.0), Safety(hard_brake_mps2=5.5)).summary([])[0]
    assert strict["hard_brakes"] == 0 and strict["max_decel_mps2"] is None


def test_the_threshold_must_be_positive() -> None:
    with pytest.raises(ValueError, match="hard_brake_mps2 must be > 0"):
        Safety(hard_brake_mps2=-4.0)


# -- post-encroachment time -----------------------------------------------------------------
def test_two_vehicles_through_the_zone_one_after_the_other_give_the_pet_by_hand() -> None:
    # a: its front at the line at 1.05 s, in the zone at 7.5 m (1.80 s), its rear out of it
    # at 12.5 + 5 m (2.80 s); b on the crossing path at the line at 2.43 s, in at 3.18 s.
    s = run_summary([Trip("a", 0, 1.05), Trip("b", 1, 2.43)], 5.0)
    assert s["min_pet_s"] == pytest.approx(3.18 - 2.80, abs=1e-6)
    assert s["min_pet_t_s"] == pytest.approx(3.18, abs=1e-6)
    assert s["min_pet_vehicles"] == ["a", "b"] and s["min_pet_movements"] == [0, 1]
    assert s["min_pet_speeds_mps"] == [10.0, 10.0]
    assert s["conflict_overlaps"] == 0
    (zone,) = s["pet_by_zone"]
    assert zone["movements"] == [0, 1] and zone["min_pet_s"] == s["min_pet_s"]
    assert zone["vehicles"] == ["a", "b"] and zone["encounters"] == 1


def test_pet_is_measured_from_the_foe_that_left_last_at_any_speed() -> None:
    # b (5 m/s) is out at 2.0 + 17.5 / 5 = 5.5 s; c, 1 m behind it, out at 5.9 s; a at
    # 20 m/s is in at 5.8 + 7.5 / 20 = 6.175 s: 0.275 s after c, not 0.675 s after b.
    trips = [Trip("b", 1, 2.0, speed_mps=5.0), Trip("c", 1, 2.4, speed_mps=5.0),
             Trip("a", 0, 5.8, speed_mps=20.0)]
    s = run_summary(trips, 8.0)
    assert s["min_pet_s"] == pytest.approx(0.275, abs=1e-6)
    assert s["min_pet_vehicles"] == ["c", "a"] and s["min_pet_speeds_mps"] == [5.0, 20.0]


def test_vehicles_in_the_zone_at_once_overlap_with_pet_0() -> None:
    # a is in from 1.80 s to 2.80 s; b from 2.35 s: they overlap from 2.35 s on.
    s = run_summary([Trip("a", 0, 1.05), Trip("b", 1, 1.60)], 5.0)
    assert s["min_pet_s"] == 0.0 and s["conflict_overlaps"] == 1
    assert s["min_pet_t_s"] == pytest.approx(2.35, abs=1e-6)
    assert s["min_pet_vehicles"] == ["a", "b"]


def test_a_vehicle_that_changes_to_the_parallel_lane_leaves_the_zone_then() -> None:
    # a is in its zone from 1.80 s; at 9 m along the path (the step of 2.0 s, where it is
    # 9.5 m on) it is on movement 2's lane, beside b's path: out of the zone at 2.0 s, and
    # b, in at 2.43 s, comes 0.43 s after it (straight on it would have overlapped).
    s = run_summary([Trip("a", 0, 1.05, change_at_m=9.0), Trip("b", 1, 1.68)], 5.0)
    assert s["conflict_overlaps"] == 0
    assert s["min_pet_s"] == pytest.approx(0.43, abs=1e-6)


def test_no_two_conflicting_vehicles_no_pet() -> None:
    s = run_summary([Trip("a", 0, 1.05), Trip("a2", 0, 2.05)], 5.0)
    assert s["min_pet_s"] is None and s["pet_by_zone"] == [] and s["crossings"] == 2


def test_the_projection_follows_a_bent_path() -> None:
    paths = PathProjector([((0.0, 0.0), (10.0, 0.0), (10.0, 0.0), (10.0, 10.0))])
    s_m = paths.project(np.array([0, 0, 0]), np.array([[10.5, 4.0], [3.0, -1.0], [-2.0, 0.0]]))
    assert s_m.tolist() == pytest.approx([14.0, 3.0, 0.0])


# -- crossings on red and yellow --------------------------------------------------------------
def test_a_crossing_at_a_red_link_counts_one_at_green_not() -> None:
    trips = [Trip("a", 0, 1.05), Trip("b", 1, 1.25)]  # a on link 0, b on link 1
    s = run_summary(trips, 2.0, light(5, "rG"))
    assert (s["crossings"], s["crossings_on_red"], s["crossings_on_yellow"]) == (2, 1, 0)


def test_yellow_counts_apart_and_the_newest_light_before_the_step_applies() -> None:
    trips = [Trip("a", 0, 1.05), Trip("b", 1, 1.25), Trip("c", 0, 2.45), Trip("d", 1, 2.65)]
    s = run_summary(trips, 3.0, light(5, "rG") | light(20, "yr"))
    assert (s["crossings_on_red"], s["crossings_on_yellow"]) == (2, 1)  # a and d; c
    # The light set in the step of the crossing shows from the next step on.
    s = run_summary([Trip("a", 0, 1.05)], 2.0, light(11, "rr"))
    assert s["crossings_on_red"] == 0


def test_no_light_recorded_no_red_crossings_not_zero() -> None:
    s = run_summary([Trip("a", 0, 1.05)], 2.0)
    assert s["crossings"] == 1
    assert s["crossings_on_red"] is None and s["crossings_on_yellow"] is None


# -- crossings without a slot -------------------------------------------------------------------
def reservation_steps() -> dict[int, list[Record]]:
    """At 0.5 s the ITC sends p1 (a then d: own times 1.0 s and 2.0 s, 0.5 s late
    tolerance, valid until 5 s) and c's (own time 1.0 s, valid until 1.2 s), and something
    for b that never reaches it; a, d and c get theirs at 0.6 s."""
    p1 = factories.reservation(dest=("a", "d"), seq=0, t_ns=5 * STEP_NS, revision=1,
                               arrive_t_ns=NS_PER_S, headway_ns=NS_PER_S,
                               late_tolerance_ns=NS_PER_S // 2, valid_until_ns=5 * NS_PER_S)
    p2 = factories.reservation(dest=("c",), seq=1, t_ns=5 * STEP_NS, revision=2,
                               arrive_t_ns=NS_PER_S, late_tolerance_ns=NS_PER_S // 2,
                               valid_until_ns=12 * STEP_NS)
    p3 = factories.reservation(dest=("b",), seq=2, t_ns=5 * STEP_NS, revision=3,
                               arrive_t_ns=NS_PER_S, valid_until_ns=5 * NS_PER_S)
    frames: list[AnyFrame] = [p1, p2, p3]
    copies = [("a", 0), ("d", 0), ("c", 1)]
    delivered = rec.Delivered(frame_type=["Reservation"] * 3, sender=["itc"] * 3,
                              seq=[seq for _, seq in copies], receiver=[v for v, _ in copies],
                              latency_ns=[1_000_000] * 3)
    return {5: [("/v2x/tx", rec.Transmitted(frames=frames), 5 * STEP_NS)],
            6: [("/v2x/delivered", delivered, 6 * STEP_NS)]}


def test_crossings_with_and_without_a_valid_delivered_reservation() -> None:
    trips = [Trip("a", 0, 1.05),  # within its window [1.0, 1.5] s
             Trip("b", 0, 1.15),  # its reservation was never delivered
             Trip("c", 1, 1.25),  # its reservation expired at 1.2 s
             Trip("d", 1, 1.55)]  # 0.45 s before its own time, 2.0 s
    safety = fed(records(trips, 2.0, reservation_steps()))
    s = safety.summary([])[0]
    assert s["crossings_without_slot"] == 2  # b and c
    assert s["crossings_outside_window"] == 1  # d
    assert s["max_window_miss_s"] == pytest.approx(0.45)
    assert {c.vehicle_id: c.slot for c in safety.crossings} == {
        "a": "within", "b": "none", "c": "none", "d": "outside"}


def test_a_run_without_reservations_has_none_not_zero() -> None:
    s = run_summary([Trip("a", 0, 1.05)], 2.0)
    assert s["crossings_without_slot"] is None and s["crossings_outside_window"] is None


# -- segments and the summary ------------------------------------------------------------------
def test_events_count_in_the_segment_of_their_time() -> None:
    trips = [Trip("a", 0, 1.05, accel_by_step={5: -5.0, 6: -5.0, 25: -5.0}),
             Trip("b", 1, 2.43)]
    safety = fed(records(trips, 5.0, light(1, "GG")))
    run, (first, second, third, never) = safety.summary([2 * NS_PER_S, 4 * NS_PER_S,
                                                         6 * NS_PER_S, 8 * NS_PER_S])
    # Brakes at 0.5 s (two steps: one episode) and 2.5 s; crossings at 1.05 and 2.43 s; the
    # encounter at 3.18 s.
    assert (first["hard_brakes"], second["hard_brakes"], third["hard_brakes"]) == (1, 1, 0)
    assert (first["crossings"], second["crossings"]) == (1, 1)
    assert first["min_pet_s"] is None and second["min_pet_s"] == pytest.approx(0.38)
    assert third["crossings_on_red"] == 0  # reached (its start at 4 s), nothing in it
    assert never["segment"] == 3 and never["hard_brakes"] is None  # the log ends at 5 s
    assert run["hard_brakes"] == 2 and run["crossings"] == 2


def test_what_comes_after_the_last_segment_counts_for_the_run_only() -> None:
    run, (only,) = fed(records([Trip("a", 0, 1.05), Trip("b", 1, 2.43)], 5.0)).summary(
        [2 * NS_PER_S])
    assert only["crossings"] == 1 and run["crossings"] == 2
    assert only["min_pet_s"] is None and run["min_pet_s"] == pytest.approx(0.38)


def test_the_summary_has_its_keys_and_the_run_setup_gives_the_segments() -> None:
    setup = rec.RunSetup(run_name="t", controller="fixed", seed=1, step_ns=STEP_NS,
                         segments_s=(1.5, 2.0), segments_pcu_per_lane_h=(400.0, 800.0),
                         zone_radius_m=150.0, inbound_lanes=3, pcu_by_type={})
    assert segment_ends_ns(setup) == [1_500_000_000, 3_500_000_000]
    run, segments = Safety().summary(segment_ends_ns(setup))
    assert tuple(run) == (*SUMMARY_KEYS, "pet_by_zone")
    assert [tuple(s) for s in segments] == [("segment", *SUMMARY_KEYS)] * 2


def test_live_and_from_the_file_the_same(tmp_path: Path) -> None:
    trips = [Trip("a", 0, 1.05, accel_by_step={5: -5.0}), Trip("b", 1, 1.25),
             Trip("c", 1, 1.55), Trip("d", 0, 2.45)]
    live = Safety()
    recorder = Recorder(tmp_path / "run.mcap", sinks=(live,))
    for topic, record, t_ns in records(trips, 4.0, reservation_steps() | light(2, "rG")):
        recorder.write(topic, record, t_ns)
    recorder.finish()
    replayed = fed(list(iter_records(tmp_path / "run.mcap")))
    ends = [2 * NS_PER_S, 4 * NS_PER_S]
    assert replayed.summary(ends) == live.summary(ends)
    assert live.summary(ends)[0]["crossings"] == 4


# -- a real run -------------------------------------------------------------------------
def _real_run(made: CliRun) -> tuple[dict, list[dict], dict]:
    """Safety's figures from a smoke run's log, with the run's summary."""
    safety = Safety()
    setup: rec.RunSetup | None = None
    for topic, record, t_ns in iter_records(made.mcap):
        setup = record if isinstance(record, rec.RunSetup) else setup
        safety(topic, record, t_ns)
    assert setup is not None
    run, segments = safety.summary(segment_ends_ns(setup))
    return run, segments, made.summary


@pytest.mark.slow
def test_a_real_vtl_ev_and_fixed_run_are_plausible(shared_run: Callable[..., CliRun],
                                                   reference: CliRun) -> None:
    """The session's smoke runs of vtl-ev and fixed (no drain: read by other tests too)."""
    run, segments, metrics = _real_run(shared_run("--controller", "vtl-ev"))
    # Every vehicle that arrived crossed the line once, and so may some still in the
    # network.
    assert 0 < metrics["arrived"] <= run["crossings"] <= metrics["departed"]
    assert sum(s["crossings"] for s in segments) <= run["crossings"]
    assert metrics["collisions"] == 0 and run["conflict_overlaps"] == 0
    assert run["min_pet_s"] is not None and run["min_pet_s"] > 0
    # Its fail-safe: a vehicle without a valid slot stops before the line.
    assert run["crossings_without_slot"] == 0
    # Crossing early is at most within a step (its vehicles act on steps).
    assert run["max_window_miss_s"] is None or run["max_window_miss_s"] < 0.1
    assert run["hard_brakes"] >= 0 and run["pet_by_zone"]

    fixed, _, fixed_metrics = _real_run(reference)
    assert fixed["crossings_on_red"] == 0 and fixed["crossings_on_yellow"] is not None
    assert fixed["crossings_without_slot"] is None  # no reservations in a fixed light's run
    assert fixed_metrics["collisions"] == 0 and fixed["conflict_overlaps"] == 0
    assert fixed["min_pet_s"] is not None and fixed["min_pet_s"] > 0
