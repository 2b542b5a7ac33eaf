"""Packed records (logs.packing, log format 3) unpack bit for bit to what was packed.

Property tests: sequences of ground truth, frames of every type, copies delivered and
dropped, with any float (NaN payloads, infinities, -0.0, subnormals), any int64, vehicles
that come and go, records of the form a run writes (which the predictions work on) and
of other forms (columns of other lengths, duplicates: kept as they are), packed by one
Packing and unpacked by another; and a real run's log, written as JSON, packed record by
record.
"""

from __future__ import annotations

import json
import math
import random
import struct
from pathlib import Path
from typing import Annotated, Any, Literal, get_args, get_origin

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from comms.frames import FRAME_TYPES, Beacon, Frame, Integer, Quantity
from comms.security.envelope import Certificate, Envelope, Permission
from logs import records as rec
from logs.copy_block import CopyBlock
from logs.packing import (
    PACKED,
    TRUTH_COLUMNS,
    PackError,
    Packing,
    pack_deltas,
    pack_floats,
    pack_ints,
    unpack_deltas,
    unpack_floats,
    unpack_ints,
)
from logs.reader import LogError, RunLog, iter_records, read_log
from logs.recorder import Recorder
from logs.replay import metrics_from_log
from tests.logs import hand_made_run
from tests.logs.blocks import block_of

STEP_NS = 100_000_000
IDS = [f"v{i:04d}" for i in range(12)]
LANES = ["N_in_0", "N_in_1", "S_in_0", ":C_1_0", "E_out_0"]
ENCODE = msgspec.msgpack.Encoder()
ENVELOPE = Envelope(psid=32, signature="c2ln", signer=Certificate(
    subject="v0001", issuer="0011223344556677", valid_from_ns=0, valid_until_ns=10**12,
    permissions=(Permission(32, ("car",), ("Beacon",)),), key="a2V5"))

Record = tuple[str, msgspec.Struct, int]


def same_bits(a: msgspec.Struct, b: msgspec.Struct) -> bool:
    """Equal field for field, floats by their bits (msgpack keeps them as float64)."""
    return type(a) is type(b) and ENCODE.encode(a) == ENCODE.encode(b)


def of_a_runs_form(topic: str, record: Any) -> bool:
    """Whether a record is of the form a run writes, which the packing must pack (not
    write as it is): frames of the known types; a ground truth of one value per vehicle
    in each column, each vehicle once; copies, one value per copy in each column."""
    if topic == "/v2x/tx":
        return all(type(f).__name__ in FRAME_TYPES for f in record.frames)
    if topic == "/sim/ground_truth":
        n = len(record.ids)
        return len(set(record.ids)) == n and len(record.lane_id) == n and all(
            len(getattr(record, c)) == n for c in TRUTH_COLUMNS)
    n = len(record.sender)
    return n > 0 and len(record.distance_m) in (0, n) and (
        topic == "/v2x/dropped" or len(record.sent_ns) in (0, n))


def round_trip(records: list[Record]) -> None:
    """Each record packed (an error in the packing raised: strict) and unpacked, bit for
    bit; one of a run's form packed, never written as it is."""
    packer, unpacker = Packing(strict=True), Packing()
    for topic, record, t_ns in records:
        data = packer.pack(topic, record, t_ns)
        back = unpacker.unpack(topic, data, t_ns)
        assert same_bits(back, record), (topic, t_ns, record, back)
        plain = msgspec.msgpack.decode(data)["plain"]
        assert bool(plain) != of_a_runs_form(topic, record), (topic, t_ns, record)
    assert not any(count.unexpected for count in packer.as_it_is.values())


# -- strategies -----------------------------------------------------------------------------

any_float = st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True)
nan_payload = st.integers(0, 2**51 - 1).map(
    lambda m: struct.unpack("<d", struct.pack("<Q", 0x7FF8_0000_0000_0000 | m))[0])
wild_float = st.one_of(any_float, nan_payload, st.sampled_from([0.0, -0.0, 5e-324, -1e308]))
road_float = st.floats(-1000.0, 1000.0, allow_nan=False).map(lambda x: round(x, 3))
a_float = st.one_of(road_float, road_float, wild_float)
an_int = st.integers(-(2**63), 2**63 - 1)


