"""Messages of the lock-step protocol (docs/design.md §4), as they travel over Zenoh.

All are JSON. Per step k the driver sends each host one `Tick` on
`vtl/<run>/clock/<host>`; the host answers with one `Done` on
`vtl/<run>/done/<host>` that carries the frames its agents transmitted in step
k and their actuation commands. Frames inside are ordinary frame objects
(comms.frames), each with its own sender and sequence number. See docs/wire.md.
"""

from __future__ import annotations

import base64
from collections.abc import Iterator
from typing import Annotated, Any, Union

import msgspec
from msgspec import UNSET, UnsetType

from comms.frames import AnyFrame, StationType
from comms.kinematics import VehicleLimits
from comms.security.envelope import SecurityReport

# 2: Done.listening (listen sets that change during a run); 3: the SetLaneChangeMode command;
# 4: no Done.joined or Done.left (who is on the air comes from the simulation and the
# scenario; a host only says what its agents listen to, a new agent's first set included);
# Spawn.limits (the vehicle's own acceleration, braking and top speed); SetDisplay;
# the faults of nodes in Tick (paused, restart, clock_offsets_ns), damaged deliveries
# (Delivery.damaged) and what a host's decoders refused (Done.rejected); 6: every Tick,
# Ready and Done carries a proof of its origin in its Zenoh attachment (comms.bus_auth),
# a Done the number of the tick it answers; a set-up query may ask for one; a host's
# Done.rejected also says what its clock refused (tick_malformed, tick_bad_proof,
# tick_replayed); 7: a Delivery's receivers (`to`) by their index in its Tick's
# `receivers`, not by name (at broadcast a tick carries tens of thousands of copies)
PROTOCOL_VERSION = 7


class VehicleState(msgspec.Struct, frozen=True, array_like=True):
    """Ground truth of one vehicle, given only to the agent of that vehicle.

    array_like: encoded as a JSON array in field order, to keep ticks small.
    """

    vehicle_id: str
    x_m: float
    y_m: float
    speed_mps: float
    accel_mps2: float
    heading_deg: float
    lane_id: str
    lane_pos_m: float
    dist_to_stop_m: float  # to the stop line of the controlled junction; -1 off the approaches


class Spawn(msgspec.Struct, frozen=True, kw_only=True):
    """A vehicle that departed in this step: its agent is to be created, knowing its own
    type's specification."""

    vehicle_id: str
    type_id: str
    station_type: StationType
    route: tuple[str, ...]
    length_m: float
    limits: VehicleLimits


Index = Annotated[int, msgspec.Meta(ge=0)]


class Delivery(msgspec.Struct, frozen=True, kw_only=True):
    """A frame handed to some of the host's agents in this step: the frame, or, when a
    fault corrupted the copy, the damaged bytes the receiver got (base64), which do not
    decode: the host rejects and counts them. Its receivers are given by their index in
    the tick's `receivers` (at 802.11p's broadcast every car hears every car: a name per
    copy would be most of a tick)."""

    arrival_t_ns: int  # arrival time decided by the channel (<= the tick's t_ns)
    to: tuple[Index, ...]  # receiving agents, as indices into Tick.receivers (ascending)
    frame: AnyFrame | None = None
    damaged: str = ""


class Deliveries(msgspec.Struct, frozen=True, kw_only=True):
    """One host's copies of a step as its tick carries them: the agents they go to
    (sorted) and the deliveries, whose `to` index those."""

    receivers: tuple[str, ...] = ()
    items: tuple[Delivery, ...] = ()

    def to(self, delivery: Delivery) -> tuple[str, ...]:
        """A delivery's receivers by name."""
        return names_of(self.receivers, delivery)

    def __len__(self) -> int:
        return len(self.items)

    def __iter__(self) -> Iterator[Delivery]:
        return iter(self.items)

    def __getitem__(self, i: int) -> Delivery:
        return self.items[i]


def names_of(receivers: tuple[str, ...], delivery: Delivery) -> tuple[str, ...]:
    """A delivery's receivers by name, given the receivers of its tick."""
    return tuple(receivers[i] for i in delivery.to)


