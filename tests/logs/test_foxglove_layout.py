"""docs/foxglove-layout.json: generated from logs.foxglove_layout, on the scene's topics."""

from __future__ import annotations

import json
import re
from pathlib import Path

from logs.foxglove_layout import VEHICLE_VARIABLE, layout, layout_json
from logs.foxglove_scene import VehicleStatus
from logs.foxglove_topics import TOPIC_STATE, TOPICS

DOC = Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json"


def _panels_in(tree: object) -> list[str]:
    if isinstance(tree, str):
        return [tree]
    assert isinstance(tree, dict) and tree["direction"] in ("row", "column")
    return _panels_in(tree["first"]) + _panels_in(tree["second"])


def test_the_docs_layout_is_the_generated_one() -> None:
    assert DOC.read_text() == layout_json(), (
        "regenerate it: python -m logs.foxglove_layout docs/foxglove-layout.json")


def test_the_layout_is_an_exported_layout_whose_tree_holds_every_panel() -> None:
    data = json.loads(DOC.read_text())
    assert set(data) == {"configById", "globalVariables", "userNodes", "playbackConfig",
                         "layout"}
    assert sorted(_panels_in(data["layout"])) == sorted(data["configById"])
    assert {key.split("!")[0] for key in data["configById"]} <= {
        "3D", "Plot", "StateTransitions", "RawMessages"}


def test_the_3d_panel_shows_the_scene_and_a_click_picks_the_plotted_vehicle() -> None:
    three_d = layout()["configById"]["3D!vtl-scene"]
    assert set(three_d["topics"]) <= set(TOPICS)
    assert all(t["visible"] for t in three_d["topics"].values())
    assert three_d["topics"]["/scene/vehicles"]["selectedIdVariable"] == VEHICLE_VARIABLE
    assert three_d["followTf"] == "junction"


def test_the_plots_follow_the_selected_vehicle_on_the_state_topic() -> None:
    config = layout()["configById"]
    paths = [p["value"] for key, c in config.items() if not key.startswith("3D")
             for p in c.get("paths", [])]
    assert "/vehicles/state{id==$vehicle}.speed_mps" in paths
    pattern = re.compile(r"/vehicles/state\{id==\$vehicle\}\.(\w+)")
    fields = {m.group(1) for p in paths if (m := pattern.fullmatch(p))}
    assert len(fields) == len(paths)  # each a field of the selected vehicle's state
    assert fields <= set(VehicleStatus.__struct_fields__)  # no path to a missing field
    assert config["RawMessages!vtl-state"]["topicPath"].startswith(TOPIC_STATE)
    assert layout()["globalVariables"] == {VEHICLE_VARIABLE: "v0001"}
