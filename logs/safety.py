"""Safety measures of a run, from SUMO's ground truth alone (never from what agents were
told), computed from the recorded records like logs.metrics.Metrics: the same sink is fed
live and from the file, in file order, so the two give the same figures.

Definitions (docs/metrics.md, "Safety (from ground truth)"):

- hard braking: an episode is a run of consecutive steps in which one vehicle's
  acceleration (GroundTruth.accel_mps2: SUMO's, over the step that ends at the record's
  time) is below -`hard_brake_mps2` (HARD_BRAKE_MPS2, 4.0 m/s^2, by default). Each episode
  counts once, in the segment of its first step; `max_decel_mps2` is the strongest
  deceleration in any episode.
- crossing: a vehicle on an approach (dist_to_stop_m >= 0) in one step and, in the next,
  off the approaches (dist_to_stop_m == -1) on an internal lane (":...") has crossed its
  stop line. Its movement: the one from its last approach lane to the edge its route
  (Spawn.route) takes after that lane's edge (any movement between those two edges when
  the lane does not lead there). Its position along the movement's path is
  -dist_to_stop_m before the line, inside the junction the arc length of the projection of
  (x_m, y_m) onto the path's centre line (Movement.shape), and on the exit edge the path's
  length plus lane_pos_m. Times between steps are interpolated linearly in that position:
  SUMO's (Euler) update moves a vehicle at one speed through a step, so this is exact up
  to the geometry (the projection agrees with SUMO's lane position to 2 mm).
- crossing on red (on yellow): the signal head shows 'r' or 'u' ('y') on the movement's
  tls_link_index in the newest /sim/light state of the junction's light recorded before
  the step's ground truth: the state SUMO showed during the step. Before any is recorded
  it is unknown and not counted; null when the run records none.
- crossing without a valid slot (reservations, vtl-ev): the vehicle's reservation is the
  Reservation of the highest revision delivered to it (a /v2x/delivered copy, its content
  from the /v2x/tx frame of that sender and seq) while still valid; it holds it at its
  crossing time t if valid_until_ns >= t. Without one it crosses without a slot; with one,
  outside its window when t is before its own time (arrive_t_ns + its place in `dest` x
  headway_ns) or more than late_tolerance_ns after it (`max_window_miss_s`: by how much at
  most). Null when the run sent no Reservation frame.
- post-encroachment time (PET): for each pair of conflicting movements {i, j} with a zone on
  both paths (ConflictZone(i, j) on i's path, ConflictZone(j, i) on j's), a vehicle on i
  occupies its zone from when its front (SUMO's position) reaches from_m until its rear
  (front - Spawn.length_m) passes to_m, and likewise on j; entry and exit are interpolated
  between steps. The PET of two vehicles is the time from the first one leaving its zone to
  the second one entering its own. Each vehicle entering is paired with the foe that left
  last before it (of all earlier foes, the smallest PET). Occupancies that overlap in time
  are conflicts of PET 0, counted in `conflict_overlaps` once per pair, at the time the
  overlap began. The speeds beside a PET are the first one's leaving and the second one's
  entering (an overlap's: both entering). A vehicle that changes to the parallel internal
  lane of another movement to the same exit (SUMO lets a straight one) leaves the zones of
  its path then and is in those of the new one it has reached. One that leaves the log
  inside a zone (arrived, teleported) never leaves it: it overlaps the foes that leave
  while it is there, and no PET is measured from it.

Events belong to the segment of their time: an episode's first step, a crossing's time,
an encounter's second entry (an overlap's start).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np
import numpy.typing as npt

from comms.frames import Reservation
from comms.junction_map import JunctionMap, Movement
from comms.units import NS_PER_S, s_to_ns
from logs import records as r

# Hard braking, m/s^2, about 0.4 g. Studies of real driving put the threshold between
# 0.25 and 0.6 g (Botzer et al. 2019, Accid. Anal. Prev. 132:105267, compare that range);
# Japanese ones between 1.96 and 3.92 m/s^2 (0.2-0.4 g, Naito et al. 2009). 4.0 is above
# AASHTO's 3.4 m/s^2 comfortable deceleration (stopping sight distance) and just below the
# 4.5 m/s^2 `decel` of SUMO's passenger car and this project's vehicle types, the hardest
# SUMO's car-following model brakes in normal driving: beyond 4.0 a vehicle brakes about
# as hard as its driver model ever chooses to (or harder: an emergency).
HARD_BRAKE_MPS2 = 4.0
RED_LINK_STATES = frozenset("ru")  # SUMO's red and red-yellow: both mean stop
YELLOW_LINK_STATES = frozenset("y")
_INTERNAL_LANE_PREFIX = ":"
_EXIT, _ENTRY = 0, 1  # at the same time a zone is left before it is entered: no overlap

SUMMARY_KEYS = (  # of the run's dict and each segment's (the run's has pet_by_zone too)
    "hard_brakes", "max_decel_mps2", "min_pet_s", "min_pet_t_s", "min_pet_vehicles",
    "min_pet_movements", "min_pet_speeds_mps", "conflict_overlaps", "crossings",
    "crossings_on_red", "crossings_on_yellow", "crossings_without_slot",
    "crossings_outside_window", "max_window_miss_s",
)

Pair = tuple[int, int]  # two conflicting movements, the lower index first


@dataclass
class BrakeEpisode:
    vehicle_id: str
    start_ns: int  # the time of its first step
    peak_decel_mps2: float


@dataclass(frozen=True)
class Crossing:
    """A vehicle passing its stop line."""

    vehicle_id: str
    t_ns: float  # interpolated between the steps before and after
    movement: int | None  # None: no movement of the map leads where its route goes
    link_state: str | None  # the light on its link then (None: unknown)
    slot: str  # SLOT_NONE, SLOT_OUTSIDE or SLOT_WITHIN (meaningful only with reservations)
    window_miss_s: float | None = None  # before (< 0) or after (> 0) its window; None: no slot
    # Of its reservation, when it held one (logs.arrivals): its own time at the line, its
    # place in the platoon (0: the leader), the line speed the slot counted on; and its
    # speed just past the line (SUMO's, of the step it crossed in).
    own_ns: int | None = None
    place: int | None = None
    min_line_speed_mps: float | None = None
    speed_mps: float = 0.0


@dataclass(frozen=True)
class Encounter:
    """Two vehicles on conflicting movements through their zones: the PET between them."""

    movements: Pair
    pet_s: float  # 0 for an overlap
    t_ns: float  # the second vehicle's entry (an overlap: when it began)
    vehicles: tuple[str, str]  # the first one through, the second
    # A PET's: the first one's speed leaving its zone, the second one's entering its own;
    # an overlap's: each one's entering.
    speeds_mps: tuple[float, float]
    overlap: bool


# -- the paths through the junction ---------------------------------------------------------
_FAR_M = 1e12  # where the padding segments lie: never the nearest


class PathProjector:
    """Arc length along each movement's centre line of the nearest point to a position,
    for many vehicles at once (the movements' segments padded into one array)."""

    def __init__(self, shapes: Sequence[Sequence[tuple[float, float]]]) -> None:
        clean = [_distinct_points(s) for s in shapes]
        n_seg = max([len(c) - 1 for c in clean] + [1])
        self.start_m = np.full((len(clean), n_seg, 2), _FAR_M)
        self.step_m = np.zeros((len(clean), n_seg, 2))
        self.has_shape = np.array([len(c) >= 2 for c in clean], dtype=bool)
        for m, points in enumerate(clean):
            if len(points) >= 2:
                xy = np.asarray(points, dtype=float)
                self.start_m[m, :len(xy) - 1] = xy[:-1]
                self.step_m[m, :len(xy) - 1] = np.diff(xy, axis=0)
        self.seg_len_m = np.hypot(self.step_m[..., 0], self.step_m[..., 1])
        self.seg_start_s_m = np.cumsum(self.seg_len_m, axis=1) - self.seg_len_m
        self.length_m = self.seg_len_m.sum(axis=1)
        self._inv_len2 = 1.0 / np.where(self.seg_len_m > 0, self.seg_len_m ** 2, 1.0)

    def project(self, movements: npt.NDArray[np.int64], xy_m: npt.NDArray[np.float64],
                ) -> npt.NDArray[np.float64]:
        """s (m from the stop line) of each position xy_m[k] on movement movements[k]'s
        path (each movement must have a shape)."""
        step = self.step_m[movements]
        rel = xy_m[:, None, :] - self.start_m[movements]
        frac = np.clip((rel * step).sum(axis=2) * self._inv_len2[movements], 0.0, 1.0)
        gap = rel - frac[..., None] * step
        nearest = (gap * gap).sum(axis=2).argmin(axis=1)
        rows = np.arange(len(movements))
        return (self.seg_start_s_m[movements, nearest]
                + frac[rows, nearest] * self.seg_len_m[movements, nearest])


def _distinct_points(shape: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """The polyline without repeated points (zero-length segments)."""
    out: list[tuple[float, float]] = []
    for point in shape:
        if not out or point != out[-1]:
            out.append(point)
    return out


def _time_at(t0_ns: float, s0_m: float, t1_ns: float, s1_m: float, at_m: float) -> float:
    """When a vehicle moving at one speed from s0 (t0) to s1 (t1) is at `at_m`."""
    if s1_m <= s0_m:
        return t1_ns
    frac = min(max((at_m - s0_m) / (s1_m - s0_m), 0.0), 1.0)
    return t0_ns + frac * (t1_ns - t0_ns)


# -- the conflict zones -------------------------------------------------------------------
@dataclass
class _ZoneState:
    """One movement's zone for one foe: who is in it, who left it last."""

    from_m: float
    to_m: float
    occupants: dict[str, tuple[float, float]] = field(default_factory=dict)  # (t ns, speed)
    last_exit: tuple[float, str, float] | None = None  # (t ns, vehicle, speed)


@dataclass(frozen=True)
class _ZoneEvent:
    t_ns: float
    kind: int  # _EXIT or _ENTRY
    zone: Pair  # (movement, foe): the zone on movement's path
    vehicle_id: str
    speed_mps: float  # its speed in the step of the event (SUMO's: one speed per step)


@dataclass
class _Visit:
    zone: Pair
    from_m: float
    to_m: float
    entered: bool = False
    left: bool = False


@dataclass
class _Passage:
    """A vehicle through the junction: its last position along its movement's path."""

    vehicle_id: str
    movement: int
    length_m: float
    t_ns: float
    s_m: float
    visits: list[_Visit]

    def advance(self, t_ns: float, s_m: float, speed_mps: float) -> list[_ZoneEvent]:
        """Move to s_m at t_ns; the zones entered and left on the way."""
        s_m = max(s_m, self.s_m)  # it does not reverse: a projection's jitter stays put
        events = []
        for visit in self.visits:
            if not visit.entered and s_m >= visit.from_m:
                visit.entered = True
                events.append(_ZoneEvent(_time_at(self.t_ns, self.s_m, t_ns, s_m, visit.from_m),
                                         _ENTRY, visit.zone, self.vehicle_id, speed_mps))
            if visit.entered and not visit.left and s_m - self.length_m >= visit.to_m:
                visit.left = True
                rear_out_m = visit.to_m + self.length_m
                events.append(_ZoneEvent(_time_at(self.t_ns, self.s_m, t_ns, s_m, rear_out_m),
                                         _EXIT, visit.zone, self.vehicle_id, speed_mps))
        self.t_ns, self.s_m = t_ns, s_m
        return events

    def switch(self, movement: int, visits: list[_Visit], t_ns: float, s_m: float,
               speed_mps: float) -> list[_ZoneEvent]:
        """Move to s_m at t_ns and onto another movement's path (a lane change inside the
        junction, in one step): it leaves the zones it was in then, and is in those of the
        new path that it reached, unless its rear is past them already."""
        events = self.advance(t_ns, s_m, speed_mps)
        for visit in self.visits:
            if visit.entered and not visit.left:
                visit.left = True
                events.append(_ZoneEvent(t_ns, _EXIT, visit.zone, self.vehicle_id, speed_mps))
        self.movement, self.visits = movement, visits
        for visit in visits:
            if self.s_m - self.length_m >= visit.to_m:
                visit.entered = visit.left = True  # passed beside it, never in it
            elif self.s_m >= visit.from_m:
                visit.entered = True
                events.append(_ZoneEvent(t_ns, _ENTRY, visit.zone, self.vehicle_id, speed_mps))
        return events

    @property
    def done(self) -> bool:
        return all(v.left for v in self.visits)


class _Zones:
    """The conflict zones of the junction and the encounters in them."""

    def __init__(self, zones: Iterable[r.ConflictZone]) -> None:
        by_key = {(z.movement, z.foe): z for z in zones}
        # A pair counts only with a zone on both paths: PET needs both occupancies.
        self.states = {key: _ZoneState(z.from_m, z.to_m) for key, z in by_key.items()
                       if (z.foe, z.movement) in by_key}
        self.encounters: list[Encounter] = []
        # Every stay in a zone: (zone, vehicle, entry ns, exit ns) (logs.arrivals).
        self.stays: list[tuple[Pair, str, float, float]] = []

    def visits(self, movement: int) -> list[_Visit]:
        return [_Visit(key, s.from_m, s.to_m) for key, s in self.states.items()
                if key[0] == movement]

    def apply(self, events: list[_ZoneEvent]) -> None:
        """The step's events in time order."""
        for event in sorted(events, key=lambda e: (e.t_ns, e.kind)):
            if event.kind == _ENTRY:
                self._enter(event)
            else:
                self._leave(event)

    def _enter(self, event: _ZoneEvent) -> None:
        zone, foe = self.states[event.zone], self.states[event.zone[::-1]]
        zone.occupants[event.vehicle_id] = (event.t_ns, event.speed_mps)
        if foe.last_exit is not None:  # the foe through last before it: its smallest PET
            left_ns, first, first_speed_mps = foe.last_exit
            self.encounters.append(Encounter(
                _pair(event.zone), (event.t_ns - left_ns) / NS_PER_S, event.t_ns,
                (first, event.vehicle_id), (first_speed_mps, event.speed_mps), overlap=False))

    def _leave(self, event: _ZoneEvent) -> None:
        zone, foe = self.states[event.zone], self.states[event.zone[::-1]]
        entered = zone.occupants.pop(event.vehicle_id, (event.t_ns, event.speed_mps))
        self.stays.append((event.zone, event.vehicle_id, entered[0], event.t_ns))
        for other_id, other in foe.occupants.items():  # both in at once: an overlap
            (first_id, first), (second_id, second) = sorted(
                [(event.vehicle_id, entered), (other_id, other)], key=lambda v: v[1][0])
            self.encounters.append(Encounter(
                _pair(event.zone), 0.0, second[0], (first_id, second_id),
                (first[1], second[1]), overlap=True))
        zone.last_exit = (event.t_ns, event.vehicle_id, event.speed_mps)

    def vanish(self, passage: _Passage) -> None:
        """The vehicle left the log: it is in no zone any more, and left none."""
        for visit in passage.visits:
            self.states[visit.zone].occupants.pop(passage.vehicle_id, None)


def _pair(zone: Pair) -> Pair:
    return (min(zone), max(zone))


# -- the reservations ---------------------------------------------------------------------
SLOT_NONE, SLOT_OUTSIDE, SLOT_WITHIN = "none", "outside", "within"
_RESERVATION = "Reservation"


class _SlotBook:
    """The reservation each vehicle holds, from /v2x/tx and /v2x/delivered (as
    logs.reservation_book's; this one keeps the whole frame, for its late tolerance)."""

    def __init__(self) -> None:
        self.any_sent = False
        self._frames: dict[tuple[str, int], Reservation] = {}  # still valid, by (sender, seq)
        self._held: dict[str, Reservation] = {}

    def on_transmitted(self, record: r.Transmitted) -> None:
        for frame in record.frames:
            if type(frame) is Reservation:  # the cheap test: most frames are beacons
                self.any_sent = True
                self._frames[(frame.sender_id, frame.seq)] = frame

    def on_delivered(self, record: r.Delivered, t_ns: int) -> None:
        if _RESERVATION not in record.frame_type:
            return
        for kind, sender, seq, receiver in zip(record.frame_type, record.sender, record.seq,
                                               record.receiver, strict=True):
            frame = self._frames.get((sender, seq)) if kind == _RESERVATION else None
            if frame is None or receiver not in frame.dest:
                continue
            held = self._held.get(receiver)
            if held is None or frame.revision > held.revision:
                self._held[receiver] = frame
        void = [key for key, f in self._frames.items() if f.valid_until_ns < t_ns]
        for key in void:  # a copy delivered after this would not be valid
            del self._frames[key]

    def held(self, vehicle_id: str, t_ns: float) -> Reservation | None:
        """The valid reservation the vehicle holds at t_ns, if any."""
        frame = self._held.get(vehicle_id)
        return None if frame is None or frame.valid_until_ns < t_ns else frame

    def slot(self, vehicle_id: str, t_ns: float) -> tuple[str, float | None]:
        """Whether the vehicle holds a valid reservation at t_ns and crosses within its own
        window; how far outside it, s (< 0 before it)."""
        frame = self.held(vehicle_id, t_ns)
        if frame is None:
            return SLOT_NONE, None
        own_ns = frame.arrive_t_ns + frame.dest.index(vehicle_id) * frame.headway_ns
        if t_ns < own_ns:
            return SLOT_OUTSIDE, (t_ns - own_ns) / NS_PER_S
        late_ns = t_ns - own_ns - frame.late_tolerance_ns
        return (SLOT_OUTSIDE, late_ns / NS_PER_S) if late_ns > 0 else (SLOT_WITHIN, 0.0)

    def forget(self, vehicle_id: str) -> None:
        self._held.pop(vehicle_id, None)


# -- the junction's movements -----------------------------------------------------------
class _Movements:
    """Which movement a vehicle takes, from its last approach lane and its route."""

    def __init__(self, jmap: JunctionMap) -> None:
        self.jmap = jmap
        self.by_lane = {(m.from_lane, m.to_edge): m for m in jmap.movements}
        self.by_edge: dict[tuple[str, str], Movement] = {}
        for m in jmap.movements:
            self.by_edge.setdefault((m.from_edge, m.to_edge), m)
        self.edge_of_lane = {lane: a.edge_id for a in jmap.approaches for lane in a.lane_ids}
        self.by_via = {m.via_lane: m for m in jmap.movements if m.via_lane}
        self.projector = PathProjector([m.shape for m in jmap.movements])

    def taken(self, lane_id: str, route: Sequence[str]) -> Movement | None:
        edge = self.edge_of_lane.get(lane_id)
        if edge is None or edge not in route:
            return None
        at = route.index(edge)
        if at + 1 >= len(route):
            return None
        to_edge = route[at + 1]
        return self.by_lane.get((lane_id, to_edge)) or self.by_edge.get((edge, to_edge))

    def has_shape(self, movement: Movement) -> bool:
        return bool(self.projector.has_shape[movement.index])

    def project(self, movements: list[int], xy_m: list[tuple[float, float]]) -> list[float]:
        s_m = self.projector.project(np.asarray(movements, dtype=np.int64),
                                     np.asarray(xy_m, dtype=float))
        return s_m.tolist()  # type: ignore[no-any-return]

    def past_junction_m(self, movement: int, lane_id: str, lane_pos_m: float) -> float | None:
        """Where a vehicle on lane_id is along the movement's path once on its exit edge
        (None: elsewhere)."""
        if lane_id.rsplit("_", 1)[0] != self.jmap.movements[movement].to_edge:
            return None
        return float(self.projector.length_m[movement]) + lane_pos_m


@dataclass(frozen=True)
class _Spawned:
    route: tuple[str, ...]
    length_m: float


@dataclass
class _Step:
    """The previous step's ground truth, by vehicle (what a crossing is told from)."""

    t_ns: int = 0
    row_of: dict[str, int] = field(default_factory=dict)
    lane_id: list[str] = field(default_factory=list)
    dist_to_stop_m: list[float] = field(default_factory=list)

    def approach_lane(self, vehicle_id: str) -> tuple[str, float] | None:
        """Its lane and distance to the stop line, when it was on an approach."""
        row = self.row_of.get(vehicle_id)
        if row is None or self.dist_to_stop_m[row] < 0:
            return None
        return self.lane_id[row], self.dist_to_stop_m[row]


# -- the sink ---------------------------------------------------------------------------
class Safety:
    """A sink for recorded records, like logs.metrics.Metrics; `summary()` gives the
    safety figures of the run and of each segment."""

    def __init__(self, hard_brake_mps2: float = HARD_BRAKE_MPS2) -> None:
        if not hard_brake_mps2 > 0:
            raise ValueError(f"hard_brake_mps2 must be > 0, got {hard_brake_mps2}")
        self.hard_brake_mps2 = hard_brake_mps2
        self.episodes: list[BrakeEpisode] = []
        self.crossings: list[Crossing] = []
        self._t_ns = 0
        self._movements: _Movements | None = None
        self._zones = _Zones(())
        self._vehicles: dict[str, _Spawned] = {}
        self._braking: dict[str, BrakeEpisode] = {}
        self._previous = _Step()
        self._passages: dict[str, _Passage] = {}
        self._light: str | None = None  # the newest link-state string
        self._light_seen = False
        self._slots = _SlotBook()

    @property
    def encounters(self) -> list[Encounter]:
        return self._zones.encounters

    @property
    def jmap(self) -> JunctionMap | None:
        """The junction's map, once the log has given it."""
        return None if self._movements is None else self._movements.jmap

    @property
    def stays(self) -> list[tuple[Pair, str, float, float]]:
        """Every stay of a vehicle in a conflict zone: (zone, vehicle, entry ns, exit ns)."""
        return self._zones.stays

    def __call__(self, topic: str, record: msgspec.Struct, t_ns: int) -> None:
        self._t_ns = max(self._t_ns, t_ns)
        if isinstance(record, r.GroundTruth):
            self._on_truth(record, t_ns)
        elif isinstance(record, r.Transmitted):
            self._slots.on_transmitted(record)
        elif isinstance(record, r.Delivered):
            self._slots.on_delivered(record, t_ns)
        elif isinstance(record, r.Departed):
            for spawn in record.vehicles:
                self._vehicles[spawn.vehicle_id] = _Spawned(spawn.route, spawn.length_m)
        elif isinstance(record, r.Arrived):
            for vid in record.ids:
                self._vehicles.pop(vid, None)
                self._slots.forget(vid)
        elif isinstance(record, r.LightState):
            self._on_light(record)
        elif isinstance(record, r.JunctionRecord):
            self._movements = _Movements(record.junction)
            self._zones = _Zones(record.conflict_zones)

    def _on_light(self, record: r.LightState) -> None:
        if self._movements is None or record.tls_id == self._movements.jmap.tls_id:
            self._light = record.state
            self._light_seen = True

    # -- one step ---------------------------------------------------------------------
    def _on_truth(self, rec: r.GroundTruth, t_ns: int) -> None:
        self._count_hard_brakes(rec, t_ns)
        dist = np.asarray(rec.dist_to_stop_m, dtype=float)
        moving: list[tuple[_Passage, int]] = []  # passages and their rows in the record
        for i in np.flatnonzero(dist < 0).tolist():
            vid = rec.ids[i]
            passage = self._passages.get(vid)
            if passage is None and rec.lane_id[i].startswith(_INTERNAL_LANE_PREFIX):
                before = self._previous.approach_lane(vid)
                passage = None if before is None else self._crossed(rec, i, t_ns, *before)
            if passage is not None:
                moving.append((passage, i))
        self._advance(rec, moving, t_ns)
        rows = dict(zip(rec.ids, range(len(rec.ids)), strict=True))
        self._previous = _Step(t_ns, rows, rec.lane_id, rec.dist_to_stop_m)

    def _count_hard_brakes(self, rec: r.GroundTruth, t_ns: int) -> None:
        accel = np.asarray(rec.accel_mps2, dtype=float)
        braking: dict[str, BrakeEpisode] = {}
        for i in np.flatnonzero(accel < -self.hard_brake_mps2).tolist():
            vid, decel = rec.ids[i], -float(accel[i])
            episode = self._braking.get(vid)
            if episode is None:
                episode = BrakeEpisode(vid, t_ns, decel)
                self.episodes.append(episode)
            episode.peak_decel_mps2 = max(episode.peak_decel_mps2, decel)
            braking[vid] = episode
        self._braking = braking  # an episode ends at the first step without

    def _crossed(self, rec: r.GroundTruth, i: int, t_ns: int, lane_id: str,
                 dist_to_stop_m: float) -> _Passage | None:
        """Vehicle i crossed its stop line in this step, from lane_id, dist_to_stop_m short
        of it the step before: the crossing, and its passage through the junction when it
        has zones to follow."""
        vid = rec.ids[i]
        spawned = self._vehicles.get(vid)
        movements = self._movements
        movement = (movements.taken(lane_id, spawned.route)
                    if movements is not None and spawned is not None else None)
        crossed_ns: float = t_ns  # the step's end when its path is not known
        passage = None
        if movements is not None and spawned is not None and movement is not None:
            passage = self._passage(vid, movement, spawned.length_m, -dist_to_stop_m)
            if passage is not None:
                (s_m,) = movements.project([movement.index], [(rec.x_m[i], rec.y_m[i])])
                crossed_ns = _time_at(passage.t_ns, passage.s_m, t_ns, s_m, 0.0)
        slot, miss_s = self._slots.slot(vid, crossed_ns)
        held = self._slots.held(vid, crossed_ns)
        place = None if held is None else held.dest.index(vid)
        self.crossings.append(Crossing(
            vid, crossed_ns, None if movement is None else movement.index,
            self._link_state(movement), slot, miss_s,
            own_ns=None if held is None or place is None
            else held.arrive_t_ns + place * held.headway_ns,
            place=place, min_line_speed_mps=None if held is None else held.min_line_speed_mps,
            speed_mps=float(rec.speed_mps[i])))
        if passage is None or not passage.visits:
            return None
        self._passages[vid] = passage
        return passage

    def _passage(self, vehicle_id: str, movement: Movement, length_m: float,
                 s_m: float) -> _Passage | None:
        """Its passage from s_m, at the previous step (None: the path has no shape)."""
        assert self._movements is not None
        if not self._movements.has_shape(movement):
            return None
        return _Passage(vehicle_id, movement.index, length_m, self._previous.t_ns, s_m,
                        self._zones.visits(movement.index))

    def _link_state(self, movement: Movement | None) -> str | None:
        light = self._light
        if movement is None or light is None or not 0 <= movement.tls_link_index < len(light):
            return None
        return light[movement.tls_link_index]

    def _advance(self, rec: r.GroundTruth, moving: list[tuple[_Passage, int]],
                 t_ns: int) -> None:
        """Move each passage to its position in this step; end those done or gone."""
        assert self._movements is not None or not moving
        # A vehicle that changed lanes inside the junction (SUMO lets a straight one onto
        # the parallel internal lane) takes the movement of the lane it is on now.
        paths = [self._path_of(p, rec.lane_id[i]) for p, i in moving]
        events: list[_ZoneEvent] = []
        seen: set[str] = set()
        for (passage, i), path, s_m in zip(moving, paths, self._positions(rec, moving, paths),
                                           strict=True):
            if s_m is None:
                continue  # off its path: it ends below
            seen.add(passage.vehicle_id)
            if path == passage.movement:
                events += passage.advance(t_ns, s_m, rec.speed_mps[i])
            else:
                events += passage.switch(path, self._zones.visits(path), t_ns, s_m,
                                         rec.speed_mps[i])
        self._zones.apply(events)
        for vid, passage in list(self._passages.items()):
            if passage.done or vid not in seen:
                if not passage.done:
                    self._zones.vanish(passage)
                del self._passages[vid]

    def _path_of(self, passage: _Passage, lane_id: str) -> int:
        """The movement whose path the vehicle is on: its own, or the one whose first
        internal lane it changed to (to the same exit)."""
        assert self._movements is not None
        other = self._movements.by_via.get(lane_id)
        if other is None or other.index == passage.movement:
            return passage.movement
        own = self._movements.jmap.movements[passage.movement]
        if other.to_edge != own.to_edge or not self._movements.has_shape(other):
            return passage.movement
        return other.index

    def _positions(self, rec: r.GroundTruth, moving: list[tuple[_Passage, int]],
                   paths: list[int]) -> list[float | None]:
        """Where each moving vehicle is along its path: projected in the junction, from
        its lane position on the exit edge (None: elsewhere)."""
        movements = self._movements
        if not moving or movements is None:
            return []
        inside = [k for k, (_, i) in enumerate(moving)
                  if rec.lane_id[i].startswith(_INTERNAL_LANE_PREFIX)]
        out: list[float | None] = [
            movements.past_junction_m(path, rec.lane_id[i], rec.lane_pos_m[i])
            for (_, i), path in zip(moving, paths, strict=True)]
        if inside:
            projected = movements.project([paths[k] for k in inside],
                                          [(rec.x_m[moving[k][1]], rec.y_m[moving[k][1]])
                                           for k in inside])
            for k, s_m in zip(inside, projected, strict=True):
                out[k] = s_m
        return out

    # -- the summary ------------------------------------------------------------------
    def summary(self, segment_end_ns: list[int]) -> tuple[dict, list[dict]]:
        """The run's figures and one dict per segment (segment i covers [end of i-1,
        end of i); what comes after the last end counts for the run only). A segment the
        log never reached has null everywhere."""
        run = self._figures(self.episodes, self.crossings, self.encounters)
        run["pet_by_zone"] = self._pet_by_zone()
        segments: list[dict] = []
        start_ns = 0
        for i, end_ns in enumerate(segment_end_ns):
            def inside(t: float, lo: int = start_ns, hi: int = end_ns) -> bool:
                return lo <= t < hi
            figures = self._figures([e for e in self.episodes if inside(e.start_ns)],
                                    [c for c in self.crossings if inside(c.t_ns)],
                                    [e for e in self.encounters if inside(e.t_ns)])
            if self._t_ns < start_ns:  # never reached: nothing is known of it, not zero
                figures = dict.fromkeys(figures)
            segments.append({"segment": i} | figures)
            start_ns = end_ns
        return run, segments

    def _figures(self, episodes: list[BrakeEpisode], crossings: list[Crossing],
                 encounters: list[Encounter]) -> dict[str, Any]:
        nearest = min(encounters, key=lambda e: e.pet_s, default=None)
        lit, slots = self._light_seen, self._slots.any_sent
        misses = [abs(c.window_miss_s) for c in crossings if c.slot == SLOT_OUTSIDE
                  and c.window_miss_s is not None]
        return {
            "hard_brakes": len(episodes),
            "max_decel_mps2": _rounded(max((e.peak_decel_mps2 for e in episodes),
                                           default=None)),
            "min_pet_s": None if nearest is None else round(nearest.pet_s, 3),
            "min_pet_t_s": None if nearest is None else round(nearest.t_ns / NS_PER_S, 3),
            "min_pet_vehicles": None if nearest is None else list(nearest.vehicles),
            "min_pet_movements": None if nearest is None else list(nearest.movements),
            "min_pet_speeds_mps": (None if nearest is None
                                   else [round(v, 2) for v in nearest.speeds_mps]),
            "conflict_overlaps": sum(e.overlap for e in encounters),
            "crossings": len(crossings),
            "crossings_on_red": _count(crossings, RED_LINK_STATES) if lit else None,
            "crossings_on_yellow": _count(crossings, YELLOW_LINK_STATES) if lit else None,
            "crossings_without_slot": (sum(c.slot == SLOT_NONE for c in crossings) if slots
                                       else None),
            "crossings_outside_window": len(misses) if slots else None,
            "max_window_miss_s": _rounded(max(misses, default=None)),
        }

    def _pet_by_zone(self) -> list[dict[str, Any]]:
        by_pair: dict[Pair, list[Encounter]] = {}
        for e in self.encounters:
            by_pair.setdefault(e.movements, []).append(e)
        out = []
        for pair, found in sorted(by_pair.items()):
            nearest = min(found, key=lambda e: e.pet_s)
            out.append({"movements": list(pair), "min_pet_s": round(nearest.pet_s, 3),
                        "t_s": round(nearest.t_ns / NS_PER_S, 3),
                        "vehicles": list(nearest.vehicles),
                        "speeds_mps": [round(v, 2) for v in nearest.speeds_mps],
                        "encounters": len(found), "overlaps": sum(e.overlap for e in found)})
        return out


def _rounded(value: float | None, digits: int = 3) -> float | None:
    return None if value is None else round(value, digits)


def _count(crossings: list[Crossing], states: frozenset[str]) -> int:
    return sum(c.link_state is not None and c.link_state in states for c in crossings)


def segment_ends_ns(setup: r.RunSetup) -> list[int]:
    """The end of each of the run's volume segments, ns (as logs.metrics counts them)."""
    ends, end_ns = [], 0
    for duration_s in setup.segments_s:
        end_ns += s_to_ns(duration_s)
        ends.append(end_ns)
    return ends
