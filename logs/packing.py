"""Packed records (log format 3): the bulky topics of a log in few bytes, exactly.

`/sim/ground_truth`, `/v2x/tx`, `/v2x/delivered` and `/v2x/dropped` hold nearly all of a
run's bytes. By default (`record.packed`) they are written as msgpack (message encoding
"msgpack"), each as one of the `Packed*` structs below, whose JSON Schema is its channel's
schema; every other topic stays JSON. A packed record unpacks to the very record that was
packed, bit for bit: a float by its IEEE-754 bits (-0.0, infinities and NaN payloads
included), an int by its value, a string, a list's order. Nothing is rounded: what is left
out is only what can be computed back from what came before in the log.

Columns. A number column is `bytes`: an 8-byte header (kind `i` int, `f` float by its
bits, `d` float as a decimal: an integer q with value q / 10^places; places; whether a
prediction was used; the width w in bytes of each residual, 0 when all are 0; the count n)
then n residuals, zigzag-coded (0, -1, 1, -2 ... as 0, 1, 2, 3 ...), as w byte planes:
all lowest bytes first. A residual is the value (its bits as an int64, or q) less its
prediction; a prediction is made from what the log said before (the previous ground
truth, earlier frames), by the same code when packing and when unpacking (logs.packing:
+, -, *, / and sqrt on float64 alone, so it is the same on every machine; a prediction
that is not finite counts as 0). Most residuals are 0.

- ground truth: each vehicle against itself in the previous record: its speed, the
  previous one plus the previous acceleration times the step; its acceleration, the
  change of speed over the step; its lane position, the previous one plus speed times
  the step; its distance to the stop line, shortened by as much; its position, moved as
  far along the direction it last moved in; its heading and time loss (3 decimals), as
  they were (the time loss: plus its last increase). Vehicle ids and the other strings
  are codes into the log's name table, which each record extends (`new_names`).
- frames sent: columnar per frame type (`types`, `kinds` the type of each frame in
  order); a header's position and a beacon's heading, speed, acceleration, lane and
  distance to the stop line are the sender's in the latest ground truth (a station
  that is not in it, the road-side unit: where its last frame said it was); the sequence
  number one more than the sender's last; the send time the record's time.
- copies delivered or dropped: in runs of copies of one frame (type, sender, seq, true
  send time); the receivers of each run as a bit mask over the record's receivers (in
  name order), XOR the previous run's; latencies and reasons as the previous copy's;
  the distance (to 0.1 m) between sender and receiver from their ground-truth positions
  at the send time.

Decoding a packed record needs the packed records before it (in file order): a reader
reads a log from its start, as logs.reader does. `record.packed = false` writes every
topic as JSON instead, readable record by record by any MCAP tool.

A record not of the form a run writes is written as it is (`plain`), and so is one the
packing fails on (a bug: counted as unexpected; `Packing(strict=True)` raises it
instead). Each is counted with why (`Packing.as_it_is`), which the recorder writes into
the log's `packing` metadata.
"""

from __future__ import annotations

import struct
import sys
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import msgspec
import numpy as np
import numpy.typing as npt

from comms.frames import FRAME_TYPES, Frame
from logs import records as r
from logs.copy_block import CopyBlock

PACKED_ENCODING = "msgpack"
I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]
U64 = npt.NDArray[np.uint64]

_HEAD = struct.Struct("<cBBBI")  # kind, places, predicted, width, count
_INT, _BITS, _DEC = b"i", b"f", b"d"
_LE64 = np.dtype("<u8")
_BIG_ENDIAN = sys.byteorder == "big"
_PLANES = np.arange(8)
_EXACT_INT = 2**53  # a decimal's q is exact as a float64 below this
_TINY, _HUGE = 1e-300, 1e300  # predictions outside count as 0 (no subnormals, infinities)
_HISTORY = 64  # ground truths kept for the copies' send-time positions (6.4 s at 0.1 s)
TRUTH_PLACES = 3  # the time loss (sim.sumo.driver rounds it to ms)
DISTANCE_PLACES = 1  # the copies' distances (sim.pipeline.record rounds them to 0.1 m)


class PackError(ValueError):
    """A packed record that does not unpack (a damaged or foreign log), or a record that
    is not of the form the packing works on (written as it is: `plain`)."""


@dataclass
class AsItIs:
    """The records of one topic written as they are (`plain`) rather than packed, and why
    the first of them was: a record not of the form a run writes (a hand-made one, an
    older log's), or an error in the packing itself (`unexpected`: a bug, which a test
    must catch; the record is still written, exactly)."""

    records: int = 0
    unexpected: int = 0
    first_why: str = ""


# -- number columns -------------------------------------------------------------------------

def _zigzag(v: I64) -> U64:
    return ((v << 1) ^ (v >> 63)).view(np.uint64)


def _unzigzag(u: U64) -> I64:
    return (u >> np.uint64(1)).view(np.int64) ^ -(u & np.uint64(1)).view(np.int64)


def _put_rows(kinds: Sequence[bytes], places: Sequence[int], predicted: Sequence[bool],
              res: I64) -> list[bytes]:
    """Each row of a matrix of residuals as a column (header, then its byte planes)."""
    rows, n = res.shape
    if not n:
        return [_HEAD.pack(kinds[i], places[i], predicted[i], 0, 0) for i in range(rows)]
    u = _zigzag(res)
    widths = [(top.bit_length() + 7) >> 3 for top in u.max(axis=1).tolist()]
    if _BIG_ENDIAN:
        u = u.byteswap()
    planes = u.view(np.uint8).reshape(rows, n, 8).transpose(0, 2, 1)
    blob = planes[np.array(widths)[:, None] > _PLANES].tobytes()  # rows' lowest planes
    out, at = [], 0
    for i, width in enumerate(widths):
        end = at + width * n
        out.append(_HEAD.pack(kinds[i], places[i], predicted[i], width, n) + blob[at:end])
        at = end
    return out


def _get(data: bytes) -> tuple[bytes, int, bool, I64]:
    try:
        kind, places, predicted, width, n = _HEAD.unpack_from(data)
        if width > 8:
            raise ValueError(f"width {width}")
        if width == 0:
            return kind, places, bool(predicted), np.zeros(n, dtype=np.int64)
        planes = np.zeros((8, n), dtype=np.uint8)
        planes[:width] = np.frombuffer(data, np.uint8, n * width, _HEAD.size).reshape(width, n)
    except (struct.error, ValueError, TypeError) as exc:
        raise PackError(f"a damaged column ({exc})") from None
    return kind, places, bool(predicted), _unzigzag(
        np.ascontiguousarray(planes.T).view(_LE64).reshape(n).astype(np.uint64))


def _clean(pred: F64) -> F64:
    """A prediction as both sides make it: not finite, or too small to be sure of, is 0."""
    m = np.abs(pred)
    return np.where((m >= _TINY) & (m <= _HUGE), pred, 0.0)


def _decimal(pred: F64, places: int) -> I64:
    q = np.rint(pred * 10.0**places)
    return np.where(np.abs(q) < _EXACT_INT, q, 0.0).astype(np.int64)


def _as_decimal(a: F64, places: int) -> I64 | None:
    """The integers q with a == q / 10^places exactly (bit for bit), or None."""
    q = np.rint(a * 10.0**places)
    if not bool((np.abs(q) < _EXACT_INT).all()):
        return None
    qi = q.astype(np.int64)
    return qi if np.array_equal((qi / 10.0**places).view(np.int64), a.view(np.int64)) else None


