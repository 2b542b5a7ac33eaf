"""A user's routes file read for the run's length and volume (no SUMO)."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim.sumo.routes import RoutesError, read_departures, routes_profile

ROUTES = """<routes>
    <vType id="car" accel="2.6"/>
    <vType id="bus" accel="1.2"/>
    <route id="r" edges="N_in S_out"/>
    <vehicle id="a" type="car" route="r" depart="0.00"/>
    <vehicle id="b" type="bus" route="r" depart="12.5"/>
    <trip id="c" type="car" from="N_in" to="S_out" depart="30"/>
    <vehicle id="d" type="car" route="r" depart="triggered"/>
    <flow id="f" type="car" route="r" begin="60" end="120" vehsPerHour="360"/>
    <flow id="g" route="r" begin="0" end="100" period="25"/>
    <flow id="h" route="r" begin="0" end="100" number="3"/>
</routes>
"""


@pytest.fixture
def routes(tmp_path: Path) -> Path:
    path = tmp_path / "my.rou.xml"
    path.write_text(ROUTES)
    return path


def test_vehicles_trips_and_flows_are_counted_as_sumo_makes_them(routes: Path) -> None:
    d = read_departures(routes, 0.1)
    # 3 with a time (not the triggered one), 6 of flow f (60 s at 360/h), 4 of g, 3 of h.
    assert len(d.times_s) == 3 + 6 + 4 + 3
    assert d.types.count("bus") == 1 and d.types.count("DEFAULT_VEHTYPE") == 7
    assert max(d.times_s) < 120


def test_the_run_lasts_to_the_last_departure_with_the_files_own_volume(routes: Path) -> None:
    profile = routes_profile(routes, inbound_lanes=8, step_s=0.1, end_s=0.0,
                             pcu_by_type={"car": 1.0, "bus": 2.0})
    (segment,) = profile.segments
    assert profile.name == "routes"
    last = max(read_departures(routes, 0.1).times_s)
    assert last < segment.duration_s <= last + 0.2
    pcu = 1 + 2 + 1 + 6 + 4 + 3  # the bus counts 2
    assert segment.pcu_per_lane_h == pytest.approx(pcu / 8 / (segment.duration_s / 3600))


def test_an_end_cuts_the_run_and_its_volume(routes: Path) -> None:
    (segment,) = routes_profile(routes, 8, 0.1, end_s=20.0, pcu_by_type={}).segments
    assert segment.duration_s == 20.0
    # a, b, and g's and h's first vehicles (at 0): 4 vehicles in the first 20 s.
    assert segment.pcu_per_lane_h == pytest.approx(4 / 8 / (20 / 3600))


def test_a_file_without_times_or_xml_is_a_one_line_error(tmp_path: Path) -> None:
    empty = tmp_path / "e.rou.xml"
    empty.write_text("<routes/>")
    with pytest.raises(RoutesError, match="no vehicle with a departure time.*--end"):
        routes_profile(empty, 8, 0.1, 0.0, {})
    broken = tmp_path / "b.rou.xml"
    broken.write_text("<routes><vehicle")
    with pytest.raises(RoutesError, match="cannot be read"):
        routes_profile(broken, 8, 0.1, 0.0, {})
