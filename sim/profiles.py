"""Traffic-volume profiles: piecewise-constant demand over time.

The paper ramps the volume 400 -> 800 -> 1600 -> 800 -> 400 pcu/lane/h; a profile
is that ramp as a tuple of segments, so demand generation and the per-segment
metrics share one definition of "which volume was in force at time t". The saturation
test's profiles (`capacity`, `capacity-short`) step a constant demand up instead, to find
where a controller stops serving it (docs/metrics.md, capacity).
"""

from __future__ import annotations

import bisect
import itertools

import msgspec


class Segment(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A stretch of time with constant demand on every inbound lane."""

    duration_s: float
    pcu_per_lane_h: float  # passenger-car units per inbound lane per hour

    def __post_init__(self) -> None:
        if not self.duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")
        if not self.pcu_per_lane_h >= 0:
            raise ValueError(f"pcu_per_lane_h must be >= 0, got {self.pcu_per_lane_h}")


class VolumeProfile(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Named sequence of segments, played back to back from t = 0."""

    name: str
    segments: tuple[Segment, ...]

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError(f"name must be non-empty, got {self.name!r}")
        if not self.segments:
            raise ValueError(f"segments must hold at least one segment, got {self.segments!r}")

    @property
    def duration_s(self) -> float:
        """Total length of the profile."""
        return sum(s.duration_s for s in self.segments)

    @property
    def segment_ends_s(self) -> tuple[float, ...]:
        """End time of each segment (cumulative durations)."""
        return tuple(itertools.accumulate(s.duration_s for s in self.segments))

    def segment_index_at(self, t_s: float) -> int:
        """Index of the segment in force at `t_s`.

        Segments are half-open [start, end): a time exactly on a boundary belongs
        to the later segment. Times at or after the end map to the last segment,
        so vehicles still in the network after the demand stops are counted there.
        """
        if t_s < 0:
            raise ValueError(f"t_s must be >= 0, got {t_s}")
        index = bisect.bisect_right(self.segment_ends_s, t_s)
        return min(index, len(self.segments) - 1)


PAPER_VOLUMES = (400.0, 800.0, 1600.0, 800.0, 400.0)
# A ramp of the paper's shape whose peak the built-in junction can serve: 1600 pcu/lane/h
# on all eight lanes is about twice what any controller here serves (the saturation
# test), so the paper's peak measures how queues grow, not how a controller serves.
SERVABLE_VOLUMES = (300.0, 500.0, 700.0, 500.0, 300.0)


def _ramp(name: str, step_duration_s: float,
          volumes: tuple[float, ...] = PAPER_VOLUMES) -> VolumeProfile:
    """The paper's 400 -> 800 -> 1600 -> 800 -> 400 pcu/lane/h ramp (or other volumes)."""
    segments = tuple(Segment(duration_s=step_duration_s, pcu_per_lane_h=v) for v in volumes)
    return VolumeProfile(name=name, segments=segments)


def _steps(name: str, step_s: float, volumes: tuple[float, ...]) -> VolumeProfile:
    """Constant demand stepped up, one segment of `step_s` per volume: a saturation test."""
    return VolumeProfile(name=name, segments=tuple(
        Segment(duration_s=step_s, pcu_per_lane_h=v) for v in volumes))


# The saturation test's steps. Each lasts whole cycles of the fixed-time light (70 s:
# 2 x (30 + 3 + 2) s), so that no controller's throughput or backlog is measured over part
# of one: 280 s, four cycles, its second half (where the backlog must not grow) two; the
# short version 140 s. The volumes bracket the built-in junction's capacities, about
# 500-600 pcu/lane/h for today's controllers (docs/vtl-ev.md), 100 apart.
CAPACITY_VOLUMES = (300.0, 400.0, 500.0, 600.0, 700.0, 800.0, 900.0, 1000.0)


def _crowd() -> VolumeProfile:
    """Demand far above what the junction serves, for long enough that its arms fill:
    with experiments/crowd.toml's 2 km legs of 3 lanes, about 2000 vehicles at once at
    the end (the scaling test of docs/performance.md)."""
    levels = ((120.0, 400.0), (120.0, 800.0), (600.0, 1400.0))
    return VolumeProfile(name="crowd", segments=tuple(
        Segment(duration_s=d, pcu_per_lane_h=v) for d, v in levels))


PROFILES: dict[str, VolumeProfile] = {
    "paper": _ramp("paper", 600.0),  # 10 min per volume level, 50 min in total
    "short": _ramp("short", 60.0),  # same ramp in 5 min, for quick runs and tests
    "smoke": _ramp("smoke", 10.0),  # the ramp in 50 s: checks that a set-up works end to end
    # The paper's ramp with a peak the junction serves, 300 -> 700 -> 300, 600 s a level
    "servable": _ramp("servable", 600.0, SERVABLE_VOLUMES),
    # Constant demand stepped up, 300 -> 1000 pcu/lane/h: 280 s a step, 37 min 20 s
    "capacity": _steps("capacity", 280.0, CAPACITY_VOLUMES),
    "capacity-short": _steps("capacity-short", 140.0, CAPACITY_VOLUMES),  # 140 s a step
    "crowd": _crowd(),  # filling the arms: the network's vehicles from 0 to ~2000
}


def with_volumes(profile: VolumeProfile, volumes: tuple[float, ...]) -> VolumeProfile:
    """`profile` with these volumes, one segment each, as long as its segments (which must
    all be as long); named after both, e.g. short-v400-800-1000-800-400. No volumes, or
    its own: the profile itself."""
    if not volumes or tuple(volumes) == tuple(s.pcu_per_lane_h for s in profile.segments):
        return profile  # nothing to change: the same run, under the same name
    durations = {s.duration_s for s in profile.segments}
    if len(durations) != 1:
        raise ValueError(f"profile {profile.name!r} has segments of unequal length; "
                         "volumes_pcu_per_lane_h needs one of equal segments")
    (duration_s,) = durations
    name = profile.name + "-v" + "-".join(f"{v:g}" for v in volumes)
    return VolumeProfile(name=name, segments=tuple(
        Segment(duration_s=duration_s, pcu_per_lane_h=v) for v in volumes))


def get_profile(name: str) -> VolumeProfile:
    """The built-in profile called `name`."""
    try:
        return PROFILES[name]
    except KeyError:
        choices = ", ".join(PROFILES)
        raise ValueError(f"unknown profile {name!r}; choose one of: {choices}") from None