@st.composite
def truth_steps(draw: st.DrawFn, steps: int = 6) -> list[Record]:
    """Ground truths of a few steps, vehicles coming and going, most of them moving as a
    vehicle does (so that the predictions hit), some anything."""
    out: list[Record] = []
    state: dict[str, list[float]] = {}
    for k in range(1, draw(st.integers(1, steps)) + 1):
        ids = draw(st.lists(st.sampled_from(IDS), unique=True, max_size=8))
        if draw(st.booleans()):
            ids.sort()
        cols: dict[str, list[float]] = {c: [] for c in
                                        ("x_m", "y_m", "speed_mps", "accel_mps2", "heading_deg",
                                         "lane_pos_m", "dist_to_stop_m", "time_loss_s")}
        for vid in ids:
            x, y, v, lp, d, tl = state.get(vid, [0.0, 100.0, 10.0, 0.0, 90.0, 0.0])
            if draw(st.booleans()):  # as SUMO moves it
                v2 = max(0.0, v + draw(st.sampled_from([0.0, 0.0, -0.5, 0.26])))
                lp2, tl2 = lp + v2 * 0.1, round(tl + 0.001 * draw(st.integers(0, 100)), 3)
                row = [x, y - (lp2 - lp), v2, (v2 - v) / 0.1, 180.0, lp2,
                       max(0.0, d - (lp2 - lp)), tl2]
            else:
                row = [draw(a_float) for _ in range(8)]
            state[vid] = [row[0], row[1], row[2], row[5], row[6], row[7]]
            for name, value in zip(cols, row, strict=True):
                cols[name].append(value)
        lanes = [draw(st.sampled_from(LANES)) for _ in ids]
        truth = rec.GroundTruth(k=k, ids=ids, lane_id=lanes,
                                waiting_to_enter=draw(st.none() | st.integers(0, 50)), **cols)
        shape = draw(st.sampled_from(["run", "run", "run", "no time loss", "short", "twice"]))
        if shape == "no time loss":  # an older log's
            truth = msgspec.structs.replace(truth, time_loss_s=[])
        elif shape == "short" and ids:
            truth = msgspec.structs.replace(truth, x_m=truth.x_m[:-1])
        elif shape == "twice" and ids:
            truth = msgspec.structs.replace(truth, ids=[*ids[:-1], ids[0]])
        out.append(("/sim/ground_truth", truth, k * STEP_NS))
    return out


def _value(draw: st.DrawFn, annotation: Any) -> Any:
    if get_origin(annotation) is Annotated:  # a frame's domain (comms.frames.Quantity):
        annotation = get_args(annotation)[0]  # packed exactly within it and beyond
    if annotation is float:
        return draw(a_float)
    if annotation is int:
        return draw(an_int)
    if annotation is str:
        return draw(st.sampled_from(["", "itc", *IDS, *LANES, "p1", "s"]) | st.text(max_size=4))
    if get_origin(annotation) is Literal:
        return draw(st.sampled_from(get_args(annotation)))
    if get_origin(annotation) is tuple:
        return tuple(draw(st.lists(st.sampled_from(["itc", *IDS]), max_size=3)))
    if annotation == Envelope | msgspec.UnsetType:  # a secured run's frames have one
        return draw(st.sampled_from([msgspec.UNSET, msgspec.UNSET, ENVELOPE]))
    raise AssertionError(annotation)


@st.composite
def any_frame(draw: st.DrawFn, truth: rec.GroundTruth | None, t_ns: int) -> Frame:
    """A frame of any type; often a beacon of a vehicle in the truth, as it sends them."""
    if truth is not None and truth.ids and len(truth.x_m) == len(truth.ids) and draw(
            st.booleans()):
        i = draw(st.integers(0, len(truth.ids) - 1))
        return Beacon(sender_id=truth.ids[i], station_type="car", seq=draw(st.integers(0, 9)),
                      send_t_ns=t_ns, pos_x_m=truth.x_m[i], pos_y_m=truth.y_m[i],
                      heading_deg=truth.heading_deg[i], speed_mps=truth.speed_mps[i],
                      accel_mps2=truth.accel_mps2[i], lane_id=truth.lane_id[i],
                      dist_to_stop_m=truth.dist_to_stop_m[i], next_edge_id="S_out",
                      turn="s", length_m=5.0, reservation_rev=-1)
    cls = draw(st.sampled_from(list(FRAME_TYPES.values())))
    fields = {f.name: _value(draw, f.type) for f in msgspec.structs.fields(cls)}
    if draw(st.booleans()):
        fields["sender_id"] = draw(st.sampled_from(["itc", *IDS]))
    return cls(**fields)


