"""The static map of the controlled junction (MAP-message-like).

This is what a road-side unit knows about its own junction before any vehicle
talks to it: approaches, lanes, movements and which movements conflict. It is
not ground truth about traffic, so controllers may use it freely. It is built
once from the SUMO network by `sim.sumo.network.read_junction_map` and handed to
the ITC (and, in the baselines, to vehicles) as plain data.
"""

from __future__ import annotations

import msgspec


class Movement(msgspec.Struct, frozen=True, kw_only=True):
    """One connection through the junction, from an inbound lane to an outbound lane."""

    index: int  # position of this movement in `JunctionMap.movements`
    tls_link_index: int  # index into the traffic light's state string (-1 when none)
    from_edge: str
    from_lane: str
    to_edge: str
    to_lane: str
    via_lane: str  # SUMO internal lane id of the first internal lane ("" when none)
    turn: str  # SUMO link direction: "s" straight, "l" left, "r" right, "t" U-turn, ...
    length_m: float  # length of the path inside the junction
    # Lowest speed limit of the path's internal lanes: SUMO slows a turning vehicle to
    # it before the stop line (0: not known, the approach's limit is assumed).
    speed_mps: float = 0.0
    foes: tuple[int, ...]  # indices of movements whose paths cross or merge with this one
    # Centre line of the path inside the junction, from the stop line on (network coords).
    shape: tuple[tuple[float, float], ...] = ()


class Approach(msgspec.Struct, frozen=True, kw_only=True):
    """An inbound edge of the junction."""

    edge_id: str
    lane_ids: tuple[str, ...]  # rightmost lane first (SUMO lane index order)
    length_m: float  # length of the inbound edge up to its stop line
    heading_deg: float  # direction of travel towards the junction, SUMO convention (0 = north)
    axis: str  # "NS" or "EW": which of the two signal groups the approach belongs to
    speed_mps: float = 0.0  # the highest speed limit of its lanes (0: not known)


class MapLane(msgspec.Struct, frozen=True, kw_only=True):
    """The geometry of one lane into or out of the junction (a MAP message's lane)."""

    lane_id: str
    shape: tuple[tuple[float, float], ...]  # centre line, network coordinates, m
    width_m: float


class JunctionMap(msgspec.Struct, frozen=True, kw_only=True):
    """Everything static about the controlled junction."""

    junction_id: str
    tls_id: str  # id of the traffic light program at the junction ("" when none)
    center_x_m: float
    center_y_m: float
    approaches: tuple[Approach, ...]
    movements: tuple[Movement, ...]
    outbound_edges: tuple[str, ...]
    # The lanes of its approaches and exits, with their shapes (empty in maps made before
    # they were recorded): where a vehicle can be (itc.misbehaviour's off-the-map check).
    lanes: tuple[MapLane, ...] = ()

    def approach_of_lane(self, lane_id: str) -> Approach | None:
        for approach in self.approaches:
            if lane_id in approach.lane_ids:
                return approach
        return None

    @property
    def inbound_lane_count(self) -> int:
        return sum(len(a.lane_ids) for a in self.approaches)
