"""The Foxglove layout that opens a scene ready to watch (docs/foxglove-layout.json).

Written in the format of a layout exported from the Foxglove app ("Import from file..."
takes it back): `configById` (each panel's configuration by "Type!id"), `layout` (the
tree of splits), `globalVariables`, `playbackConfig`. The panels' configurations are
built with foxglove-sdk's own layout classes (foxglove.layouts), whose JSON is the app's
panel configuration, so their keys are Foxglove's, not guessed.

Panels: the 3D scene (top-down over the junction; clicking a vehicle sets the variable
`vehicle`), and for that vehicle its speed, its distance to the stop line, its slot
(/vehicles/state) over time, whether it holds a reservation, and its latest state.

Regenerate the file with `python -m logs.foxglove_layout docs/foxglove-layout.json`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import foxglove.layouts as fl

from logs.foxglove_topics import (
    JUNCTION_FRAME,
    TOPIC_FRAMES,
    TOPIC_JUNCTION,
    TOPIC_STATE,
    TOPIC_VEHICLES,
)

VEHICLE_VARIABLE = "vehicle"  # the vehicle the plots follow: set by a click in 3D
FIRST_VEHICLE = "v0001"  # every generated demand has it
VIEW_DISTANCE_M = 420.0  # the camera's height over the junction: the zone and the arms


def _config(model: fl.PlotConfig | fl.ThreeDeeConfig | fl.StateTransitionsConfig
            | fl.RawMessagesConfig) -> dict[str, Any]:
    """A panel's configuration as the app stores it (the SDK's JSON, nulls left out)."""
    config: dict[str, Any] = json.loads(model.to_json())
    return config


def _selected(field: str) -> str:
    return f"{TOPIC_STATE}{{id==${VEHICLE_VARIABLE}}}.{field}"


def three_d() -> dict[str, Any]:
    return _config(fl.ThreeDeeConfig(
        follow_tf=JUNCTION_FRAME, follow_mode="follow-position",
        camera_state=fl.ThreeDeeCameraState(perspective=False, distance=VIEW_DISTANCE_M,
                                            phi=0.0, theta_offset=0.0,
                                            target_offset=(0.0, 0.0, 0.0), fovy=45.0,
                                            near=0.5, far=5000.0),
        scene=fl.BaseRendererSceneSettings(
            background_color="#15181c", label_scale_factor=1.0,
            transforms=fl.BaseRendererTransforms(visible=False)),
        topics={
            TOPIC_JUNCTION: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            TOPIC_VEHICLES: fl.BaseRendererSceneUpdateTopicSettings(
                visible=True, selected_id_variable=VEHICLE_VARIABLE),
            TOPIC_FRAMES: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        },
        layers={"grid": fl.BaseRendererGridLayerSettings(
            visible=True, instance_id="grid", label="Grid, 50 m", frame_id=JUNCTION_FRAME,
            size=600.0, divisions=12, line_width=0.5, color="#2e3440",
            position=(0.0, 0.0, -0.05), rotation=(0.0, 0.0, 0.0))},
    ))


def plot(value: str, label: str, y_label: str) -> dict[str, Any]:
    return _config(fl.PlotConfig(
        paths=[fl.PlotSeries(value=_selected(value), label=label, enabled=True,
                             timestamp_method="receiveTime")],
        show_legend=True, legend_display="floating", show_plot_values_in_legend=True,
        x_axis_val="timestamp", is_synced=True, y_axis_label=y_label,
        x_axis_label="sim time (s)"))


def slot_plot() -> dict[str, Any]:
    return _config(fl.PlotConfig(
        paths=[fl.PlotSeries(value=_selected("slot_t_s"), label="its own slot", enabled=True,
                             timestamp_method="receiveTime"),
               fl.PlotSeries(value=_selected("platoon_arrive_t_s"),
                             label="its platoon leader's slot", enabled=True,
                             timestamp_method="receiveTime", line_style="dashed")],
        show_legend=True, legend_display="floating", show_plot_values_in_legend=True,
        x_axis_val="timestamp", is_synced=True,
        y_axis_label="slot at the stop line, newest sent (sim time, s)",
        x_axis_label="sim time (s)"))


def reservation_states() -> dict[str, Any]:
    return _config(fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(value=_selected("holds_reservation"),
                                         label="holds a reservation",
                                         timestamp_method="receiveTime"),
               fl.StateTransitionsSeries(value=_selected("platoon_id"), label="platoon",
                                         timestamp_method="receiveTime")],
        is_synced=True))


def layout() -> dict[str, Any]:
    """The layout, as an exported layout file holds it."""
    panels = {
        "3D!vtl-scene": three_d(),
        "Plot!vtl-speed": plot("speed_mps", "speed", "speed (m/s)"),
        "Plot!vtl-distance": plot("dist_to_stop_m", "distance to the stop line",
                                  "distance to the stop line (m; -1 off the approach)"),
        "Plot!vtl-slot": slot_plot(),
        "StateTransitions!vtl-reservation": reservation_states(),
        "RawMessages!vtl-state": _config(fl.RawMessagesConfig(
            topic_path=f"{TOPIC_STATE}{{id==${VEHICLE_VARIABLE}}}", expansion="all")),
    }
    for key, title in (("3D!vtl-scene", "Junction, vehicles, frames (click a vehicle)"),
                       ("Plot!vtl-speed", "Speed of the selected vehicle ($vehicle)"),
                       ("Plot!vtl-distance", "Distance to the stop line ($vehicle)"),
                       ("Plot!vtl-slot", "Slot at the stop line ($vehicle)"),
                       ("StateTransitions!vtl-reservation", "Reservation ($vehicle)"),
                       ("RawMessages!vtl-state", "Latest state ($vehicle)")):
        panels[key]["foxglovePanelTitle"] = title
    right = {"direction": "column", "splitPercentage": 22, "first": "Plot!vtl-speed",
             "second": {"direction": "column", "splitPercentage": 28,
                        "first": "Plot!vtl-distance",
                        "second": {"direction": "column", "splitPercentage": 40,
                                   "first": "Plot!vtl-slot",
                                   "second": {"direction": "column", "splitPercentage": 40,
                                              "first": "StateTransitions!vtl-reservation",
                                              "second": "RawMessages!vtl-state"}}}}
    return {
        "configById": panels,
        "globalVariables": {VEHICLE_VARIABLE: FIRST_VEHICLE},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {"direction": "row", "splitPercentage": 62, "first": "3D!vtl-scene",
                   "second": right},
    }


def layout_json() -> str:
    return json.dumps(layout(), indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m logs.foxglove_layout OUT.json", file=sys.stderr)
        return 2
    Path(args[0]).write_text(layout_json())
    return 0


if __name__ == "__main__":
    sys.exit(main())
