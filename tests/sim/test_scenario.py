"""The generated junction and the map read from it, against real netconvert output."""

from __future__ import annotations

import subprocess
from pathlib import Path

import msgspec
import pytest
import sumolib

from comms.junction_map import JunctionMap, Movement
from sim.sumo.network import (
    IntersectionConfig,
    ScenarioError,
    _run_netconvert,
    build_intersection,
    read_junction_map,
)
from tests import factories as f


@pytest.fixture(scope="module")
def net_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_intersection(IntersectionConfig(), tmp_path_factory.mktemp("net"))


@pytest.fixture(scope="module")
def jmap(net_path: Path) -> JunctionMap:
    return read_junction_map(net_path, "C")


def _moves(jmap: JunctionMap, from_edge: str, turn: str) -> list[Movement]:
    return [m for m in jmap.movements if m.from_edge == from_edge and m.turn == turn]


def test_four_approaches_of_two_lanes(jmap: JunctionMap) -> None:
    assert jmap.junction_id == "C" and jmap.tls_id == "C"
    assert (jmap.center_x_m, jmap.center_y_m) == (0.0, 0.0)
    assert [a.edge_id for a in jmap.approaches] == ["N_in", "E_in", "S_in", "W_in"]
    assert all(a.lane_ids == (f"{a.edge_id}_0", f"{a.edge_id}_1") for a in jmap.approaches)
    assert sorted(jmap.outbound_edges) == ["E_out", "N_out", "S_out", "W_out"]
    assert jmap.inbound_lane_count == 8
    # The junction area is cut out of the 300 m legs: the stop line is a few metres short.
    assert all(280.0 < a.length_m < 300.0 for a in jmap.approaches)


def test_headings_and_axes(jmap: JunctionMap) -> None:
    headings = {a.edge_id: a.heading_deg for a in jmap.approaches}
    assert headings == {"N_in": 180.0, "E_in": 270.0, "S_in": 0.0, "W_in": 90.0}
    axes = {a.edge_id: a.axis for a in jmap.approaches}
    assert axes == {"N_in": "NS", "S_in": "NS", "E_in": "EW", "W_in": "EW"}


def test_turns_only_from_their_lanes(jmap: JunctionMap) -> None:
    for a in jmap.approaches:
        rightmost, leftmost = a.lane_ids[0], a.lane_ids[-1]
        assert [m.from_lane for m in _moves(jmap, a.edge_id, "l")] == [leftmost]
        assert [m.from_lane for m in _moves(jmap, a.edge_id, "r")] == [rightmost]
        assert sorted(m.from_lane for m in _moves(jmap, a.edge_id, "s")) == list(a.lane_ids)
    assert {m.turn for m in jmap.movements} == {"l", "s", "r"}  # no U-turns
    assert len(jmap.movements) == 16


def test_movement_fields(jmap: JunctionMap) -> None:
    assert [m.index for m in jmap.movements] == list(range(16))
    assert [m.tls_link_index for m in jmap.movements] == list(range(16))
    (left,) = _moves(jmap, "N_in", "l")
    assert (left.to_edge, left.to_lane, left.from_lane) == ("E_out", "E_out_1", "N_in_1")
    assert left.via_lane.startswith(":C_")
    (right,) = _moves(jmap, "N_in", "r")
    assert right.to_edge == "W_out"
    # A left turn sweeps a longer arc than a right turn; straight spans the junction.
    straight = _moves(jmap, "N_in", "s")[0]
    assert 0 < right.length_m < left.length_m < straight.length_m + 5.0


def test_foes_symmetric_and_not_self(jmap: JunctionMap) -> None:
    for m in jmap.movements:
        assert m.index not in m.foes
        for foe in m.foes:
            assert m.index in jmap.movements[foe].foes


def test_foes_match_sumo_request_data(jmap: JunctionMap, net_path: Path) -> None:
    node = sumolib.net.readNet(str(net_path)).getNode("C")
    for m in jmap.movements:
        sumo_foes = {j for j in range(16) if j != m.index and node.areFoes(m.index, j)}
        assert set(m.foes) == sumo_foes


def test_left_turn_conflicts_with_opposing_straight(jmap: JunctionMap) -> None:
    (left,) = _moves(jmap, "N_in", "l")
    opposing_straight = {m.index for m in _moves(jmap, "S_in", "s")}
    assert opposing_straight <= set(left.foes)


def test_right_turns_from_different_approaches_do_not_conflict(jmap: JunctionMap) -> None:
    rights = [m for m in jmap.movements if m.turn == "r"]
    assert len(rights) == 4
    for a in rights:
        assert not {b.index for b in rights} & set(a.foes)


def test_right_turn_merges_with_straight_into_the_same_edge(jmap: JunctionMap) -> None:
    # SUMO counts merging paths as foes: N right turn and E straight both enter W_out.
    (right,) = _moves(jmap, "N_in", "r")
    assert {m.index for m in _moves(jmap, "E_in", "s")} == set(right.foes)


