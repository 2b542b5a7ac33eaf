"""Misbehaviour detection at the ITC: each check on hand-made beacons, at its thresholds'
edges, and the detector's verdicts on senders (docs/detection.md)."""

from __future__ import annotations

import math

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from comms.frames import Beacon
from comms.junction_map import MapLane
from itc import misbehaviour as md
from itc.misbehaviour import DetectionConfig, Detector
from tests import factories as f

S = f.NS_PER_S
STEP = f.STEP_NS
CFG = DetectionConfig(mode="record")
RSU = (0.0, 0.0)


def beacon(t_s: float, y_m: float, speed_mps: float = 10.0, seq: int | None = None,
           sender: str = "v1", x_m: float = 0.0, **fields: object) -> Beacon:
    """v1 coming south on N_in (heading 180), at (x, y)."""
    t_ns = round(t_s * S)
    return f.beacon(sender, seq=round(t_s * 10) if seq is None else seq, t_ns=t_ns,
                    xy=(x_m, y_m), speed_mps=speed_mps, **fields)


def road_map() -> md.RoadMap:
    """The factories' junction with its four approach lanes (3.2 m wide), 200 m long up to
    10 m from the centre, and no exits."""
    ends = {"N_in": ((0.0, 210.0), (0.0, 10.0)), "E_in": ((210.0, 0.0), (10.0, 0.0)),
            "S_in": ((0.0, -210.0), (0.0, -10.0)), "W_in": ((-210.0, 0.0), (-10.0, 0.0))}
    lanes = tuple(MapLane(lane_id=f"{e}_0", shape=shape, width_m=3.2)
                  for e, shape in ends.items())
    return md.RoadMap(msgspec.structs.replace(f.junction_map(), lanes=lanes))


# -- one check at a time -------------------------------------------------------------
def test_range_plausibility_at_its_edge() -> None:
    assert md.range_plausible(beacon(0, 420.0), RSU, CFG)
    assert not md.range_plausible(beacon(0, 420.01), RSU, CFG)
    assert md.range_plausible(beacon(0, 300.0, x_m=290.0), RSU, CFG)  # 417 m
    assert not md.range_plausible(beacon(0, 300.0, x_m=300.0), RSU, CFG)  # 424 m


def test_off_map_flags_a_position_between_the_roads_and_passes_one_on_a_lane() -> None:
    road = road_map()
    assert md.on_map(beacon(0, 100.0), road, CFG)  # on N_in's centre line
    assert md.on_map(beacon(0, 100.0, x_m=1.6 + 2.0), road, CFG)  # the edge + 2 m
    assert not md.on_map(beacon(0, 100.0, x_m=1.6 + 2.01), road, CFG)
    assert not md.on_map(beacon(0, 100.0, x_m=100.0), road, CFG)  # a field between legs
    assert md.on_map(beacon(0, 400.0, x_m=300.0), road, CFG)  # beyond the map: cannot tell


def test_without_lanes_the_map_flags_nothing() -> None:
    road = md.RoadMap(f.junction_map())  # a map made before lanes were recorded
    assert md.on_map(beacon(0, 100.0, x_m=100.0), road, CFG)


def test_speed_plausibility_at_its_edge() -> None:
    assert md.speed_plausible(beacon(0, 50.0, speed_mps=40.0), CFG)
    assert not md.speed_plausible(beacon(0, 50.0, speed_mps=40.01), CFG)
    assert not md.speed_plausible(beacon(0, 50.0, speed_mps=-41.0), CFG)


def test_position_consistency_at_its_edge() -> None:
    ref = beacon(0, 100.0)
    assert md.position_consistent(beacon(1, 60.0), ref, CFG)  # 40 m in 1 s: 40 m/s
    assert not md.position_consistent(beacon(1, 59.9), ref, CFG)
    assert md.position_consistent(beacon(2, 20.1), ref, CFG)