@st.composite
def copies(draw: st.DrawFn, delivered: bool, t_ns: int, frames: list[Frame]) -> msgspec.Struct:
    """The copies of some of the frames (or of made-up ones), in runs per frame and
    receivers in name order as the medium records them, or in any order."""
    rows: list[tuple[str, str, int, str]] = []
    sources = [(type(f).__name__, f.sender_id, f.seq) for f in frames] or [("Beacon", "v0001", 3)]
    for kind, sender, seq in draw(st.lists(st.sampled_from(sources), max_size=4)):
        receivers = draw(st.lists(st.sampled_from(["itc", *IDS]), unique=True, max_size=6))
        rows += [(kind, sender, seq, rx) for rx in sorted(receivers)]
    if rows and draw(st.booleans()):
        rows = draw(st.permutations(rows))
    if rows and draw(st.booleans()):
        rows.append(rows[0])  # a duplicate
    n = len(rows)
    distance = draw(st.sampled_from(["rounded", "any", "none"]))
    dist = ([round(draw(st.floats(0, 2000)), 1) for _ in rows] if distance == "rounded" else
            [draw(a_float) for _ in rows] if distance == "any" else [])
    cols: dict[str, Any] = {"frame_type": [r[0] for r in rows], "sender": [r[1] for r in rows],
                            "seq": [r[2] for r in rows], "receiver": [r[3] for r in rows],
                            "distance_m": dist}
    if delivered:
        sent = draw(st.sampled_from(["step", "any", "none"]))
        return rec.Delivered(
            latency_ns=[draw(st.sampled_from([2_000_000, 2_000_000, 7_500_000]) | an_int)
                        for _ in rows],
            sent_ns=([t_ns - STEP_NS] * n if sent == "step" else
                     [draw(an_int) for _ in rows] if sent == "any" else []), **cols)
    return rec.Dropped(reason=[draw(st.sampled_from(["loss", "out_of_range", "burst"]))
                               for _ in rows], **cols)


@st.composite
def run_steps(draw: st.DrawFn) -> list[Record]:
    """Steps as a run records them: truth, frames, then copies."""
    out: list[Record] = []
    frames: list[Frame] = []
    for topic, truth, t_ns in draw(truth_steps()):
        out.append((topic, truth, t_ns))
        out.append(("/v2x/delivered", draw(copies(True, t_ns, frames)), t_ns))
        out.append(("/v2x/dropped", draw(copies(False, t_ns, frames)), t_ns))
        frames = draw(st.lists(any_frame(truth, t_ns), max_size=6))  # type: ignore[arg-type]
        if frames:
            out.append(("/v2x/tx", rec.Transmitted(frames=frames), t_ns))  # type: ignore[arg-type]
    return out


# -- properties -----------------------------------------------------------------------------

@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(truth_steps(steps=10))
def test_ground_truth_unpacks_bit_for_bit(records: list[Record]) -> None:
    round_trip(records)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(run_steps())
def test_every_topic_unpacks_bit_for_bit(records: list[Record]) -> None:
    round_trip(records)


def blockable(topic: str, record: Any) -> bool:
    if topic not in ("/v2x/delivered", "/v2x/dropped") or not of_a_runs_form(topic, record):
        return False
    n = len(record.sender)
    return len(record.distance_m) == n and (topic == "/v2x/dropped"
                                            or len(record.sent_ns) == n)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(run_steps(), st.randoms(use_true_random=False))
def test_copies_packed_from_a_block_are_the_message_their_record_packs_to(
        records: list[Record], shuffle: random.Random) -> None:
    """The recorder hands a step's copies to the writer as a block (logs.copy_block): packed
    from its arrays, whatever the order of its names, it is the very message its record
    packs to, step after step (the packing's state moves on the same); and it gives back
    that record."""
    by_record, by_block = Packing(strict=True), Packing(strict=True)
    for topic, record, t_ns in records:
        expected = by_record.pack(topic, record, t_ns)
        if blockable(topic, record):
            block = msgspec.msgpack.decode(ENCODE.encode(block_of(record, shuffle)),
                                           type=CopyBlock)  # as the pipe carries it
            assert same_bits(block.record(), record)
            assert by_block.pack_block(topic, block, t_ns) == expected, (topic, t_ns)
        else:
            assert by_block.pack(topic, record, t_ns) == expected
    assert by_block.as_it_is == by_record.as_it_is


