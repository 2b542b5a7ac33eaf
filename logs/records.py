"""The records of a run as stored in MCAP, one Struct per topic.

Every record of step k has log_time t_k (sim time, ns). Per-step records are
columnar (lists of equal length) to keep the file and the writing cheap. The
JSON Schema of each topic is generated from its Struct. In a log of format 3 the
bulky topics (ground truth, frames sent, copies delivered and dropped) are stored packed
(logs.packing), and read back as these very records.

A log stands alone: besides the records it holds, as metadata, the run's name, its
resolved configuration, the versions that made it and the log format (`LOG_FORMAT`),
and as attachments the SUMO network and routes it ran on; `/map/junction` at t = 0
holds the junction's map, its conflict zones and the network's lane shapes.
"""

from __future__ import annotations

import msgspec

from comms.frames import AnyFrame
from comms.junction_map import JunctionMap
from comms.wire import AgentLog, AnyCommand, Spawn

# The log format: 1, logs made before it was recorded (no /map/junction, no attachments);
# 2, self-contained logs; 3, the bulky topics packed (logs.packing; each channel says how
# its messages are encoded). A log all of whose topics are JSON (`record.packed` off,
# `vtl replay unpack`) is of format 2, as before packing, so an older vtl reads it too.
# A reader reads them all and refuses a log of a newer format than it knows.
LOG_FORMAT = 3
JSON_LOG_FORMAT = 2


class RunSetup(msgspec.Struct, frozen=True, kw_only=True):
    """What the metrics need to know about the run, recorded once at its start."""

    run_name: str
    controller: str
    seed: int
    step_ns: int
    segments_s: tuple[float, ...]  # duration of each volume segment
    segments_pcu_per_lane_h: tuple[float, ...]
    zone_radius_m: float
    inbound_lanes: int
    pcu_by_type: dict[str, float]


class LaneShape(msgspec.Struct, frozen=True, kw_only=True):
    """One lane of the network (not the junction's internal ones: see Movement.shape)."""

    lane_id: str
    edge_id: str
    shape: list[tuple[float, float]]  # centre line, network coordinates, m
    width_m: float
    speed_mps: float


class ConflictZone(msgspec.Struct, frozen=True, kw_only=True):
    """Where on `movement`'s path `foe`'s path comes close (itc.conflicts)."""

    movement: int
    foe: int
    from_m: float  # along the movement's path from its stop line
    to_m: float


class JunctionRecord(msgspec.Struct, frozen=True, kw_only=True):
    """The static scene, recorded once: the controlled junction's map (movements with
    their paths, approaches), its conflict zones, and every lane of the network."""

    junction: JunctionMap
    conflict_zones: list[ConflictZone]
    lanes: list[LaneShape]


class GroundTruth(msgspec.Struct, frozen=True, kw_only=True):
    """Every vehicle in the network after step k (SUMO's truth)."""

    k: int
    ids: list[str]
    x_m: list[float]
    y_m: list[float]
    speed_mps: list[float]
    accel_mps2: list[float]
    heading_deg: list[float]
    lane_id: list[str]
    lane_pos_m: list[float]
    dist_to_stop_m: list[float]  # -1 off the junction's approaches
    # SUMO's time loss of each vehicle since it departed, s: the time lost against driving
    # at the highest speed its lanes allow it, waiting included. Empty in older logs.
    time_loss_s: list[float] = msgspec.field(default_factory=list)
    # Vehicles whose departure time has come but that SUMO could not yet insert (their
    # entry lane was full): a queue beyond the network's edge. None in older logs.
    waiting_to_enter: int | None = None


class Departed(msgspec.Struct, frozen=True, kw_only=True):
    vehicles: list[Spawn]
    # SUMO's departDelay of each vehicle, s: how long after its departure time it could be
    # inserted (the entry lane was full until then). Empty in older logs.
    depart_delay_s: list[float] = msgspec.field(default_factory=list)


def depart_delays(rec: Departed, t_ns: int) -> list[float]:
    """The record's depart delays, one per vehicle, or [] in older logs; a column of
    another length is an error."""
    delays = rec.depart_delay_s
    if delays and len(delays) != len(rec.vehicles):
        raise ValueError(f"departures at {t_ns / 1e9:g} s: {len(delays)} depart delays for "
                         f"{len(rec.vehicles)} vehicles")
    return delays


class NotEntered(msgspec.Struct, frozen=True, kw_only=True):
    """At the run's end: the vehicles due to depart that never got into the network, with
    how long each had waited for it (SUMO's departDelay so far) (columnar)."""

    ids: list[str]
    station_type: list[str]
    waited_s: list[float]


class Arrived(msgspec.Struct, frozen=True, kw_only=True):
    ids: list[str]


