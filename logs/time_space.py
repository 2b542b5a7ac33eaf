"""The data of a run's time-space diagrams, one per approach, from its records.

- trajectories: each vehicle's distance to the stop line (GroundTruth.dist_to_stop_m)
  against time while on its approach, and past the line as a negative distance: minus
  the distance it has driven since (speed x step, SUMO's Euler update), up to
  PAST_LINE_SHOWN_M;
- slots: where the controller granted them (vtl-ev's Reservation frames, /v2x/tx): each
  member's own time at the stop line, arrive_t + its place x headway, at distance 0;
  the last revision sent to a vehicle is its final slot;
- fail-safe stops: the vehicles' "failsafe" agent logs (/agents/log), where they stopped;
- the light: each approach movement's link state (/sim/light, one character per
  tls_link_index of /map/junction's movements) over time, as bands.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import msgspec

from comms.frames import Reservation
from comms.junction_map import JunctionMap
from comms.units import NS_PER_S
from logs import records as r
from logs.reservation_book import grants

PAST_LINE_SHOWN_M = 50.0  # how far past the stop line a trajectory goes on
FAILSAFE_TOPIC = "failsafe"  # agents.vehicle's AgentLog topic of a fail-safe stop


@dataclass
class Trajectory:
    vehicle_id: str
    approach: str  # the inbound edge it came on
    is_ev: bool
    t_s: list[float] = field(default_factory=list)
    dist_m: list[float] = field(default_factory=list)  # negative past the stop line


@dataclass(frozen=True)
class Slot:
    vehicle_id: str
    approach: str
    t_s: float  # its own time at the stop line
    revision: int
    platoon_id: str
    is_ev: bool
    final: bool  # the newest revision sent to the vehicle


@dataclass(frozen=True)
class FailsafeStop:
    vehicle_id: str
    approach: str
    t_s: float
    dist_m: float


@dataclass(frozen=True)
class SignalBand:
    """One movement's link state from start_s to end_s."""

    approach: str
    link_index: int
    movement: str  # e.g. "N_in_0 s": its lane and turn
    state: str  # SUMO's link state character (G, g, y, r, ...)
    start_s: float
    end_s: float


@dataclass
class TimeSpaceData:
    approaches: list[str]  # inbound edges, the map's order
    trajectories: list[Trajectory]
    slots: list[Slot]
    stops: list[FailsafeStop]
    bands: list[SignalBand]
    end_s: float
    zone_radius_m: float | None
    controller: str


@dataclass
class _Track:
    trajectory: Trajectory | None = None  # None until it is seen on an approach
    last_dist_m: float = 0.0
    past_m: float | None = None  # driven past the stop line
    done: bool = False


