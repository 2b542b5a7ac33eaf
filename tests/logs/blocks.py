"""A record of copies as a block (logs.copy_block), for the tests."""

from __future__ import annotations

import random
from typing import Any

import numpy as np

from logs import records as rec
from logs.copy_block import CopyBlock


def block_of(record: Any, shuffle: random.Random | None = None) -> CopyBlock:
    """A record of copies (with a distance per copy, and a send time per delivered one)
    as a block, its name table in the order the names first come, or shuffled."""
    delivered = isinstance(record, rec.Delivered)
    names = list(dict.fromkeys([*record.frame_type, *record.sender, *record.receiver,
                                *([] if delivered else record.reason)]))
    if shuffle is not None:
        shuffle.shuffle(names)
    code = {name: i for i, name in enumerate(names)}

    def codes(values: list[str]) -> bytes:
        return np.array([code[v] for v in values], dtype=np.int32).tobytes()

    return CopyBlock(
        delivered=delivered, names=names, frame_type=codes(record.frame_type),
        sender=codes(record.sender), seq=np.array(record.seq, dtype=np.int64).tobytes(),
        receiver=codes(record.receiver),
        value=(np.array(record.latency_ns, dtype=np.int64).tobytes() if delivered
               else codes(record.reason)),
        sent_ns=np.array(record.sent_ns, dtype=np.int64).tobytes() if delivered else b"",
        distance_m=np.array(record.distance_m, dtype=np.float64).tobytes())
