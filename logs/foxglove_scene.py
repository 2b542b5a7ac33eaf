"""A run's records as a Foxglove scene, step by step.

`SceneConverter` is fed the records of a run in order, (topic, record, t_ns) as the
recorder writes them or logs.reader.iter_records reads them, and gives back Foxglove
messages (`SceneMessage`: topic, message, log time = sim time). It knows nothing of
where they go: logs.foxglove_output writes them to an MCAP file or serves them live.

Topics (docs/replay.md):

- /tf (foxglove.FrameTransform): the `junction` frame, at the junction's centre, in the
  `network` frame (SUMO's coordinates), once;
- /scene/junction (foxglove.SceneUpdate): lanes, internal paths, stop lines, the control
  zone and the road-side unit, once (lifetime 0);
- /scene/vehicles (foxglove.SceneUpdate): per step every vehicle in the network, a box
  coloured by EV, platoon and reservation, entity id = vehicle id (a newer one replaces
  it; deleted when the vehicle has left);
- /scene/frames (foxglove.SceneUpdate): a share of the frames, one arrow per copy from
  sender to receiver (delivered and dropped apart), held for a second, each message the
  whole set (so that seeking shows the right ones);
- /vehicles/state (JSON, vtl.VehicleStatus): one message per vehicle and step, for
  Foxglove's Plot panel: /vehicles/state{id=="v0042"}.speed_mps.

A step's records come in several topics (truth first, the radio last), so its messages
come out when the first record of a later step is fed, or at `finish()`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import msgspec
from foxglove.messages import (
    Color,
    FrameTransform,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    Vector3,
)

from comms.junction_map import JunctionMap
from comms.keyed_random import id_hash
from comms.units import NS_PER_S
from comms.wire import Spawn
from logs import foxglove_shapes as shapes
from logs import records as r
from logs.foxglove_topics import (
    DEFAULT_ARROW_HOLD_S,
    DEFAULT_FRAMES_SHARE,
    JUNCTION_FRAME,
    NETWORK_FRAME,
    TOPIC_FRAMES,
    TOPIC_JUNCTION,
    TOPIC_STATE,
    TOPIC_TF,
    TOPIC_VEHICLES,
)
from logs.reader import LogError
from logs.reservation_book import Grant, ReservationBook
from logs.stations import XY, Stations, truth_positions

DEFAULT_LENGTH_M = 5.0  # a vehicle whose departure the converter did not see


class VehicleStatus(msgspec.Struct, frozen=True, kw_only=True):
    """One vehicle at one step (/vehicles/state): fields that stay put, so that the Plot
    panel can follow a vehicle by its id."""

    id: str
    station_type: str
    speed_mps: float
    accel_mps2: float
    dist_to_stop_m: float  # to the stop line ahead; -1 off the junction's approaches
    lane_id: str
    holds_reservation: bool  # a Reservation listing it was delivered and is still valid
    platoon_id: str  # of the reservation it holds ("" when none)
    # Of the newest Reservation sent to it (delivered or not): its own time at the stop
    # line (arrive_t + its place * headway) and the platoon leader's (arrive_t), sim time.
    slot_t_s: float | None
    platoon_arrive_t_s: float | None
    reservation_revision: int  # of that Reservation; -1 when none was sent


@dataclass(frozen=True)
class SceneMessage:
    topic: str
    message: SceneUpdate | FrameTransform | VehicleStatus
    log_time_ns: int


class MissingMap(LogError):
    """A log without /map/junction (log format 1)."""


def frame_sampled(sender: str, seq: int, share: float) -> bool:
    """Whether frame (sender, seq) is among the `share` drawn: a hash of its key, so the
    same frames in every run of the conversion and for all of a frame's copies."""
    if share >= 1.0:
        return True
    if share <= 0.0:
        return False
    x = (id_hash(sender) ^ (seq * 0x9E3779B97F4A7C15)) & 0xFFFFFFFFFFFFFFFF
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF  # SplitMix64's mix
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    x ^= x >> 31
    return (x >> 11) / float(1 << 53) < share


