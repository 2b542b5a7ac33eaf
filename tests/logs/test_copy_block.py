"""A step's copies as a block (logs.copy_block): the record it gives is, copy for copy,
what the medium's chunks say; through the pipe's encoding too."""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest

from comms.frames import Beacon, Frame
from comms.medium import REASONS, Copies
from logs import records as rec
from logs.copy_block import CopyBlock, copy_block
from logs.metrics import Metrics
from logs.packing import PACKED
from logs.reader import read_log
from logs.recorder import Recorder
from tests.logs import hand_made_run
from tests.logs.blocks import block_of

STEP_NS = 100_000_000


def beacon(sender: str, seq: int) -> Frame:
    return Beacon(sender_id=sender, station_type="car", seq=seq, send_t_ns=0, pos_x_m=1.0,
                  pos_y_m=2.0, heading_deg=90.0, speed_mps=10.0, accel_mps2=0.0,
                  lane_id="N_in_0", dist_to_stop_m=50.0, next_edge_id="S_out", turn="s",
                  length_m=5.0, reservation_rev=-1)


def chunks(value: list[list[int]]) -> list[Copies]:
    """Two chunks: frames of three senders; receivers by index into each chunk's table."""
    a = [beacon("v0002", 7), beacon("v0001", 3), beacon("itc", 40)]
    b = [beacon("v0001", 4)]
    return [
        Copies(a, np.array([0, 0, 1, 2, 2]), np.array(["itc", "v0001", "v0003"], dtype=object),
               np.array([0, 2, 2, 1, 2]), np.array(value[0], dtype=np.int64),
               np.array([STEP_NS, 2 * STEP_NS, STEP_NS], dtype=np.int64),
               np.array([10.04, 99.96, 3.25, 0.0, 1234.56])),
        Copies(b, np.array([0]), np.array(["v0009", "v0002"], dtype=object), np.array([1]),
               np.array(value[1], dtype=np.int64), np.array([3 * STEP_NS], dtype=np.int64),
               np.array([7.0])),
    ]


def through_the_pipe(block: CopyBlock) -> CopyBlock:
    return msgspec.msgpack.decode(msgspec.msgpack.encode(block), type=CopyBlock)


def test_delivered_copies_as_a_block_give_their_record() -> None:
    arrivals = [[STEP_NS + 5, STEP_NS + 9, 2 * STEP_NS + 2, STEP_NS + 1, STEP_NS + 3],
                [3 * STEP_NS + 8]]
    block = copy_block(chunks(arrivals), delivered=True)
    assert block is not None and len(block) == 6
    record = through_the_pipe(block).record()
    assert record == rec.Delivered(
        frame_type=["Beacon"] * 6, sender=["v0002", "v0002", "v0001", "itc", "itc", "v0001"],
        seq=[7, 7, 3, 40, 40, 4], receiver=["itc", "v0003", "v0003", "v0001", "v0003", "v0002"],
        latency_ns=[5, 9, 2, 1, 3, 8],
        sent_ns=[STEP_NS, STEP_NS, 2 * STEP_NS, STEP_NS, STEP_NS, 3 * STEP_NS],
        distance_m=[10.0, 100.0, 3.2, 0.0, 1234.6, 7.0])
    # Each name once in the table, however often it comes.
    assert sorted(block.names) == sorted({"Beacon", "v0001", "v0002", "v0003", "itc"})


def test_dropped_copies_as_a_block_name_their_reasons() -> None:
    loss, out, left = (REASONS.index(x) for x in ("loss", "out_of_range", "receiver_left"))
    block = copy_block(chunks([[loss, out, loss, left, loss], [out]]), delivered=False,
                       reasons=REASONS)
    assert block is not None
    record = through_the_pipe(block).record()
    assert isinstance(record, rec.Dropped)
    assert record.reason == ["loss", "out_of_range", "loss", "receiver_left", "loss",
                             "out_of_range"]
    assert record.receiver == ["itc", "v0003", "v0003", "v0001", "v0003", "v0002"]
    assert block.sent_ns == b""


def test_no_copies_is_no_block() -> None:
    empty = Copies([], np.zeros(0, dtype=np.int64), np.zeros(0, dtype=object),
                   np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.int64),
                   np.zeros(0, dtype=np.int64), np.zeros(0))
    assert copy_block([], delivered=True) is None
    assert copy_block([empty], delivered=False, reasons=REASONS) is None


def test_the_metrics_of_blocks_are_those_of_their_records() -> None:
    """The live metrics take a step's copies as a block (the delivered ones counted from
    its columns, the record made only for reservations and attackers): the summary is
    that of the records, a reservation delivered and beacons heard by the ITC among them."""
    plain, blocks = Metrics(), Metrics()
    for topic, record, t_ns in hand_made_run.records(light=True):
        if topic in ("/v2x/delivered", "/v2x/dropped"):
            n = len(record.sender)
            extra: dict[str, list[Any]] = {"distance_m": [12.5 + 100 * i for i in range(n)]}
            if topic == "/v2x/delivered":
                extra["sent_ns"] = [t_ns - STEP_NS - i for i in range(n)]
            record = msgspec.structs.replace(record, **extra)
            blocks.take_block(topic, block_of(record, random.Random(t_ns)), t_ns)
        else:
            blocks(topic, record, t_ns)
        plain(topic, record, t_ns)
    summary = plain.summary()
    assert summary["frames_delivered"] == 3
    assert blocks.summary() == summary


@pytest.mark.parametrize(("packed", "background"), [(True, True), (True, False), (False, False)])
def test_a_block_is_logged_and_sunk_as_its_record(tmp_path: Path, packed: bool,
                                                  background: bool) -> None:
    """Written by the background writer, in the run's thread, or as JSON: the log reads
    back the block's record, and a sink without `take_block` gets that record."""
    loss = REASONS.index("loss")
    delivered = copy_block(chunks([[STEP_NS + 5] * 5, [3 * STEP_NS + 8]]), delivered=True)
    dropped = copy_block(chunks([[loss] * 5, [loss]]), delivered=False, reasons=REASONS)
    assert delivered is not None and dropped is not None
    sunk: list[tuple[str, msgspec.Struct, int]] = []
    path = tmp_path / "run.mcap"
    recorder = Recorder(path, sinks=(lambda *x: sunk.append(x),), packed=packed,
                        background=background)
    recorder.metadata("log", {"format": str(rec.LOG_FORMAT if packed else rec.JSON_LOG_FORMAT)})
    written = hand_made_run.records()
    for topic, record, t_ns in written:
        recorder.write(topic, record, t_ns)
    t = written[-1][2]
    recorder.write_copies("/v2x/delivered", delivered, t)
    recorder.write_copies("/v2x/dropped", dropped, t)
    recorder.finish()
    expected = [("/v2x/delivered", delivered.record(), t), ("/v2x/dropped", dropped.record(), t)]
    log, records = read_log(path)
    assert records == written + expected
    assert sunk == written + expected
    if packed:  # the blocks packed, not written as they are
        assert log.as_it_is["/v2x/delivered"] == log.as_it_is["/v2x/dropped"] == 0
    else:
        assert not set(log.as_it_is) & set(PACKED)
