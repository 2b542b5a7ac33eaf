"""End to end: the vtl-ev controller on the smoke ramp (SUMO, agents, radio, recording).

The issue's own check (`short`, seeds 1 and 2, against `fixed`) is test_vtl_ev_issue.py.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from comms.frames import Reservation
from logs.reader import iter_records
from tests.sim.conftest import CliRun

pytestmark = pytest.mark.slow

# Drain until the junction is empty, so that every vehicle that entered also crossed.
VTL_EV = ("--controller", "vtl-ev", "--set", "drain_s=60")


def crossings_vs_slots(mcap: Path) -> list[tuple[str, float, float | None, float]]:
    """(vehicle, crossing time, its reserved time or None, late tolerance) per crossing, s."""
    reserved: dict[str, tuple[float, float]] = {}
    approaching: set[str] = set()
    crossed: dict[str, float] = {}
    for topic, record, t_ns in iter_records(mcap):
        if topic == "/v2x/tx":
            for frame in record.frames:  # type: ignore[attr-defined]
                if isinstance(frame, Reservation):
                    for i, vid in enumerate(frame.dest):
                        if vid not in crossed:
                            reserved[vid] = ((frame.arrive_t_ns + i * frame.headway_ns) / 1e9,
                                             frame.late_tolerance_ns / 1e9)
        elif topic == "/sim/ground_truth":
            for vid, dist in zip(record.ids, record.dist_to_stop_m, strict=True):  # type: ignore[attr-defined]
                if dist >= 0:
                    approaching.add(vid)
                elif vid in approaching and vid not in crossed:
                    crossed[vid] = t_ns / 1e9
    return [(vid, t, *reserved.get(vid, (None, 0.0))) for vid, t in crossed.items()]


@pytest.fixture(scope="module")
def perfect(smoke_run: Callable[..., CliRun]) -> CliRun:
    return smoke_run(*VTL_EV)


@pytest.fixture(scope="module")
def lossy(smoke_run: Callable[..., CliRun]) -> CliRun:
    return smoke_run(*VTL_EV, "--loss", "0.2")


def test_no_collision_and_real_platoons_on_a_perfect_channel(perfect: CliRun) -> None:
    s = perfect.summary
    assert s["controller"] == "vtl-ev"
    assert s["collisions"] == 0
    assert s["departed"] > 50 and s["arrived"] > 0
    assert s["platoons_formed"] > 0
    assert s["max_platoon_size"] > 1  # platoons of more than one vehicle form
    assert s["max_platoon_size"] <= 12


def test_every_vehicle_crosses_on_a_reservation_and_never_early(perfect: CliRun) -> None:
    crossings = crossings_vs_slots(perfect.mcap)
    assert len(crossings) >= perfect.summary["arrived"] > 0
    assert [v for v, _, slot, _ in crossings if slot is None] == []  # none without a slot
    early = [(v, t, slot) for v, t, slot, _ in crossings if slot is not None and t < slot - 0.1]
    assert early == []  # 0.1 s: one step of timing resolution


def test_vehicles_keep_their_lane_on_the_approach(perfect: CliRun) -> None:
    """Each departs on a lane of its movement, and the lane change mode the vehicles set
    forbids SUMO's other changes: nobody leaves the lane its slot was planned for."""
    lane_of: dict[str, str] = {}
    changed = []
    for topic, record, _ in iter_records(perfect.mcap):
        if topic != "/sim/ground_truth":
            continue
        for vid, lane in zip(record.ids, record.lane_id, strict=True):  # type: ignore[attr-defined]
            if "_in_" not in lane:
                continue  # inside the junction or past it
            if lane_of.setdefault(vid, lane) != lane:
                changed.append((vid, lane_of[vid], lane))
                lane_of[vid] = lane
    assert len(lane_of) > 50
    assert changed == []


def test_no_collision_with_twenty_percent_loss_on_every_frame(lossy: CliRun) -> None:
    s = lossy.summary
    assert s["collisions"] == 0
    assert s["radio"]["dropped_by_reason"].get("loss", 0) > 0
    assert s["failsafe_stops"] >= 0  # counted (and reported in the summary)
    crossings = crossings_vs_slots(lossy.mcap)
    assert [v for v, _, slot, _ in crossings if slot is None] == []
    early = [(v, t, slot) for v, t, slot, _ in crossings if slot is not None and t < slot - 0.1]
    assert early == []


def test_reservations_need_the_radio(smoke_run: Callable[..., CliRun]) -> None:
    # With every Reservation lost nobody may cross: all stop before the line, no collision.
    s = smoke_run(*VTL_EV, "--set", "channel.frames.Reservation.loss=1.0",
                  "--set", "drain_s=0").summary
    assert s["collisions"] == 0
    assert s["arrived"] == 0
    assert s["failsafe_stops"] > 0
