"""Longitudinal kinematics of the planner, against values computed by hand."""

from __future__ import annotations

import math

import pytest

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