def _ints(values: Sequence[Any] | npt.NDArray[Any]) -> I64:
    """An int column as int64; anything else (floats, past int64) is refused."""
    if isinstance(values, np.ndarray):
        if values.dtype.kind not in "iu" or values.ndim != 1:
            raise PackError(f"an int column of {values.dtype}")
        return values.astype(np.int64, casting="safe")
    a = np.array(values, dtype=np.int64)  # OverflowError past int64; a float is cut...
    if a.tolist() != list(values):  # ... so it is refused here (1.0 == 1 is not)
        raise PackError("an int column with something else than ints in it")
    return a


def float_residuals(a: F64, pred: F64, places: int | None) -> tuple[bytes, I64]:
    """(kind, residuals) of a float column against its prediction (cleaned)."""
    p = _clean(pred)
    if places is not None and len(a):
        q = _as_decimal(a, places)
        if q is not None:
            return _DEC, q - _decimal(p, places)
    return _BITS, a.view(np.int64) - p.view(np.int64)


def pack_floats(values: Sequence[float] | F64, pred: F64 | None = None,
                places: int | None = None) -> bytes:
    """A float column against a prediction of its length (None: against 0); as a decimal
    of `places` places if every value is one exactly, else by its bits."""
    a = np.asarray(values, dtype=np.float64)
    use = pred is not None and len(pred) == len(a)
    with np.errstate(all="ignore"):
        kind, res = float_residuals(a, pred if use else np.zeros(len(a)), places)  # type: ignore[arg-type]
    return _put_rows([kind], [places if places is not None and kind == _DEC else 0], [use],
                     res.reshape(1, -1))[0]


def unpack_floats(data: bytes, pred: F64 | None = None) -> F64:
    kind, places, predicted, res = _get(data)
    if predicted and (pred is None or len(pred) != len(res)):
        raise PackError("a float column whose prediction is not there")
    p = _clean(pred) if predicted else np.zeros(len(res))  # type: ignore[arg-type]
    if kind == _DEC:
        with np.errstate(all="ignore"):
            return (res + _decimal(p, places)) / 10.0**places
    if kind != _BITS:
        raise PackError(f"a float column of kind {kind!r}")
    return (res + p.view(np.int64)).view(np.float64)


def pack_ints(values: Sequence[int] | I64, pred: I64 | None = None) -> bytes:
    """An int column against a prediction of its length (None: against 0)."""
    a = _ints(values)
    use = pred is not None and len(pred) == len(a)
    return _put_rows([_INT], [0], [use], (a - pred if use else a).reshape(1, -1))[0]  # type: ignore[operator]


def unpack_ints(data: bytes, pred: I64 | None = None) -> I64:
    kind, _, predicted, res = _get(data)
    if kind != _INT:
        raise PackError(f"an int column of kind {kind!r}")
    if predicted:
        if pred is None or len(pred) != len(res):
            raise PackError("an int column whose prediction is not there")
        return res + pred
    return res


def pack_deltas(values: Sequence[int] | I64, first: int = 0, step: int = 0) -> bytes:
    """An int column, each value against the previous one plus `step` (the first against
    `first`)."""
    a = _ints(values)
    pred = np.empty_like(a)
    if len(a):
        pred[0] = first
        pred[1:] = a[:-1] + np.int64(step)
    return _put_rows([_INT], [0], [False], (a - pred).reshape(1, -1))[0]


def unpack_deltas(data: bytes, first: int = 0, step: int = 0) -> I64:
    kind, _, _, res = _get(data)
    if kind != _INT:
        raise PackError(f"an int column of kind {kind!r}")
    if not len(res):
        return res
    res = res + np.int64(step)  # int64 all along: it wraps as the packing did
    res[:1] += np.array([first], dtype=np.int64) - np.array([step], dtype=np.int64)
    return np.cumsum(res)


# -- names ----------------------------------------------------------------------------------

class _Names:
    """Strings by code, in the order they were first packed; each packed record carries
    the ones it added (`new_names`)."""

    def __init__(self) -> None:
        self.code: dict[str, int] = {}
        self.names: list[str] = []

    def codes(self, values: Sequence[str], new: list[str]) -> I64:
        get = self.code.__getitem__
        try:
            return np.fromiter(map(get, values), np.int64, len(values))
        except (KeyError, TypeError):
            for value in values:
                if value not in self.code:
                    if not isinstance(value, str):
                        raise PackError(f"a name that is not a string: {value!r}") from None
                    new.append(value)
                    self.add(value)
            return np.fromiter(map(get, values), np.int64, len(values))

    def add(self, name: str) -> None:
        self.code[name] = len(self.names)
        self.names.append(name)

    def learn(self, new: list[str]) -> None:
        for name in new:
            if name in self.code or not isinstance(name, str):
                raise PackError(f"the name {name!r} twice in the log's name table")
            self.add(name)

    def rollback(self, size: int) -> None:
        """Forget the names added since the table had `size` (a record that was not packed
        after all)."""
        for name in self.names[size:]:
            del self.code[name]
        del self.names[size:]

    def of(self, codes: I64) -> list[str]:
        names = self.names
        try:
            return [names[c] for c in codes.tolist()]
        except (IndexError, TypeError):
            raise PackError("a code past the log's name table") from None


def _gather(table: npt.NDArray[Any], codes: I64, missing: Any) -> npt.NDArray[Any]:
    """table[codes], `missing` where a code is past the table's end (or negative)."""
    if len(codes) and codes.min() >= 0 and codes.max() < len(table):
        return table[codes]
    inside = (codes >= 0) & (codes < len(table))
    out = np.full(len(codes), missing, dtype=table.dtype)
    out[inside] = table[codes[inside]]
    return out


def _grown(a: npt.NDArray[Any], size: int, fill: Any) -> npt.NDArray[Any]:
    if len(a) >= size:
        return a
    return np.concatenate([a, np.full(max(size, 2 * len(a)) - len(a), fill, dtype=a.dtype)])


def _last_of(codes: I64) -> I64:
    """The index of each distinct code's last occurrence (in a deterministic order)."""
    _, first_of_reversed = np.unique(codes[::-1], return_index=True)
    return len(codes) - 1 - first_of_reversed


# -- the packed records ---------------------------------------------------------------------

class PackedGroundTruth(msgspec.Struct, frozen=True, kw_only=True):
    """/sim/ground_truth packed (logs.packing): `ids` codes into the log's name table,
    each the previous one's + 1 plus its residual; number columns against the vehicle's
    previous record; `plain`, when not empty, is the record itself (msgpack) instead."""

    k: int = 0
    new_names: list[str] = []
    ids: bytes = b""
    lane_id: list[str] = []
    speed_mps: bytes = b""
    accel_mps2: bytes = b""
    lane_pos_m: bytes = b""
    dist_to_stop_m: bytes = b""
    x_m: bytes = b""
    y_m: bytes = b""
    heading_deg: bytes = b""
    time_loss_s: bytes = b""
    waiting_to_enter: int | None = None
    plain: bytes = b""


