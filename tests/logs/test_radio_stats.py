"""Delivery ratio against distance and latency from hand-made records."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from logs import records as rec
from logs.link import _N_BINS, _counts
from logs.radio_stats import RadioStats, _recorded_distances
from tests import factories
from tests.logs import hand_made_run as run


def fed(records: list[run.Record], **kwargs: float) -> RadioStats:
    stats = RadioStats(**kwargs)
    for topic, record, t_ns in records:
        stats(topic, record, t_ns)
    return stats


def test_a_copy_is_placed_by_where_both_were_when_it_was_sent() -> None:
    stats = fed(run.records(), bin_m=5.0)
    curves = stats.pdr_by_distance()
    assert set(curves) == {"Beacon", "Reservation"}
    beacon = curves["Beacon"]
    # v1's beacons: sent 12 m and 11 m from the ITC (not where v1 was on delivery), both
    # delivered; e1's, sent 98.5 m away, lost.
    assert beacon.total[2] == 2 and beacon.delivered[2] == 2
    assert beacon.total[19] == 1 and beacon.delivered[19] == 0
    assert beacon.total.sum() == 3
    assert np.isnan(beacon.pdr[0]) and beacon.pdr[2] == 1.0 and beacon.pdr[19] == 0.0
    reservation = curves["Reservation"]  # from the junction's centre to v1 at 12 m
    assert reservation.total.tolist() == [0, 0, 1] and reservation.bin_start_m[2] == 10.0
    assert stats.unplaced == 0


def test_a_copy_whose_send_is_not_in_the_log_is_counted_apart() -> None:
    records = [r for r in run.records() if r[0] != "/v2x/tx"]
    stats = fed(records)
    assert stats.pdr_by_distance() == {} and stats.unplaced == 4  # every copy


def test_positions_older_than_the_history_are_forgotten() -> None:
    stats = fed(run.records(), history_s=0.05)  # less than the 0.1 s a beacon takes
    assert stats.unplaced == 3  # the delivered copies; the lost one was dropped at once


def test_latency_is_per_frame_type_in_ms() -> None:
    latency = fed(run.records()).latency_ms()
    assert latency["Beacon"].tolist() == [2.0, 2.0]
    assert latency["Reservation"].tolist() == [3.0]


def test_a_log_s_own_distances_are_used_when_it_has_them() -> None:
    records = run.records()
    for i, (topic, record, t_ns) in enumerate(records):
        if isinstance(record, rec.Delivered | rec.Dropped):
            records[i] = (topic, msgspec.structs.replace(
                record, distance_m=[123.0] * len(record.sender)), t_ns)
    curves = fed(records, bin_m=100.0).pdr_by_distance()
    assert {kind: c.total.tolist() for kind, c in curves.items()} == {
        "Beacon": [0, 3], "Reservation": [0, 1]}
    assert _recorded_distances(rec.Dropped(frame_type=["Beacon"], sender=["a"], seq=[0],
                                           receiver=["b"], reason=["loss"])) is None


def test_an_rsu_is_at_the_junction_s_centre() -> None:
    jmap = factories.junction_map(center_xy=(100.0, 200.0))
    stats = fed([
        ("/map/junction", rec.JunctionRecord(junction=jmap, conflict_zones=[], lanes=[]), 0),
        ("/sim/departed", rec.Departed(vehicles=[factories.spawn("v1")]), run.STEP_NS),
        ("/sim/ground_truth", run.truth(1, [("v1", 100.0, 230.0, 180.0, 5.0, "N_in_0", 20.0)]),
         run.STEP_NS),
        ("/v2x/tx", rec.Transmitted(frames=[factories.signal_state(seq=0, t_ns=run.STEP_NS)]),
         run.STEP_NS),
        ("/v2x/dropped", rec.Dropped(frame_type=["SignalState"], sender=["itc"], seq=[0],
                                     receiver=["v1"], reason=["loss"]), run.STEP_NS),
    ], bin_m=10.0)
    curve = stats.pdr_by_distance()["SignalState"]
    assert curve.total.tolist() == [0, 0, 0, 1]  # 30 m
    assert curve.pdr[3] == pytest.approx(0.0)


@pytest.mark.parametrize("bins", [[0], [3, 3, 1, -2, 7, 7, 7], list(range(0, 4000, 7)) * 3])
def test_latency_bins_are_counted_as_numpys_unique_counts_them(bins: list[int]) -> None:
    """The live link's histogram counts (bincount) are np.unique's of the clipped bins."""
    values = np.array(bins, dtype=np.int64)
    seen, times = _counts(values)
    want_seen, want_times = np.unique(np.clip(values, 0, _N_BINS - 1), return_counts=True)
    assert seen.tolist() == want_seen.tolist()
    assert times.tolist() == want_times.tolist()
