"""The shapes of the Foxglove scene: the junction, a vehicle, a frame in the air.

Pure functions from the log's values to foxglove-sdk message objects (foxglove.messages:
Foxglove's official schemas), in the network's coordinates (x east, y north, m; frame
NETWORK_FRAME). SUMO's heading is 0 = north, clockwise; Foxglove's yaw is about +z from
+x, counter-clockwise.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    Duration,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from comms.junction_map import JunctionMap
from comms.keyed_random import id_hash
from logs.foxglove_topics import NETWORK_FRAME
from logs.records import LaneShape

VEHICLE_WIDTH_M = 1.8  # not recorded; a passenger car's
VEHICLE_HEIGHT_M = 1.5
LABEL_HEIGHT_M = 3.5  # the vehicle's id floats above it
LABEL_SIZE_M = 1.6
ARROW_HEIGHT_M = 2.5  # frames fly above the vehicles
ARROW_SHAFT_M = 0.25
ARROW_HEAD_LENGTH_M = 2.0
ARROW_HEAD_DIAMETER_M = 1.0
RSU_HEIGHT_M = 6.0
ZONE_LINE_M = 0.6
ZONE_POINTS = 180

LANE_COLOR = Color(r=0.22, g=0.22, b=0.25, a=1.0)
PATH_COLOR = Color(r=0.75, g=0.75, b=0.75, a=0.7)
STOP_LINE_COLOR = Color(r=0.95, g=0.95, b=0.95, a=1.0)
ZONE_COLOR = Color(r=0.25, g=0.55, b=1.0, a=0.9)
RSU_COLOR = Color(r=1.0, g=0.75, b=0.1, a=1.0)
EV_COLOR = Color(r=0.9, g=0.1, b=0.1, a=1.0)
NO_RESERVATION_COLOR = Color(r=0.6, g=0.6, b=0.6, a=1.0)
LABEL_COLOR = Color(r=1.0, g=1.0, b=1.0, a=1.0)
DELIVERED_COLOR = Color(r=0.1, g=0.85, b=0.35, a=0.85)
DROPPED_COLOR = Color(r=1.0, g=0.2, b=0.7, a=0.9)
# Platoons holding a reservation, by a stable hash of their id; no red (the EVs').
PLATOON_COLORS = tuple(Color(r=r, g=g, b=b, a=1.0) for r, g, b in (
    (0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.58, 0.4, 0.74),
    (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81)))

_FOREVER = Duration(sec=0, nsec=0)  # lifetime 0: until replaced or deleted
_UP = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def timestamp(t_ns: int) -> Timestamp:
    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def yaw_of_heading(heading_deg: float) -> float:
    """Foxglove's yaw (rad, counter-clockwise from east) of SUMO's heading (deg,
    clockwise from north)."""
    return math.radians(90.0 - heading_deg)


def yaw_quaternion(yaw_rad: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw_rad / 2), w=math.cos(yaw_rad / 2))


def platoon_color(platoon_id: str) -> Color:
    return PLATOON_COLORS[id_hash(platoon_id) % len(PLATOON_COLORS)]


def _points(shape: Iterable[tuple[float, float]], z_m: float = 0.0) -> list[Point3]:
    return [Point3(x=x, y=y, z=z_m) for x, y in shape]


def _strip(shape: Iterable[tuple[float, float]], thickness_m: float, color: Color,
           z_m: float = 0.0, loop: bool = False) -> LinePrimitive:
    return LinePrimitive(
        type=LinePrimitiveLineType.LineLoop if loop else LinePrimitiveLineType.LineStrip,
        thickness=thickness_m, scale_invariant=False, points=_points(shape, z_m), color=color)


def _entity(entity_id: str, t_ns: int, **primitives: object) -> SceneEntity:
    return SceneEntity(timestamp=timestamp(t_ns), frame_id=NETWORK_FRAME, id=entity_id,
                       lifetime=_FOREVER, **primitives)  # type: ignore[arg-type]


def stop_line(lane: LaneShape) -> list[tuple[float, float]]:
    """Across the lane's end (where an approach lane meets the junction), one lane wide."""
    (x0, y0), (x1, y1) = lane.shape[-2], lane.shape[-1]
    length = math.hypot(x1 - x0, y1 - y0) or 1.0
    nx, ny = -(y1 - y0) / length, (x1 - x0) / length  # the lane's left normal
    half = lane.width_m / 2
    return [(x1 - nx * half, y1 - ny * half), (x1 + nx * half, y1 + ny * half)]


def zone_circle(center: tuple[float, float], radius_m: float) -> list[tuple[float, float]]:
    cx, cy = center
    return [(cx + radius_m * math.cos(a), cy + radius_m * math.sin(a))
            for a in (2 * math.pi * i / ZONE_POINTS for i in range(ZONE_POINTS))]


