"""Hypothesis strategies for the fuzzing suite: valid messages of the wire, their bytes
mutated, their JSON mutated field by field, and frames that decode but say anything."""

from __future__ import annotations

import random
from typing import Any, Literal, get_args, get_origin

import msgspec
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from comms import wire
from comms.frames import FRAME_TYPES, Frame
from comms.kinematics import VehicleLimits
from tests import factories as f

STEP = f.STEP_NS
IDS = ("itc", "v1", "v2", "ev1", "x9", "", "v1 ", "ïd", "a" * 80)
LANES = ("N_in_0", "E_in_0", "S_in_0", "W_in_0", ":C_3_0", "N_out_0", "", "nowhere_7",
         "N_in", "_0")
EDGES = ("N_in", "S_out", "E_out", "W_out", "N_out", "", "ghost")
STATES = ("GGgrrrGGgrrr", "rrrGGgrrrGGg", "yyyyyyyyyyyy", "rrrrrrrrrrrr", "", "G", "x" * 40)

# Numbers as a mutated frame may carry them: ordinary, extreme, infinite (a JSON 1e999).
FLOATS = st.one_of(
    st.floats(-1e4, 1e4, allow_nan=False),
    st.sampled_from([0.0, -0.0, -1.0, 1e-300, 1e300, -1e300, float("inf"), float("-inf")]),
    st.floats(allow_nan=False),
)
INTS = st.one_of(st.integers(-10, 10**12), st.sampled_from([-1, 0, 2**63 - 1, -(2**63)]),
                 st.integers(-(2**63), 2**63 - 1))
TEXT = st.one_of(st.sampled_from(IDS + LANES + EDGES + STATES), st.text(max_size=20))


def _field_strategy(name: str, annotation: Any) -> st.SearchStrategy[Any]:
    if name == "security":
        return st.just(msgspec.UNSET)
    if annotation is float:
        return FLOATS
    if annotation is int:
        return INTS
    if annotation is str:
        if name.endswith("lane_id"):
            return st.one_of(st.sampled_from(LANES), TEXT)
        if name.endswith("edge_id"):
            return st.one_of(st.sampled_from(EDGES), TEXT)
        if name == "state":
            return st.one_of(st.sampled_from(STATES), TEXT)
        if name == "turn":
            return st.sampled_from(("s", "l", "r", "", "u", "sl"))
        return st.one_of(st.sampled_from(IDS), TEXT)
    if get_origin(annotation) is Literal:
        return st.sampled_from(get_args(annotation))
    if get_origin(annotation) is tuple:
        return st.lists(st.sampled_from(IDS), max_size=4).map(tuple)
    raise AssertionError(f"no strategy for {name}: {annotation}")


def _builds(cls: type[Frame]) -> st.SearchStrategy[Frame]:
    hints = {fi.name: _field_strategy(fi.name, fi.type) for fi in msgspec.structs.fields(cls)}
    return st.fixed_dictionaries(hints).map(lambda kw: cls(**kw))


# Any frame that decodes: every type, any field values of the right types.
FRAMES: st.SearchStrategy[Frame] = st.one_of(*(_builds(c) for c in FRAME_TYPES.values()))

# Values a JSON field may be mutated to.
JSON_VALUES = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70),
              st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=12)),
    lambda inner: st.one_of(st.lists(inner, max_size=3),
                            st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=6,
)


def _seed_frames() -> list[Frame]:
    return [f.beacon("v1", seq=3, t_ns=STEP), f.reservation(("v1", "v2"), seq=1, t_ns=STEP),
            f.ev_request("ev1", seq=2, t_ns=STEP), f.ev_ack("ev1", t_ns=STEP),
            f.ev_clear("ev1", t_ns=STEP), f.signal_state(t_ns=STEP)]


