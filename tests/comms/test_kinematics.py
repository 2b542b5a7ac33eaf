"""Longitudinal kinematics of the planner, against values computed by hand."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from comms import kinematics as kin

# a = 2 m/s^2, vmax = 10 m/s: from standstill vmax is reached after 5 s and 25 m.
A, VMAX = 2.0, 10.0


def test_time_to_cover_from_standstill_below_vmax() -> None:
    # 16 m = 0.5 * 2 * t^2  ->  t = 4 s (speed 8 m/s < vmax at the end)
    assert kin.time_to_cover(16.0, 0.0, A, VMAX) == pytest.approx(4.0)
    assert kin.earliest_arrival(16.0, 0.0, A, VMAX) == pytest.approx(4.0)


def test_time_to_cover_already_at_vmax() -> None:
    assert kin.time_to_cover(50.0, VMAX, A, VMAX) == pytest.approx(5.0)
    # Faster than vmax is treated as vmax (the planner never assumes more).
    assert kin.time_to_cover(50.0, 15.0, A, VMAX) == pytest.approx(5.0)


def test_time_to_cover_reaching_vmax_mid_way() -> None:
    # 5 s and 25 m to reach 10 m/s, then 20 m at 10 m/s: 7 s.
    assert kin.time_to_cover(45.0, 0.0, A, VMAX) == pytest.approx(7.0)
    # From 4 m/s: 3 s and 21 m to vmax, then 19 m in 1.9 s.
    assert kin.earliest_arrival(40.0, 4.0, A, VMAX) == pytest.approx(4.9)
    # Exactly at the distance where vmax is reached: both branches agree.
    assert kin.time_to_cover(25.0, 0.0, A, VMAX) == pytest.approx(5.0)


def test_time_to_cover_nothing_left() -> None:
    assert kin.time_to_cover(0.0, 5.0, A, VMAX) == 0.0
    assert kin.time_to_cover(-3.0, 5.0, A, VMAX) == 0.0


def test_latest_arrival_infinite_when_the_vehicle_can_stop() -> None:
    # 10 m/s at 2 m/s^2 stops within 25 m.
    assert kin.latest_arrival(30.0, 10.0, 2.0) == math.inf
    assert kin.latest_arrival(25.0, 10.0, 2.0) == math.inf
    assert kin.latest_arrival(5.0, 0.0, 2.0) == math.inf


def test_latest_arrival_finite_when_the_vehicle_cannot_stop() -> None:
    # 16 = 10 t - t^2  ->  t = 2 s (speed 6 m/s at the line).
    assert kin.latest_arrival(16.0, 10.0, 2.0) == pytest.approx(2.0)
    # 9 = 10 t - t^2 -> t = 1 s
    assert kin.latest_arrival(9.0, 10.0, 2.0) == pytest.approx(1.0)
    # Never earlier than the earliest arrival for the same state.
    assert kin.latest_arrival(16.0, 10.0, 2.0) >= kin.earliest_arrival(16.0, 10.0, A, VMAX)


def test_stopping_distance_by_hand() -> None:
    assert kin.stopping_distance(10.0, 2.0) == pytest.approx(25.0)
    assert kin.stopping_distance(0.0, 2.0) == 0.0


@pytest.mark.parametrize("distance", [0.0, 0.5, 4.0, 25.0, 120.0])
@pytest.mark.parametrize("decel", [1.5, 3.0, 4.5])
def test_stop_speed_and_can_stop_consistent_with_stopping_distance(distance: float,
                                                                   decel: float) -> None:
    v = kin.stop_speed(distance, decel)
    assert kin.stopping_distance(v, decel) == pytest.approx(distance)
    assert kin.can_stop(distance, v * (1 - 1e-9), decel)
    assert not kin.can_stop(distance, v + 0.01, decel)
    assert kin.can_stop(distance, v, decel) == (distance >= kin.stopping_distance(v, decel))
    # can_stop is exactly "latest arrival is infinite".
    assert (kin.latest_arrival(distance, v + 0.01, decel) == math.inf) is kin.can_stop(
        distance, v + 0.01, decel)


def test_stop_speed_by_hand() -> None:
    assert kin.stop_speed(25.0, 2.0) == pytest.approx(10.0)
    assert kin.stop_speed(-1.0, 2.0) == 0.0


# A turn: at most 6 m/s at the line, braking at 4 m/s^2 (a = 2, vmax = 10 as above).
VL, B = 6.0, 4.0


def test_time_to_line_by_hand() -> None:
    # At vmax: cruise until 8 m before the line ((100 - 36) / 8), then brake 1 s to 6 m/s.
    assert kin.time_to_line(100.0, VMAX, A, VMAX, VL, B) == pytest.approx(9.2 + 1.0)
    # From a standstill over 20 m: peak^2 = (2*2*4*20 + 2*36) / 6, then brake to 6 m/s.
    peak = math.sqrt(392.0 / 6.0)
    assert kin.time_to_line(20.0, 0.0, A, VMAX, VL, B) == pytest.approx(
        peak / A + (peak - VL) / B)
    # 5 m from a standstill: it never gets to 6 m/s, the line speed does not matter.
    assert kin.time_to_line(5.0, 0.0, A, VMAX, VL, B) == pytest.approx(math.sqrt(20.0) / A)
    # 5 m at 10 m/s: too fast to slow to 6 m/s in time, it brakes all the way.
    assert kin.time_to_line(5.0, VMAX, A, VMAX, VL, B) == pytest.approx(
        (10.0 - math.sqrt(60.0)) / B)


def test_time_to_line_without_a_slower_line_is_time_to_cover() -> None:
    assert kin.time_to_line(45.0, 3.0, A, VMAX, VMAX, B) == kin.time_to_cover(45.0, 3.0, A, VMAX)
    assert kin.time_to_line(45.0, 3.0, A, VMAX, 20.0, B) == kin.time_to_cover(45.0, 3.0, A, VMAX)


@pytest.mark.parametrize(("distance", "v0"), [(3.0, 0.0), (30.0, 4.0), (80.0, 10.0), (200.0, 7.0)])
def test_time_to_line_never_sooner_than_time_to_cover(distance: float, v0: float) -> None:
    assert kin.time_to_line(distance, v0, A, VMAX, VL, B) >= kin.time_to_cover(
        distance, v0, A, VMAX) - 1e-12


@pytest.mark.parametrize(("distance", "to_go"), [(20.0, 4.0), (60.0, 8.0), (100.0, 11.0)])
def test_latest_speed_to_line_just_makes_the_time(distance: float, to_go: float) -> None:
    v = kin.latest_speed_to_line(distance, to_go, A, VMAX, VL, B)
    assert 0.0 < v < VMAX
    assert kin.time_to_line(distance, v, A, VMAX, VL, B) >= to_go  # not early from v
    assert kin.time_to_line(distance, v + 0.01, A, VMAX, VL, B) < to_go  # the highest such v


def test_latest_speed_to_line_limits() -> None:
    assert kin.latest_speed_to_line(100.0, 5.0, A, VMAX, VL, B) == VMAX  # late: all out
    assert kin.latest_speed_to_line(5.0, 60.0, A, VMAX, VL, B) == 0.0  # wait at the line
    assert kin.latest_speed_to_line(45.0, 9.0, A, VMAX, VMAX, B) == kin.latest_speed(
        45.0, 9.0, A, VMAX)


def test_line_speed_floor_by_hand() -> None:
    # 40 m out at 6 m/s, braking at 3: halts after 6 m, then 34 m of acceleration at 2:
    # sqrt(2 * 2 * 34) = 11.66, capped at 10.
    assert kin.line_speed_floor(40.0, 6.0, A, 3.0, VMAX) == VMAX
    # 20 m out at 6 m/s: halts 14 m out, then sqrt(2 * 2 * 14) = 7.48 m/s.
    assert kin.line_speed_floor(20.0, 6.0, A, 3.0, VMAX) == pytest.approx(math.sqrt(56.0))
    # 4 m out at 6 m/s cannot stop (6 m): braking all the way leaves sqrt(36 - 24).
    assert kin.line_speed_floor(4.0, 6.0, A, 3.0, VMAX) == pytest.approx(math.sqrt(12.0))
    assert kin.line_speed_floor(0.0, 0.0, A, 3.0, VMAX) == 0.0  # queued at the line


@pytest.mark.parametrize(("distance", "v0", "to_go"), [
    (60.0, 10.0, 5.0), (60.0, 10.0, 12.0), (60.0, 10.0, 30.0), (25.0, 8.0, 9.0),
    (12.0, 0.0, 20.0), (90.0, 4.0, 15.0), (30.0, 10.0, 6.0)])
def test_line_speed_floor_bounds_the_never_early_law(distance: float, v0: float,
                                                     to_go: float) -> None:
    """A point mass driving the vehicles' law (the latest speed each step, braking and
    accelerating within its limits) reaches the line no slower than the floor."""
    dt, decel = 0.01, 3.0
    d, v, t = distance, v0, 0.0
    while d > 0:
        wanted = kin.latest_speed(d, to_go - t, A, VMAX)
        v = min(max(wanted, v - decel * dt), v + A * dt)
        d -= v * dt
        t += dt
    assert t >= to_go - 2 * dt  # never early
    assert v >= kin.line_speed_floor(distance, v0, A, decel, VMAX) - A * dt


def test_glide_time_by_hand() -> None:
    # 100 m at 4 m/s: accelerating from 4 to 10 takes 3 s and 21 m; 79 m at 4 m/s are 19.75 s.
    assert kin.glide_time(100.0, 4.0, A, VMAX, VMAX, B) == pytest.approx(19.75 + 3.0)
    # A turn's line speed of 6 m/s: from 4 m/s, 1 s and 5 m of acceleration; 95 m cruising.
    assert kin.glide_time(100.0, 4.0, A, VMAX, 6.0, B) == pytest.approx(95.0 / 4.0 + 1.0)
    # Faster than the turn's speed: it brakes to it at the end (B) instead.
    change_m = (8.0**2 - 6.0**2) / (2 * B)
    assert kin.glide_time(100.0, 8.0, A, VMAX, 6.0, B) == pytest.approx(
        (100.0 - change_m) / 8.0 + 2.0 / B)
    # No room to cruise: the all-out drive from that speed.
    assert kin.glide_time(10.0, 4.0, A, VMAX, VMAX, B) == kin.time_to_line(
        10.0, 4.0, A, VMAX, VMAX, B)
    assert kin.glide_time(10.0, 0.0, A, VMAX, VMAX, B) == math.inf


@pytest.mark.parametrize(("distance", "to_go", "line_speed"), [
    (70.0, 9.0, VMAX), (70.0, 14.0, VMAX), (150.0, 25.0, VMAX), (60.0, 12.0, VL)])
def test_glide_speed_just_makes_the_time_and_is_never_below_the_latest_speed(
        distance: float, to_go: float, line_speed: float) -> None:
    u = kin.glide_speed(distance, to_go, A, VMAX, line_speed, B, 2.0)
    assert u is not None and 2.0 <= u < VMAX
    assert kin.glide_time(distance, u, A, VMAX, line_speed, B) >= to_go  # not early
    assert kin.glide_time(distance, u + 0.01, A, VMAX, line_speed, B) < to_go  # the highest
    assert u >= kin.latest_speed_to_line(distance, to_go, A, VMAX, line_speed, B)


def test_glide_speed_limits() -> None:
    assert kin.glide_speed(100.0, 5.0, A, VMAX, VMAX, B, 2.0) == VMAX  # late: all out
    # 100 m in 40 s: a glide at about 2.1 m/s (75 m of it, then 25 m accelerating to VMAX).
    assert kin.glide_speed(100.0, 40.0, A, VMAX, VMAX, B, 2.0) == pytest.approx(2.1, abs=0.05)
    assert kin.glide_speed(100.0, 40.0, A, VMAX, VMAX, B, 3.0) is None  # too slow: it waits
    # 20 m left: no room to accelerate from a glide, the vehicle waits near the line.
    assert kin.glide_speed(20.0, 30.0, A, VMAX, VMAX, B, 0.5) is None


def _drive_to_line(distance: float, v0: float, to_go: float, glide_min: float,
                   decel: float = 3.0) -> tuple[float, float, float]:
    """A point mass on the vehicles' law (glide if it can, else the latest speed), braking
    and accelerating within its limits: (time at the line, speed there, lowest speed)."""
    dt = 0.01
    d, v, t, lowest = distance, v0, 0.0, v0
    while d > 0:
        glide = kin.glide_speed(d, to_go - t, A, VMAX, VMAX, B, glide_min)
        wanted = glide if glide is not None else kin.latest_speed(d, to_go - t, A, VMAX)
        v = min(max(wanted, v - decel * dt), v + A * dt)
        d -= v * dt
        t += dt
        lowest = min(lowest, v)
    return t, v, lowest


@pytest.mark.parametrize(("distance", "v0", "to_go"), [
    (60.0, 10.0, 5.0), (60.0, 10.0, 12.0), (60.0, 10.0, 30.0), (25.0, 8.0, 9.0),
    (12.0, 0.0, 20.0), (90.0, 4.0, 15.0), (30.0, 10.0, 6.0), (70.0, 10.0, 9.0)])
def test_line_speed_floor_bounds_the_gliding_law(distance: float, v0: float,
                                                 to_go: float) -> None:
    """The glide keeps both promises the ITC plans on: never early, and at the line no
    slower than the floor."""
    t, v, _ = _drive_to_line(distance, v0, to_go, glide_min=2.0)
    assert t >= to_go - 0.02
    assert v >= kin.line_speed_floor(distance, v0, A, 3.0, VMAX) - A * 0.01


def test_a_short_wait_is_glided_through_a_long_one_is_waited() -> None:
    # 70 m out at 10 m/s, due 4 s after its soonest arrival: it glides, it never stops,
    # and it is at the line at its time (the never-early law alone would halt it).
    soonest = kin.time_to_cover(70.0, 10.0, A, VMAX)
    t, v, lowest = _drive_to_line(70.0, 10.0, soonest + 4.0, glide_min=2.0)
    assert lowest > 2.0 and v == pytest.approx(VMAX, abs=0.05)
    assert soonest + 4.0 - 0.02 <= t <= soonest + 4.0 + 0.1
    assert kin.latest_speed(70.0, soonest + 4.0, A, VMAX) == 0.0
    # Due 40 s later: a glide would be slower than 2 m/s, so it comes to a halt and waits.
    _, _, lowest = _drive_to_line(70.0, 10.0, soonest + 40.0, glide_min=2.0)
    assert lowest == 0.0


def _after(v0: float, accel: float, age: float, vmax: float) -> tuple[float, float]:
    """(distance covered, speed) after `age` s at a constant `accel`, held within [0, vmax]."""
    bound = vmax if accel > 0 else 0.0
    t_bound = (bound - v0) / accel if accel != 0 else math.inf
    if age <= t_bound:
        return v0 * age + 0.5 * accel * age * age, v0 + accel * age
    return v0 * t_bound + 0.5 * accel * t_bound**2 + bound * (age - t_bound), bound


@settings(max_examples=300, deadline=None)
@given(d=st.floats(20.0, 200.0), v0=st.floats(0.0, VMAX), age=st.floats(0.0, 1.0),
       accel=st.floats(-4.5, A))
def test_the_soonest_arrival_from_an_old_beacons_state_is_a_lower_bound(
        d: float, v0: float, age: float, accel: float) -> None:
    """However the vehicle drove since its beacon (any acceleration it can do), it cannot be
    at the line sooner than going all out from the beacon's state would have brought it:
    so judging lateness from that state never takes an on-time vehicle for a late one."""
    covered, v = _after(v0, accel, age, VMAX)
    assume(covered < d)
    from_beacon = kin.time_to_cover(d, v0, A, VMAX)
    from_now = age + kin.time_to_cover(d - covered, v, A, VMAX)
    assert from_beacon <= from_now + 1e-9


@settings(max_examples=300, deadline=None)
@given(d=st.floats(20.0, 200.0), v0=st.floats(0.0, VMAX - 0.5), age=st.floats(0.05, 1.0))
def test_going_all_out_it_stays_as_late_and_the_constant_speed_prediction_says_later(
        d: float, v0: float, age: float) -> None:
    """A vehicle going all out (late, or on its last stretch to its time) keeps its soonest
    arrival: its late report holds however old the beacon. Predicted to now at the beacon's
    speed, it looks later than it is, by up to the beacon's age."""
    covered, v = _after(v0, A, age, VMAX)
    assume(covered < d)
    soonest = kin.time_to_cover(d, v0, A, VMAX)
    assert age + kin.time_to_cover(d - covered, v, A, VMAX) == pytest.approx(soonest, abs=1e-6)
    predicted = age + kin.time_to_cover(d - v0 * age, v0, A, VMAX)
    assert soonest < predicted <= soonest + age + 1e-9