class Tick(msgspec.Struct, frozen=True, kw_only=True):
    """Step k for one host; an event tick (`event`) hands over only the copies that
    arrived within the step for agents that react to them at once: each such agent runs
    at the arrival of its last one, on its state of the step, and sends what it reacts
    with then."""

    k: int
    t_ns: int
    stop: bool = False  # the run is over: the host answers nothing and exits
    event: bool = False
    spawned: tuple[Spawn, ...] = ()
    removed: tuple[str, ...] = ()
    states: tuple[VehicleState, ...] = ()
    receivers: tuple[str, ...] = ()  # the agents of the deliveries, sorted: `to` indexes it
    deliveries: tuple[Delivery, ...] = ()  # sorted by (arrival time, sender, seq)
    # Faults of the nodes (comms.fault_profile): agents that do not run in this step (a
    # road-side unit out), agents to build anew, their state lost (it restarted), and
    # agents whose clocks are off by so much (ns; they see and stamp t_ns + offset).
    paused: tuple[str, ...] = ()
    restart: tuple[str, ...] = ()
    clock_offsets_ns: dict[str, int] = {}


class SetSpeed(msgspec.Struct, frozen=True, kw_only=True, tag=True):
    """Hold a speed (SUMO still keeps safe car following); speed < 0 gives control back."""

    vehicle_id: str
    speed_mps: float


class SetSpeedMode(msgspec.Struct, frozen=True, kw_only=True, tag=True):
    """SUMO speed mode bits of one vehicle (e.g. to release right of way at the junction)."""

    vehicle_id: str
    speed_mode: int


class SetLaneChangeMode(msgspec.Struct, frozen=True, kw_only=True, tag=True):
    """SUMO lane change mode bits of one vehicle (e.g. to keep it in its lane)."""

    vehicle_id: str
    lane_change_mode: int


class SetLight(msgspec.Struct, frozen=True, kw_only=True, tag=True):
    """Show a link-state string on a physical traffic light."""

    tls_id: str
    state: str


class SetDisplay(msgspec.Struct, frozen=True, kw_only=True, tag=True):
    """What a vehicle's in-vehicle display shows of a virtual light: the link-state string
    it obeys ("": no live light, so it must stop before the line)."""

    vehicle_id: str
    state: str


AnyCommand = Union[SetSpeed, SetSpeedMode, SetLaneChangeMode, SetLight, SetDisplay]  # noqa: UP007


class Listening(msgspec.Struct, frozen=True, kw_only=True):
    """An agent's radio now listens to these topics (from this step's frames on).

    A topic is a frame type name (`Beacon`) or a frame type narrowed to the senders of
    one station type (`Beacon:ev`). A new agent listens to nothing until its host says."""

    agent_id: str
    listens: tuple[str, ...]
    # The frame types it reacts to at their arrival, within the step (sub-step events,
    # docs/wire.md): a copy of one that arrives before the next step is handed over at
    # once, in an event tick. The rest wait for the next step's tick.
    reacts: tuple[str, ...] = ()


class AgentLog(msgspec.Struct, frozen=True, kw_only=True):
    """An agent's own diagnostics (controller decisions, its view), for the recorder."""

    agent_id: str
    topic: str  # e.g. "decision", "view"
    data: dict[str, Any]


class Done(msgspec.Struct, frozen=True, kw_only=True):
    """A host has finished step k.

    `frames` is the JSON array of the frames transmitted, kept as raw bytes so that the
    driver decodes them on its own (a malformed frame list rejects only the frames) and
    the recorder can store them without encoding them again. Build it with `pack_frames`.
    """

    host: str
    k: int
    frames: msgspec.Raw = msgspec.Raw(b"[]")
    commands: tuple[AnyCommand, ...] = ()
    listening: tuple[Listening, ...] = ()  # agents whose listen set changed in this step
    logs: tuple[AgentLog, ...] = ()
    # what the host's decoders refused (damaged frames), and since its last answer its
    # clock (ticks that did not decode, had no valid proof, or came again: tick_*)
    rejected: dict[str, int] = {}
    # A secured run (docs/security.md): the verdicts on the copies it screened, the frames
    # it signed. Unset (not encoded) in a run without security.
    security: SecurityReport | UnsetType = UNSET
    # Frames of other stations that its agents' radios send again as they were (an
    # attacker's replay): per agent, the JSON array of them (`pack_frames`). Unset (not
    # encoded) when there are none.
    relayed: dict[str, msgspec.Raw] | UnsetType = UNSET