class PackedFrames(msgspec.Struct, frozen=True, kw_only=True):
    """/v2x/tx packed (logs.packing): `kinds` each frame's type (an index into `types`),
    `columns` per type and field: a number column (bytes), or a list of the field's
    values (strings; None where a beacon's lane is the sender's in the ground truth)."""

    new_names: list[str] = []
    types: list[str] = []
    kinds: bytes = b""
    columns: dict[str, dict[str, Any]] = {}
    plain: bytes = b""


class PackedCopies(msgspec.Struct, frozen=True, kw_only=True):
    """/v2x/delivered or /v2x/dropped packed (logs.packing), in runs of copies of one
    frame: per run its frame type, sender (codes into the topic's name table), seq and
    true send time; `receivers` the record's receivers (codes, in name order), `mask`
    each run's as a bit mask over them XOR the previous run's (or, when a run's are not
    in name order, `receiver`: each copy's index into `receivers`, with `runs` each run's
    length); per copy its latency or drop reason and its distance."""

    new_names: list[str] = []
    frame_type: bytes = b""
    sender: bytes = b""
    seq: bytes = b""
    sent_ns: bytes = b""
    receivers: bytes = b""
    mask: bytes = b""
    runs: bytes = b""
    receiver: bytes = b""
    latency_ns: bytes = b""
    reason: bytes = b""
    distance_m: bytes = b""
    plain: bytes = b""


PACKED: dict[str, type[msgspec.Struct]] = {
    "/sim/ground_truth": PackedGroundTruth,
    "/v2x/tx": PackedFrames,
    "/v2x/delivered": PackedCopies,
    "/v2x/dropped": PackedCopies,
}
# What a packed topic needs unpacked before it (the state its predictions come from; the
# ground truth and the frames sent share one name table), each set closed under NEEDS.
NEEDS: dict[str, frozenset[str]] = {
    "/sim/ground_truth": frozenset({"/v2x/tx"}),
    "/v2x/tx": frozenset({"/sim/ground_truth"}),
    "/v2x/delivered": frozenset({"/sim/ground_truth", "/v2x/tx"}),
    "/v2x/dropped": frozenset({"/sim/ground_truth", "/v2x/tx"}),
}


def packed_schema(topic: str) -> dict[str, Any]:
    """The JSON Schema of a packed topic's messages (msgpack maps as JSON objects, bytes
    as msgpack bin), with a pointer to how its columns are coded and, under
    `x-vtl-unpacks-to`, the schema of the record it unpacks to (its definitions beside the
    packed ones: a frame type's, say)."""
    packed = msgspec.json.schema(PACKED[topic])
    record = msgspec.json.schema(r.TOPICS[topic])
    packed.setdefault("$defs", {}).update(record.pop("$defs", {}))
    packed["description"] = ("msgpack; its columns coded as docs/design.md section 8 and "
                             "logs/packing.py say; decoded by logs.reader (vtl) into the "
                             "record of x-vtl-unpacks-to")
    packed["x-vtl-unpacks-to"] = record
    return packed


# -- the state both sides keep --------------------------------------------------------------

# The ground truth's float columns packed by their bits, in the order their predictions
# need them; then the time loss, as a decimal.
TRUTH_COLUMNS = ("speed_mps", "accel_mps2", "lane_pos_m", "dist_to_stop_m", "x_m", "y_m",
                 "heading_deg", "time_loss_s")
_V, _A, _LP, _D, _X, _Y, _H, _TL = range(len(TRUTH_COLUMNS))
# Frame fields that are the sender's ground truth when it sent them (agents.vehicle).
_FROM_TRUTH = {"pos_x_m": _X, "pos_y_m": _Y, "heading_deg": _H, "speed_mps": _V,
               "accel_mps2": _A, "dist_to_stop_m": _D}


@dataclass
class _Truth:
    """The latest ground truth, as columns aligned to its vehicles."""

    t_ns: int
    ids: list[str]
    codes: I64
    cols: F64  # TRUTH_COLUMNS x vehicles
    motion: F64  # 2 x vehicles: the direction it last moved in (x, y) per metre of lane
    loss: I64  # 2 x vehicles: its time loss in ms, and that time loss's last increase
    lane: list[str]


def _no_truth() -> _Truth:
    return _Truth(0, [], np.zeros(0, dtype=np.int64), np.zeros((len(TRUTH_COLUMNS), 0)),
                  np.zeros((2, 0)), np.zeros((2, 0), dtype=np.int64), [])


def _bare(annotation: Any) -> Any:
    """An annotation without its constraints: `Annotated[float, Meta(...)]` (a frame's
    domain, comms.frames.Quantity) as float. The packing keeps any value of the bare type
    exactly; whether it is in the domain is for the decoder of a frame to judge."""
    while get_origin(annotation) is Annotated:
        annotation = get_args(annotation)[0]
    return annotation


def _kind(annotation: Any) -> str:
    """How a frame field is packed: f float, i int, s string, o anything else."""
    annotation = _bare(annotation)
    if annotation is float:
        return "f"
    if annotation is int:
        return "i"
    if annotation is str or (get_origin(annotation) is Literal
                             and all(isinstance(a, str) for a in get_args(annotation))):
        return "s"
    return "o"


@dataclass(frozen=True)
class _FrameType:
    cls: type[Frame]
    names: tuple[str, ...]
    kinds: tuple[str, ...]
    types: dict[str, Any]  # list[annotation] of the fields of kind "o"
    sender: int  # the index of sender_id among the fields
    floats: tuple[int, ...]  # the fields packed as float columns
    ints: tuple[int, ...]  # ... as int columns (sender_id first)
    truth_rows: tuple[int, ...]  # per float field, its ground truth column, or -1
    others: tuple[int, ...]  # the fields kept as lists of values (strings, ...)


def _set(annotation: Any) -> Any:
    """The annotation of a field that may be unset (`X | UnsetType`), as set (X)."""
    annotation = _bare(annotation)
    args = get_args(annotation)
    if msgspec.UnsetType in args:
        rest = tuple(_bare(a) for a in args if a is not msgspec.UnsetType)
        return rest[0] if len(rest) == 1 else Union[rest]  # noqa: UP007
    return annotation


def _pack_objects(column: Sequence[Any]) -> Any:
    """A column of other values: as a list; where some are unset (msgspec.UNSET, not
    encoded), those set and a bit mask of which; where none is, nothing (None)."""
    present = [v is not msgspec.UNSET for v in column]
    if all(present):
        return list(column)
    if not any(present):
        return None
    return {"present": np.packbits(np.array(present, dtype=bool)).tobytes(),
            "values": [v for v in column if v is not msgspec.UNSET]}


def _unpack_objects(data: Any, annotation: Any, n: int) -> list[Any]:
    if data is None:
        return [msgspec.UNSET] * n
    if isinstance(data, dict):
        present = np.unpackbits(np.frombuffer(data["present"], np.uint8), count=n).tolist()
        values = iter(msgspec.convert(data["values"], annotation))
        out = [next(values) if p else msgspec.UNSET for p in present]
        if next(values, None) is not None:
            raise PackError("a column whose values do not match its mask")
        return out
    return msgspec.convert(data, annotation)  # type: ignore[no-any-return]