def test_a_block_that_cannot_be_packed_is_written_as_its_record() -> None:
    """A block of drops sent on /v2x/delivered (not of the form packing counts on) is
    counted and written as its record, which reads back."""
    record = rec.Dropped(frame_type=["Beacon"], sender=["v0001"], seq=[3], receiver=["itc"],
                         reason=["loss"], distance_m=[12.5])
    packer = Packing()
    data = packer.pack_block("/v2x/delivered", block_of(record), STEP_NS)
    assert packer.as_it_is["/v2x/delivered"].records == 1
    assert msgspec.msgpack.decode(msgspec.msgpack.decode(data)["plain"]) == msgspec.to_builtins(
        record)


@settings(max_examples=200, deadline=None)
@given(st.lists(wild_float, max_size=20), st.booleans(), st.sampled_from([None, 1, 3]))
def test_a_float_column_against_any_prediction(values: list[float], predicted: bool,
                                               places: int | None) -> None:
    pred = np.array(values[::-1], dtype=np.float64) if predicted else None
    back = unpack_floats(pack_floats(values, pred, places), pred)
    assert np.array_equal(back.view(np.int64), np.array(values, dtype=np.float64).view(np.int64))


@settings(max_examples=200, deadline=None)
@given(st.lists(an_int, max_size=20), st.integers(-5, 5), an_int)
def test_int_columns_against_a_prediction_or_the_previous_value(values: list[int], step: int,
                                                               first: int) -> None:
    pred = np.array(values[::-1], dtype=np.int64)
    assert unpack_ints(pack_ints(values, pred), pred).tolist() == values
    assert unpack_ints(pack_ints(values)).tolist() == values
    assert unpack_deltas(pack_deltas(values, first, step), first, step).tolist() == values


def test_every_number_of_every_frame_type_is_a_number_column() -> None:
    """A frame field the packing does not recognise is packed as a list of objects (or,
    where the frames' columns need it, the whole record is written as it is): the numbers
    of every frame type, of their domain (comms.frames.Quantity, Integer) or bare, are
    float and int columns; the only fields kept as lists are the addressees and the
    security envelope."""
    from logs.packing import _frame_types  # noqa: PLC2701

    specs = _frame_types()
    assert set(specs) == set(FRAME_TYPES)
    for name, cls in FRAME_TYPES.items():
        spec = specs[name]
        for field, kind in zip(spec.names, spec.kinds, strict=True):
            annotation = msgspec.structs.fields(cls)[spec.names.index(field)].type
            if annotation in (Quantity, float):
                assert kind == "f", (name, field)
            elif annotation in (Integer, int):
                assert kind == "i", (name, field)
            else:
                assert kind == "s" or field in ("dest", "security"), (name, field, kind)
        assert {"seq", "send_t_ns"} <= {spec.names[i] for i in spec.ints}, name