class TimeSpace:
    """A records sink, like logs.metrics.Metrics; `data()` gives the diagrams' data."""

    def __init__(self) -> None:
        self.setup: r.RunSetup | None = None
        self.jmap: JunctionMap | None = None
        self._tracks: dict[str, _Track] = {}
        self._evs: set[str] = set()
        self._slots: list[tuple[str, int, int, str]] = []  # vehicle, slot ns, rev, platoon
        self._stops: list[FailsafeStop] = []
        self._light: tuple[str, float] | None = None  # the state shown and since when
        self._bands: list[SignalBand] = []
        self._end_s = 0.0

    def __call__(self, topic: str, record: msgspec.Struct, t_ns: int) -> None:
        t_s = t_ns / NS_PER_S
        if isinstance(record, r.RunSetup):
            self.setup = record
        elif isinstance(record, r.JunctionRecord):
            self.jmap = record.junction
        elif isinstance(record, r.Departed):
            self._evs.update(s.vehicle_id for s in record.vehicles if s.station_type == "ev")
        elif isinstance(record, r.GroundTruth):
            self._on_truth(record, t_s)
        elif isinstance(record, r.Transmitted):
            for frame in record.frames:
                if isinstance(frame, Reservation):
                    self._slots += [(g.vehicle_id, g.slot_t_ns, g.revision, g.platoon_id)
                                    for g in grants(frame)]
        elif isinstance(record, r.AgentLogs):
            for log in record.logs:
                if log.topic == FAILSAFE_TOPIC:
                    self._on_failsafe(log.agent_id, log.data, t_s)
        elif isinstance(record, r.LightState):
            self._on_light(record, t_s)

    def _step_s(self) -> float:
        return self.setup.step_ns / NS_PER_S if self.setup is not None else 0.1

    def _on_truth(self, rec: r.GroundTruth, t_s: float) -> None:
        self._end_s = t_s
        step_s = self._step_s()
        for i, vid in enumerate(rec.ids):
            track = self._tracks.setdefault(vid, _Track())
            if track.done:
                continue
            dist = rec.dist_to_stop_m[i]
            if dist >= 0:
                if track.trajectory is None:
                    track.trajectory = Trajectory(vid, self._approach(rec.lane_id[i]),
                                                  vid in self._evs)
                track.last_dist_m = dist
                track.trajectory.t_s.append(t_s)
                track.trajectory.dist_m.append(dist)
                continue
            if track.trajectory is None:
                continue  # not yet on an approach (a user's network: upstream of it)
            driven = rec.speed_mps[i] * step_s
            track.past_m = (driven - track.last_dist_m if track.past_m is None
                            else track.past_m + driven)
            if track.past_m > PAST_LINE_SHOWN_M:
                track.done = True
                continue
            track.trajectory.t_s.append(t_s)
            track.trajectory.dist_m.append(-track.past_m)

    def _approach(self, lane_id: str) -> str:
        approach = self.jmap.approach_of_lane(lane_id) if self.jmap is not None else None
        return approach.edge_id if approach is not None else lane_id.rsplit("_", 1)[0]

    def _on_failsafe(self, vehicle_id: str, data: dict, t_s: float) -> None:
        track = self._tracks.get(vehicle_id)
        if track is None or track.trajectory is None:
            return
        dist = data.get("dist_m")
        self._stops.append(FailsafeStop(
            vehicle_id, track.trajectory.approach, t_s,
            float(dist) if isinstance(dist, int | float) else track.last_dist_m))

    def _on_light(self, rec: r.LightState, t_s: float) -> None:
        if self.jmap is not None and rec.tls_id != self.jmap.tls_id:
            return
        self._close_bands(t_s)
        self._light = (rec.state, t_s)

    def _close_bands(self, end_s: float) -> None:
        if self._light is None or self.jmap is None:
            return
        state, start_s = self._light
        for m in self.jmap.movements:
            if 0 <= m.tls_link_index < len(state) and end_s > start_s:
                self._bands.append(SignalBand(m.from_edge, m.tls_link_index,
                                              f"{m.from_lane} {m.turn}",
                                              state[m.tls_link_index], start_s, end_s))

    def data(self) -> TimeSpaceData:
        """The diagrams' data of the records so far (the light's last state up to the
        last step)."""
        self._close_bands(self._end_s)
        self._light = (self._light[0], self._end_s) if self._light is not None else None
        trajectories = [t.trajectory for t in self._tracks.values() if t.trajectory is not None]
        approach_of = {t.vehicle_id: t.approach for t in trajectories}
        final: dict[str, int] = {}
        for vid, _, rev, _ in self._slots:
            final[vid] = max(rev, final.get(vid, rev))
        slots = sorted({Slot(vid, approach_of[vid], slot_ns / NS_PER_S, rev, platoon,
                             vid in self._evs, rev == final[vid])
                        for vid, slot_ns, rev, platoon in self._slots if vid in approach_of},
                       key=lambda s: (s.t_s, s.vehicle_id, s.revision))
        approaches = ([a.edge_id for a in self.jmap.approaches] if self.jmap is not None
                      else sorted(set(approach_of.values())))
        return TimeSpaceData(
            approaches=approaches, trajectories=trajectories, slots=slots,
            stops=list(self._stops), bands=list(self._bands), end_s=self._end_s,
            zone_radius_m=self.setup.zone_radius_m if self.setup is not None else None,
            controller=self.setup.controller if self.setup is not None else "")
