"""The road network: build the four-legged test junction, read any junction's map.

Ids of the generated network (all fixed, so tests and configs can name them):

- junction (centre node, type ``traffic_light``): ``IntersectionConfig.junction_id``,
  default ``"C"``, at (0, 0); its traffic light program has the same id;
- leg end nodes ``"N"``, ``"E"``, ``"S"``, ``"W"`` at ``leg_length_m`` from the centre;
- inbound edges ``"N_in"``, ``"E_in"``, ``"S_in"``, ``"W_in"`` (towards the centre) and
  outbound edges ``"N_out"``, ... (away from it), so ``"N_in"`` carries southbound
  traffic coming from the north;
- lanes ``"<edge>_<i>"``, i = 0 the rightmost (SUMO's convention).

SUMO's geometry cuts the junction area out of the legs, so an edge is somewhat
shorter than ``leg_length_m`` (by the junction's half size, about 10 m with two
lanes); `Approach.length_m` is the real distance to the stop line.
"""

from __future__ import annotations

import math
import re
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import msgspec
import sumolib

from comms.junction_map import Approach, JunctionMap, MapLane, Movement
from comms.quantities import Positive
from logs.records import LaneShape

NET_FILE_NAME = "intersection.net.xml"
LEGS: tuple[str, ...] = ("N", "E", "S", "W")
# Unit vector from the centre to each leg's end node (x east, y north).
_LEG_DIRECTIONS: dict[str, tuple[int, int]] = {"N": (0, 1), "E": (1, 0), "S": (0, -1), "W": (-1, 0)}
# Leg reached by going straight, turning left or right from each leg (right-hand traffic).
_STRAIGHT = {"N": "S", "E": "W", "S": "N", "W": "E"}
_LEFT = {"N": "E", "E": "S", "S": "W", "W": "N"}
_RIGHT = {"N": "W", "E": "N", "S": "E", "W": "S"}
# Junction types whose internal conflicts SUMO knows and checks (docs/design.md section 7).
ACCEPTED_JUNCTION_TYPES: tuple[str, ...] = ("traffic_light", "priority")
# The vehicle class whose lanes and connections make up the map; EVs use the same lanes.
MAP_VCLASS = "passenger"


LaneCount = Annotated[int, msgspec.Meta(ge=1, le=4)]


class ScenarioError(Exception):
    """A network cannot be built or does not fit the controlled-junction model."""


def inbound_edge_id(leg: str) -> str:
    return f"{leg}_in"


def outbound_edge_id(leg: str) -> str:
    return f"{leg}_out"


class IntersectionConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Geometry of the generated four-legged junction."""

    leg_length_m: Positive = 300.0  # m, centre to leg end: longer than the control zone
    lanes_per_approach: LaneCount = 2  # lanes each way on every leg, as in the paper's figure
    speed_limit_mps: Positive = 13.89  # m/s, 50 km/h urban limit
    junction_id: str = "C"  # id of the centre node and of its traffic light

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[A-Za-z0-9]+", self.junction_id) or self.junction_id in LEGS:
            raise ValueError(
                f"junction_id must be alphanumeric and not one of {', '.join(LEGS)}, "
                f"got {self.junction_id!r}"
            )


# --- building -------------------------------------------------------------------------------


def _nodes_xml(cfg: IntersectionConfig) -> str:
    lines = [f'    <node id="{cfg.junction_id}" x="0.00" y="0.00" type="traffic_light"/>']
    for leg in LEGS:
        dx, dy = _LEG_DIRECTIONS[leg]
        x, y = dx * cfg.leg_length_m, dy * cfg.leg_length_m
        lines.append(f'    <node id="{leg}" x="{x:.2f}" y="{y:.2f}" type="priority"/>')
    return "<nodes>\n" + "\n".join(lines) + "\n</nodes>\n"


def _edges_xml(cfg: IntersectionConfig) -> str:
    common = f'numLanes="{cfg.lanes_per_approach}" speed="{cfg.speed_limit_mps:.2f}"'
    lines = []
    for leg in LEGS:
        c = cfg.junction_id
        lines.append(f'    <edge id="{inbound_edge_id(leg)}" from="{leg}" to="{c}" {common}/>')
        lines.append(f'    <edge id="{outbound_edge_id(leg)}" from="{c}" to="{leg}" {common}/>')
    return "<edges>\n" + "\n".join(lines) + "\n</edges>\n"


def _lane_connections(leg: str, n_lanes: int) -> list[tuple[str, int, int]]:
    """(target leg, from lane, to lane) of one approach.

    Straight from every lane into the same lane; right from the rightmost lane
    into the rightmost lane; left from the leftmost lane into the leftmost lane.
    """
    conns = [(_RIGHT[leg], 0, 0)]
    conns += [(_STRAIGHT[leg], i, i) for i in range(n_lanes)]
    conns.append((_LEFT[leg], n_lanes - 1, n_lanes - 1))
    return conns


def _connections_xml(cfg: IntersectionConfig) -> str:
    lines = []
    for leg in LEGS:
        for target, from_lane, to_lane in _lane_connections(leg, cfg.lanes_per_approach):
            lines.append(
                f'    <connection from="{inbound_edge_id(leg)}" to="{outbound_edge_id(target)}" '
                f'fromLane="{from_lane}" toLane="{to_lane}"/>'
            )
    return "<connections>\n" + "\n".join(lines) + "\n</connections>\n"


def _netconvert_command(out_name: str) -> list[str]:
    return [
        "--node-files", "intersection.nod.xml",
        "--edge-files", "intersection.edg.xml",
        "--connection-files", "intersection.con.xml",
        "--output-file", out_name,
        "--no-turnarounds", "true",
        "--no-internal-links", "false",  # internal lanes: SUMO checks junction collisions on them
        "--offset.disable-normalization", "true",  # keep the centre at (0, 0)
        "--xml-validation", "never",  # no schema lookups (SUMO_HOME may be unset)
    ]  # fmt: skip


def _error_line(stderr: str) -> str:
    """netconvert's last "Error:" line (its very last line is only "Quitting (on error).")."""
    lines = [line.strip() for line in stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("Error")]
    if errors:
        return errors[-1]
    return lines[-1] if lines else "(no output)"