class Collision(msgspec.Struct, frozen=True, kw_only=True):
    """A collision SUMO reported (each pair once, at its first step)."""

    collider: str
    victim: str
    kind: str  # SUMO's collision type, e.g. "collision", "junction"
    lane_id: str
    pos_m: float
    collider_speed_mps: float
    victim_speed_mps: float


class Collisions(msgspec.Struct, frozen=True, kw_only=True):
    collisions: list[Collision]


class Transmitted(msgspec.Struct, frozen=True, kw_only=True):
    """Every frame sent in step k, in (sender, seq) order."""

    frames: list[AnyFrame]


class Relayed(msgspec.Struct, frozen=True, kw_only=True):
    """Frames of other stations an attacker's radio sent again in step k, as they were
    (their sender, sequence number and envelope): each frame, the agent whose radio sent
    it and when (docs/attacks.md, `ev_replay`). Not in /v2x/tx, which holds each frame
    once, as its sender sent it."""

    radio: list[str]
    sent_ns: list[int]
    frames: list[AnyFrame]


class Delivered(msgspec.Struct, frozen=True, kw_only=True):
    """Frame copies handed to receivers in step k (columnar)."""

    frame_type: list[str]
    sender: list[str]
    seq: list[int]
    receiver: list[str]
    latency_ns: list[int]  # arrival time decided by the channel minus the true send time
    # Sender to receiver when it was sent, m, to 0.1 m (empty in older logs).
    distance_m: list[float] = msgspec.field(default_factory=list)
    # When it was sent, truly (a header's send time may be off: a skewed clock), ns.
    sent_ns: list[int] = msgspec.field(default_factory=list)


class Dropped(msgspec.Struct, frozen=True, kw_only=True):
    """Frame copies that did not reach a receiver, with the reason (columnar): the
    channel's (out_of_range, loss), the medium's (receiver_left) or a fault's name."""

    frame_type: list[str]
    sender: list[str]
    seq: list[int]
    receiver: list[str]
    reason: list[str]
    distance_m: list[float] = msgspec.field(default_factory=list)  # as in Delivered


class FaultEvent(msgspec.Struct, frozen=True, kw_only=True):
    name: str  # the fault's name (the reason its drops carry)
    kind: str
    event: str  # "start" or "end"


class FaultEvents(msgspec.Struct, frozen=True, kw_only=True):
    """Faults of the profile that started or ended in this step."""

    events: list[FaultEvent]


class Rejected(msgspec.Struct, frozen=True, kw_only=True):
    """Messages on the run's keys that were not accepted (malformed, foreign, ...)."""

    reason: str
    count: int


class SecurityVerdicts(msgspec.Struct, frozen=True, kw_only=True):
    """A secured run's verdicts on the copies its hosts screened in step k, before any
    agent saw them (docs/security.md): the copies by verdict (`accepted` too), each
    rejected copy (columnar), the frames signed and the signature checks made."""

    verdicts: dict[str, int]
    frame_type: list[str]
    sender: list[str]
    seq: list[int]
    receiver: list[str]
    verdict: list[str]
    signed: int = 0
    verified: int = 0


class Commands(msgspec.Struct, frozen=True, kw_only=True):
    host: str
    commands: list[AnyCommand]


class LightState(msgspec.Struct, frozen=True, kw_only=True):
    tls_id: str
    state: str


class AgentLogs(msgspec.Struct, frozen=True, kw_only=True):
    logs: list[AgentLog]


RUN_ENDED = -1  # Progress.segment of the run's normal end: the whole profile was run
RUN_ABORTED = -2  # ... of a run aborted on a failure (a dead or silent host)


class Progress(msgspec.Struct, frozen=True, kw_only=True):
    """Wall-clock time spent so far, written when a segment (or the run) ends."""

    segment: int  # RUN_ENDED at the run's normal end, RUN_ABORTED when it was aborted
    wall_s: float


TOPICS: dict[str, type[msgspec.Struct]] = {
    "/run/setup": RunSetup,
    "/map/junction": JunctionRecord,
    "/sim/ground_truth": GroundTruth,
    "/sim/departed": Departed,
    "/sim/arrived": Arrived,
    "/sim/not_entered": NotEntered,
    "/sim/collisions": Collisions,
    "/sim/light": LightState,
    "/v2x/tx": Transmitted,
    "/v2x/relayed": Relayed,
    "/v2x/delivered": Delivered,
    "/v2x/dropped": Dropped,
    "/v2x/rejected": Rejected,
    "/v2x/security": SecurityVerdicts,
    "/faults": FaultEvents,
    "/cmd": Commands,
    "/agents/log": AgentLogs,
    "/run/progress": Progress,
}
