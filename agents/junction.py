"""What a vehicle knows of the junction before it gets there: its map, as tables.

Static map data (the MAP message a road-side unit would broadcast, here handed to the
vehicle hosts at the start), never traffic: per (inbound edge, outbound edge) the turn
and the speed limit of the path through the junction; the lanes each movement starts
from; each movement's index in the signal head's link-state string; the approaches'
speed limits.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from comms.junction_map import JunctionMap

# How a vehicle crosses the junction: by a physical light that it sees (SUMO makes it
# obey the signal head), by a reservation from the ITC (an unsignalled junction: no
# valid slot, no crossing), or by the virtual light it hears over the radio (vtl-pic).
Crossing = Literal["light", "reservation", "virtual-light"]


@dataclass(frozen=True)
class JunctionKnowledge:
    turns: dict[tuple[str, str], str] = field(default_factory=dict)
    # The lowest speed limit of a movement's path (0: not known, the approach's).
    line_speeds: dict[tuple[str, str], float] = field(default_factory=dict)
    turn_lanes: frozenset[tuple[str, str]] | None = None  # None: every lane leads anywhere
    links: dict[tuple[str, str], int] = field(default_factory=dict)  # (lane, out edge)
    edge_links: dict[tuple[str, str], int] = field(default_factory=dict)  # (edge, out edge)
    lane_speeds_mps: dict[str, float] = field(default_factory=dict)  # approach lanes
    tls_id: str = ""

    @classmethod
    def from_map(cls, jmap: JunctionMap) -> JunctionKnowledge:
        movements = jmap.movements
        edge_links: dict[tuple[str, str], int] = {}
        for m in movements:
            if m.tls_link_index >= 0:
                edge_links.setdefault((m.from_edge, m.to_edge), m.tls_link_index)
        return cls(
            turns={(m.from_edge, m.to_edge): m.turn for m in movements},
            line_speeds={(m.from_edge, m.to_edge): m.speed_mps for m in movements},
            turn_lanes=frozenset((m.from_lane, m.to_edge) for m in movements),
            links={(m.from_lane, m.to_edge): m.tls_link_index for m in movements
                   if m.tls_link_index >= 0},
            edge_links=edge_links,
            lane_speeds_mps={lane: a.speed_mps for a in jmap.approaches for lane in a.lane_ids
                             if a.speed_mps > 0},
            tls_id=jmap.tls_id,
        )

    def link_of(self, lane_id: str, next_edge: str) -> int | None:
        """The signal link of the movement ahead: from this lane, or (a lane it has still
        to leave for its turn) from its edge; None when the map has none."""
        link = self.links.get((lane_id, next_edge))
        if link is None:
            link = self.edge_links.get((lane_id.rsplit("_", 1)[0], next_edge))
        return link