def _run_netconvert(out_dir: Path, args: list[str]) -> None:
    try:
        # cwd=out_dir: the file names netconvert records in its header stay relative.
        result = subprocess.run([sumolib.checkBinary("netconvert"), *args], cwd=out_dir,
                                capture_output=True, text=True, check=False)
    except FileNotFoundError as exc:
        raise ScenarioError(
            f"netconvert not found ({exc}); install the eclipse-sumo package"
        ) from exc
    if result.returncode != 0:
        raise ScenarioError(
            f"netconvert failed (exit {result.returncode}): {_error_line(result.stderr)}"
        )


def _strip_timestamp(net_path: Path) -> None:
    """Drop the generation time from netconvert's header so equal inputs give equal bytes."""
    text = net_path.read_text(encoding="utf-8")
    text = re.sub(r"<!-- generated on \S+ by", "<!-- generated by", text, count=1)
    net_path.write_text(text, encoding="utf-8")


def build_intersection(cfg: IntersectionConfig, out_dir: Path) -> Path:
    """Write the plain XML of the junction into `out_dir` and run netconvert on it.

    Returns the path of ``out_dir/intersection.net.xml``; equal configs give equal bytes.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "intersection.nod.xml").write_text(_nodes_xml(cfg), encoding="utf-8")
    (out_dir / "intersection.edg.xml").write_text(_edges_xml(cfg), encoding="utf-8")
    (out_dir / "intersection.con.xml").write_text(_connections_xml(cfg), encoding="utf-8")
    _run_netconvert(out_dir, _netconvert_command(NET_FILE_NAME))
    net_path = out_dir / NET_FILE_NAME
    _strip_timestamp(net_path)
    return net_path


def install_traffic_light(net_path: Path, junction_id: str, out_path: Path) -> Path:
    """A copy of the network with a traffic light (netconvert's default program) at the
    junction, written to out_path; the original is left as it is."""
    _run_netconvert(out_path.parent, [
        "--sumo-net-file", str(Path(net_path).resolve()), "--tls.set", junction_id,
        "--output-file", out_path.name, "--xml-validation", "never"])
    _strip_timestamp(out_path)
    return out_path


# --- reading --------------------------------------------------------------------------------


def _load_net(net_path: Path) -> sumolib.net.Net:
    net_path = Path(net_path)
    if not net_path.is_file():
        raise ScenarioError(f"network file not found: {net_path}")
    try:
        # Internal lanes are needed for the length of each path through the junction.
        return sumolib.net.readNet(str(net_path), withInternal=True)
    except Exception as exc:  # sumolib raises whatever its XML parser raises
        raise ScenarioError(f"cannot read network file {net_path}: {exc}") from exc


def _get_junction(net: sumolib.net.Net, junction_id: str) -> sumolib.net.node.Node:
    if not net.hasNode(junction_id):
        ids = sorted(n.getID() for n in net.getNodes())
        sample = ", ".join(ids[:8]) + (", ..." if len(ids) > 8 else "")
        raise ScenarioError(
            f"junction {junction_id!r} not in the network; pick one of: {sample} (--junction ID)"
        )
    node = net.getNode(junction_id)
    if node.getType() not in ACCEPTED_JUNCTION_TYPES:
        raise ScenarioError(
            f"junction {junction_id!r} is of type {node.getType()!r}; accepted types: "
            f"{', '.join(ACCEPTED_JUNCTION_TYPES)} (set the node type in netconvert)"
        )
    return node


def _heading_deg(shape: list[tuple[float, float]]) -> float:
    """Direction of the last shape segment, SUMO convention: 0 = north, clockwise."""
    (x0, y0), (x1, y1) = shape[-2][:2], shape[-1][:2]
    return math.degrees(math.atan2(x1 - x0, y1 - y0)) % 360.0


def _axis(heading_deg: float) -> str:
    rad = math.radians(heading_deg)
    return "NS" if abs(math.cos(rad)) >= abs(math.sin(rad)) else "EW"


def _map_lanes(edge: sumolib.net.edge.Edge) -> list[sumolib.net.lane.Lane]:
    """Lanes of an edge that vehicles of the map's class may use, rightmost first."""
    return [lane for lane in edge.getLanes() if lane.allows(MAP_VCLASS)]


def _approach(edge: sumolib.net.edge.Edge) -> Approach:
    lanes = _map_lanes(edge)
    heading = _heading_deg(lanes[0].getShape())
    return Approach(
        edge_id=edge.getID(),
        lane_ids=tuple(lane.getID() for lane in lanes),
        length_m=round(edge.getLength(), 3),
        heading_deg=round(heading, 3),
        axis=_axis(heading),
        speed_mps=max(lane.getSpeed() for lane in lanes),
    )


def _inbound_edges(node: sumolib.net.node.Node) -> list[sumolib.net.edge.Edge]:
    # Ordinary edges only: with internal lanes loaded, the node also lists ":C_..." edges.
    return [e for e in node.getIncoming() if e.getFunction() == "" and _map_lanes(e)]


def _internal_lanes(net: sumolib.net.Net, via_lane_id: str) -> Iterator[sumolib.net.lane.Lane]:
    """The chain of internal lanes starting at `via_lane_id` (none for ""), in order."""
    lane_id, hops = via_lane_id, 0
    while lane_id and hops < 16:  # a chain is 1-3 lanes long; the bound guards odd files
        lane = net.getLane(lane_id)
        yield lane
        outgoing = lane.getOutgoing()
        lane_id = outgoing[0].getViaLaneID() if outgoing else ""
        hops += 1


def _internal_length_m(net: sumolib.net.Net, via_lane_id: str) -> float:
    """Length of the chain of internal lanes starting at `via_lane_id`."""
    return sum(lane.getLength() for lane in _internal_lanes(net, via_lane_id))


def _internal_speed_mps(net: sumolib.net.Net, via_lane_id: str) -> float:
    """Lowest speed limit on the chain of internal lanes starting at `via_lane_id` (0: none)."""
    speeds = [lane.getSpeed() for lane in _internal_lanes(net, via_lane_id)]
    return round(min(speeds), 3) if speeds else 0.0


def _internal_shape(net: sumolib.net.Net, via_lane_id: str) -> tuple[tuple[float, float], ...]:
    """Centre line of the chain of internal lanes starting at `via_lane_id`."""
    points: list[tuple[float, float]] = []
    for lane in _internal_lanes(net, via_lane_id):
        for x, y in lane.getShape():
            point = (round(x, 3), round(y, 3))
            if not points or points[-1] != point:
                points.append(point)
    return tuple(points)


def _connections(
    approaches: list[sumolib.net.edge.Edge],
) -> list[sumolib.net.connection.Connection]:
    conns = []
    for edge in approaches:
        for lane in _map_lanes(edge):
            conns += [c for c in lane.getOutgoing() if c.allows(MAP_VCLASS)]
    return conns


def _movements(
    net: sumolib.net.Net, node: sumolib.net.node.Node, approaches: list[sumolib.net.edge.Edge]
) -> tuple[Movement, ...]:
    """Every connection from an inbound lane, in SUMO's junction link order, with foes."""
    keyed = [(node.getLinkIndex(c), c) for c in _connections(approaches)]
    keyed.sort(key=lambda kc: (kc[0], kc[1].getFromLane().getID(), kc[1].getToLane().getID()))
    link_indices = [k for k, _ in keyed]
    movements = []
    for i, (link_i, conn) in enumerate(keyed):
        movements.append(
            Movement(
                index=i,
                tls_link_index=conn.getTLLinkIndex() if conn.getTLSID() else -1,
                from_edge=conn.getFrom().getID(),
                from_lane=conn.getFromLane().getID(),
                to_edge=conn.getTo().getID(),
                to_lane=conn.getToLane().getID(),
                via_lane=conn.getViaLaneID() or "",
                turn=conn.getDirection(),
                length_m=round(_internal_length_m(net, conn.getViaLaneID() or ""), 3),
                speed_mps=_internal_speed_mps(net, conn.getViaLaneID() or ""),
                foes=_foes_of(node, link_i, link_indices),
                shape=_internal_shape(net, conn.getViaLaneID() or ""),
            )
        )
    return tuple(movements)


def _foes_of(node: sumolib.net.node.Node, link_i: int, link_indices: list[int]) -> tuple[int, ...]:
    """Movement indices in conflict with junction link `link_i`.

    SUMO's request "foes" bits cover crossing and merging paths; they are
    symmetric in the networks we checked, and or-ing both directions keeps the
    map symmetric even if a hand-edited file is not.
    """
    if link_i < 0:
        return ()
    return tuple(
        j
        for j, link_j in enumerate(link_indices)
        if link_j >= 0
        and link_j != link_i
        and (node.areFoes(link_i, link_j) or node.areFoes(link_j, link_i))
    )


def _in_link_order(
    edges: list[sumolib.net.edge.Edge], movements: tuple[Movement, ...]
) -> list[sumolib.net.edge.Edge]:
    """Edges ordered like their movements: SUMO's link order, clockwise from north here."""
    first_movement: dict[str, int] = {}
    for m in movements:
        first_movement.setdefault(m.from_edge, m.index)
    return sorted(edges, key=lambda e: first_movement.get(e.getID(), len(movements)))


def lane_shapes(net_path: Path) -> list[LaneShape]:
    """Every lane of the network but the internal ones, for a log's picture of the scene."""
    net = _load_net(net_path)
    out = []
    for edge in net.getEdges(withInternal=False):
        for lane in edge.getLanes():
            out.append(LaneShape(
                lane_id=lane.getID(), edge_id=edge.getID(),
                shape=[(round(x, 3), round(y, 3)) for x, y, *_ in lane.getShape()],
                width_m=lane.getWidth(), speed_mps=lane.getSpeed()))
    return out


def read_junction_map(net_path: Path, junction_id: str) -> JunctionMap:
    """The static map of junction `junction_id` in the SUMO network `net_path`."""
    net = _load_net(net_path)
    node = _get_junction(net, junction_id)
    inbound = _inbound_edges(node)
    if not 2 <= len(inbound) <= 4:
        raise ScenarioError(
            f"junction {junction_id!r} has {len(inbound)} inbound approaches; "
            "2 to 4 are supported (choose another --junction)"
        )
    movements = _movements(net, node, inbound)
    if not movements:
        raise ScenarioError(
            f"junction {junction_id!r} has no movements from its inbound lanes for "
            f"vClass {MAP_VCLASS}; add connections in netconvert"
        )
    inbound = _in_link_order(inbound, movements)
    x, y = node.getCoord()
    outbound = [e.getID() for e in node.getOutgoing() if e.getFunction() == ""]
    exits = [e for e in node.getOutgoing() if e.getFunction() == ""]
    return JunctionMap(
        junction_id=junction_id,
        tls_id=node.getTLSID() or "",
        center_x_m=x,
        center_y_m=y,
        approaches=tuple(_approach(e) for e in inbound),
        movements=movements,
        outbound_edges=tuple(outbound),
        lanes=tuple(_map_lane(lane) for edge in (*inbound, *exits) for lane in _map_lanes(edge)),
    )


def _map_lane(lane: sumolib.net.lane.Lane) -> MapLane:
    return MapLane(lane_id=lane.getID(), width_m=lane.getWidth(),
                   shape=tuple((round(x, 3), round(y, 3)) for x, y, *_ in lane.getShape()))
