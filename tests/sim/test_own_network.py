"""A user's own network: a light installed where the controller needs one, a zone longer
than an arm named, a run as long as the user's routes file."""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest
import sumolib

from sim.config import resolve_config
from sim.sumo.files import prepare_scenario
from sim.sumo.network import IntersectionConfig, build_intersection, read_junction_map
from tests.sim.conftest import CliRun

pytestmark = pytest.mark.slow


def _without_light(tmp_path: Path, leg_length_m: float = 300.0) -> Path:
    """The generated junction as a priority junction, with no traffic light."""
    gen = tmp_path / "gen"
    build_intersection(IntersectionConfig(leg_length_m=leg_length_m), gen)
    nodes = gen / "intersection.nod.xml"
    nodes.write_text(nodes.read_text().replace('type="traffic_light"', 'type="priority"'))
    out = tmp_path / "plain.net.xml"
    subprocess.run([sumolib.checkBinary("netconvert"), "--node-files", nodes.name,
                    "--edge-files", "intersection.edg.xml",
                    "--connection-files", "intersection.con.xml", "--output-file", str(out),
                    "--no-turnarounds", "true", "--offset.disable-normalization", "true",
                    "--xml-validation", "never"], cwd=gen, check=True, capture_output=True)
    assert read_junction_map(out, "C").tls_id == ""
    return out


def test_a_light_is_installed_where_the_controller_needs_one(tmp_path: Path) -> None:
    plain = _without_light(tmp_path)
    before = plain.read_bytes()
    cfg = resolve_config(sets=['controller="fixed"', f'network.net_file="{plain}"',
                               'network.junction_id="C"'])
    files = prepare_scenario(cfg, tmp_path / "run")
    assert files.jmap.tls_id == "C"
    assert files.net_file.name == "plain.tls.net.xml" and files.net_file.parent.name == "run"
    assert any("has no traffic light" in n and "--tls.set C" in n for n in files.notes)
    assert plain.read_bytes() == before  # the user's file is left as it is
    dark = resolve_config(sets=['controller="vtl-ev"', f'network.net_file="{plain}"',
                                'network.junction_id="C"'])
    assert prepare_scenario(dark, tmp_path / "dark").jmap.tls_id == ""  # it needs none


def test_a_zone_longer_than_an_arm_is_a_note_naming_both(tmp_path: Path) -> None:
    short = _without_light(tmp_path, leg_length_m=150.0)
    cfg = resolve_config(sets=['controller="vtl-ev"', f'network.net_file="{short}"',
                               'network.junction_id="C"'])
    notes = prepare_scenario(cfg, tmp_path / "run").notes
    assert len(notes) == 4  # every arm of the junction
    assert all("itc.zone_radius_m (200 m) is longer than approach" in n for n in notes)
    assert any("N_in" in n for n in notes)


def test_actuated_on_a_network_without_a_light_runs(tmp_path: Path,
                                                    smoke_run: Callable[..., CliRun]) -> None:
    plain = _without_light(tmp_path)
    run = smoke_run("--controller", "actuated", "--net", str(plain), "--junction", "C")
    assert run.summary["arrived"] > 0 and run.summary["collisions"] == 0


def test_a_run_on_a_users_routes_lasts_as_long_as_they_do(
        reference: CliRun, smoke_run: Callable[..., CliRun]) -> None:
    (net,) = reference.run_dir.glob("*.net.xml")
    (routes,) = reference.run_dir.glob("*.rou.xml")
    mine = smoke_run("--net", str(net), "--routes", str(routes), "--junction", "C",
                     "--end", "25")
    (segment,) = mine.summary["segments"]
    assert segment["sim_time_s"] == pytest.approx(25.0)
    assert mine.run_dir.name.startswith("fixed-routes-s1-")
    departed = sum(s["departed"] for s in reference.summary["segments"][:2])  # its first 20 s
    assert departed < segment["departed"] < reference.summary["departed"]