def junction_entities(jmap: JunctionMap, lanes: list[LaneShape], zone_radius_m: float | None,
                      t_ns: int = 0) -> list[SceneEntity]:
    """The static scene: the network's lanes (as wide as they are), the junction's
    internal paths and stop lines, the control zone and the road-side unit."""
    approach_lanes = {lane for a in jmap.approaches for lane in a.lane_ids}
    entities = [
        _entity("lanes", t_ns, lines=[_strip(lane.shape, lane.width_m, LANE_COLOR)
                                      for lane in lanes if len(lane.shape) >= 2]),
        _entity("junction_paths", t_ns, lines=[_strip(m.shape, 0.15, PATH_COLOR, 0.02)
                                               for m in jmap.movements if len(m.shape) >= 2]),
        _entity("stop_lines", t_ns, lines=[
            _strip(stop_line(lane), 0.5, STOP_LINE_COLOR, 0.03)
            for lane in lanes if lane.lane_id in approach_lanes and len(lane.shape) >= 2]),
    ]
    center = (jmap.center_x_m, jmap.center_y_m)
    if zone_radius_m is not None:
        entities.append(_entity("control_zone", t_ns, lines=[_strip(
            zone_circle(center, zone_radius_m), ZONE_LINE_M, ZONE_COLOR, 0.05, loop=True)]))
    rsu_pose = Pose(position=Vector3(x=center[0], y=center[1], z=RSU_HEIGHT_M / 2),
                    orientation=_UP)
    label_pose = Pose(position=Vector3(x=center[0], y=center[1], z=RSU_HEIGHT_M + 1.5),
                      orientation=_UP)
    entities.append(_entity(
        "rsu", t_ns,
        cylinders=[CylinderPrimitive(pose=rsu_pose, size=Vector3(x=0.8, y=0.8, z=RSU_HEIGHT_M),
                                     bottom_scale=1.0, top_scale=1.0, color=RSU_COLOR)],
        texts=[TextPrimitive(pose=label_pose, billboard=True, font_size=LABEL_SIZE_M,
                             scale_invariant=False, color=RSU_COLOR,
                             text=f"RSU (ITC) {jmap.junction_id}")]))
    return entities


def vehicle_entity(vehicle_id: str, t_ns: int, front_xy: tuple[float, float],
                   heading_deg: float, length_m: float, color: Color, label: str,
                   metadata: dict[str, str]) -> SceneEntity:
    """A box of the vehicle's length, its back behind its front bumper (SUMO's position),
    turned to its heading, with its label above it."""
    yaw = yaw_of_heading(heading_deg)
    cx = front_xy[0] - math.cos(yaw) * length_m / 2
    cy = front_xy[1] - math.sin(yaw) * length_m / 2
    body = CubePrimitive(
        pose=Pose(position=Vector3(x=cx, y=cy, z=VEHICLE_HEIGHT_M / 2),
                  orientation=yaw_quaternion(yaw)),
        size=Vector3(x=length_m, y=VEHICLE_WIDTH_M, z=VEHICLE_HEIGHT_M), color=color)
    text = TextPrimitive(pose=Pose(position=Vector3(x=cx, y=cy, z=LABEL_HEIGHT_M),
                                   orientation=_UP),
                         billboard=True, font_size=LABEL_SIZE_M, scale_invariant=False,
                         color=LABEL_COLOR, text=label)
    return _entity(vehicle_id, t_ns, cubes=[body], texts=[text],
                   metadata=[KeyValuePair(key=k, value=v) for k, v in metadata.items()])


def arrow_entity(entity_id: str, t_ns: int, from_xy: tuple[float, float],
                 to_xy: tuple[float, float], color: Color,
                 metadata: dict[str, str]) -> SceneEntity | None:
    """An arrow from sender to receiver; None when they are closer than its head."""
    dx, dy = to_xy[0] - from_xy[0], to_xy[1] - from_xy[1]
    length = math.hypot(dx, dy)
    if length <= ARROW_HEAD_LENGTH_M:
        return None
    arrow = ArrowPrimitive(
        pose=Pose(position=Vector3(x=from_xy[0], y=from_xy[1], z=ARROW_HEIGHT_M),
                  orientation=yaw_quaternion(math.atan2(dy, dx))),
        shaft_length=length - ARROW_HEAD_LENGTH_M, shaft_diameter=ARROW_SHAFT_M,
        head_length=ARROW_HEAD_LENGTH_M, head_diameter=ARROW_HEAD_DIAMETER_M, color=color)
    return _entity(entity_id, t_ns, arrows=[arrow],
                   metadata=[KeyValuePair(key=k, value=v) for k, v in metadata.items()])