def _frame_types() -> dict[str, _FrameType]:
    out = {}
    for name, cls in FRAME_TYPES.items():
        infos = msgspec.structs.fields(cls)
        names = tuple(f.name for f in infos)
        kinds = tuple(_kind(f.type) for f in infos)
        floats = tuple(i for i, k in enumerate(kinds) if k == "f")
        sender = names.index("sender_id")
        out[name] = _FrameType(
            cls, names, kinds,
            {f.name: list[_set(f.type)] for f in infos if _kind(f.type) == "o"},  # type: ignore[misc]
            sender, floats, (sender, *(i for i, k in enumerate(kinds) if k == "i")),
            tuple(_FROM_TRUTH.get(names[i], -1) for i in floats),
            tuple(i for i, k in enumerate(kinds) if k in "so" and i != sender))
    return out


def _delta_pred(a: I64, first: I64 | int, step: int = 0) -> I64:
    """Each value's prediction along the last axis: the previous one plus step."""
    pred = np.empty_like(a)
    if a.shape[-1]:
        pred[..., 0] = first
        pred[..., 1:] = a[..., :-1] + step
    return pred


class _CopyState:
    """What one topic of copies keeps: its names, each one's code among the ground truth's
    and frames' names (-1: none), each sender's newest seq."""

    def __init__(self) -> None:
        self.names = _Names()
        self.to_main = np.zeros(0, dtype=np.int64)
        self.seq = np.zeros(0, dtype=np.int64)
        self.resolved = (-1, -1)  # (names, main names) when to_main was last looked up

    def grow(self) -> None:
        size = len(self.names.names)
        if len(self.seq) < size:
            extra = max(size, 2 * len(self.seq), 64) - len(self.seq)
            self.seq = np.concatenate([self.seq, np.full(extra, -1, dtype=np.int64)])
            self.to_main = np.concatenate([self.to_main, np.full(extra, -1, dtype=np.int64)])


