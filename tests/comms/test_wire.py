"""Frames and protocol messages on the wire: JSON round trips, garbage, schemas."""

from __future__ import annotations

import json

import msgspec
import pytest

from comms import wire
from comms.frames import (
    FRAME_TYPES,
    MAX_ABS_INTEGER,
    MAX_ABS_QUANTITY,
    AnyFrame,
    Beacon,
    Frame,
    Reservation,
    frame_schema,
    frame_type_name,
)
from tests import factories as f

EXAMPLES: list[AnyFrame] = [
    f.beacon(seq=3, t_ns=1_200_000_000),
    f.reservation(dest=("v1", "v2"), seq=4, t_ns=2_000_000_000, revision=2),
    f.ev_request(seq=5),
    f.ev_ack(seq=6, request_seq=5),
    f.ev_clear(seq=7),
    f.signal_state(seq=8),
]

_any_frame = msgspec.json.Decoder(AnyFrame)


def test_examples_cover_every_frame_type() -> None:
    assert sorted(frame_type_name(x) for x in EXAMPLES) == sorted(FRAME_TYPES)


@pytest.mark.parametrize("frame", EXAMPLES, ids=frame_type_name)
def test_frame_round_trip_through_json(frame: Frame) -> None:
    data = wire.encode(frame)
    assert json.loads(data)["type"] == frame_type_name(frame)
    back = _any_frame.decode(data)
    assert type(back) is type(frame)
    assert back == frame


def test_frame_decodes_to_its_type_from_the_tag() -> None:
    data = wire.encode(f.beacon())
    with pytest.raises(msgspec.ValidationError):
        msgspec.json.decode(data, type=Reservation)
    assert isinstance(msgspec.json.decode(data, type=Beacon), Beacon)


def test_tick_round_trip() -> None:
    tick = wire.Tick(
        k=12,
        t_ns=1_200_000_000,
        spawned=(f.spawn("v1"), f.spawn("ev1", station="ev", route=("E_in", "W_out"))),
        removed=("v0",),
        states=(f.state("v1"), f.state("ev1", lane_id="E_in_0", xy=(60.0, 0.0))),
        receivers=("ev1", "v1"),
        deliveries=tuple(
            wire.Delivery(arrival_t_ns=1_100_000_000 + i, to=(0, 1), frame=frame)
            for i, frame in enumerate(EXAMPLES)
        ),
    )
    back = wire.decode_tick(wire.encode(tick))
    assert back == tick
    assert [type(d.frame) for d in back.deliveries] == [type(x) for x in EXAMPLES]
    # VehicleState is array-like on the wire (small ticks).
    assert isinstance(json.loads(wire.encode(tick))["states"][0], list)


def test_done_round_trip() -> None:
    done = wire.Done(
        host="h1",
        k=12,
        frames=wire.pack_frames(EXAMPLES),  # type: ignore[arg-type]
        commands=(
            wire.SetSpeed(vehicle_id="v1", speed_mps=8.5),
            wire.SetSpeedMode(vehicle_id="v1", speed_mode=23),
            wire.SetLaneChangeMode(vehicle_id="v1", lane_change_mode=513),
            wire.SetLight(tls_id="C", state=f.NS_GREEN),
        ),
        listening=(
            wire.Listening(agent_id="v1", listens=("Reservation",)),
            wire.Listening(agent_id="itc", listens=("Beacon", "EvRequest:ev")),
        ),
        logs=(wire.AgentLog(agent_id="itc", topic="view", data={"vehicles": 3, "evs": 1}),),
    )
    back = wire.decode_done(wire.encode(done))
    assert back.frames == done.frames  # the frames stay raw JSON until the driver unpacks them
    assert back == done
    assert wire.unpack_frames(back.frames) == EXAMPLES
    assert [type(x) for x in wire.unpack_frames(back.frames)] == [type(x) for x in EXAMPLES]
    assert [type(c) for c in back.commands] == [wire.SetSpeed, wire.SetSpeedMode,
                                               wire.SetLaneChangeMode, wire.SetLight]


def test_ready_round_trip_carries_the_protocol_version() -> None:
    back = wire.decode_ready(wire.encode(wire.Ready(host="h1")))
    assert back == wire.Ready(host="h1", protocol=wire.PROTOCOL_VERSION)


@pytest.mark.parametrize("data", [b"", b"garbage", b"\xff\xfe\x00", b"{", b"[1, 2, 3]", b"null"])
def test_garbage_raises_decode_error(data: bytes) -> None:
    # The clock catches msgspec.DecodeError: every bad payload must raise exactly that family.
    for decode in (wire.decode_done, wire.decode_tick, wire.decode_ready):
        with pytest.raises(msgspec.DecodeError):
            decode(data)


@pytest.mark.parametrize(
    "data",
    [
        b'{"host": "h1"}',  # k is missing
        b'{"host": "h1", "k": "one"}',
        b'{"host": "h1", "k": 1, "frames": [1, 2',  # truncated
        b'{"host": "h1", "k": 1, "commands": [{"type": "SetSpeed", "vehicle_id": 3}]}',
    ],
)
def test_well_formed_json_of_the_wrong_shape_raises_decode_error(data: bytes) -> None:
    with pytest.raises(msgspec.DecodeError):
        wire.decode_done(data)