def test_speed_consistency_at_its_edges() -> None:
    ref = beacon(0, 100.0, speed_mps=10.0)
    assert md.speed_consistent(beacon(1, 90.0, speed_mps=13.0), ref, CFG)  # +3 m/s^2
    assert not md.speed_consistent(beacon(1, 90.0, speed_mps=13.01), ref, CFG)
    assert md.speed_consistent(beacon(1, 90.0, speed_mps=5.5), ref, CFG)  # -4.5 m/s^2
    assert not md.speed_consistent(beacon(1, 90.0, speed_mps=5.49), ref, CFG)
    assert md.speed_consistent(beacon(2, 80.0, speed_mps=1.0), ref, CFG)  # -4.5 over 2 s


def test_position_speed_consistency_at_its_edges() -> None:
    ref = beacon(0, 100.0, speed_mps=10.0)
    assert md.position_speed_consistent(beacon(1, 90.0, speed_mps=10.0), ref, CFG)
    # between 10 and 12 m/s for 1 s: 10-12 m, +-4 m
    assert md.position_speed_consistent(beacon(1, 84.0, speed_mps=12.0), ref, CFG)
    assert not md.position_speed_consistent(beacon(1, 83.9, speed_mps=12.0), ref, CFG)
    assert md.position_speed_consistent(beacon(1, 94.0, speed_mps=12.0), ref, CFG)
    assert not md.position_speed_consistent(beacon(1, 94.1, speed_mps=12.0), ref, CFG)
    # standing still while claiming 10 m/s: a constant position
    assert not md.position_speed_consistent(beacon(1, 100.0, speed_mps=10.0), ref, CFG)


def test_position_heading_consistency() -> None:
    ref = beacon(0, 100.0)
    assert md.position_heading_consistent(beacon(1, 90.0), ref, CFG)  # south, heading south
    # moved east at right angles to its heading: exactly 90 degrees passes, more fails
    assert md.position_heading_consistent(beacon(1, 100.0, x_m=10.0), ref, CFG)
    assert not md.position_heading_consistent(beacon(1, 100.1, x_m=10.0), ref, CFG)
    assert not md.position_heading_consistent(beacon(1, 110.0), ref, CFG)  # backwards
    # hardly moved, or hardly moving: not judged
    assert md.position_heading_consistent(beacon(1, 100.9), ref, CFG)
    assert md.position_heading_consistent(beacon(1, 110.0, speed_mps=0.9), ref, CFG)


def test_beacon_frequency_at_its_edge() -> None:
    b = beacon(1.0, 50.0)
    assert md.frequency_plausible(b, [round(0.91 * S), round(0.8 * S)], CFG)
    assert md.frequency_plausible(b, [round(0.91 * S) - 1], CFG)  # 90 ms apart
    assert not md.frequency_plausible(b, [round(0.92 * S)], CFG)  # 80 ms
    assert not md.frequency_plausible(b, [S], CFG)  # a flood: the same time


def test_sudden_appearance_at_its_edge() -> None:
    assert md.appeared_plausibly(beacon(0, 210.0), RSU, CFG)
    assert not md.appeared_plausibly(beacon(0, 209.9), RSU, CFG)


def test_overlap_of_two_footprints() -> None:
    front = beacon(0, 50.0)  # covers y 50..55
    assert not md.overlaps(beacon(0, 57.5, sender="v2"), front, CFG)  # 2.5 m behind
    assert md.overlap_share(md.footprint(0, 52.5, 180, 5, 1.8),
                            md.footprint(0, 50, 180, 5, 1.8)) == pytest.approx(0.5)
    assert not md.overlaps(beacon(0, 52.51, sender="v2"), front, CFG)  # under half
    assert md.overlaps(beacon(0, 52.49, sender="v2"), front, CFG)
    assert md.overlaps(beacon(0, 50.0, x_m=0.5, sender="v2"), front, CFG)
    assert not md.overlaps(beacon(0, 50.0, x_m=1.8, sender="v2"), front, CFG)  # beside it
    # the other's beacon is 0.5 s old: it has moved on 5 m since, out of the way
    assert not md.overlaps(beacon(0.5, 50.0, sender="v2", seq=0), front, CFG)


@given(x=st.floats(-50, 50), y=st.floats(-50, 50), h1=st.floats(0, 360),
       h2=st.floats(0, 360), dx=st.floats(-10, 10), dy=st.floats(-10, 10))
