"""Longitudinal kinematics: what a vehicle can physically do (shared by ITC and vehicles).

All functions are pure: distances in m, speeds in m/s, accelerations in m/s^2,
times in s. A plan is "arrive at the stop line at time T": it is feasible when
T lies in [earliest_arrival, latest_arrival] for the vehicle's state and limits.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import msgspec


class VehicleLimits(msgspec.Struct, frozen=True, kw_only=True):
    """What a vehicle can do, by its type's specification: its acceleration, its braking
    (the hardest it does in normal driving, SUMO's decel) and its top speed. A vehicle
    knows its own; the ITC knows the fleet's (the lowest acceleration, the hardest
    braking and the highest top speed of its types)."""

    accel_mps2: float
    decel_mps2: float
    max_speed_mps: float

    def cap_mps(self, limit_mps: float) -> float:
        """The highest speed it drives under a speed limit (0: no limit known)."""
        return min(self.max_speed_mps, limit_mps) if limit_mps > 0 else self.max_speed_mps


def fleet_limits(types: list[VehicleLimits]) -> VehicleLimits:
    """The limits a plan for any of these types can count on."""
    return VehicleLimits(accel_mps2=min(t.accel_mps2 for t in types),
                         decel_mps2=max(t.decel_mps2 for t in types),
                         max_speed_mps=max(t.max_speed_mps for t in types))


_BISECT_STEPS = 16  # speeds to within vmax / 65536 (0.0002 m/s at 50 km/h)


def time_to_cover(distance_m: float, v0_mps: float, accel_mps2: float, vmax_mps: float) -> float:
    """Time to cover a distance from speed v0, accelerating at `accel` up to vmax."""
    if distance_m <= 0:
        return 0.0
    v0 = min(max(v0_mps, 0.0), vmax_mps)
    t_to_vmax = (vmax_mps - v0) / accel_mps2
    d_to_vmax = v0 * t_to_vmax + 0.5 * accel_mps2 * t_to_vmax**2
    if distance_m <= d_to_vmax:
        return (-v0 + math.sqrt(v0 * v0 + 2.0 * accel_mps2 * distance_m)) / accel_mps2
    return t_to_vmax + (distance_m - d_to_vmax) / vmax_mps


def earliest_arrival(distance_m: float, v0_mps: float, accel_mps2: float,
                     vmax_mps: float) -> float:
    """Soonest the vehicle can reach the stop line (relative time)."""
    return time_to_cover(distance_m, v0_mps, accel_mps2, vmax_mps)


def stopping_distance(v_mps: float, decel_mps2: float) -> float:
    return v_mps * v_mps / (2.0 * decel_mps2)


def latest_arrival(distance_m: float, v0_mps: float, decel_mps2: float) -> float:
    """Latest arrival at the line (relative); infinite when the vehicle can stop before it."""
    if distance_m >= stopping_distance(v0_mps, decel_mps2):
        return math.inf
    # It cannot stop: braking at full `decel` it still reaches the line at this time.
    root = math.sqrt(max(v0_mps * v0_mps - 2.0 * decel_mps2 * distance_m, 0.0))
    return (v0_mps - root) / decel_mps2


def can_stop(distance_m: float, v_mps: float, decel_mps2: float) -> bool:
    return distance_m >= stopping_distance(v_mps, decel_mps2)


def stop_speed(distance_m: float, decel_mps2: float) -> float:
    """Highest speed from which the vehicle still stops within distance_m."""
    return math.sqrt(2.0 * decel_mps2 * max(distance_m, 0.0))


def latest_speed(distance_m: float, to_go_s: float, accel_mps2: float, vmax_mps: float) -> float:
    """The highest v with time_to_cover(distance, v, accel, vmax) >= to_go (closed form):
    from this speed, even full acceleration does not reach the line before to_go."""
    if vmax_mps * to_go_s <= distance_m:
        return vmax_mps  # even at vmax it is not early
    v = distance_m / to_go_s - 0.5 * accel_mps2 * to_go_s  # accelerating all the way
    if v + accel_mps2 * to_go_s > vmax_mps:  # it would reach vmax on the way
        v = vmax_mps - math.sqrt(2.0 * accel_mps2 * (vmax_mps * to_go_s - distance_m))
    return min(max(v, 0.0), vmax_mps)


def line_speed_floor(distance_m: float, v0_mps: float, accel_mps2: float, decel_mps2: float,
                     vmax_mps: float) -> float:
    """Lowest speed at which a vehicle now at (distance, v0) reaches the line when it is
    never early: it brakes at most at `decel` (to wait, or even to a halt), and it drives
    its last stretch at full `accel`, up to vmax, as the never-early law does.

    The worst case is the longest braking: to a halt at d - v0^2 / (2 decel), then full
    acceleration from there; a vehicle that cannot stop before the line is at least as
    fast as braking all the way leaves it. Braking gentler, or meeting the law's speed
    while still moving, only leaves it faster.
    """
    braking_m = v0_mps * v0_mps / (2.0 * decel_mps2)
    if braking_m >= distance_m:
        v2 = v0_mps * v0_mps - 2.0 * decel_mps2 * max(distance_m, 0.0)
    else:
        v2 = 2.0 * accel_mps2 * (distance_m - braking_m)
    return min(math.sqrt(max(v2, 0.0)), vmax_mps)


def time_to_line(distance_m: float, v0_mps: float, accel_mps2: float, vmax_mps: float,
                 line_speed_mps: float, decel_mps2: float) -> float:
    """Soonest the vehicle covers the distance when it may be at most at line_speed at its end.

    A turn's internal lanes are slower than the approach: a vehicle going all out
    accelerates towards vmax and brakes at `decel` so as to be at line_speed at the stop
    line, as SUMO's car following does. Without a lower line speed this is time_to_cover.
    A vehicle too fast to slow down in time brakes at `decel` all the way (and crosses
    faster than line_speed).
    """
    if line_speed_mps >= vmax_mps:
        return time_to_cover(distance_m, v0_mps, accel_mps2, vmax_mps)
    if distance_m <= 0:
        return 0.0
    v0 = min(max(v0_mps, 0.0), vmax_mps)
    vl, a, b = line_speed_mps, accel_mps2, decel_mps2
    if v0 >= vl and (v0 * v0 - vl * vl) / (2.0 * b) >= distance_m:
        v_end = math.sqrt(max(v0 * v0 - 2.0 * b * distance_m, 0.0))
        return (v0 - v_end) / b
    if v0 * v0 + 2.0 * a * distance_m <= vl * vl:  # accelerating all the way stays below it
        return time_to_cover(distance_m, v0, a, vl)
    # Accelerate from v0 to a peak, brake from the peak to the line speed.
    peak = math.sqrt((2.0 * a * b * distance_m + b * v0 * v0 + a * vl * vl) / (a + b))
    peak = max(peak, v0)
    cruise_s = 0.0
    if peak > vmax_mps:
        peak = vmax_mps
        d_accel = (peak * peak - v0 * v0) / (2.0 * a)
        d_brake = (peak * peak - vl * vl) / (2.0 * b)
        cruise_s = (distance_m - d_accel - d_brake) / peak
    return (peak - v0) / a + cruise_s + (peak - vl) / b


def latest_speed_to_line(distance_m: float, to_go_s: float, accel_mps2: float,
                         vmax_mps: float, line_speed_mps: float, decel_mps2: float) -> float:
    """`latest_speed` for a line speed: the highest v with time_to_line(..., v, ...) >= to_go,
    so that from v even going all out (up to vmax, braking for the line speed) is not early.
    Closed form without a lower line speed, else by bisection (time_to_line falls as v rises).
    """
    if line_speed_mps >= vmax_mps:
        return latest_speed(distance_m, to_go_s, accel_mps2, vmax_mps)

    def early(v: float) -> bool:
        return time_to_line(distance_m, v, accel_mps2, vmax_mps, line_speed_mps,
                            decel_mps2) < to_go_s

    if not early(vmax_mps):
        return vmax_mps
    if early(0.0):
        return 0.0
    return _highest_not_early(early, 0.0, vmax_mps)


def _highest_not_early(early: Callable[[float], bool], lo: float, hi: float) -> float:
    """Bisection for the highest speed in [lo, hi] that is not early, for an `early` that
    is false at lo, true at hi, and monotone in between."""
    for _ in range(_BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        if early(mid):
            hi = mid
        else:
            lo = mid
    return lo


def glide_time(distance_m: float, glide_mps: float, accel_mps2: float, vmax_mps: float,
               line_speed_mps: float, decel_mps2: float) -> float:
    """Time to the line of a glide: cruise at glide_mps, then, as late as possible, change
    speed to the line's (accelerating at `accel` up to vmax, or braking at `decel` down to
    a turn's line_speed) so as to reach the line at it. With no room to cruise it is
    time_to_line from glide_mps. Falls as glide_mps rises."""
    top = min(vmax_mps, line_speed_mps) if line_speed_mps > 0 else vmax_mps
    u = min(max(glide_mps, 0.0), vmax_mps)
    if u <= 0.0:
        return math.inf
    if u < top:
        change_m, change_s = (top * top - u * u) / (2.0 * accel_mps2), (top - u) / accel_mps2
    else:
        change_m, change_s = (u * u - top * top) / (2.0 * decel_mps2), (u - top) / decel_mps2
    if change_m >= distance_m:
        return time_to_line(distance_m, u, accel_mps2, vmax_mps, top, decel_mps2)
    return (distance_m - change_m) / u + change_s


def glide_speed(distance_m: float, to_go_s: float, accel_mps2: float, vmax_mps: float,
                line_speed_mps: float, decel_mps2: float, min_glide_mps: float) -> float | None:
    """The speed of the glide (glide_time) that reaches the line exactly in to_go_s, or None
    when even a glide at min_glide_mps would be early (the vehicle must wait, not glide).

    A vehicle that glides crosses at the line's speed without stopping; it is never early
    as long as it keeps to it, and it is always at least as fast as the never-early law's
    latest_speed_to_line (whose all-out drive is the quickest way to the line from a speed).
    """
    def early(u: float) -> bool:
        return glide_time(distance_m, u, accel_mps2, vmax_mps, line_speed_mps,
                          decel_mps2) < to_go_s

    if not early(vmax_mps):
        return vmax_mps
    if early(min_glide_mps):
        return None
    return _highest_not_early(early, min_glide_mps, vmax_mps)
