"""Counter-based random numbers: a value is a pure function of its key.

A frame's fate must not depend on which process decides it or in which order
frames are handled (docs/design.md §6). So instead of drawing from a stream, every
random number is a hash of (run seed, purpose, sender, sequence number,
receiver), mixed with SplitMix64 and mapped to [0, 1).
"""

from __future__ import annotations

import hashlib
from functools import lru_cache

import numpy as np
import numpy.typing as npt

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_TO_UNIT = 1.0 / float(1 << 53)

U64Array = npt.NDArray[np.uint64]


@lru_cache(maxsize=65536)
def id_hash(name: str) -> int:
    """A stable 64-bit hash of an id (Python's hash() is salted per process)."""
    return int.from_bytes(hashlib.blake2b(name.encode(), digest_size=8).digest(), "little")


def _mix(x: U64Array) -> U64Array:
    x = x + _GOLDEN
    x = (x ^ (x >> np.uint64(30))) * _M1
    x = (x ^ (x >> np.uint64(27))) * _M2
    return x ^ (x >> np.uint64(31))


def uniform(seed: int, purpose: int, *keys: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Uniform numbers in [0, 1), one per element of the broadcast keys."""
    with np.errstate(over="ignore"):
        h = _mix(np.asarray([seed & 0xFFFFFFFFFFFFFFFF], dtype=np.uint64))
        h = _mix(h ^ np.uint64(purpose))
        for key in keys:
            h = _mix(h ^ np.asarray(key, dtype=np.uint64))
    return (h >> np.uint64(11)).astype(np.float64) * _TO_UNIT