@pytest.mark.parametrize("lanes", [1, 3])
def test_other_lane_counts(tmp_path: Path, lanes: int) -> None:
    cfg = IntersectionConfig(lanes_per_approach=lanes)
    jmap = read_junction_map(build_intersection(cfg, tmp_path), "C")
    assert all(len(a.lane_ids) == lanes for a in jmap.approaches)
    assert len(jmap.movements) == 4 * (lanes + 2)
    for a in jmap.approaches:
        assert [m.from_lane for m in _moves(jmap, a.edge_id, "l")] == [a.lane_ids[-1]]
        assert [m.from_lane for m in _moves(jmap, a.edge_id, "r")] == [a.lane_ids[0]]


def test_build_is_deterministic(tmp_path: Path, net_path: Path) -> None:
    again = build_intersection(IntersectionConfig(), tmp_path / "again")
    assert again == tmp_path / "again" / "intersection.net.xml"
    assert again.read_bytes() == net_path.read_bytes()


def test_missing_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.net.xml"
    with pytest.raises(ScenarioError) as err:
        read_junction_map(missing, "C")
    assert str(err.value) == f"network file not found: {missing}"


def test_unknown_junction_lists_existing_ones(net_path: Path) -> None:
    with pytest.raises(ScenarioError) as err:
        read_junction_map(net_path, "X")
    assert "junction 'X' not in the network" in str(err.value)
    assert "C, E, N, S, W" in str(err.value)


def test_wrong_junction_type(net_path: Path) -> None:
    with pytest.raises(ScenarioError) as err:
        read_junction_map(net_path, "N")
    assert "type 'dead_end'" in str(err.value)
    assert "traffic_light, priority" in str(err.value)


def test_too_few_approaches(tmp_path: Path) -> None:
    # A through node on a single road: priority type, one inbound edge.
    (tmp_path / "a.nod.xml").write_text(
        '<nodes><node id="A" x="0" y="0"/><node id="B" x="100" y="0" type="priority"/>'
        '<node id="D" x="200" y="0"/></nodes>'
    )
    (tmp_path / "a.edg.xml").write_text(
        '<edges><edge id="AB" from="A" to="B"/><edge id="BD" from="B" to="D"/></edges>'
    )
    cmd = [sumolib.checkBinary("netconvert"), "-n", "a.nod.xml", "-e", "a.edg.xml",
           "-o", "a.net.xml", "--xml-validation", "never"]  # fmt: skip
    subprocess.run(cmd, cwd=tmp_path, check=True, capture_output=True)
    with pytest.raises(ScenarioError, match="has 1 inbound approaches; 2 to 4 are supported"):
        read_junction_map(tmp_path / "a.net.xml", "B")


def test_netconvert_failure_reports_its_error(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="netconvert failed .*Error: "):
        _run_netconvert(tmp_path, "x.net.xml")  # no input files in tmp_path


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"lanes_per_approach": 0}, "scenario.lanes_per_approach must be >= 1, got 0"),
        ({"lanes_per_approach": 5}, "scenario.lanes_per_approach must be <= 4, got 5"),
        ({"leg_length_m": -1.0}, "scenario.leg_length_m must be > 0, got -1.0"),
        ({"speed_limit_mps": 0.0}, "scenario.speed_limit_mps must be > 0, got 0.0"),
        ({"junction_id": '"N"'}, "junction_id must be alphanumeric"),
        ({"junction_id": '"a b"'}, "junction_id must be alphanumeric"),
    ],
)
def test_config_validation(kwargs: dict, message: str) -> None:
    assert message in f.config_error(*(f"scenario.{k}={v}" for k, v in kwargs.items()))


def test_config_defaults_and_unknown_fields() -> None:
    cfg = IntersectionConfig()
    assert (cfg.leg_length_m, cfg.lanes_per_approach) == (300.0, 2)
    assert cfg.speed_limit_mps == pytest.approx(50 / 3.6, abs=0.01)
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert({"lanes": 2}, IntersectionConfig)


def test_movement_speeds_from_the_internal_lanes(jmap: JunctionMap, net_path: Path) -> None:
    """Turns are slower than the 50 km/h approach (netconvert's turn speeds); straight is not."""
    net = sumolib.net.readNet(str(net_path), withInternal=True)
    for m in jmap.movements:
        assert m.speed_mps == pytest.approx(net.getLane(m.via_lane).getSpeed(), abs=1e-3)
    (right,) = _moves(jmap, "N_in", "r")
    (left,) = _moves(jmap, "N_in", "l")
    straight = _moves(jmap, "N_in", "s")[0]
    assert 0 < right.speed_mps < left.speed_mps < straight.speed_mps == pytest.approx(13.89)
