"""Demand generation: determinism, arrival statistics, turn split, and SUMO loading it."""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import libsumo
import msgspec
import pytest
import sumolib

from comms.junction_map import JunctionMap
from sim.profiles import Segment, VolumeProfile, get_profile
from sim.sumo.demand import DemandConfig, DemandStats, generate_demand
from sim.sumo.network import IntersectionConfig, build_intersection, read_junction_map
from tests import factories as f

STEP_S = 0.1


@pytest.fixture(scope="module")
def net_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_intersection(IntersectionConfig(), tmp_path_factory.mktemp("net"))


@pytest.fixture(scope="module")
def jmap(net_path: Path) -> JunctionMap:
    return read_junction_map(net_path, "C")


@pytest.fixture(scope="module")
def paper_demand(jmap: JunctionMap, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("demand") / "demand.rou.xml"
    stats = generate_demand(DemandConfig(), get_profile("paper"), jmap, 7, STEP_S, out)
    return stats, ET.parse(out).getroot()


def _generate(jmap: JunctionMap, path: Path, seed: int, cfg: DemandConfig | None = None) -> bytes:
    generate_demand(cfg or DemandConfig(), get_profile("short"), jmap, seed, STEP_S, path)
    return path.read_bytes()


def _generate_stats(jmap: JunctionMap, out: Path, cfg: DemandConfig) -> DemandStats:
    return generate_demand(cfg, get_profile("short"), jmap, 5, STEP_S, out)


def _within(count: int, expected: float, n_sigma: float = 5.0) -> bool:
    """Count within n_sigma of a Poisson expectation (binomial with small p is close)."""
    return abs(count - expected) <= n_sigma * math.sqrt(expected)


def test_same_seed_same_bytes_other_seed_differs(jmap: JunctionMap, tmp_path: Path) -> None:
    a = _generate(jmap, tmp_path / "a.rou.xml", seed=1)
    b = _generate(jmap, tmp_path / "b.rou.xml", seed=1)
    c = _generate(jmap, tmp_path / "c.rou.xml", seed=2)
    assert a == b
    assert a != c


def test_departures_per_lane_match_the_profile(paper_demand, jmap: JunctionMap) -> None:
    stats, root = paper_demand
    # 400, 800, 1600, 800, 400 pcu/lane/h for 600 s each, 1 pcu per vehicle.
    expected_per_lane = sum(
        s.pcu_per_lane_h * s.duration_s / 3600 for s in get_profile("paper").segments
    )
    assert expected_per_lane == pytest.approx(666.67, abs=0.01)
    vehicles = root.findall("vehicle")
    one_lane = [v for v in vehicles if v.find("route").get("edges").startswith("N_in ")
                and v.get("departLane") == "0"]  # fmt: skip
    assert _within(len(one_lane), expected_per_lane)
    assert stats.vehicles == len(vehicles)
    lanes = jmap.inbound_lane_count
    for seg, count in zip(get_profile("paper").segments, stats.segment_vehicles, strict=True):
        assert _within(count, lanes * seg.pcu_per_lane_h * seg.duration_s / 3600)


def test_turn_split_as_configured(paper_demand) -> None:
    stats, _ = paper_demand
    share = {turn: n / stats.vehicles for turn, n in stats.turn_counts.items()}
    assert share == pytest.approx({"l": 0.2, "s": 0.6, "r": 0.2}, abs=0.03)


def test_other_turn_split(jmap: JunctionMap, tmp_path: Path) -> None:
    cfg = DemandConfig(turn_left=0.3, turn_straight=0.45, turn_right=0.25)
    stats = generate_demand(cfg, get_profile("paper"), jmap, 3, STEP_S, tmp_path / "d.rou.xml")
    share = {turn: n / stats.vehicles for turn, n in stats.turn_counts.items()}
    assert share == pytest.approx({"l": 0.3, "s": 0.45, "r": 0.25}, abs=0.03)


def test_right_only_demand_uses_only_the_rightmost_lanes(jmap: JunctionMap, tmp_path: Path) -> None:
    cfg = DemandConfig(turn_left=0.0, turn_straight=0.0, turn_right=1.0)
    out = tmp_path / "d.rou.xml"
    stats = _generate_stats(jmap, out, cfg)
    assert stats.turn_counts.keys() == {"r"}
    assert {v.get("departLane") for v in ET.parse(out).getroot().iter("vehicle")} == {"0"}


def test_ev_share_over_a_long_profile(jmap: JunctionMap, tmp_path: Path) -> None:
    long = VolumeProfile(name="long", segments=(Segment(duration_s=7200, pcu_per_lane_h=1600),))
    stats = generate_demand(DemandConfig(), long, jmap, 11, STEP_S, tmp_path / "d.rou.xml")
    assert _within(stats.evs, 0.01 * stats.vehicles)
    assert stats.vehicles > 20_000
    assert stats.segment_evs == (stats.evs,)


def test_routes_are_real_movements_from_the_departure_lane(paper_demand, jmap) -> None:
    _, root = paper_demand
    allowed = {(m.from_edge, m.to_edge, m.from_lane) for m in jmap.movements}
    for v in root.iter("vehicle"):
        from_edge, to_edge = v.find("route").get("edges").split()
        assert (from_edge, to_edge, f"{from_edge}_{v.get('departLane')}") in allowed
        assert (v.get("departSpeed"), v.get("departPos")) == ("max", "base")


def test_vehicles_sorted_ids_opaque_types_plain(paper_demand) -> None:
    stats, root = paper_demand
    vehicles = root.findall("vehicle")
    departs = [float(v.get("depart")) for v in vehicles]
    assert departs == sorted(departs)
    ids = [v.get("id") for v in vehicles]
    assert ids == [f"v{i:04d}" for i in range(1, len(ids) + 1)]
    types = {t.get("id"): t for t in root.findall("vType")}
    assert types["ev"].get("vClass") == "emergency" and types["ev"].get("guiShape") == "emergency"
    assert types["car"].get("vClass") == "passenger"
    assert all(t.get("speedDev") == "0" and t.get("sigma") == "0" for t in types.values())
    assert all(t.get("carFollowModel") == "Krauss" for t in types.values())
    assert root.find(".//param") is None  # no bluelight device, no other device
    assert sum(v.get("type") == "ev" for v in vehicles) == stats.evs > 0


def test_sumo_loads_the_demand(net_path: Path, jmap: JunctionMap, tmp_path: Path) -> None:
    routes = tmp_path / "demand.rou.xml"
    _generate(jmap, routes, seed=1)
    due = sum(float(v.get("depart")) < 30 for v in ET.parse(routes).getroot().iter("vehicle"))
    cmd = [sumolib.checkBinary("sumo"), "-n", str(net_path), "-r", str(routes),
           "--end", "30", "--no-step-log", "true"]  # fmt: skip
    libsumo.start(cmd)
    try:
        departed = 0
        while libsumo.simulation.getTime() < 30:
            libsumo.simulationStep()
            departed += libsumo.simulation.getDepartedNumber()
        assert libsumo.vehicletype.getVehicleClass("ev") == "emergency"
        assert libsumo.vehicletype.getMaxSpeed("car") == pytest.approx(16.67)
    finally:
        libsumo.close()
    assert 0 < departed <= due


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"ev_share": 1.5}, "^demand.ev_share must be <= 1, got 1.5$"),
        ({"turn_left": -0.1, "turn_straight": 0.9}, "^demand.turn_left must be >= 0, got -0.1$"),
        ({"turn_left": 0.3}, "turn_left \\+ turn_straight \\+ turn_right must be 1"),
    ],
)
def test_demand_config_validation(kwargs: dict, message: str) -> None:
    assert re.search(message, f.config_error(*(f"demand.{k}={v}" for k, v in kwargs.items())))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"length_m": 0.0}, "demand.car.length_m must be > 0, got 0.0"),
        ({"min_gap_m": -1.0}, "demand.car.min_gap_m must be >= 0, got -1.0"),
        ({"emergency_decel_mps2": 3.0}, "emergency_decel_mps2 must be >= decel_mps2"),
        ({"sigma": 2.0}, "demand.car.sigma must be <= 1, got 2.0"),
        ({"pcu": 0.0}, "demand.car.pcu must be > 0, got 0.0"),
    ],
)
def test_vehicle_type_validation(kwargs: dict, message: str) -> None:
    assert message in f.config_error(*(f"demand.car.{k}={v}" for k, v in kwargs.items()))


def test_defaults_and_unknown_fields() -> None:
    cfg = DemandConfig()
    assert cfg.ev.max_speed_mps > cfg.car.max_speed_mps
    assert cfg.car.sigma == 0.0 and cfg.mean_pcu == 1.0
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert({"ev_percent": 1}, DemandConfig)


def test_step_bounds(jmap: JunctionMap, tmp_path: Path) -> None:
    out = tmp_path / "d.rou.xml"
    with pytest.raises(ValueError, match="step_s must be >= 0.001"):
        generate_demand(DemandConfig(), get_profile("short"), jmap, 1, 0.0, out)
    with pytest.raises(ValueError, match="step_s too long"):
        generate_demand(DemandConfig(), get_profile("short"), jmap, 1, 10.0, out)
