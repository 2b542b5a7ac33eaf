"""Whom a fault or an attack takes: agents named by id or station type, and a keyed share
of them. Light on purpose (numpy only): agent hosts import it for their attackers, and a
host process should not pay for the fault models' scipy."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from comms.keyed_random import id_hash, uniform

Mask = npt.NDArray[np.bool_]


def selects(selectors: Sequence[str], ids: npt.NDArray[np.object_],
            stations: npt.NDArray[np.object_]) -> Mask:
    """Whether each (id, station type) is named by the selectors: an id, a station type,
    or "vehicle" (a car or an EV); nothing named selects everyone."""
    if not selectors:
        return np.ones(len(ids), dtype=bool)
    wanted = set(selectors)
    if "vehicle" in wanted:
        wanted |= {"car", "ev"}
    return np.isin(ids, list(wanted)) | np.isin(stations, list(wanted))


def in_share(ids: npt.NDArray[np.object_], share: float, salt: int) -> Mask:
    """A keyed share of the agents: the same ones in every process."""
    if share >= 1.0:
        return np.ones(len(ids), dtype=bool)
    hashes = np.fromiter((id_hash(str(i)) for i in ids), np.uint64, len(ids))
    return uniform(salt, 7, hashes) < share