@pytest.mark.parametrize(
    "frames", [b"{}", b"[1]", b'[{"type": "Bogus"}]', b'[{"type": "Beacon", "sender_id": "v1"}]'],
)
def test_a_malformed_frame_list_fails_only_when_unpacked(frames: bytes) -> None:
    # The Done itself decodes (its host and step count); its frames are rejected on their own.
    done = wire.decode_done(b'{"host": "h1", "k": 1, "frames": ' + frames + b"}")
    assert (done.host, done.k) == ("h1", 1)
    with pytest.raises(msgspec.DecodeError):
        wire.unpack_frames(done.frames)
    with pytest.raises(msgspec.DecodeError):
        wire.unpack_frames(b"garbage")


def test_tick_is_not_a_done() -> None:
    tick = wire.encode(wire.Tick(k=1, t_ns=100))
    with pytest.raises(msgspec.DecodeError):
        wire.decode_done(tick)


@pytest.mark.parametrize("name", sorted(FRAME_TYPES))
def test_json_schema_of_each_frame_type(name: str) -> None:
    frame_type = FRAME_TYPES[name]
    schema = frame_schema(frame_type)
    json.dumps(schema)  # a plain JSON document
    body = schema["$defs"][name]
    assert schema["$ref"] == f"#/$defs/{name}"
    assert body["type"] == "object"
    fields = set(frame_type.__struct_fields__)
    assert set(body["properties"]) == fields | {"type"}
    assert body["properties"]["type"] == {"enum": [name]}
    header = {"sender_id", "station_type", "seq", "send_t_ns", "pos_x_m", "pos_y_m"}
    assert header | {"type"} <= set(body["required"])
    assert "dest" not in body["required"]
    # Every key of an encoded example is described by the schema.
    example = next(x for x in EXAMPLES if frame_type_name(x) == name)
    assert set(json.loads(wire.encode(example))) <= set(body["properties"])


@pytest.mark.parametrize(("field", "value"), [
    ("length_m", 1e308), ("pos_x_m", -1.01e6), ("speed_mps", float("inf")),
    ("seq", 2**63 - 1), ("send_t_ns", 2**62 + 1), ("reservation_rev", -(2**63)),
])
def test_a_frame_with_a_number_outside_the_domain_does_not_decode(field: str, value: float) -> None:
    data = wire.encode(msgspec.structs.replace(f.beacon(), **{field: value}))
    with pytest.raises(msgspec.ValidationError):
        wire.decode_frame(data)
    with pytest.raises(msgspec.ValidationError):
        wire.unpack_frames(b"[" + data + b"]")


def test_a_frame_at_the_edges_of_the_domain_decodes() -> None:
    edge = msgspec.structs.replace(f.beacon(), length_m=MAX_ABS_QUANTITY,
                                   pos_x_m=-MAX_ABS_QUANTITY, seq=MAX_ABS_INTEGER,
                                   send_t_ns=-MAX_ABS_INTEGER)
    assert wire.decode_frame(wire.encode(edge)) == edge
    schema = frame_schema(Beacon)["$defs"]["Beacon"]["properties"]
    assert schema["length_m"]["maximum"] == MAX_ABS_QUANTITY  # the domain is in the schema


@pytest.mark.parametrize("frame", EXAMPLES, ids=frame_type_name)
def test_a_damaged_copy_never_decodes_wherever_the_damage(frame: Frame) -> None:
    """wire.damage replaces the middle byte and the closing brace; with the brace, no
    byte's damage decodes. The middle byte alone did, in a key msgspec skips unread."""
    import base64

    data = wire.encode(msgspec.structs.replace(frame, dest=("v1",)))
    alone = 0
    for i in range(len(data) - 1):
        with pytest.raises(msgspec.DecodeError):
            wire.decode_frame(data[:i] + b"\xff" + data[i + 1:-1] + b"\xff")
        try:
            wire.decode_frame(data[:i] + b"\xff" + data[i + 1:])
            alone += 1
        except msgspec.DecodeError:
            pass
    assert alone > 0  # "dest" is a key with a default: its damage went unseen
    with pytest.raises(msgspec.DecodeError):
        wire.decode_frame(base64.b64decode(wire.damage(data)))


def test_a_delivery_names_its_receivers_by_index_and_beyond_them_does_not_decode() -> None:
    frame = f.beacon("v9")
    tick = wire.Tick(k=1, t_ns=10**8, receivers=("ev1", "v1", "v2"),
                     deliveries=(wire.Delivery(arrival_t_ns=10**8, to=(0, 2),
                                               frame=frame),))  # type: ignore[arg-type]
    back = wire.decode_tick(wire.encode(tick))
    assert wire.names_of(back.receivers, back.deliveries[0]) == ("ev1", "v2")
    assert b'"to":[0,2]' in wire.encode(tick)  # no receiver's id per copy
    for bad in (b'"to":[0,3]', b'"to":[-1]'):
        with pytest.raises(msgspec.ValidationError):
            wire.decode_tick(wire.encode(tick).replace(b'"to":[0,2]', bad))