def seed_messages() -> dict[str, bytes]:
    """One valid message of each kind the run's bus and air carry."""
    frames = _seed_frames()
    tick = wire.Tick(
        k=3, t_ns=3 * STEP, spawned=(f.spawn("v2"), f.spawn("ev1", station="ev")),
        removed=("v9",), states=(f.state("v1"), f.state("ev1", lane_id="W_in_0")),
        deliveries=tuple(wire.Delivery(arrival_t_ns=3 * STEP - 10**6, to=("v1", "itc"),
                                       frame=x) for x in frames)  # type: ignore[arg-type]
        + (wire.Delivery(arrival_t_ns=3 * STEP, to=("v1",),
                         damaged=wire.damage(wire.encode(frames[0]))),),
        paused=("itc",), restart=("itc",), clock_offsets_ns={"v1": 5 * 10**6})
    done = wire.Done(host="vehicles", k=3, frames=wire.pack_frames(frames),  # type: ignore[arg-type]
                     commands=(wire.SetSpeed(vehicle_id="v1", speed_mps=3.0),
                               wire.SetLight(tls_id="C", state=f.NS_GREEN)),
                     listening=(wire.Listening(agent_id="v1", listens=("Beacon",)),),
                     logs=(wire.AgentLog(agent_id="v1", topic="view", data={"n": 1}),),
                     rejected={"corrupt_frame": 1})
    info = wire.RunInfo(run_id="r1", step_ns=STEP, hosts={"itc": msgspec.Raw(b'{"a":1}')})
    return {
        "tick": wire.encode(tick), "done": wire.encode(done),
        "frame": wire.encode(frames[0]), "frames": wire.encode_frames(frames),
        "ready": wire.encode(wire.Ready(host="itc")), "run_info": wire.encode(info),
    }


DECODERS = {
    "tick": wire.decode_tick, "done": wire.decode_done, "frame": wire.decode_frame,
    "frames": wire.unpack_frames, "ready": wire.decode_ready, "run_info": wire.decode_run_info,
}