def test_overlap_share_is_symmetric_and_within_0_and_1(x: float, y: float, h1: float,
                                                        h2: float, dx: float,
                                                        dy: float) -> None:
    a = md.footprint(x, y, h1, 5.0, 1.8)
    b = md.footprint(x + dx, y + dy, h2, 5.0, 1.8)
    share = md.overlap_share(a, b)
    assert 0.0 <= share <= 1.0 + 1e-9
    assert math.isclose(share, md.overlap_share(b, a), abs_tol=1e-6)
    assert math.isclose(md.overlap_share(a, a), 1.0)


@given(speed=st.floats(0.0, 16.67), accel=st.floats(-4.5, 2.6))
def test_an_honest_vehicle_passes_every_check(speed: float, accel: float) -> None:
    """A vehicle driving straight down N_in at up to 60 km/h, speeding up or braking
    within a car's limits, beaconing at 10 Hz: no check fails over 3 s."""
    accel = accel if speed + accel * 3 >= 0 else -speed / 3
    det = Detector(CFG, msgspec.structs.replace(
        f.junction_map(), lanes=(MapLane(lane_id="N_in_0", shape=((0.0, 310.0), (0.0, 10.0)),
                                         width_m=3.2),)))
    y = 300.0
    for k in range(31):
        t = k * 0.1
        v = speed + accel * t
        y_k = y - (speed * t + accel * t * t / 2)
        events = det.check(k * STEP, [beacon(t, y_k, speed_mps=v, seq=k)]).events
        assert [e for e in events if e["event"] == "flagged"] == []
    assert det.flagged == frozenset()


# -- the detector: verdicts on senders -----------------------------------------------
def detector(**cfg: object) -> Detector:
    return Detector(msgspec.structs.replace(CFG, **cfg), f.junction_map())


def drive(det: Detector, steps: range, lie: dict[int, dict[str, float]] | None = None,
          ) -> list[dict[str, object]]:
    """v1 comes down N_in at 10 m/s from 200 m; at step k it lies as `lie[k]` says."""
    events = []
    for k in steps:
        fields = {"y_m": 200.0 - k, "speed_mps": 10.0} | (lie or {}).get(k, {})
        events += det.check(k * STEP, [beacon(k / 10, seq=k, **fields)]).events
    return events


def test_a_constant_position_is_flagged_and_the_sender_stays_flagged_for_the_hold() -> None:
    det = detector(flag_hold_s=2.0)
    frozen = {k: {"y_m": 180.0} for k in range(20, 40)}  # from 2 s it claims to stand
    events = drive(det, range(0, 40), frozen)
    assert events[0] == {"event": "heard", "sender": "v1", "t_ns": 0}
    flagged = [e for e in events if e["event"] == "flagged"]
    # against its beacon of 1 s before, it moved 5 m claiming 10 m/s: less than 10 - 4 m
    assert flagged == [{"event": "flagged", "sender": "v1", "t_ns": 25 * STEP,
                        "checks": ["position_speed"]}]
    assert det.flagged == {"v1"}
    # honest again from where it really is: its jump from the lie fails until the
    # reference is honest too (k = 49), and the hold runs 2 s from then
    later = drive(det, range(40, 75))
    assert [e for e in later if e["event"] == "cleared"] == [
        {"event": "cleared", "sender": "v1", "t_ns": 70 * STEP}]
    assert det.flagged == frozenset()


def test_a_flood_fails_the_beacon_frequency_check() -> None:
    det = detector()
    drive(det, range(0, 5))
    flood = [beacon(0.5, 195.0, seq=5 + j) for j in range(4)]  # four at once, own numbers
    events = det.check(5 * STEP, flood).events
    assert [e["checks"] for e in events if e["event"] == "flagged"] == [["beacon_frequency"]]


def test_a_copy_of_a_beacon_already_checked_is_not_a_flood() -> None:
    det = detector()
    drive(det, range(0, 5))
    again = beacon(0.4, 196.0, seq=4)  # a duplicate of the channel's
    assert det.check(5 * STEP, [again]).events == []
    assert det.flagged == frozenset()


