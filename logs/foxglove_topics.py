"""The names of the Foxglove scene: its topics, frames and defaults.

The contract between the converter (logs.foxglove_scene), the layout
(docs/foxglove-layout.json, logs.foxglove_layout) and the command line; it imports
nothing of Foxglove's, so the command line can name them without loading the SDK.
"""

from __future__ import annotations

NETWORK_FRAME = "network"  # SUMO's network coordinates, m (x east, y north)
JUNCTION_FRAME = "junction"  # the same axes, its origin at the junction's centre

TOPIC_TF = "/tf"
TOPIC_JUNCTION = "/scene/junction"
TOPIC_VEHICLES = "/scene/vehicles"
TOPIC_FRAMES = "/scene/frames"
TOPIC_STATE = "/vehicles/state"

# What each topic carries, for --help and the docs.
TOPICS = {
    TOPIC_TF: f'foxglove.FrameTransform: frame "{JUNCTION_FRAME}" at the junction\'s centre, '
              f'in frame "{NETWORK_FRAME}" (SUMO\'s coordinates, m), once',
    TOPIC_JUNCTION: "foxglove.SceneUpdate: lanes, internal paths, stop lines, the control "
                    "zone, the road-side unit, once",
    TOPIC_VEHICLES: "foxglove.SceneUpdate: the vehicles, one update per step",
    TOPIC_FRAMES: "foxglove.SceneUpdate: the frames drawn, as arrows, each held 1 s",
    TOPIC_STATE: "JSON vtl.VehicleStatus: one message per vehicle and step, for the Plot "
                 'panel: /vehicles/state{id=="v0042"}.speed_mps',
}

DEFAULT_FRAMES_SHARE = 0.05  # of the frames drawn as arrows
DEFAULT_ARROW_HOLD_S = 1.0  # how long an arrow stays
