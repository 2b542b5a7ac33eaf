"""V2X frame types (IEEE 802.11p / ETSI ITS-G5 style), the only things agents exchange.

Every frame carries the header of docs/design.md §5: sender id, station type, sequence
number, send time and the sender's position. On the wire a frame is a JSON object
whose `"type"` field names its class (`"Beacon"`, `"Reservation"`, ...); the JSON
Schema of each type is `frame_schema(FrameType)`.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

import msgspec
from msgspec import UNSET, UnsetType

from comms.security.envelope import Envelope

StationType = Literal["car", "ev", "rsu"]
"""What kind of station sent a frame: a car, an emergency vehicle, a road-side unit."""

# The domain of a frame's numbers. JSON carries any finite number (msgspec ints up to
# 2^64 - 1), but no quantity a station can mean exceeds these in magnitude: metres,
# m/s, m/s^2 and degrees up to 10^6 (a thousand kilometres), times, sequence numbers and
# revisions up to 2^62 (ns: 146 years). Beyond them a receiver's arithmetic would
# overflow (a car 1e308 m long crosses in an infinite time), so a frame outside them does
# not decode: whoever decodes it refuses and counts it, like any malformed frame. Inside
# them, whether a value is plausible is for misbehaviour detection to judge.
MAX_ABS_QUANTITY = 1e6
MAX_ABS_INTEGER = 2**62
Quantity = Annotated[float, msgspec.Meta(ge=-MAX_ABS_QUANTITY, le=MAX_ABS_QUANTITY)]
Integer = Annotated[int, msgspec.Meta(ge=-MAX_ABS_INTEGER, le=MAX_ABS_INTEGER)]


class Frame(msgspec.Struct, frozen=True, kw_only=True, tag_field="type", tag=True):
    """Header fields shared by every frame."""

    sender_id: str
    station_type: StationType
    seq: Integer  # per-sender sequence number, from 0
    send_t_ns: Integer  # sim time of transmission
    pos_x_m: Quantity  # sender position at send time (SUMO network coordinates)
    pos_y_m: Quantity
    dest: tuple[str, ...] = ()  # addressees; empty means broadcast
    # Its security envelope (application id, signer certificate, signature; added by the
    # sender's host in a secured run, docs/security.md). Unset: not encoded at all, so an
    # unsecured frame's bytes are as they always were.
    security: Envelope | UnsetType = UNSET


class Beacon(Frame, frozen=True, kw_only=True):
    """Periodic status message (BSM/CAM-like), 10 Hz by default."""

    heading_deg: Quantity  # SUMO convention: 0 = north, clockwise
    speed_mps: Quantity
    accel_mps2: Quantity
    lane_id: str
    dist_to_stop_m: Quantity  # distance to the stop line ahead; -1 when not on an approach
    next_edge_id: str  # edge the vehicle intends to take after the junction ("" if none)
    turn: str  # intended movement at the junction: "s", "l", "r", "" if unknown
    length_m: Quantity
    reservation_rev: Integer = -1  # revision of the reservation the vehicle holds (-1: none)
    # Its late report: how much later than its own time in that reservation it reaches the
    # stop line even going all out from its state (its own type's limits), ns; 0 when it
    # can make its time (or holds none). Sent at once when it falls late. At most
    # LATE_REPORT_MAX_NS: a vehicle later than that says so; a report beyond it is no
    # vehicle's (a broken or lying radio) and is not taken (itc/vtl_ev.py).
    late_ns: Integer = 0


LATE_REPORT_MAX_NS = 120 * 1_000_000_000  # Beacon.late_ns: two minutes, seconds at most in fact


class Reservation(Frame, frozen=True, kw_only=True):
    """A crossing slot granted by the ITC to a platoon: `dest` lists its members, front first.

    Member i may cross the stop line from arrive_t_ns + i * headway_ns until
    late_tolerance_ns after that; the platoon has left the junction by clear_t_ns.
    """

    platoon_id: str
    arrive_t_ns: Integer  # reserved time of the leader at the stop line
    clear_t_ns: Integer  # time by which the platoon has left the junction
    target_speed_mps: Quantity  # the leader's speed to arrive at arrive_t_ns
    valid_until_ns: Integer  # after this the reservation is void (vehicle must stop)
    revision: Integer = 0  # unique and increasing per ITC: the newest one a vehicle hears wins
    headway_ns: Integer = 0  # between members at the stop line
    late_tolerance_ns: Integer = 0  # a member may enter this long after its own time
    # The lowest speed at the stop line the slot counts on (its exit bounds): a member
    # that is never early reaches the line no slower (kinematics.line_speed_floor).
    min_line_speed_mps: Quantity = 0.0


class EvRequest(Frame, frozen=True, kw_only=True):
    """An emergency vehicle asks for priority."""

    lane_id: str
    dist_to_stop_m: Quantity
    next_edge_id: str
    eta_ns: Integer  # expected arrival time at the stop line


class EvAck(Frame, frozen=True, kw_only=True):
    """The controller (ITC or VTL leader) acknowledges an EvRequest."""

    ev_id: str
    request_seq: Integer


class EvClear(Frame, frozen=True, kw_only=True):
    """The emergency vehicle has crossed; priority can end."""

    lane_id: str


class SignalState(Frame, frozen=True, kw_only=True):
    """SPaT-like state of a (physical or virtual) traffic light."""

    tls_id: str
    state: str  # SUMO link-state string, one character per link index
    phase: Integer
    next_change_t_ns: Integer  # -1 when unknown
    # vtl-pic: the vehicle that runs this virtual light (the sender, or its successor
    # during a hand-over); "" for a physical light.
    leader_id: str = ""


AnyFrame = Union[Beacon, Reservation, EvRequest, EvAck, EvClear, SignalState]  # noqa: UP007
FRAME_TYPES: dict[str, type[Frame]] = {
    cls.__name__: cls for cls in (Beacon, Reservation, EvRequest, EvAck, EvClear, SignalState)
}


def frame_type_name(frame: Frame) -> str:
    return type(frame).__name__


def frame_schema(frame_type: type[Frame]) -> dict:
    """JSON Schema of one frame type (the same document MCAP stores)."""
    return msgspec.json.schema(frame_type)
