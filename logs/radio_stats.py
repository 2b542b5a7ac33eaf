"""The radio's figures from a run's records: delivery ratio against distance, latency.

Every copy of a frame (one per receiver) is delivered (/v2x/delivered) or dropped
(/v2x/dropped, any reason). Its distance is the sender's to the receiver's when it was
sent: the records' own distance_m where a log has it, else from the ground truth of the
step it was sent in (/v2x/tx gives the step; vehicles from /sim/ground_truth, the
road-side unit at the junction's centre, logs.stations). A copy whose send step is more
than SEND_HISTORY_S back, or whose sender or receiver had no position then, is counted
in `unplaced` and in no bin.
"""

from __future__ import annotations

import math
from collections import defaultdict, deque
from dataclasses import dataclass

import msgspec
import numpy as np
import numpy.typing as npt

from comms.units import NS_PER_S
from logs import records as r
from logs.stations import XY, Stations, truth_positions

DISTANCE_BIN_M = 25.0
SEND_HISTORY_S = 60.0  # positions kept to place a copy delivered this long after its send


@dataclass(frozen=True)
class PdrCurve:
    """One frame type's copies by distance bin [bin_start_m, bin_start_m + DISTANCE_BIN_M)."""

    bin_start_m: npt.NDArray[np.float64]
    delivered: npt.NDArray[np.int64]
    total: npt.NDArray[np.int64]

    @property
    def pdr(self) -> npt.NDArray[np.float64]:
        """Delivered over all copies per bin (NaN for an empty bin)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.total > 0, self.delivered / np.maximum(self.total, 1), np.nan)


class _SendHistory:
    """Where every station was when each recent frame was sent."""

    def __init__(self, stations: Stations, history_ns: int) -> None:
        self._stations = stations
        self._history_ns = history_ns
        self._positions: dict[int, dict[str, XY]] = {}  # step time -> vehicles' positions
        self._steps: deque[int] = deque()  # the step times of _positions, oldest first
        self._sent: dict[tuple[str, int], int] = {}  # (sender, seq) -> send step time
        self._sent_by_step: deque[tuple[int, list[tuple[str, int]]]] = deque()

    def on_truth(self, rec: r.GroundTruth, t_ns: int) -> None:
        self._positions[t_ns] = truth_positions(rec)
        self._steps.append(t_ns)
        horizon = t_ns - self._history_ns
        while self._steps[0] < horizon:
            del self._positions[self._steps.popleft()]
        while self._sent_by_step and self._sent_by_step[0][0] < horizon:
            for key in self._sent_by_step.popleft()[1]:
                self._sent.pop(key, None)

    def on_transmitted(self, rec: r.Transmitted, t_ns: int) -> None:
        keys = [(f.sender_id, f.seq) for f in rec.frames]
        self._sent.update(dict.fromkeys(keys, t_ns))
        self._sent_by_step.append((t_ns, keys))

    def distance_m(self, sender: str, seq: int, receiver: str) -> float | None:
        sent_t = self._sent.get((sender, seq))
        positions = self._positions.get(sent_t) if sent_t is not None else None
        if positions is None:
            return None
        a = self._stations.position(sender, positions)
        b = self._stations.position(receiver, positions)
        if a is None or b is None:
            return None
        return math.hypot(a[0] - b[0], a[1] - b[1])


class RadioStats:
    """A records sink; `pdr_by_distance()` and `latency_ms()` give the figures' data."""

    def __init__(self, bin_m: float = DISTANCE_BIN_M,
                 history_s: float = SEND_HISTORY_S) -> None:
        self.bin_m = bin_m
        self._stations = Stations()
        self._history = _SendHistory(self._stations, round(history_s * NS_PER_S))
        # frame type -> distance bin -> [delivered, total]
        self._bins: dict[str, dict[int, list[int]]] = defaultdict(dict)
        self._latency_ns: dict[str, list[npt.NDArray[np.int64]]] = defaultdict(list)
        self.unplaced = 0  # copies with no distance (module docstring)

    def __call__(self, topic: str, record: msgspec.Struct, t_ns: int) -> None:
        if isinstance(record, r.JunctionRecord):
            self._stations.rsu_xy = (record.junction.center_x_m, record.junction.center_y_m)
        elif isinstance(record, r.Departed):
            self._stations.on_departed(record)
        elif isinstance(record, r.GroundTruth):
            self._history.on_truth(record, t_ns)
        elif isinstance(record, r.Transmitted):
            self._history.on_transmitted(record, t_ns)
        elif isinstance(record, r.Delivered):
            self._count(record.frame_type, record.sender, record.seq, record.receiver,
                        _recorded_distances(record), delivered=True)
            kinds = np.asarray(record.frame_type)
            latency = np.asarray(record.latency_ns, dtype=np.int64)
            for kind in set(record.frame_type):
                self._latency_ns[kind].append(latency[kinds == kind])
        elif isinstance(record, r.Dropped):
            self._count(record.frame_type, record.sender, record.seq, record.receiver,
                        _recorded_distances(record), delivered=False)

    def _count(self, kinds: list[str], senders: list[str], seqs: list[int],
               receivers: list[str], distances: list[float] | None, delivered: bool) -> None:
        for i, (kind, sender, seq, receiver) in enumerate(zip(kinds, senders, seqs, receivers,
                                                              strict=True)):
            dist = (distances[i] if distances is not None
                    else self._history.distance_m(sender, seq, receiver))
            if dist is None:
                self.unplaced += 1
                continue
            counts = self._bins[kind].setdefault(int(dist // self.bin_m), [0, 0])
            counts[0] += delivered
            counts[1] += 1

    def pdr_by_distance(self) -> dict[str, PdrCurve]:
        """Per frame type, every bin from 0 to its farthest copy."""
        curves = {}
        for kind in sorted(self._bins):
            bins = self._bins[kind]
            n = max(bins) + 1
            delivered = np.zeros(n, dtype=np.int64)
            total = np.zeros(n, dtype=np.int64)
            for b, (d, t) in bins.items():
                delivered[b], total[b] = d, t
            curves[kind] = PdrCurve(np.arange(n, dtype=np.float64) * self.bin_m, delivered, total)
        return curves

    def latency_ms(self) -> dict[str, npt.NDArray[np.float64]]:
        """Per frame type, the latency of every delivered copy, ms."""
        return {kind: np.concatenate(parts).astype(np.float64) / 1e6
                for kind, parts in sorted(self._latency_ns.items())}


def _recorded_distances(record: r.Delivered | r.Dropped) -> list[float] | None:
    """The record's own sender-receiver distances, where the log has them."""
    distances = record.distance_m  # empty in older logs
    return distances if distances and len(distances) == len(record.sender) else None