@st.composite
def mutated_bytes(draw: st.DrawFn, data: bytes) -> bytes:
    """Bytes of a message with a few flips, insertions, deletions, a cut or a splice."""
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(("flip", "set", "insert", "delete", "cut", "splice")))
        i = draw(st.integers(0, max(len(out) - 1, 0)))
        if op == "flip" and out:
            out[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "set" and out:
            out[i] = draw(st.sampled_from(b'{}[]",:0-e.9 nt\\\xff\x00'))
        elif op == "insert":
            out[i:i] = draw(st.sampled_from([b",", b'"x":1', b"[", b"}", b"1e999", b"null",
                                             b'"', b"\\u0000", b"-", b"\xc3"]))
        elif op == "delete":
            del out[i:i + draw(st.integers(1, 8))]
        elif op == "cut":
            del out[i:]
        elif op == "splice":
            out[i:i + draw(st.integers(0, 6))] = draw(st.binary(max_size=8))
    return bytes(out)


@st.composite
def mutated_json(draw: st.DrawFn, data: bytes) -> bytes:
    """A message's JSON with a value somewhere replaced, a key removed or one added."""
    doc = msgspec.json.decode(data)
    node: Any = doc
    for _ in range(draw(st.integers(0, 5))):  # walk down a random path
        if isinstance(node, dict) and node:
            key = draw(st.sampled_from(sorted(node)))
            if isinstance(node[key], dict | list) and node[key]:
                node = node[key]
                continue
        elif isinstance(node, list) and node:
            child = node[draw(st.integers(0, len(node) - 1))]
            if isinstance(child, dict | list) and child:
                node = child
                continue
        break
    op = draw(st.sampled_from(("set", "set", "delete", "add")))
    if isinstance(node, dict) and node:
        key = draw(st.sampled_from(sorted(node)))
        if op == "delete":
            del node[key]
        elif op == "add":
            node[draw(st.text(max_size=8))] = draw(JSON_VALUES)
        else:
            node[key] = draw(JSON_VALUES)
    elif isinstance(node, list) and node:
        i = draw(st.integers(0, len(node) - 1))
        if op == "delete":
            del node[i]
        else:
            node[i] = draw(JSON_VALUES)
    return msgspec.json.encode(doc)


def limits() -> VehicleLimits:
    return f.CAR


def fast(n: int) -> settings:
    """n examples, derandomized (CI sees the same cases every time), no deadline."""
    return settings(max_examples=n, deadline=None, database=None, derandomize=True,
                    suppress_health_check=list(HealthCheck))


# -- fast mutators: one hypothesis example draws a seed, and a batch of cases follows from
# it (a case costs microseconds, not the milliseconds of a hypothesis draw)
_INSERTS = (b",", b'"x":1', b"[", b"}", b"1e999", b"null", b'"', b"\\u0000", b"-", b"\xc3",
            b"{}", b"[]", b"true", b'"rsu"', b"-9223372036854775809", b"1.5")
_SET = b'{}[]",:0-e.9 nt\\\xff\x00'


def mutate(rng: random.Random, data: bytes) -> bytes:
    """A few flips, insertions, deletions, a cut or a splice of a message's bytes."""
    out = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(6)
        i = rng.randrange(max(len(out), 1))
        if op == 0 and out:
            out[i] ^= 1 << rng.randrange(8)
        elif op == 1 and out:
            out[i] = _SET[rng.randrange(len(_SET))]
        elif op == 2:
            out[i:i] = rng.choice(_INSERTS)
        elif op == 3:
            del out[i:i + rng.randint(1, 8)]
        elif op == 4:
            del out[i:]
        else:
            out[i:i + rng.randint(0, 6)] = rng.randbytes(rng.randint(0, 8))
    return bytes(out)


_JSON_LEAVES: tuple[Any, ...] = (None, True, False, 0, -1, 1, 2**63, -(2**63), 0.5,
                                 -1e300, 1e300, "", "x", "rsu", "ev", "car", "Beacon", [], {},
                                 [1], {"type": "Beacon"}, "GGgrrr", 10**18)


def mutate_json(rng: random.Random, data: bytes) -> bytes:
    """A message's JSON with a value somewhere replaced, a key removed or one added."""
    doc = msgspec.json.decode(data)
    node: Any = doc
    for _ in range(rng.randint(0, 5)):
        children = (list(node.values()) if isinstance(node, dict) else
                    node if isinstance(node, list) else [])
        inner = [c for c in children if isinstance(c, dict | list) and c]
        if not inner:
            break
        node = rng.choice(inner)
    op = rng.randrange(4)
    value = rng.choice(_JSON_LEAVES)
    if isinstance(node, dict) and node:
        key = rng.choice(sorted(node))
        if op == 0:
            del node[key]
        elif op == 1:
            node[rng.choice(("x", "type", "k", "to", "frame", key + "_"))] = value
        else:
            node[key] = value
    elif isinstance(node, list) and node:
        i = rng.randrange(len(node))
        if op == 0:
            del node[i]
        else:
            node[i] = value
    return msgspec.json.encode(doc)


_RNG_FLOATS = (0.0, -0.0, -1.0, 1e-300, 1e300, -1e300, float("inf"), float("-inf"), 5.0, 40.0,
               -50.0, 13.9, 200.0, 1e9)
_RNG_INTS = (-1, 0, 1, 3, 2**63 - 1, -(2**63), 10**9, 10**12, 10**18, -(10**18))


def _maker(name: str, annotation: Any) -> Any:
    """How to draw a value of one field (rng -> value)."""
    if name == "security":
        return lambda rng: msgspec.UNSET
    if annotation is float:
        return lambda rng: (rng.choice(_RNG_FLOATS) if rng.random() < 0.5
                            else rng.uniform(-1e4, 1e4))
    if annotation is int:
        return lambda rng: (rng.choice(_RNG_INTS) if rng.random() < 0.5
                            else rng.randint(-10, 10**11))
    if annotation is str:
        pool = (LANES if name.endswith("lane_id") else EDGES if name.endswith("edge_id") else
                STATES if name == "state" else ("s", "l", "r", "", "u") if name == "turn"
                else IDS)
        return lambda rng: rng.choice(pool)
    if get_origin(annotation) is Literal:
        options = get_args(annotation)
        return lambda rng: rng.choice(options)
    if get_origin(annotation) is tuple:
        return lambda rng: tuple(rng.choice(IDS) for _ in range(rng.randrange(4)))
    raise AssertionError(f"no value for {name}: {annotation}")


_MAKERS = {name: [(fi.name, _maker(fi.name, fi.type)) for fi in msgspec.structs.fields(cls)]
           for name, cls in FRAME_TYPES.items()}
_TYPES = sorted(FRAME_TYPES)


def random_frame(rng: random.Random, frame_type: str | None = None) -> Frame:
    """A frame that decodes and says anything: any type, any values of its fields' types."""
    name = frame_type or rng.choice(_TYPES)
    return FRAME_TYPES[name](**{n: make(rng) for n, make in _MAKERS[name]})