def test_a_log_says_how_many_records_were_not_packed_and_why(tmp_path: Path) -> None:
    """The records written as they are (`plain`), per packed topic, and why the first
    was, in the log's `packing` metadata (RunLog.as_it_is): none in a run's form; a
    vehicle twice in a ground truth, a float seq in copies, each counted."""
    records = [(topic, msgspec.structs.replace(r, time_loss_s=[0.0] * len(r.ids))  # type: ignore[attr-defined]
                if topic == "/sim/ground_truth" else r, t_ns)  # a run's form (with time loss)
               for topic, r, t_ns in hand_made_run.records()]
    path = write_log(tmp_path / "run.mcap", records, packed=True)
    log, _ = read_log(path)
    assert log.as_it_is == dict.fromkeys(PACKED, 0)
    t_ns = records[-1][2]
    twice = next(r for topic, r, _ in records if topic == "/sim/ground_truth" and r.ids)
    twice = msgspec.structs.replace(twice, k=99, **{  # each vehicle twice
        c: getattr(twice, c) * 2 for c in ("ids", *TRUTH_COLUMNS, "lane_id")})
    odd = rec.Delivered(frame_type=["Beacon"], sender=["v1"], seq=[1.5],  # type: ignore[list-item]
                        receiver=["itc"], latency_ns=[2_000_000])
    more = [*records, ("/sim/ground_truth", twice, t_ns + STEP_NS),
            ("/v2x/delivered", odd, t_ns + STEP_NS)]
    for background in (False, True):
        path = write_log(tmp_path / f"odd-{background}.mcap", more, packed=True,
                         background=background)
        with pytest.raises(LogError):  # the float seq: refused when read, as its JSON is
            read_log(path)
        log = RunLog(path)
        list(iter_records(path, log, only={"/run/setup"}))
        assert log.as_it_is == {**dict.fromkeys(PACKED, 0), "/sim/ground_truth": 1,
                                "/v2x/delivered": 1}, background
        meta = log.metadata["packing"]
        assert meta["/sim/ground_truth why"] == "a ground truth with a vehicle twice"
        assert "int" in meta["/v2x/delivered why"]
        assert meta["/sim/ground_truth unexpected"] == meta["/v2x/delivered unexpected"] == "0"
    unpacked = write_log(tmp_path / "json.mcap", records, packed=False)
    assert read_log(unpacked)[0].as_it_is == {}


def test_an_error_in_the_packing_is_counted_as_unexpected_or_raised_when_strict() -> None:
    """A bug in the packing (here: a frame type whose columns it cannot make) never loses
    the record: it is written as it is and counted as unexpected, with its error; a
    strict Packing (the tests') raises it."""
    from logs.packing import _frame_types, _FrameType  # noqa: PLC2701

    def broken(strict: bool) -> Packing:
        p = Packing(strict=strict)
        spec = _frame_types()["EvClear"]
        p._types["EvClear"] = _FrameType(  # noqa: SLF001 - its seq not among its ints
            spec.cls, spec.names, spec.kinds, spec.types, spec.sender, spec.floats,
            spec.ints[:1], spec.truth_rows, spec.others)
        return p

    clear = rec.Transmitted(frames=[FRAME_TYPES["EvClear"](  # type: ignore[list-item]
        sender_id="e1", station_type="ev", seq=3, send_t_ns=STEP_NS, pos_x_m=1.0, pos_y_m=2.0,
        lane_id="S_in_0")])
    packer = broken(strict=False)
    data = packer.pack("/v2x/tx", clear, STEP_NS)
    assert same_bits(Packing().unpack("/v2x/tx", data, STEP_NS), clear)
    count = packer.as_it_is["/v2x/tx"]
    assert (count.records, count.unexpected) == (1, 1)
    assert count.first_why.startswith("unexpected: ValueError")
    with pytest.raises(ValueError):
        broken(strict=True).pack("/v2x/tx", clear, STEP_NS)


def test_a_float_in_an_int_column_is_never_cut() -> None:
    """A record that is not of its type is written as it is, and refused when read, as
    its JSON is (never read back as something else)."""
    packer, unpacker = Packing(), Packing()
    odd = rec.Delivered(frame_type=["Beacon"], sender=["v1"], seq=[1.5],  # type: ignore[list-item]
                        receiver=["itc"], latency_ns=[2_000_000])
    data = packer.pack("/v2x/delivered", odd, STEP_NS)
    with pytest.raises(PackError, match="Expected `int`, got `float`"):
        unpacker.unpack("/v2x/delivered", data, STEP_NS)
    with pytest.raises(msgspec.ValidationError):
        msgspec.json.decode(msgspec.json.encode(odd), type=rec.Delivered)


def test_a_vehicle_as_sumo_moves_it_is_predicted_to_the_last_bit_or_two() -> None:
    """A vehicle driving on (lane position += speed x step, the rest following): from its
    third record on, each of its columns costs at most a byte (a residual of an ulp or
    so), and the record at most a byte in all."""
    packer = Packing()
    widths = []
    for k in range(1, 30):
        lp = 5.0 + 1.389 * k
        truth = rec.GroundTruth(k=k, ids=["v0001"], x_m=[-1.6], y_m=[300.0 - lp],
                                speed_mps=[13.89], accel_mps2=[0.0], heading_deg=[180.0],
                                lane_id=["N_in_1"], lane_pos_m=[lp], dist_to_stop_m=[290.0 - lp],
                                time_loss_s=[0.0], waiting_to_enter=0)
        packed = msgspec.msgpack.decode(packer.pack("/sim/ground_truth", truth, k * STEP_NS))
        assert not packed["plain"]
        widths.append([struct.unpack_from("<cBBBI", packed[c])[3] for c in TRUTH_COLUMNS])
    assert widths[0][0] == 8  # the first: all of its bits
    assert all(w <= 1 for row in widths[2:] for w in row)
    assert sum(w for row in widths[2:] for w in row) <= len(widths[2:])  # a byte a record