class Ready(msgspec.Struct, frozen=True, kw_only=True):
    """A host is subscribed and waits for its first tick."""

    host: str
    protocol: int = PROTOCOL_VERSION


class RunInfo(msgspec.Struct, frozen=True, kw_only=True):
    """What a query on `vtl/<run>/setup` answers: how to join the run, for a host that it
    did not start (docs/wire.md). `hosts` holds each external host's spec, as a built-in
    host of the same name would get it (its role, the junction's map, its own config)."""

    run_id: str
    protocol: int = PROTOCOL_VERSION
    step_ns: int
    hosts: dict[str, msgspec.Raw]


def damage(data: bytes) -> str:
    """A frame's bytes as a damaged copy carries them, base64-encoded for the tick: the
    byte in the middle and the last one (the object's closing brace) replaced by 0xFF.
    The middle byte alone is not enough: in a key the decoder skips as unknown (a field
    with a default: "signature" of a certificate, "dest"), msgspec does not look at it,
    and the damaged copy decoded as a changed frame. An object that never closes does
    not decode."""
    mid = len(data) // 2
    damaged = data[:mid] + b"\xff" + data[mid + 1:-1] + b"\xff"
    return base64.b64encode(damaged).decode("ascii")


def decode_frame(data: bytes) -> AnyFrame:
    """One frame's JSON; raises msgspec.DecodeError (or ValidationError) if malformed."""
    return _frame_decoder.decode(data)


_encoder = msgspec.json.Encoder()
_frames_decoder = msgspec.json.Decoder(list[AnyFrame])
_raw_list_decoder = msgspec.json.Decoder(list[msgspec.Raw])
_frame_decoder = msgspec.json.Decoder(AnyFrame)
_tick_decoder = msgspec.json.Decoder(Tick)
_done_decoder = msgspec.json.Decoder(Done)
_ready_decoder = msgspec.json.Decoder(Ready)


def encode(message: msgspec.Struct) -> bytes:
    return _encoder.encode(message)


def decode_tick(data: bytes) -> Tick:
    """A Tick; raises msgspec.ValidationError (a DecodeError) if a delivery's receiver is
    beyond its receivers."""
    tick = _tick_decoder.decode(data)
    top = max(map(max, filter(None, (d.to for d in tick.deliveries))), default=-1)
    if top >= len(tick.receivers):
        raise msgspec.ValidationError(f"a delivery to receiver {top} of a tick of "
                                      f"{len(tick.receivers)} receivers")
    return tick


def decode_done(data: bytes) -> Done:
    return _done_decoder.decode(data)


def encode_frames(frames: list[AnyFrame] | tuple[AnyFrame, ...]) -> bytes:
    return _encoder.encode(frames)


def pack_frames(frames: list[AnyFrame] | tuple[AnyFrame, ...]) -> msgspec.Raw:
    return msgspec.Raw(_encoder.encode(frames))


def unpack_frames(raw: msgspec.Raw | bytes) -> list[AnyFrame]:
    """The frames of a Done; raises msgspec.DecodeError (or ValidationError) if malformed."""
    return _frames_decoder.decode(raw)


def split_frames(raw: msgspec.Raw | bytes) -> list[msgspec.Raw]:
    """The items of a Done's frame list, each undecoded (to decode one by one when the
    list does not decode as a whole); raises msgspec.DecodeError if it is no JSON array."""
    return _raw_list_decoder.decode(raw)


def decode_ready(data: bytes) -> Ready:
    return _ready_decoder.decode(data)


def decode_run_info(data: bytes) -> RunInfo:
    return msgspec.json.decode(data, type=RunInfo)
