"""The actuated copy of a junction's static program (no SUMO run)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from sim.sumo.actuated import PROGRAM_ID, ActuatedConfig, write_actuated_program

NET = """<net>
    <tlLogic id="C" type="static" programID="0" offset="0">
        <phase duration="42" state="GGgrrrGGgrrr"/>
        <phase duration="3"  state="yyyrrryyyrrr"/>
        <phase duration="42" state="rrrGGgrrrGGg"/>
        <phase duration="3"  state="rrryyyrrryyy"/>
    </tlLogic>
</net>
"""


def test_phases_become_actuated_with_all_red(tmp_path: Path) -> None:
    net = tmp_path / "x.net.xml"
    net.write_text(NET)
    cfg = ActuatedConfig(min_green_s=6.0, max_green_s=40.0, all_red_s=2.0)
    out = write_actuated_program(net, "C", cfg, tmp_path / "a.add.xml")
    logic = ET.parse(out).getroot().find("tlLogic")
    assert logic is not None
    assert (logic.get("id"), logic.get("type"), logic.get("programID")) == (
        "C", "actuated", PROGRAM_ID)
    params = {p.get("key"): p.get("value") for p in logic.iter("param")}
    assert params == {"max-gap": "3.0", "detector-gap": "2.0", "passing-time": "1.9"}
    phases = [(p.get("state"), p.get("duration"), p.get("minDur"), p.get("maxDur"))
              for p in logic.iter("phase")]
    assert phases == [
        ("GGgrrrGGgrrr", "6.0", "6.0", "40.0"), ("yyyrrryyyrrr", "3", None, None),
        ("rrrrrrrrrrrr", "2.0", None, None),
        ("rrrGGgrrrGGg", "6.0", "6.0", "40.0"), ("rrryyyrrryyy", "3", None, None),
        ("rrrrrrrrrrrr", "2.0", None, None),
    ]


def test_unknown_light_and_bad_values(tmp_path: Path) -> None:
    net = tmp_path / "x.net.xml"
    net.write_text(NET)
    with pytest.raises(ValueError, match="no traffic light program 'Z'"):
        write_actuated_program(net, "Z", ActuatedConfig(), tmp_path / "a.add.xml")
    with pytest.raises(ValueError, match="^max_green_s"):
        ActuatedConfig(min_green_s=10.0, max_green_s=5.0)