class SceneConverter:
    """Records in, Foxglove messages out (module docstring)."""

    def __init__(self, frames_share: float = DEFAULT_FRAMES_SHARE,
                 arrow_hold_s: float = DEFAULT_ARROW_HOLD_S,
                 static_every_s: float | None = None) -> None:
        """frames_share: the share of frames drawn as arrows (0 to 1); arrow_hold_s: how
        long an arrow stays; static_every_s: send the junction and /tf again this often
        (for live viewers that join late; None: once)."""
        if not 0.0 <= frames_share <= 1.0:
            raise ValueError(f"frames_share must be in [0, 1], got {frames_share}")
        self.frames_share = frames_share
        self._hold_ns = round(arrow_hold_s * NS_PER_S)
        self._static_every_ns = None if static_every_s is None else round(
            static_every_s * NS_PER_S)
        self.setup: r.RunSetup | None = None
        self._jmap: JunctionMap | None = None
        self._lanes: list[r.LaneShape] = []
        self._static_t_ns: int | None = None
        self._spawns: dict[str, Spawn] = {}
        self._stations = Stations()
        self._book = ReservationBook()
        self._step_t_ns: int | None = None
        self._truth: r.GroundTruth | None = None
        self._positions: dict[str, XY] = {}
        self._shown: set[str] = set()
        self._arrows: deque[tuple[int, SceneEntity]] = deque()
        self._arrows_shown = False
        self.steps = 0  # vehicle scenes given so far

    # -- feeding ------------------------------------------------------------------
    def feed(self, topic: str, record: msgspec.Struct, t_ns: int) -> list[SceneMessage]:
        """The messages that are complete once this record is known (maybe none)."""
        out: list[SceneMessage] = []
        if self._step_t_ns is not None and t_ns > self._step_t_ns:
            out = self._flush()
        self._step_t_ns = t_ns
        if isinstance(record, r.RunSetup):
            self.setup = record
        elif isinstance(record, r.JunctionRecord):
            self._jmap, self._lanes = record.junction, record.lanes
            self._stations.rsu_xy = (record.junction.center_x_m, record.junction.center_y_m)
            out += self._static(t_ns)
        elif isinstance(record, r.Departed):
            self._spawns.update((s.vehicle_id, s) for s in record.vehicles)
            self._stations.on_departed(record)
        elif isinstance(record, r.GroundTruth):
            if self._jmap is None:
                raise MissingMap("it has no /map/junction (a log of format 1, made before "
                                 "the junction's map was recorded): make the run again "
                                 "with this vtl to draw it")
            self._truth = record
            self._positions = truth_positions(record)
        elif isinstance(record, r.Transmitted):
            self._book.on_transmitted(record)
        elif isinstance(record, r.Delivered):
            self._book.on_delivered(record, t_ns)
            self._add_arrows(record.frame_type, record.sender, record.seq, record.receiver,
                             [f"latency {lat / 1e6:.1f} ms" for lat in record.latency_ns],
                             shapes.DELIVERED_COLOR, "delivered", t_ns)
        elif isinstance(record, r.Dropped):
            self._add_arrows(record.frame_type, record.sender, record.seq, record.receiver,
                             [f"dropped: {why}" for why in record.reason],
                             shapes.DROPPED_COLOR, "dropped", t_ns)
        return out

    def finish(self) -> list[SceneMessage]:
        """The last step's messages."""
        return self._flush()

    # -- the static scene ----------------------------------------------------------
    def _static(self, t_ns: int) -> list[SceneMessage]:
        assert self._jmap is not None
        self._static_t_ns = t_ns
        jmap = self._jmap
        zone = self.setup.zone_radius_m if self.setup is not None else None
        tf = FrameTransform(
            timestamp=shapes.timestamp(t_ns), parent_frame_id=NETWORK_FRAME,
            child_frame_id=JUNCTION_FRAME,
            translation=Vector3(x=jmap.center_x_m, y=jmap.center_y_m, z=0.0),
            rotation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
        scene = SceneUpdate(entities=shapes.junction_entities(jmap, self._lanes, zone, t_ns))
        return [SceneMessage(TOPIC_TF, tf, t_ns), SceneMessage(TOPIC_JUNCTION, scene, t_ns)]

    # -- a step ----------------------------------------------------------------------
    def _flush(self) -> list[SceneMessage]:
        t_ns = self._step_t_ns
        if t_ns is None:
            return []
        out: list[SceneMessage] = []
        if self._truth is not None:
            out += self._vehicles(self._truth, t_ns)
            self._truth = None
        out += self._frames(t_ns)
        every = self._static_every_ns
        if (every is not None and self._static_t_ns is not None
                and t_ns - self._static_t_ns >= every):
            out += self._static(t_ns)
        return out

    def _vehicles(self, truth: r.GroundTruth, t_ns: int) -> list[SceneMessage]:
        self.steps += 1
        entities: list[SceneEntity] = []
        out: list[SceneMessage] = []
        for i, vid in enumerate(truth.ids):
            spawn = self._spawns.get(vid)
            station = spawn.station_type if spawn is not None else "car"
            held = self._book.held(vid, t_ns)
            sent = self._book.sent(vid)
            entities.append(shapes.vehicle_entity(
                vid, t_ns, (truth.x_m[i], truth.y_m[i]), truth.heading_deg[i],
                spawn.length_m if spawn is not None else DEFAULT_LENGTH_M,
                _vehicle_color(station, held), _label(vid, station, held),
                {"station_type": station, "speed_mps": f"{truth.speed_mps[i]:.2f}",
                 "lane_id": truth.lane_id[i],
                 "dist_to_stop_m": f"{truth.dist_to_stop_m[i]:.1f}",
                 "reservation": _grant_text(held) if held is not None else "none"}))
            out.append(SceneMessage(TOPIC_STATE, VehicleStatus(
                id=vid, station_type=station, speed_mps=truth.speed_mps[i],
                accel_mps2=truth.accel_mps2[i], dist_to_stop_m=truth.dist_to_stop_m[i],
                lane_id=truth.lane_id[i], holds_reservation=held is not None,
                platoon_id=held.platoon_id if held is not None else "",
                slot_t_s=sent.slot_t_ns / NS_PER_S if sent is not None else None,
                platoon_arrive_t_s=sent.arrive_t_ns / NS_PER_S if sent is not None else None,
                reservation_revision=sent.revision if sent is not None else -1), t_ns))
        now = set(truth.ids)
        gone = sorted(self._shown - now)
        for vid in gone:
            self._book.forget(vid)
        self._shown = now
        deletions = [SceneEntityDeletion(timestamp=shapes.timestamp(t_ns),
                                         type=SceneEntityDeletionType.MatchingId, id=vid)
                     for vid in gone]
        update = SceneUpdate(deletions=deletions, entities=entities)
        return [SceneMessage(TOPIC_VEHICLES, update, t_ns), *out]

    def _add_arrows(self, kinds: list[str], senders: list[str], seqs: list[int],
                    receivers: list[str], notes: list[str], color: Color, fate: str,
                    t_ns: int) -> None:
        share = self.frames_share
        if share <= 0.0:
            return
        for kind, sender, seq, receiver, note in zip(kinds, senders, seqs, receivers, notes,
                                                     strict=True):
            if not frame_sampled(sender, seq, share):
                continue
            a = self._stations.position(sender, self._positions)
            b = self._stations.position(receiver, self._positions)
            if a is None or b is None:
                continue  # a vehicle that has left: nowhere to draw it
            arrow = shapes.arrow_entity(
                f"{fate}/{sender}/{seq}/{receiver}", t_ns, a, b, color,
                {"frame": f"{kind} {sender} #{seq}", "receiver": receiver, "fate": note})
            if arrow is not None:
                self._arrows.append((t_ns, arrow))

    def _frames(self, t_ns: int) -> list[SceneMessage]:
        while self._arrows and self._arrows[0][0] <= t_ns - self._hold_ns:
            self._arrows.popleft()
        if not self._arrows and not self._arrows_shown:
            return []
        self._arrows_shown = bool(self._arrows)
        update = SceneUpdate(
            deletions=[SceneEntityDeletion(timestamp=shapes.timestamp(t_ns),
                                           type=SceneEntityDeletionType.All)],
            entities=[arrow for _, arrow in self._arrows])
        return [SceneMessage(TOPIC_FRAMES, update, t_ns)]


def _vehicle_color(station: str, held: Grant | None) -> Color:
    if station == "ev":
        return shapes.EV_COLOR
    if held is not None:
        return shapes.platoon_color(held.platoon_id)
    return shapes.NO_RESERVATION_COLOR


def _grant_text(grant: Grant) -> str:
    return (f"{grant.platoon_id} #{grant.index} rev {grant.revision}, "
            f"slot {grant.slot_t_ns / NS_PER_S:.1f} s")


def _label(vehicle_id: str, station: str, held: Grant | None) -> str:
    head = f"EV {vehicle_id}" if station == "ev" else vehicle_id
    if held is None:
        return head
    return f"{head}\n{held.platoon_id} @ {held.slot_t_ns / NS_PER_S:.1f} s"


def status_schema() -> dict[str, Any]:
    """The JSON Schema of /vehicles/state (an object schema, as Foxglove wants it)."""
    (_,), components = msgspec.json.schema_components([VehicleStatus])
    schema = dict(components["VehicleStatus"])
    schema["title"] = "vtl.VehicleStatus"
    return schema