def test_a_damaged_message_is_a_pack_error() -> None:
    packer = Packing()
    records = hand_made_run.records()
    data = b""
    for topic, record, t_ns in records:
        if topic in PACKED:
            data = packer.pack(topic, record, t_ns)
            last = (topic, t_ns)
    with pytest.raises(PackError, match="a damaged message"):
        Packing().unpack(last[0], data[: len(data) // 2], last[1])


# -- logs -----------------------------------------------------------------------------------

def write_log(path: Path, records: list[Record], packed: bool, background: bool = False,
              log_format: int = rec.LOG_FORMAT) -> Path:
    recorder = Recorder(path, packed=packed, background=background)
    recorder.metadata("log", {"format": str(log_format)})
    for topic, record, t_ns in records:
        recorder.write(topic, record, t_ns)
    recorder.write_summary({"departed": 2}, records[-1][2])
    recorder.finish()
    return path


def test_a_log_of_format_2_still_reads_and_gives_its_metrics(tmp_path: Path) -> None:
    """A log as vtl wrote it before format 3 (every topic JSON, format 2): the same
    records, and the same metrics, as the same run packed."""
    records = hand_made_run.records()
    old = write_log(tmp_path / "old.mcap", records, packed=False, log_format=2)
    new = write_log(tmp_path / "new.mcap", records, packed=True)
    old_log, old_records = read_log(old)
    new_log, new_records = read_log(new)
    assert old_log.format == 2 and new_log.format == 3
    assert old_records == records == new_records
    assert metrics_from_log(old)[0] == metrics_from_log(new)[0]
    with old.open("rb") as f:
        from mcap.reader import make_reader

        assert {c.message_encoding for c in make_reader(f).get_summary().channels.values()} == {
            "json"}


def test_a_packed_topic_read_alone_is_what_it_is_read_with_the_rest(tmp_path: Path) -> None:
    """`iter_records(only=...)`: each packed topic alone (what it needs unpacked beside it,
    the name table the ground truth and the frames share) the same records as in a full
    read."""
    from logs.packing import NEEDS

    def truth(k: int, ids: list[str]) -> Record:
        n = len(ids)
        return ("/sim/ground_truth", rec.GroundTruth(
            k=k, ids=ids, x_m=[1.0] * n, y_m=[2.0] * n, speed_mps=[3.0] * n,
            accel_mps2=[0.0] * n, heading_deg=[90.0] * n, lane_id=["N_in_0"] * n,
            lane_pos_m=[4.0] * n, dist_to_stop_m=[5.0] * n, time_loss_s=[0.0] * n), k * STEP_NS)

    beacon = Beacon(sender_id="itc", station_type="car", seq=0, send_t_ns=STEP_NS, pos_x_m=0.0,
                    pos_y_m=0.0, heading_deg=0.0, speed_mps=0.0, accel_mps2=0.0,
                    lane_id="", dist_to_stop_m=-1.0, next_edge_id="", turn="s", length_m=5.0,
                    reservation_rev=-1)
    # A name the frames bring ("itc") before one the ground truth brings ("v2").
    records = [*hand_made_run.records(), truth(90, ["v1"]),
               ("/v2x/tx", rec.Transmitted(frames=[beacon]), 90 * STEP_NS),
               truth(91, ["v1", "v2"])]
    path = write_log(tmp_path / "run.mcap", records, packed=True)
    every = list(iter_records(path))
    for topic in PACKED:
        assert list(iter_records(path, only={topic})) == [
            x for x in every if x[0] in (topic, "/run/progress")], topic
        assert all(NEEDS[n] <= NEEDS[topic] | {topic} for n in NEEDS[topic])  # closed


def test_packed_channels_say_so_and_carry_their_schema(tmp_path: Path) -> None:
    import jsonschema
    from mcap.reader import make_reader

    path = write_log(tmp_path / "run.mcap", hand_made_run.records(), packed=True)
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        encodings = {c.topic: c.message_encoding for c in summary.channels.values()}
        assert {t for t, e in encodings.items() if e == "msgpack"} == set(PACKED)
        assert encodings["/run/setup"] == "json"
        for schema, channel, message in reader.iter_messages(topics=list(PACKED)):
            assert schema is not None and schema.encoding == "jsonschema"
            assert schema.name.startswith("vtl.packed.")
            document = json.loads(schema.data)
            assert "logs/packing.py" in document["description"]
            unpacked = document["x-vtl-unpacks-to"]["$ref"].rsplit("/", 1)[1]
            assert unpacked == rec.TOPICS[channel.topic].__name__
            if channel.topic == "/v2x/tx":  # the frames' own schemas are still there
                assert set(FRAME_TYPES) <= set(document["$defs"])
            jsonschema.validate(msgspec.to_builtins(msgspec.msgpack.decode(message.data)),
                                document)


def test_a_background_writer_writes_the_same_log(tmp_path: Path) -> None:
    records = hand_made_run.records()
    inline = write_log(tmp_path / "inline.mcap", records, packed=True)
    behind = write_log(tmp_path / "behind.mcap", records, packed=True, background=True)
    assert read_log(inline)[1] == read_log(behind)[1] == records
    assert read_log(behind)[0].summary == {"departed": 2}


def test_a_background_writer_finishes_the_file_when_its_caller_goes(tmp_path: Path) -> None:
    """The caller dies (its end of the pipe closes) without finishing: the writer still
    writes a whole file of what it got."""
    records = hand_made_run.records()
    path = tmp_path / "run.mcap"
    recorder = Recorder(path, packed=True, background=True)
    for topic, record, t_ns in records[:6]:
        recorder.write(topic, record, t_ns)
    pipe = recorder._pipe  # noqa: SLF001 - what a dying caller leaves behind
    assert pipe is not None
    pipe._flush()  # noqa: SLF001
    pipe._stdin.close()  # noqa: SLF001
    assert pipe._proc.wait(timeout=60) == 0  # noqa: SLF001
    log, back = read_log(path)
    assert back == records[:6] and not log.truncated and log.summary is None


def test_a_dead_background_writer_is_one_line_and_no_wait(tmp_path: Path) -> None:
    """The writer killed under the run: the next hand-over (here the finish) raises one
    WriterError saying so, at once; nothing after it raises again."""
    import os
    import signal

    from logs.recorder import WriterError

    records = hand_made_run.records()
    recorder = Recorder(tmp_path / "run.mcap", packed=True, background=True)
    for topic, record, t_ns in records:
        recorder.write(topic, record, t_ns)
    pipe = recorder._pipe  # noqa: SLF001 - the writer's process, to kill
    assert pipe is not None
    os.kill(pipe._proc.pid, signal.SIGKILL)  # noqa: SLF001
    pipe._proc.wait(timeout=60)  # noqa: SLF001
    with pytest.raises(WriterError) as err:
        recorder.finish()
    assert "killed by signal 9" in str(err.value) and "\n" not in str(err.value)
    recorder.write(*records[0])  # the run going down: dropped, not raised again
    recorder.finish()


def test_a_damaged_packed_message_in_a_log_is_one_line(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "bad.mcap"
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="vtl", library="test")
        schema = writer.register_schema(name="x", encoding="jsonschema", data=b"{}")
        channel = writer.register_channel(topic="/sim/ground_truth", message_encoding="msgpack",
                                          schema_id=schema)
        writer.add_message(channel_id=channel, log_time=1, publish_time=1, data=b"\x81\xa1")
        writer.finish()
    with pytest.raises(LogError) as err:
        list(iter_records(path))
    assert "/sim/ground_truth" in str(err.value) and "\n" not in str(err.value)


# -- a real run -----------------------------------------------------------------------------

@pytest.mark.slow
def test_every_record_of_a_real_run_packs_and_unpacks_exactly(lossy_vtl_ev_log: Path) -> None:
    """The lossy vtl-ev run's log (packed as it was recorded): read back, packed again
    by a fresh Packing and unpacked, record for record, bit for bit; and packed it is
    a fraction of its records' JSON."""
    packer, unpacker = Packing(), Packing()
    packed_bytes = json_bytes = 0
    for topic, record, t_ns in iter_records(lossy_vtl_ev_log):
        if topic not in PACKED:
            continue
        data = packer.pack(topic, record, t_ns)
        assert same_bits(unpacker.unpack(topic, data, t_ns), record), (topic, t_ns)
        assert not msgspec.msgpack.decode(data)["plain"], (topic, t_ns)  # the run's form
        packed_bytes += len(data)
        json_bytes += len(msgspec.json.encode(record))
    assert packed_bytes < 0.5 * json_bytes
    assert math.isfinite(packed_bytes)
    log = RunLog(lossy_vtl_ev_log)  # and so the run's own recorder wrote it
    list(iter_records(lossy_vtl_ev_log, log, only={"/run/setup"}))
    assert log.as_it_is == dict.fromkeys(PACKED, 0)


def test_a_field_that_may_be_unset_unpacks_unset_or_set() -> None:
    """A frame field `X | UnsetType` (not encoded when unset): unset in all frames, in
    some, or in none, each frame as it was."""
    from comms.frames import EvClear
    from logs.packing import _frame_types, _FrameType  # noqa: PLC2701

    class Marked(EvClear, frozen=True, kw_only=True):
        marks: tuple[str, ...] | msgspec.UnsetType = msgspec.UNSET

    def packing() -> Packing:
        p = Packing()
        spec = _frame_types()["EvClear"]
        infos = msgspec.structs.fields(Marked)
        names = tuple(f.name for f in infos)
        kinds = (*spec.kinds, "o")
        p._types["Marked"] = _FrameType(  # noqa: SLF001
            Marked, names, kinds, {**spec.types, "marks": list[tuple[str, ...]]}, spec.sender,
            spec.floats, spec.ints, spec.truth_rows, (*spec.others, len(names) - 1))
        return p

    def frame(seq: int, marks: Any) -> Marked:
        return Marked(sender_id="e1", station_type="ev", seq=seq, send_t_ns=seq, pos_x_m=1.0,
                      pos_y_m=2.0, lane_id="S_in_0", marks=marks)

    packer, unpacker = packing(), packing()
    for k, marks in enumerate([[msgspec.UNSET] * 2, [("a",), msgspec.UNSET], [(), ("b", "c")]]):
        sent = rec.Transmitted(frames=[frame(2 * k + i, m) for i, m in enumerate(marks)])  # type: ignore[list-item]
        data = packer.pack("/v2x/tx", sent, k * STEP_NS)
        assert not msgspec.msgpack.decode(data)["plain"]
        back = unpacker.unpack("/v2x/tx", data, k * STEP_NS)
        assert [f.marks for f in back.frames] == marks  # type: ignore[attr-defined]


def test_an_unpacked_log_is_all_json_of_format_2_with_the_same_records(tmp_path: Path) -> None:
    """`vtl replay unpack`: the packed log again, every topic JSON, of format 2 (what a vtl
    of before packing reads); the same records, metadata but the format, attachments and
    summary."""
    from mcap.reader import make_reader

    from logs.replay import unpack_log

    records = hand_made_run.records()
    packed = tmp_path / "run.mcap"
    recorder = Recorder(packed, packed=True)
    recorder.metadata("log", {"format": str(rec.LOG_FORMAT)})
    recorder.metadata("run", {"name": "x"})
    recorder.attach("net.net.xml", b"<net/>", "application/xml")
    for topic, record, t_ns in records:
        recorder.write(topic, record, t_ns)
    recorder.write_summary({"departed": 2}, records[-1][2])
    recorder.finish()
    out = tmp_path / "run.json.mcap"
    unpack_log(packed, out)
    log, back = read_log(out)
    assert back == records and log.format == 2 and log.summary == {"departed": 2}
    assert log.metadata["run"] == {"name": "x"}
    assert log.attachments == {"net.net.xml": b"<net/>"}
    with out.open("rb") as f:
        channels = make_reader(f).get_summary().channels.values()  # type: ignore[union-attr]
        assert {c.message_encoding for c in channels} == {"json"}
    with pytest.raises(LogError, match="the log itself"):
        unpack_log(packed, packed)
