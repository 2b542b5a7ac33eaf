"""A step's copies (delivered or dropped) as columns of numbers and a name table: how the
step recorder hands them to the log's writer, with no Python object per copy.

A busy vtl-pic step delivers some 15 000 copies. As a `Delivered` record that is seven
lists of as many Python objects each, encoded to msgpack, decoded again by the background
writer and turned back into arrays by the packing. A `CopyBlock` carries the same columns
as machine ints and floats (bytes), each name once (`names`, with each copy's frame type,
sender, receiver and drop reason a code into it): the writer packs it straight from its
arrays (logs.packing, `Packing.pack_block`), into the very message the record would have
packed to. `record()` gives the record itself, for the sinks that read records (the live
metrics) and for a log written unpacked.

The block is the pipe's form only: it is never stored, and a log holds the same packed
messages (or records) as before.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import msgspec
import numpy as np
import numpy.typing as npt

from comms.frames import frame_type_name
from logs import records as r

if TYPE_CHECKING:  # not at run time: the log's writer process need not import the medium
    from comms.medium import Copies

I64 = npt.NDArray[np.int64]
I32 = npt.NDArray[np.int32]
F64 = npt.NDArray[np.float64]
DISTANCE_DECIMALS = 1  # a copy's distance is recorded to 0.1 m (records.Delivered)


class CopyBlock(msgspec.Struct, frozen=True, kw_only=True):
    """Copies of one step, one row each: `frame_type`, `sender`, `receiver` (and, for
    drops, `value`) are int32 codes into `names`; `seq`, `sent_ns` and (delivered) `value`,
    the latency, are int64; `distance_m` float64, to 0.1 m. Bytes in the machine's order:
    a block goes from one process to another on the same machine, never to a file."""

    delivered: bool  # /v2x/delivered (value: latency, ns), else /v2x/dropped (value: reason)
    names: list[str]
    frame_type: bytes
    sender: bytes
    seq: bytes
    receiver: bytes
    value: bytes
    sent_ns: bytes  # delivered only (empty for drops)
    distance_m: bytes

    def columns(self) -> BlockColumns:
        """The block's columns as arrays (views of its bytes)."""
        return BlockColumns(
            frame_type=np.frombuffer(self.frame_type, np.int32),
            sender=np.frombuffer(self.sender, np.int32),
            seq=np.frombuffer(self.seq, np.int64),
            receiver=np.frombuffer(self.receiver, np.int32),
            value=(np.frombuffer(self.value, np.int64) if self.delivered
                   else np.frombuffer(self.value, np.int32)),
            sent_ns=np.frombuffer(self.sent_ns, np.int64),
            distance_m=np.frombuffer(self.distance_m, np.float64))

    def record(self) -> r.Delivered | r.Dropped:
        """The block as its record (what the recorder wrote before blocks)."""
        c = self.columns()
        table = np.array(self.names, dtype=object)
        cols = {"frame_type": table[c.frame_type].tolist(), "sender": table[c.sender].tolist(),
                "seq": c.seq.tolist(), "receiver": table[c.receiver].tolist(),
                "distance_m": c.distance_m.tolist()}
        if self.delivered:
            return r.Delivered(latency_ns=c.value.tolist(), sent_ns=c.sent_ns.tolist(),
                               **cols)  # type: ignore[arg-type]
        return r.Dropped(reason=table[c.value].tolist(), **cols)  # type: ignore[arg-type]

    def __len__(self) -> int:
        return len(self.sender) // 4


@dataclass(frozen=True)
class BlockColumns:
    frame_type: I32
    sender: I32
    seq: I64
    receiver: I32
    value: I64 | I32
    sent_ns: I64
    distance_m: F64


def copy_block(chunks: list[Copies], delivered: bool,
               reasons: tuple[str, ...] = ()) -> CopyBlock | None:
    """The copies of many chunks (comms.medium.Copies), in order, as one block; None if
    there are none. `delivered`: a chunk's value is the arrival time (the block's, the
    latency); else a reason code, an index into `reasons`."""
    names: dict[str, int] = {}

    def code(name: str) -> int:
        return names.setdefault(name, len(names))

    parts: list[list[npt.NDArray[np.generic]]] = [[] for _ in range(7)]
    for c in chunks:
        if not len(c):
            continue
        frames, at = c.frames, c.frame_i
        ft = np.fromiter((code(frame_type_name(f)) for f in frames), np.int32, len(frames))
        tx = np.fromiter((code(f.sender_id) for f in frames), np.int32, len(frames))
        seq = np.fromiter((f.seq for f in frames), np.int64, len(frames))
        table = np.zeros(len(c.receivers), dtype=np.int32)  # the chunk's receivers' codes
        used = np.unique(c.receiver_i)
        table[used] = [code(name) for name in c.receivers[used].tolist()]
        rx = table[c.receiver_i]
        sent = c.send_t_ns[at]
        if delivered:
            value: npt.NDArray[np.generic] = (c.value - sent).astype(np.int64)
        else:
            why = np.unique(c.value).tolist()
            reason_codes = np.zeros(max(why) + 1, dtype=np.int32)
            reason_codes[why] = [code(reasons[u]) for u in why]
            value = reason_codes[c.value]
        columns: tuple[npt.NDArray[np.generic], ...] = (
            ft[at], tx[at], seq[at], rx, value, sent, np.round(c.distance_m, DISTANCE_DECIMALS))
        for part, column in zip(parts, columns, strict=True):
            part.append(column)
    if not parts[0]:
        return None
    ft_c, tx_c, seq_c, rx_c, value_c, sent_c, distance_c = (np.concatenate(p) for p in parts)
    return CopyBlock(
        delivered=delivered, names=list(names), frame_type=ft_c.astype(np.int32).tobytes(),
        sender=tx_c.astype(np.int32).tobytes(), seq=seq_c.astype(np.int64).tobytes(),
        receiver=rx_c.astype(np.int32).tobytes(),
        value=value_c.astype(np.int64 if delivered else np.int32).tobytes(),
        sent_ns=sent_c.astype(np.int64).tobytes() if delivered else b"",
        distance_m=distance_c.astype(np.float64).tobytes())