class Packing:
    """Packs the bulky records of one log as they are written, or unpacks them as they
    are read, in file order: both sides keep the same state (names, the latest ground
    truth, who sent what last) and make the same predictions from it."""

    def __init__(self, strict: bool = False) -> None:
        """strict: an error in the packing itself is raised, not written around (tests)."""
        self.strict = strict
        self.as_it_is = {t: AsItIs() for t in PACKED}  # what was not packed, and why
        self._names = _Names()  # ground truth and frames sent
        # By name code, with one slot more, always empty (-1, NaN), for a code of -1:
        self._row_of = np.full(1, -1, dtype=np.int64)  # its row in the latest truth
        self._last_seq = np.full(1, -1, dtype=np.int64)  # its newest seq sent
        self._fixed = np.full((2, 1), np.nan)  # where a station not in the truth said it was
        self._truth = _no_truth()
        self._times: list[int] = []  # the truths kept for the copies' positions, ascending
        self._history: deque[tuple[I64, F64]] = deque(maxlen=_HISTORY)  # codes, x and y
        self._where: dict[tuple[int, int], F64] = {}  # positions by code, of a kept truth
        self._copies = {"/v2x/delivered": _CopyState(), "/v2x/dropped": _CopyState()}
        self._types = _frame_types()
        self._plain = {t: msgspec.msgpack.Decoder(r.TOPICS[t]) for t in PACKED}
        self._packed = {t: msgspec.msgpack.Decoder(s) for t, s in PACKED.items()}
        self._encoder = msgspec.msgpack.Encoder()

    # -- the public side ------------------------------------------------------------------
    def pack(self, topic: str, record: msgspec.Struct, t_ns: int) -> bytes:
        """The record as its packed message (the state moves on as it is written)."""
        sizes = [len(self._names.names), *(len(c.names.names) for c in self._copies.values())]
        packed: msgspec.Struct | None = None
        try:
            with np.errstate(all="ignore"):
                packed = self._pack(topic, record, t_ns)
        except PackError as exc:  # not of the form packing counts on
            self.count_as_it_is(topic, str(exc))
        except Exception as exc:  # a bug; the record still goes, as it is, and is counted
            if self.strict:
                raise
            self.count_as_it_is(topic, f"{type(exc).__name__}: {exc}", unexpected=True)
        if packed is None:
            self._rollback(sizes)
            packed = PACKED[topic](plain=self._encoder.encode(record))  # type: ignore[call-arg]
            with np.errstate(all="ignore"):
                self._observe_plain(topic, record, t_ns)
        return self._encoder.encode(packed)

    def count_as_it_is(self, topic: str, why: str, unexpected: bool = False) -> None:
        """One more record of the topic written as it is (`plain`), and why."""
        count = self.as_it_is[topic]
        count.records += 1
        count.unexpected += unexpected
        if not count.first_why:
            count.first_why = f"{'unexpected: ' if unexpected else ''}{why}"[:300]

    def as_it_is_metadata(self) -> dict[str, str]:
        """The log's `packing` metadata: per packed topic, how many of its records were
        written as they are, and why the first was."""
        out = {}
        for topic, count in self.as_it_is.items():
            out[topic] = str(count.records)
            if count.records:
                out[f"{topic} unexpected"] = str(count.unexpected)
                out[f"{topic} why"] = count.first_why
        return out

    def unpack(self, topic: str, data: bytes, t_ns: int) -> msgspec.Struct:
        """The record of a packed message (the state moves on as it is read)."""
        try:
            packed = self._packed[topic].decode(data)
            with np.errstate(all="ignore"):
                if packed.plain:  # type: ignore[attr-defined]
                    record = self._plain[topic].decode(packed.plain)  # type: ignore[attr-defined]
                    self._observe_plain(topic, record, t_ns)
                    return record
                return self._unpack(topic, packed, t_ns)
        except PackError as exc:
            raise PackError(f"{topic} at {t_ns / 1e9:g} s: {exc}") from None
        except (msgspec.DecodeError, msgspec.ValidationError, IndexError, ValueError,
                TypeError, KeyError) as exc:
            raise PackError(f"{topic} at {t_ns / 1e9:g} s: a damaged message "
                            f"({type(exc).__name__}: {exc})") from None

    def _rollback(self, sizes: list[int]) -> None:
        """Back to the names before a record that could not be packed (its state moves on
        only once it is packed)."""
        self._names.rollback(sizes[0])
        for state, size in zip(self._copies.values(), sizes[1:], strict=True):
            state.names.rollback(size)
            state.to_main[size:] = -1
            state.resolved = (-1, -1)

    def _pack(self, topic: str, record: Any, t_ns: int) -> msgspec.Struct:
        """The packed record; PackError when it is not of the form packing counts on."""
        if topic == "/sim/ground_truth":
            return self._pack_truth(record, t_ns)
        if topic == "/v2x/tx":
            return self._pack_frames(record, t_ns)
        return self._pack_copies(topic, record, t_ns)

    def _unpack(self, topic: str, packed: Any, t_ns: int) -> msgspec.Struct:
        if topic == "/sim/ground_truth":
            return self._unpack_truth(packed, t_ns)
        if topic == "/v2x/tx":
            return self._unpack_frames(packed, t_ns)
        return self._unpack_copies(topic, packed, t_ns)

    def _observe_plain(self, topic: str, record: Any, t_ns: int) -> None:
        """The state after a record written as it is (the same on both sides)."""
        if topic == "/sim/ground_truth":
            ids = list(record.ids)
            codes = self._codes(ids, [])
            n = len(codes)
            cols = np.zeros((len(TRUTH_COLUMNS), n))
            for i, name in enumerate(TRUTH_COLUMNS):
                column = np.asarray(getattr(record, name), dtype=np.float64)
                if column.shape == (n,):
                    cols[i] = column
            lane = list(record.lane_id)
            previous = self._previous(codes, t_ns)
            moved = np.where(previous[0], cols[_LP] - previous[2][_LP], 0.0)
            self._observe_truth(t_ns, ids, codes, cols, _loss_ms(cols[_TL]),
                                lane if len(lane) == n else [""] * n, moved, *previous,
                                unique=len(set(ids)) == n)
        elif topic == "/v2x/tx":
            self._observe_frames(list(record.frames), None)

    def _codes(self, values: Sequence[str], new: list[str]) -> I64:
        """Codes of the ground truth's and frames' names (the arrays kept by code grow)."""
        codes = self._names.codes(values, new)
        size = len(self._names.names)
        if size >= len(self._row_of):
            extra = max(size + 1, 2 * len(self._row_of)) - len(self._row_of)
            # The slot for code -1 stays last: insert before it.
            self._row_of = np.insert(self._row_of, -1, np.full(extra, -1))
            self._last_seq = np.insert(self._last_seq, -1, np.full(extra, -1))
            self._fixed = np.insert(self._fixed, [self._fixed.shape[1] - 1] * extra, np.nan,
                                    axis=1)
            self._where.clear()
        return codes

    # -- ground truth ---------------------------------------------------------------------
    def _previous(self, codes: I64, t_ns: int,
                  ) -> tuple[npt.NDArray[np.bool_], float, F64, F64, I64]:
        """Each vehicle in the previous truth: known, the step, its columns, motion and
        time loss there (0 where not known)."""
        prev = self._truth
        j = self._row_of[codes]
        known = j >= 0
        n = len(codes)
        if not known.any():
            return (known, 0.0, np.zeros((len(TRUTH_COLUMNS), n)), np.zeros((2, n)),
                    np.zeros((2, n), dtype=np.int64))
        at = np.where(known, j, 0)
        return (known, (t_ns - prev.t_ns) / 1e9, np.where(known, prev.cols[:, at], 0.0),
                np.where(known, prev.motion[:, at], 0.0), np.where(known, prev.loss[:, at], 0))

    @staticmethod
    def _predict_truth(known: npt.NDArray[np.bool_], dt: float, was: F64, motion: F64,
                       value: Callable[[int, F64], F64]) -> F64:
        """Each float column's prediction, in TRUTH_COLUMNS order up to the heading, given
        to `value(i, prediction)`, which gives back the column's values (packing: the
        record's; unpacking: unpacked against the prediction); returns how far each
        vehicle moved along its lane."""
        pv, pa, plp, pd = was[_V], was[_A], was[_LP], was[_D]
        v = value(_V, np.where(known, pv + pa * dt, 0.0))
        value(_A, np.where(known, (v - pv) / dt, 0.0))
        lp = value(_LP, np.where(known, plp + v * dt, 0.0))
        moved = np.where(known, lp - plp, 0.0)
        value(_D, np.where(known & (pd >= 0), pd - moved, pd))
        value(_X, was[_X] + motion[0] * moved)
        value(_Y, was[_Y] + motion[1] * moved)
        value(_H, was[_H])
        return moved

    def _observe_truth(self, t_ns: int, ids: list[str], codes: I64, cols: F64, loss: I64,
                       lane: list[str], moved: F64, known: npt.NDArray[np.bool_], dt: float,
                       was: F64, motion: F64, was_loss: I64, unique: bool = True) -> None:
        turned = moved != 0
        step = np.where(turned, moved, 1.0)
        now = np.where(turned, (cols[[_X, _Y]] - was[[_X, _Y]]) / step, motion)
        self._row_of[self._truth.codes] = -1
        if unique:
            self._row_of[codes] = np.arange(len(codes))
        elif len(codes):  # a vehicle twice (a record as it is): its last row
            last = _last_of(codes)
            self._row_of[codes[last]] = last
        self._truth = _Truth(t_ns, ids, codes, cols, _clean(now),
                             np.stack([loss, np.where(known, loss - was_loss[0], 0)]), lane)
        if self._times and t_ns < self._times[-1]:
            self._times.clear()
            self._history.clear()
        self._times.append(t_ns)
        self._history.append((codes, cols[[_X, _Y]]))
        del self._times[:-_HISTORY]

    def _truth_codes(self, ids: list[str], new: list[str]) -> I64:
        truth = self._truth
        return truth.codes if ids == truth.ids else self._codes(ids, new)

    def _pack_truth(self, rec: r.GroundTruth, t_ns: int) -> PackedGroundTruth:
        n = len(rec.ids)
        columns = [getattr(rec, c) for c in TRUTH_COLUMNS]
        # Not as a run records it (older logs, hand-made ones): as it is.
        if len(rec.lane_id) != n or any(len(c) != n for c in columns):
            raise PackError("a ground truth whose columns are not one per vehicle")
        if len(set(rec.ids)) != n:
            raise PackError("a ground truth with a vehicle twice")
        new: list[str] = []
        ids = list(rec.ids)
        codes = self._truth_codes(ids, new)
        cols = np.array(columns, dtype=np.float64).reshape(len(TRUTH_COLUMNS), n)
        preds = np.zeros((_TL, n))

        def value(i: int, pred: F64) -> F64:
            preds[i] = pred
            return cols[i]

        previous = self._previous(codes, t_ns)
        moved = self._predict_truth(*previous[:4], value)
        res = np.empty((len(TRUTH_COLUMNS), n), dtype=np.int64)
        res[:_TL] = cols[:_TL].view(np.int64) - _clean(preds).view(np.int64)
        q = _as_decimal(cols[_TL], TRUTH_PLACES)
        loss = q if q is not None else _loss_ms(cols[_TL])
        tl_kind = _DEC if q is not None else _BITS
        res[_TL] = q - (previous[4][0] + previous[4][1]) if q is not None else (
            cols[_TL].view(np.int64))
        packed = _put_rows([_BITS] * _TL + [tl_kind],
                           [0] * _TL + [TRUTH_PLACES if q is not None else 0],
                           [True] * _TL + [q is not None], res)
        self._observe_truth(t_ns, ids, codes, cols, loss, list(rec.lane_id), moved, *previous)
        return PackedGroundTruth(k=rec.k, new_names=new, ids=pack_deltas(codes, 0, 1),
                                 lane_id=list(rec.lane_id),
                                 waiting_to_enter=rec.waiting_to_enter,
                                 **dict(zip(TRUTH_COLUMNS, packed, strict=True)))

    def _unpack_truth(self, p: PackedGroundTruth, t_ns: int) -> r.GroundTruth:
        self._names.learn(p.new_names)
        codes = unpack_deltas(p.ids, 0, 1)
        n = len(codes)
        ids = self._names.of(codes)
        self._codes([], [])  # the arrays by code grow with the names learnt
        if len(p.lane_id) != n or len(set(ids)) != n:
            raise PackError("a ground truth whose columns do not match")
        cols = np.zeros((len(TRUTH_COLUMNS), n))

        def value(i: int, pred: F64) -> F64:
            column = unpack_floats(getattr(p, TRUTH_COLUMNS[i]), pred)
            if len(column) != n:
                raise PackError("a ground truth whose columns do not match")
            cols[i] = column
            return column

        previous = self._previous(codes, t_ns)
        moved = self._predict_truth(*previous[:4], value)
        kind, _, _, res = _get(p.time_loss_s)
        if len(res) != n:
            raise PackError("a ground truth whose columns do not match")
        if kind == _DEC:
            loss = res + previous[4][0] + previous[4][1]
            cols[_TL] = loss / 10.0**TRUTH_PLACES
        else:
            cols[_TL] = res.view(np.float64)
            loss = _loss_ms(cols[_TL])
        self._observe_truth(t_ns, ids, codes, cols, loss, p.lane_id, moved, *previous)
        values = dict(zip(TRUTH_COLUMNS, cols.tolist(), strict=True))
        return r.GroundTruth(k=p.k, ids=ids, lane_id=p.lane_id,
                             waiting_to_enter=p.waiting_to_enter, **values)

    # -- frames sent ----------------------------------------------------------------------
    def _frame_predictions(self, spec: _FrameType, senders: I64, rows: I64,
                           t_ns: int) -> tuple[F64, I64]:
        """The predictions of a frame type's number fields (floats; ints but sender_id,
        whose prediction is the previous one)."""
        m = len(senders)
        known = rows >= 0
        fpred = np.zeros((len(spec.floats), m))
        from_truth = [k for k, row in enumerate(spec.truth_rows) if row >= 0]
        truth = self._truth
        if from_truth and known.any():
            at = np.where(known, rows, 0)
            fpred[from_truth] = np.where(
                known, truth.cols[[spec.truth_rows[k] for k in from_truth]][:, at], 0.0)
        if not known.all():
            for k, i in enumerate(spec.floats):
                name = spec.names[i]
                if name in ("pos_x_m", "pos_y_m"):
                    said = self._fixed[0 if name == "pos_x_m" else 1][senders]
                    fpred[k] = np.where(known, fpred[k], said)
        ipred = np.zeros((len(spec.ints), m), dtype=np.int64)
        for k, i in enumerate(spec.ints):
            name = spec.names[i]
            if name == "sender_id":
                ipred[k] = _delta_pred(senders, 0)
            elif name == "seq":
                ipred[k] = self._last_seq[senders] + 1
            elif name == "send_t_ns":
                ipred[k] = t_ns
        return fpred, ipred

    def _pack_frames(self, rec: r.Transmitted, t_ns: int) -> PackedFrames:
        frames = rec.frames
        kinds = [type(f).__name__ for f in frames]
        types = list(dict.fromkeys(kinds))
        if unknown := [t for t in types if t not in self._types]:
            raise PackError(f"frames of a type the packing does not know: {unknown[0]}")
        new: list[str] = []
        columns: dict[str, dict[str, Any]] = {}
        all_senders, all_seqs = [], []
        truth = self._truth
        for name in types:
            spec = self._types[name]
            group = frames if len(types) == 1 else [f for f in frames if type(f).__name__ == name]
            m = len(group)
            values = list(zip(*map(msgspec.structs.astuple, group), strict=True))
            sent_by = list(values[spec.sender])
            senders = truth.codes if sent_by == truth.ids else self._codes(sent_by, new)
            rows = self._row_of[senders]
            fpred, ipred = self._frame_predictions(spec, senders, rows, t_ns)
            floats = np.array([values[i] for i in spec.floats],
                              dtype=np.float64).reshape(len(spec.floats), m)
            ints = np.array([senders, *(values[i] for i in spec.ints[1:])])
            if ints.dtype.kind not in "iu":
                raise PackError(f"{name} frames with an int field that is not an int")
            ints = ints.astype(np.int64, casting="safe").reshape(len(spec.ints), m)
            res = np.concatenate([floats.view(np.int64) - _clean(fpred).view(np.int64),
                                  ints - ipred])
            nums = _put_rows([_BITS] * len(spec.floats) + [_INT] * len(spec.ints),
                             [0] * len(res), [True] * len(res), res)
            cols: dict[str, Any] = dict(zip((spec.names[i] for i in spec.floats + spec.ints),
                                            nums, strict=True))
            lanes = truth.lane
            for i in spec.others:
                field = spec.names[i]
                if field == "lane_id" and spec.kinds[i] == "s":
                    cols[field] = [None if row >= 0 and lanes[row] == lane else lane
                                   for lane, row in zip(values[i], rows.tolist(), strict=True)]
                elif spec.kinds[i] == "o":
                    if (objects := _pack_objects(values[i])) is not None:
                        cols[field] = objects
                else:
                    cols[field] = list(values[i])
            columns[name] = cols
            all_senders.append(senders)
            all_seqs.append(ints[spec.ints.index(spec.names.index("seq"))])
        self._observe_frames(frames, (all_senders, all_seqs))
        index = {t: i for i, t in enumerate(types)}
        return PackedFrames(new_names=new, types=types, columns=columns,
                            kinds=pack_deltas([index[k] for k in kinds]) if len(types) > 1
                            else b"")

    def _unpack_frames(self, p: PackedFrames, t_ns: int) -> r.Transmitted:
        self._names.learn(p.new_names)
        self._codes([], [])
        made: list[list[Frame]] = []
        all_senders, all_seqs = [], []
        for name in p.types:
            spec = self._types.get(name)
            if spec is None or name not in p.columns:
                raise PackError(f"frames of an unknown type {name!r}")
            cols = p.columns[name]
            senders = unpack_deltas(cols["sender_id"])
            if len(senders) and (senders.min() < 0 or senders.max() >= len(self._names.names)):
                raise PackError("a sender past the log's name table")
            rows = self._row_of[senders]
            fpred, ipred = self._frame_predictions(spec, senders, rows, t_ns)
            values: list[list[Any]] = []
            lanes = self._truth.lane
            for i, (field, kind) in enumerate(zip(spec.names, spec.kinds, strict=True)):
                data: Any = cols.get(field) if kind == "o" else cols[field]
                if field == "sender_id":
                    values.append(self._names.of(senders))
                elif kind == "f":
                    values.append(unpack_floats(data, fpred[spec.floats.index(i)]).tolist())
                elif kind == "i":
                    ints = unpack_ints(data, ipred[spec.ints.index(i)])
                    if field == "seq":
                        all_seqs.append(ints)
                    values.append(ints.tolist())
                elif field == "lane_id" and kind == "s":
                    values.append([lanes[row] if lane is None else lane
                                   for lane, row in zip(data, rows.tolist(), strict=True)])
                elif kind == "o":
                    values.append(_unpack_objects(data, spec.types[field], len(senders)))
                else:
                    values.append(list(data))
            if any(len(v) != len(senders) for v in values):
                raise PackError(f"{name} frames whose columns do not match")
            all_senders.append(senders)
            cls, names = spec.cls, spec.names
            made.append([cls(**dict(zip(names, row, strict=True)))
                         for row in zip(*values, strict=True)])
        if len(made) == 1 and not p.kinds:
            frames = made[0]
        else:
            iters = [iter(m) for m in made]
            try:
                frames = [next(iters[k]) for k in unpack_deltas(p.kinds).tolist()]
            except (IndexError, StopIteration):
                raise PackError("frames whose types do not match their columns") from None
            if any(next(it, None) is not None for it in iters):
                raise PackError("frames whose types do not match their columns")
        self._observe_frames(frames, (all_senders, all_seqs))
        return r.Transmitted(frames=frames)  # type: ignore[arg-type]

    def _observe_frames(self, frames: Sequence[Frame],
                        columns: tuple[list[I64], list[I64]] | None) -> None:
        """Each sender's newest seq, and where a station not in the truth said it was.
        `columns`: the senders' codes and seqs, per frame type (None: from the frames)."""
        if not frames:
            return
        if columns is None:  # a record written as it is registers its new senders here
            senders = self._codes([f.sender_id for f in frames], [])
            seqs = np.fromiter((f.seq for f in frames), np.int64, len(frames))
        else:
            senders, seqs = np.concatenate(columns[0]), np.concatenate(columns[1])
        np.maximum.at(self._last_seq, senders, seqs)  # each sender's newest, in any order
        if len(self._truth.codes) == len(senders) and (self._row_of[senders] >= 0).all():
            return
        by_code = {int(c): f for c, f in zip(senders.tolist(), frames_by_type(frames, columns),
                                              strict=True) if self._row_of[c] < 0}
        if by_code:
            self._fixed[:, list(by_code)] = np.array(
                [[f.pos_x_m for f in by_code.values()], [f.pos_y_m for f in by_code.values()]],
                dtype=np.float64)
            self._where.clear()

    # -- copies delivered or dropped ------------------------------------------------------
    def _main_codes(self, state: _CopyState, codes: I64) -> I64:
        """The topic's name codes as codes of the ground truth's and frames' names (-1:
        not one of those)."""
        seen = (len(state.names.names), len(self._names.names))
        if state.resolved != seen:  # names new on either side: look the unknown up again
            unknown = np.flatnonzero(state.to_main[:seen[0]] < 0)
            if len(unknown):
                main, names = self._names.code, state.names.names
                state.to_main[unknown] = [main.get(names[c], -1) for c in unknown.tolist()]
            state.resolved = seen
        return state.to_main[codes]

    def _positions(self, snapshot: int) -> F64:
        """x and y of each station by code (one slot more: NaN) in a kept ground truth:
        where the truth had it, else where its last frame said it was (or NaN)."""
        key = (self._times[snapshot], len(self._names.names))
        where = self._where.get(key)
        if where is None:
            codes, xy = self._history[snapshot]
            where = self._fixed.copy()
            where[:, codes] = xy
            if len(self._where) > 4:
                self._where.clear()
            self._where[key] = where
        return where

    def _distances(self, state: _CopyState, r_sender: I64, receiver: I64, run_of: I64,
                   r_sent: I64 | None) -> F64:
        """The predicted distance of each copy: sender to receiver at its send time."""
        n = len(receiver)
        if not self._times:
            return np.full(n, np.nan)
        tx = self._main_codes(state, r_sender)[run_of]
        rx = self._main_codes(state, receiver)
        if r_sent is None:  # the drops of a step: decided at its time, the latest truth
            first = last = len(self._times) - 1
        else:
            snaps = np.searchsorted(np.array(self._times), r_sent, side="right") - 1
            first, last = int(snaps.min()), int(snaps.max())
        if first == last:
            groups: list[tuple[int, Any]] = [(first, slice(None))]
        else:
            per_copy = snaps[run_of]
            groups = [(s, np.flatnonzero(per_copy == s)) for s in np.unique(snaps).tolist()]
        d = np.full(n, np.nan)
        for snap, copies in groups:
            if snap < 0:
                continue  # sent before the truths kept
            where = self._positions(snap)
            a, b = where[:, tx[copies]], where[:, rx[copies]]
            dx, dy = b[0] - a[0], b[1] - a[1]
            d[copies] = np.sqrt(dx * dx + dy * dy)
        return d

    def _pack_copies(self, topic: str, rec: Any, t_ns: int) -> PackedCopies:
        delivered = topic == "/v2x/delivered"
        n = len(rec.sender)
        per_copy = rec.latency_ns if delivered else rec.reason
        if not n:
            raise PackError("no copies")  # nothing to pack (a run writes none)
        if not (len(rec.frame_type) == len(rec.seq) == len(rec.receiver) == len(per_copy)
                == n) or len(rec.distance_m) not in (0, n) or (
                delivered and len(rec.sent_ns) not in (0, n)):
            raise PackError("copies whose columns are not one per copy")
        names = self._copies[topic].names
        new: list[str] = []
        seq = _ints(rec.seq)
        sent = _ints(rec.sent_ns) if delivered and rec.sent_ns else None
        ft_o = np.asarray(rec.frame_type, dtype=object)
        tx_o = np.asarray(rec.sender, dtype=object)
        change = (seq[1:] != seq[:-1]) | (tx_o[1:] != tx_o[:-1]) | (ft_o[1:] != ft_o[:-1])
        if sent is not None:
            change |= sent[1:] != sent[:-1]
        starts = np.flatnonzero(np.concatenate([[True], change]))
        r_ft = names.codes(ft_o[starts].tolist(), new)
        r_sender = names.codes(tx_o[starts].tolist(), new)
        receiver = names.codes(rec.receiver, new)
        copy_col = _ints(rec.latency_ns) if delivered else names.codes(rec.reason, new)
        distance = np.asarray(rec.distance_m, dtype=np.float64)
        return self._pack_copy_columns(topic, t_ns, new, seq, sent, change, starts, r_ft,
                                       r_sender, receiver, copy_col, distance)

    def pack_block(self, topic: str, block: CopyBlock, t_ns: int) -> bytes:
        """A step's copies (logs.copy_block) as the packed message their record packs to
        (`pack(topic, block.record(), t_ns)`, which is what is written when it cannot be
        packed), packed from the block's arrays."""
        sizes = [len(self._names.names), *(len(c.names.names) for c in self._copies.values())]
        packed: msgspec.Struct | None = None
        try:
            with np.errstate(all="ignore"):
                packed = self._pack_block(topic, block, t_ns)
        except PackError as exc:
            self.count_as_it_is(topic, str(exc))
        except Exception as exc:  # a bug: as pack() does
            if self.strict:
                raise
            self.count_as_it_is(topic, f"{type(exc).__name__}: {exc}", unexpected=True)
        if packed is None:
            self._rollback(sizes)
            packed = PACKED[topic](plain=self._encoder.encode(block.record()))  # type: ignore[call-arg]
        return self._encoder.encode(packed)

    def _pack_block(self, topic: str, block: CopyBlock, t_ns: int) -> PackedCopies:
        delivered = topic == "/v2x/delivered"
        if block.delivered != delivered:
            raise PackError(f"a block of {'delivered' if block.delivered else 'dropped'} "
                            f"copies on {topic}")
        try:
            c = block.columns()
        except ValueError as exc:
            raise PackError(f"a damaged block ({exc})") from None
        n = len(c.sender)
        if not n:
            raise PackError("no copies")
        if not (len(c.frame_type) == len(c.seq) == len(c.receiver) == len(c.value)
                == len(c.distance_m) == n) or (delivered and len(c.sent_ns) != n):
            raise PackError("copies whose columns are not one per copy")
        codes = np.concatenate([c.frame_type, c.sender, c.receiver,
                                c.value if not delivered else c.frame_type[:0]])
        if codes.min() < 0 or codes.max() >= len(block.names):
            raise PackError("a code past the block's names")
        seq, sent = c.seq, (c.sent_ns if delivered else None)
        ft, tx = c.frame_type, c.sender
        change = (seq[1:] != seq[:-1]) | (tx[1:] != tx[:-1]) | (ft[1:] != ft[:-1])
        if sent is not None:
            change |= sent[1:] != sent[:-1]
        starts = np.flatnonzero(np.concatenate([[True], change]))
        names = self._copies[topic].names
        new: list[str] = []
        table = np.full(len(block.names), -1, dtype=np.int64)

        def topic_codes(local: npt.NDArray[np.int32]) -> I64:
            """The codes of the block's names in the topic's table; names new to it are
            added in the order they first come, as `_Names.codes` of the names would.
            (Each name's first copy found through a table as long as the block's names,
            not by sorting the copies: a busy step's thousands.)"""
            n = len(local)
            first = np.full(len(block.names), n, dtype=np.int64)
            np.minimum.at(first, local, np.arange(n, dtype=np.int64))
            unique = np.flatnonzero(first < n)
            in_order = unique[np.argsort(first[unique])]
            table[in_order] = names.codes([block.names[i] for i in in_order.tolist()], new)
            return table[local]

        r_ft = topic_codes(ft[starts])
        r_sender = topic_codes(tx[starts])
        receiver = topic_codes(c.receiver)
        copy_col = c.value.astype(np.int64) if delivered else topic_codes(c.value)  # type: ignore[arg-type]
        return self._pack_copy_columns(topic, t_ns, new, seq.astype(np.int64), sent, change,
                                       starts, r_ft, r_sender, receiver, copy_col,
                                       c.distance_m)

    def _pack_copy_columns(self, topic: str, t_ns: int, new: list[str], seq: I64,
                           sent: I64 | None, change: npt.NDArray[np.bool_], starts: I64,
                           r_ft: I64, r_sender: I64, receiver: I64, copy_col: I64,
                           distance: F64) -> PackedCopies:
        """Copies packed from their columns: the topic's name codes of each run's frame
        type and sender and of each copy's receiver; per copy its seq, send time (None:
        not recorded), latency or reason code, distance (empty: not recorded)."""
        delivered = topic == "/v2x/delivered"
        state = self._copies[topic]
        names = state.names
        n = len(receiver)
        state.grow()
        run_of = np.cumsum(np.concatenate([[0], change]))
        present = np.zeros(len(names.names), dtype=bool)
        present[receiver] = True
        universe = np.array(sorted(np.flatnonzero(present).tolist(),
                                   key=names.names.__getitem__), dtype=np.int64)
        rank = np.zeros(len(names.names), dtype=np.int64)
        rank[universe] = np.arange(len(universe))
        rr = rank[receiver]
        out: dict[str, Any] = {}
        if bool((np.diff(rr)[~change] > 0).all()):
            bits = np.zeros((len(starts), len(universe)), dtype=bool)
            bits[run_of, rr] = True
            rows = np.packbits(bits, axis=1)
            rows[1:] ^= rows[:-1].copy()
            out["mask"] = rows.tobytes()
        else:
            out["runs"] = pack_ints(np.diff(np.append(starts, n)))
            out["receiver"] = pack_deltas(rr)
        r_seq = seq[starts]
        r_sent = sent[starts] if sent is not None else None
        if len(distance):
            pred = self._distances(state, r_sender, receiver, run_of, r_sent)
            out["distance_m"] = pack_floats(distance, pred, DISTANCE_PLACES)
        # Per run: type, sender, seq, send time; per copy: latency or reason.
        per_run = np.stack([r_ft, r_sender, r_seq, r_sent if r_sent is not None else r_seq])
        run_pred = _delta_pred(per_run, np.array([0, 0, 0, t_ns]))
        run_pred[2] = state.seq[r_sender] + 1
        run_cols = _put_rows([_INT] * 4, [0] * 4, [False, False, True, False],
                             per_run - run_pred)
        copy_res = copy_col - _delta_pred(copy_col, 0)
        out["latency_ns" if delivered else "reason"] = _put_rows(
            [_INT], [0], [False], copy_res.reshape(1, -1))[0]
        if r_sent is not None:
            out["sent_ns"] = run_cols[3]
        packed = PackedCopies(new_names=new, frame_type=run_cols[0], sender=run_cols[1],
                              seq=run_cols[2], receivers=pack_deltas(universe), **out)
        np.maximum.at(state.seq, r_sender, r_seq)
        return packed

    def _unpack_copies(self, topic: str, p: PackedCopies, t_ns: int) -> msgspec.Struct:
        delivered = topic == "/v2x/delivered"
        state = self._copies[topic]
        names = state.names
        names.learn(p.new_names)
        state.grow()
        r_ft, r_sender = unpack_deltas(p.frame_type), unpack_deltas(p.sender)
        runs = len(r_sender)
        if runs and (r_sender.min() < 0 or r_sender.max() >= len(names.names)):
            raise PackError("a sender past the topic's name table")
        r_seq = unpack_ints(p.seq, state.seq[r_sender] + 1)
        r_sent = unpack_deltas(p.sent_ns, t_ns) if p.sent_ns else None
        universe = unpack_deltas(p.receivers)
        if p.mask:
            width = (len(universe) + 7) // 8
            rows = np.frombuffer(p.mask, np.uint8).reshape(runs, width)
            rows = np.bitwise_xor.accumulate(rows, axis=0)
            bits = np.unpackbits(rows, axis=1, count=len(universe)).astype(bool)
            run_of, rr = np.nonzero(bits)
        else:
            lengths = unpack_ints(p.runs)
            if len(lengths) != runs or (lengths < 0).any():
                raise PackError("copies whose runs do not match")
            run_of = np.repeat(np.arange(runs), lengths)
            rr = unpack_deltas(p.receiver)
        receiver = universe[rr]
        n = len(receiver)
        if len(r_ft) != runs or len(r_seq) != runs or len(run_of) != n or (
                r_sent is not None and len(r_sent) != runs) or (
                n and (receiver.min() < 0 or receiver.max() >= len(names.names))):
            raise PackError("copies whose columns do not match")
        distance: list[float] = []
        if p.distance_m:
            pred = self._distances(state, r_sender, receiver, run_of, r_sent)
            distance = unpack_floats(p.distance_m, pred).tolist()
        np.maximum.at(state.seq, r_sender, r_seq)
        cols = {"frame_type": names.of(r_ft[run_of]), "sender": names.of(r_sender[run_of]),
                "seq": r_seq[run_of].tolist(), "receiver": names.of(receiver),
                "distance_m": distance}
        if delivered:
            sent = r_sent[run_of].tolist() if r_sent is not None else []
            return r.Delivered(latency_ns=unpack_deltas(p.latency_ns).tolist(), sent_ns=sent,
                               **cols)  # type: ignore[arg-type]
        return r.Dropped(reason=names.of(unpack_deltas(p.reason)), **cols)  # type: ignore[arg-type]


def _loss_ms(loss_s: F64) -> I64:
    """A time loss in whole ms, as the state keeps it (0 where it is not finite)."""
    q = np.rint(loss_s * 10.0**TRUTH_PLACES)
    return np.where(np.abs(q) < _EXACT_INT, q, 0.0).astype(np.int64)


def frames_by_type(frames: Sequence[Frame], columns: tuple[list[I64], list[I64]] | None,
                   ) -> list[Frame]:
    """The frames in the order their packed columns are (grouped by type, as they come)."""
    if columns is None or len(columns[0]) == 1:
        return list(frames)
    order = list(dict.fromkeys(type(f).__name__ for f in frames))
    return [f for name in order for f in frames if type(f).__name__ == name]
