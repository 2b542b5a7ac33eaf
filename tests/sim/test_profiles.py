"""Volume profiles: durations, segment lookup at the boundaries, validation."""

from __future__ import annotations

import msgspec
import pytest

from sim.profiles import PROFILES, Segment, VolumeProfile, get_profile, with_volumes


def test_paper_and_short_follow_the_ramp() -> None:
    for name, seg_s in (("paper", 600.0), ("short", 60.0)):
        profile = get_profile(name)
        assert profile.name == name
        assert [s.pcu_per_lane_h for s in profile.segments] == [400, 800, 1600, 800, 400]
        assert all(s.duration_s == seg_s for s in profile.segments)
        assert profile.duration_s == 5 * seg_s


@pytest.mark.parametrize(
    ("t_s", "index"),
    [(0.0, 0), (599.999, 0), (600.0, 1), (1199.9, 1), (1200.0, 2), (2999.9, 4), (3000.0, 4),
     (1e6, 4)],
)  # fmt: skip
def test_segment_index_at_boundaries(t_s: float, index: int) -> None:
    assert get_profile("paper").segment_index_at(t_s) == index


def test_segment_index_rejects_negative_time() -> None:
    with pytest.raises(ValueError, match="t_s must be >= 0, got -1"):
        get_profile("short").segment_index_at(-1.0)


def test_unknown_profile_names_the_choices() -> None:
    with pytest.raises(ValueError) as err:
        get_profile("rush")
    assert str(err.value) == ("unknown profile 'rush'; choose one of: paper, short, smoke, "
                              "servable, capacity, capacity-short, crowd")
    assert set(PROFILES) == {"paper", "short", "smoke", "capacity", "capacity-short", "crowd",
                             "servable"}
    servable = PROFILES["servable"]
    assert [s.pcu_per_lane_h for s in servable.segments] == [300.0, 500.0, 700.0, 500.0, 300.0]
    assert servable.duration_s == PROFILES["paper"].duration_s


def test_crowd_rises_to_far_above_what_a_junction_serves() -> None:
    volumes = [s.pcu_per_lane_h for s in get_profile("crowd").segments]
    assert volumes == sorted(volumes) and volumes[-1] >= 1400


def test_segment_validation() -> None:
    with pytest.raises(ValueError, match="duration_s must be > 0, got 0"):
        Segment(duration_s=0.0, pcu_per_lane_h=400.0)
    with pytest.raises(ValueError, match="pcu_per_lane_h must be >= 0, got -1"):
        Segment(duration_s=10.0, pcu_per_lane_h=-1.0)
    assert Segment(duration_s=10.0, pcu_per_lane_h=0.0).pcu_per_lane_h == 0.0


def test_profile_validation_and_decoding() -> None:
    with pytest.raises(ValueError, match="segments must hold at least one segment"):
        VolumeProfile(name="empty", segments=())
    raw = {"name": "flat", "segments": [{"duration_s": 30, "pcu_per_lane_h": 900}]}
    flat = msgspec.convert(raw, VolumeProfile)
    assert flat.duration_s == 30.0
    assert flat.segment_ends_s == (30.0,)
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert({**raw, "colour": "red"}, VolumeProfile)


def test_with_volumes_keeps_the_segment_length_and_names_the_volumes() -> None:
    custom = with_volumes(PROFILES["short"], (400.0, 1000.0, 400.0))
    assert custom.name == "short-v400-1000-400"
    assert [(s.duration_s, s.pcu_per_lane_h) for s in custom.segments] == [
        (60.0, 400.0), (60.0, 1000.0), (60.0, 400.0)]
    assert with_volumes(PROFILES["paper"], ()) is PROFILES["paper"]


def test_with_volumes_needs_segments_of_one_length() -> None:
    uneven = VolumeProfile(name="uneven", segments=(
        Segment(duration_s=10.0, pcu_per_lane_h=400.0),
        Segment(duration_s=20.0, pcu_per_lane_h=800.0)))
    with pytest.raises(ValueError, match="segments of unequal length"):
        with_volumes(uneven, (400.0,))
