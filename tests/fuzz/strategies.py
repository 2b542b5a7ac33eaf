"""What the fuzzing suite feeds: valid messages of the wire, their bytes mutated, their
JSON mutated field by field, and frames that decode but say anything. Hypothesis draws a
seed per example, and a batch of cases follows from it with these fast mutators (a case
costs microseconds, not the milliseconds of a hypothesis draw)."""

from __future__ import annotations

import random
from typing import Annotated, Any, Literal, get_args, get_origin, get_type_hints

import msgspec
from hypothesis import HealthCheck, settings

from comms import wire
from comms.frames import FRAME_TYPES, MAX_ABS_INTEGER, MAX_ABS_QUANTITY, Frame
from tests import factories as f

STEP = f.STEP_NS
MAX_F = MAX_ABS_QUANTITY
MAX_I = MAX_ABS_INTEGER
IDS = ("itc", "v1", "v2", "ev1", "x9", "", "v1 ", "ïd", "a" * 80)
LANES = ("N_in_0", "E_in_0", "S_in_0", "W_in_0", ":C_3_0", "N_out_0", "", "nowhere_7",
         "N_in", "_0")
EDGES = ("N_in", "S_out", "E_out", "W_out", "N_out", "", "ghost")
STATES = ("GGgrrrGGgrrr", "rrrGGgrrrGGg", "yyyyyyyyyyyy", "rrrrrrrrrrrr", "", "G", "x" * 40)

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
        receivers=("itc", "v1"),
        deliveries=tuple(wire.Delivery(arrival_t_ns=3 * STEP - 10**6, to=(0, 1),
                                       frame=x) for x in frames)  # type: ignore[arg-type]
        + (wire.Delivery(arrival_t_ns=3 * STEP, to=(1,),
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


def fast(n: int) -> settings:
    """n examples, derandomized (the same code gets the same cases: hypothesis also draws
    on constants it finds in the source, so an edit may change them), no deadline."""
    return settings(max_examples=n, deadline=None, database=None, derandomize=True,
                    suppress_health_check=list(HealthCheck))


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
                                 [1], {"type": "Beacon"}, "GGgrrr", 10**18, 2**64 - 1,
                                 MAX_I, MAX_I + 1, MAX_F, -MAX_F * 1.5)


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


# Numbers as a frame may carry them: ordinary ones, the edges of the frames' domain
# (comms.frames: what decodes) and, with `beyond`, past it (what must not).
_IN_FLOATS = (0.0, -0.0, -1.0, 1e-300, 5.0, 40.0, -50.0, 13.9, 200.0, MAX_F, -MAX_F,
              MAX_F * (1 - 1e-12), 0.5 * MAX_F)
_OUT_FLOATS = (1e300, -1e300, float("inf"), float("-inf"), MAX_F * 1.01, 1.7976931348623157e308)
_IN_INTS = (-1, 0, 1, 3, 10**9, 10**12, 10**18, -(10**18), MAX_I, -MAX_I, MAX_I - 1)
_OUT_INTS = (2**63 - 1, -(2**63), 2**64 - 1, MAX_I + 1)


def _base(annotation: Any) -> Any:
    """A field's type without its constraints (Annotated[float, Meta(...)] -> float)."""
    return get_args(annotation)[0] if get_origin(annotation) is Annotated else annotation


def _maker(name: str, annotation: Any, beyond: bool) -> Any:
    """How to draw a value of one field (rng -> value)."""
    kind = _base(annotation)
    if name == "security":
        return lambda rng: msgspec.UNSET
    if kind is float:
        floats = _IN_FLOATS + (_OUT_FLOATS if beyond else ())
        return lambda rng: (rng.choice(floats) if rng.random() < 0.5
                            else rng.uniform(-1e4, 1e4))
    if kind is int:
        ints = _IN_INTS + (_OUT_INTS if beyond else ())
        return lambda rng: (rng.choice(ints) if rng.random() < 0.5
                            else rng.randint(-10, 10**11))
    if kind is str:
        pool = (LANES if name.endswith("lane_id") else EDGES if name.endswith("edge_id") else
                STATES if name == "state" else ("s", "l", "r", "", "u") if name == "turn"
                else IDS)
        return lambda rng: rng.choice(pool)
    if get_origin(kind) is Literal:
        options = get_args(kind)
        return lambda rng: rng.choice(options)
    if get_origin(kind) is tuple:
        return lambda rng: tuple(rng.choice(IDS) for _ in range(rng.randrange(4)))
    raise AssertionError(f"no value for {name}: {annotation}")


def _makers(beyond: bool) -> dict[str, list[tuple[str, Any]]]:
    return {name: [(n, _maker(n, t, beyond)) for n, t in get_type_hints(
        cls, include_extras=True).items() if not n.startswith("_")]
        for name, cls in FRAME_TYPES.items()}


_MAKERS = {False: _makers(False), True: _makers(True)}
_TYPES = sorted(FRAME_TYPES)


def random_frame(rng: random.Random, frame_type: str | None = None,
                 beyond: bool = False) -> Frame:
    """A frame that says anything: any type, any values of its fields' types, inside the
    frames' domain (it decodes), or with `beyond` past it too (it may not)."""
    name = frame_type or rng.choice(_TYPES)
    return FRAME_TYPES[name](**{n: make(rng) for n, make in _MAKERS[beyond][name]})


def numbers(frame: Frame) -> tuple[list[float], list[int]]:
    """A frame's floats and its ints (bools aside)."""
    values = [getattr(frame, n) for n in frame.__struct_fields__]
    return ([v for v in values if type(v) is float], [v for v in values if type(v) is int])


def plausible_frame(rng: random.Random, t_ns: int, k: int) -> Frame:
    """A frame as the junction's stations send them (ids, lanes and times that make sense),
    then one or two of its numbers pushed to the edges of the domain: frames that reach
    the controllers' deeper states, where nonsense in a random frame stops at the door."""
    ids = ("v1", "v2", "ev1", "v9", "ev9", "itc")
    kind = rng.randrange(6)
    frame: Frame
    if kind == 0:
        frame = f.beacon(rng.choice(ids), seq=k, t_ns=t_ns, station=rng.choice(("car", "ev")),
                         dist_to_stop_m=rng.uniform(0, 100), reservation_rev=rng.randrange(-1, 5))
    elif kind == 1:
        frame = f.reservation(tuple(rng.sample(("v1", "v2", "ev1"), rng.randint(1, 3))),
                              seq=k, t_ns=t_ns, revision=rng.randrange(10),
                              headway_ns=10**9)
    elif kind == 2:
        frame = f.ev_request(rng.choice(ids), seq=k, t_ns=t_ns)
    elif kind == 3:
        frame = f.ev_ack(rng.choice(("ev1", "ev9")), seq=k, t_ns=t_ns, request_seq=k - 1)
    elif kind == 4:
        frame = f.ev_clear(rng.choice(("ev1", "ev9")), seq=k, t_ns=t_ns)
    else:
        frame = f.signal_state(seq=k, t_ns=t_ns,
                               state=rng.choice((f.NS_GREEN, f.EW_GREEN, f.ALL_RED)))
        if rng.random() < 0.5:  # a virtual light of vtl-pic, run by a car
            frame = msgspec.structs.replace(frame, sender_id=rng.choice(ids),
                                            station_type="car", leader_id=rng.choice(ids))
    numbers = [n for n in frame.__struct_fields__
               if type(getattr(frame, n)) in (int, float)]
    for _ in range(rng.randint(1, 2)):
        name = rng.choice(numbers)
        pool = _IN_FLOATS if type(getattr(frame, name)) is float else _IN_INTS
        frame = msgspec.structs.replace(frame, **{name: rng.choice(pool)})
    return frame