def test_sudden_appearance_only_after_listening_and_only_for_a_first_beacon() -> None:
    det = detector()
    det.check(0, [beacon(0, 100.0, sender="v1", seq=0)])  # at the start: not judged
    assert det.flagged == frozenset()
    det.check(21 * STEP, [beacon(2.1, 100.0, sender="v2", seq=0)])
    assert det.flagged == {"v2"}
    det.check(22 * STEP, [beacon(2.2, 300.0, sender="v3", seq=0)])  # far: it came in range
    assert det.flagged == {"v2"}


def test_no_sudden_appearance_right_after_the_itc_heard_nothing() -> None:
    """After a step without any beacon (its radio out, say) it has not been listening: a
    car it did not hear meanwhile may well be near."""
    det = detector()
    for k in range(30):
        det.check(k * STEP, [beacon(k / 10, 300.0, speed_mps=0.0, sender="far", seq=k)])
    det.check(30 * STEP, [])  # heard nothing
    det.check(31 * STEP, [beacon(3.1, 100.0, sender="v2", seq=0)])
    assert det.flagged == frozenset()
    for k in range(32, 53):
        det.check(k * STEP, [beacon(k / 10, 300.0, speed_mps=0.0, sender="far", seq=k)])
    det.check(53 * STEP, [beacon(5.3, 100.0, sender="v3", seq=0)])  # 2.1 s heard again
    assert det.flagged == {"v3"}


def test_ghosts_on_a_queue_are_flagged_by_overlap() -> None:
    """A Sybil's ghost claims the place of a real car of a queue."""
    det = detector(checks=("overlap",))
    det.check(0, [beacon(0, 50.0, speed_mps=0.0, sender="real", seq=0)])
    det.check(STEP, [beacon(0.1, 50.0, speed_mps=0.0, sender="a~1", seq=0),
                     beacon(0.1, 57.5, speed_mps=0.0, sender="a~2", seq=0)])
    assert det.flagged == {"a~1"}


@pytest.mark.parametrize("order", [1, -1])
def test_an_overlap_flags_both_whatever_the_order_of_arrival(order: int) -> None:
    det = detector(checks=("overlap",))
    pair = [beacon(0, 50.0, speed_mps=0.0, sender="a", seq=0),
            beacon(0, 51.0, speed_mps=0.0, sender="b", seq=0)]
    det.check(0, pair[::order])
    assert det.flagged == {"a", "b"}


def test_a_car_on_the_place_a_flagged_liar_claims_is_not_flagged() -> None:
    """A const_pos liar, flagged, claims to stand at y = 50 m; a car drives through."""
    det = detector(checks=("speed", "overlap"))
    det.check(0, [beacon(0, 50.0, speed_mps=45.0, sender="liar", seq=0)])  # too fast
    assert det.flagged == {"liar"}
    for k in range(1, 12):
        det.check(k * STEP, [beacon(k / 10, 50.0, speed_mps=45.0, sender="liar", seq=k),
                             beacon(k / 10, 55.0 - k, speed_mps=10.0, sender="car", seq=k)])
    assert det.flagged == {"liar"}


def test_the_checks_that_run_are_configured() -> None:
    det = detector(checks=("speed",))
    drive(det, range(0, 20), {k: {"y_m": 150.0} for k in range(10, 20)})
    assert det.flagged == frozenset()  # its constant position goes unchecked
    det.check(20 * STEP, [beacon(2.0, 150.0, seq=20, speed_mps=50.0)])
    assert det.flagged == {"v1"}


def test_a_sender_unheard_is_lost_with_its_counts() -> None:
    det = detector(max_consistency_dt_s=1.0)
    drive(det, range(0, 3))
    events = det.check(14 * STEP, []).events
    assert events == [{"event": "lost", "sender": "v1", "t_ns": 14 * STEP, "beacons": 3,
                       "failed": 0}]


def test_config_checks_its_fields() -> None:
    with pytest.raises(ValueError, match="max_consistency_dt_s"):
        DetectionConfig(consistency_dt_s=2.0, max_consistency_dt_s=1.0)
    with pytest.raises(ValueError, match="twice"):
        DetectionConfig(checks=("speed", "speed"))
    assert "itc.detection.max_speed_mps must be > 0" in f.config_error(
        "itc.detection.max_speed_mps=0")
    assert "itc.detection.checks" in f.config_error('itc.detection.checks=["nope"]')
    assert "itc.detection.mode" in f.config_error("itc.detection.mode=maybe")
