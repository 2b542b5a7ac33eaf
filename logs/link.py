"""Link-level measures of a run, from its records alone (docs/metrics.md, "The radio").

A sink like logs.metrics.Metrics, fed the records in file order. Per frame type and per
segment (a copy counts in the segment of the step it was delivered or dropped in):

- packet delivery ratio (PDR): copies delivered over copies delivered or lost on the
  air (every drop reason but `receiver_left`, the receiver's vehicle having arrived
  before the frame did: that is not the channel's doing), and against the distance
  between sender and receiver when it was sent, in bins of BIN_M;
- latency: arrival less true send time, percentiles from a histogram of 0.1 ms bins;
- drops by cause: the channel's (`out_of_range`, `loss`), the medium's
  (`receiver_left`) and each fault's, by its name;
- age of information at the ITC: for each vehicle on an approach within the control
  zone, every simulated second, the time since the newest of its beacons that had
  reached the ITC was sent (the age of what the ITC acted on); a vehicle in the zone of
  which no beacon has reached the ITC yet counts as `aoi_unheard` instead.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from comms.units import NS_PER_MS, NS_PER_S
from logs import records as r
from logs.copy_block import CopyBlock

BIN_M = 50.0  # distance bins of the PDR
LAST_BIN_M = 1000.0  # farther copies fall into the last bin
_HIST_MS = 0.1  # latency and age histograms: bins of 0.1 ms ...
_HIST_MAX_MS = 20_000.0  # ... up to 20 s, beyond that in the last bin
_N_BINS = int(_HIST_MAX_MS / _HIST_MS) + 1
_N_DIST = int(LAST_BIN_M / BIN_M) + 1
NOT_THE_CHANNEL = ("receiver_left",)
ITC_ID = "itc"
_AOI_SAMPLE_NS = NS_PER_S


def _hist_add(hist: npt.NDArray[np.int64], ms: npt.NDArray[np.float64]) -> None:
    bins = np.minimum((ms / _HIST_MS).astype(np.int64), _N_BINS - 1)
    np.add.at(hist, np.maximum(bins, 0), 1)


def _percentile(hist: npt.NDArray[np.int64], q: float) -> float | None:
    total = int(hist.sum())
    if total == 0:
        return None
    i = int(np.searchsorted(np.cumsum(hist), q / 100.0 * total, side="left"))
    return round((min(i, _N_BINS - 1) + 0.5) * _HIST_MS, 3)  # the bin's middle


@dataclass
class _TypeStats:
    delivered: int = 0
    lost: int = 0  # on the air: every reason but NOT_THE_CHANNEL
    by_cause: Counter[str] = field(default_factory=Counter)
    dist_delivered: npt.NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(_N_DIST, dtype=np.int64))
    dist_lost: npt.NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(_N_DIST, dtype=np.int64))
    latency: npt.NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(_N_BINS, dtype=np.int64))
    latency_sum_ms: float = 0.0


@dataclass
class _Bucket:
    types: dict[str, _TypeStats] = field(default_factory=dict)
    aoi: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(_N_BINS, dtype=np.int64))
    aoi_unheard: int = 0

    def of(self, frame_type: str) -> _TypeStats:
        stats = self.types.get(frame_type)
        if stats is None:
            stats = self.types[frame_type] = _TypeStats()
        return stats


def _distance_bins(distance_m: list[float] | npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
    return np.minimum((np.asarray(distance_m) // BIN_M).astype(np.int64), _N_DIST - 1)


def _by_type(frame_type: list[str]) -> list[tuple[str, npt.NDArray[np.bool_] | None]]:
    """Each frame type of a record's copies, with its rows (None: all of them)."""
    kinds = set(frame_type)
    if len(kinds) == 1:
        return [(kinds.pop(), None)]
    types = np.asarray(frame_type, dtype=object)
    return [(kind, types == kind) for kind in sorted(kinds)]


def _counts(bins: npt.NDArray[np.int64]) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """The distinct histogram bins and how many of each (to add to a histogram): those
    of `np.unique(..., return_counts=True)`, counted without a sort."""
    counts = np.bincount(np.clip(bins, 0, _N_BINS - 1), minlength=0)
    seen = np.flatnonzero(counts)
    return seen, counts[seen]


class Link:
    """A sink for recorded records; `summary()` gives the link-level measures."""

    def __init__(self) -> None:
        self._segment_end_ns: list[int] = []
        self._run = _Bucket()
        self._buckets: list[_Bucket] = []
        self._zone_m = 0.0
        self._heard_sent_ns: dict[str, int] = {}  # vehicle -> newest beacon at the ITC, sent
        self._has_distance = False
        self._has_sent = False
        # Of the latest record of copies, for the metrics: copies by frame type, the sum
        # of their latencies (delivered), the drops by (frame type, reason).
        self.counts: dict[str, int] = {}
        self.latency_ns = 0
        self.by_reason: Counter[tuple[str, str]] = Counter()

    def __call__(self, topic: str, record: Any, t_ns: int) -> None:
        if isinstance(record, r.RunSetup):
            end = 0
            for duration_s in record.segments_s:
                end += round(duration_s * NS_PER_S)
                self._segment_end_ns.append(end)
            self._buckets = [_Bucket() for _ in record.segments_s]
            self._zone_m = record.zone_radius_m
        elif isinstance(record, r.Delivered):
            self._delivered(record, t_ns)
        elif isinstance(record, r.Dropped):
            self._dropped(record, t_ns)
        elif isinstance(record, r.GroundTruth) and t_ns % _AOI_SAMPLE_NS == 0:
            self._age(record, t_ns)

    def _targets(self, t_ns: int) -> list[_Bucket]:
        for i, end in enumerate(self._segment_end_ns):
            if t_ns < end:
                return [self._run, self._buckets[i]]
        return [self._run]

    def _delivered(self, rec: r.Delivered, t_ns: int) -> None:
        """Per frame type (each computed once, added to the run's and the segment's)."""
        self.counts = {}
        if not rec.frame_type:
            return
        dist = _distance_bins(rec.distance_m) if rec.distance_m else None
        self._add_delivered(_by_type(rec.frame_type),
                            np.asarray(rec.latency_ns, dtype=np.int64), dist, t_ns)
        if rec.sent_ns and ITC_ID in rec.receiver:
            self._has_sent = True
            # The beacons that reached the ITC: the newest sent of each vehicle.
            to_itc = np.flatnonzero((np.asarray(rec.receiver, dtype=object) == ITC_ID)
                                    & (np.asarray(rec.frame_type, dtype=object) == "Beacon"))
            self._heard_at_itc(to_itc, rec.sender, rec.sent_ns)
        elif rec.sent_ns:
            self._has_sent = True

    def delivered_block(self, block: CopyBlock, t_ns: int) -> None:
        """A step's delivered copies as a block (logs.copy_block), from its columns: the
        same as `_delivered` of its record."""
        assert block.delivered
        self.counts = {}
        c = block.columns()
        if not len(c.sender):
            return
        names = block.names
        kinds = np.unique(c.frame_type).tolist()
        if len(kinds) == 1:
            by_type: list[tuple[str, npt.NDArray[np.bool_] | None]] = [(names[kinds[0]], None)]
        else:
            by_type = [(names[k], c.frame_type == k)
                       for k in sorted(kinds, key=names.__getitem__)]
        self._add_delivered(by_type, c.value.astype(np.int64), _distance_bins(c.distance_m),
                            t_ns)
        self._has_sent = True
        code = {name: i for i, name in enumerate(names)}
        itc, beacon = code.get(ITC_ID), code.get("Beacon")
        if itc is not None and beacon is not None:
            to_itc = np.flatnonzero((c.receiver == itc) & (c.frame_type == beacon))
            senders = np.array(names, dtype=object)[c.sender[to_itc]].tolist()
            self._heard_at_itc(np.arange(len(to_itc)), senders, c.sent_ns[to_itc].tolist())

    def _add_delivered(self, by_type: list[tuple[str, npt.NDArray[np.bool_] | None]],
                       latency_ns: npt.NDArray[np.int64],
                       dist: npt.NDArray[np.int64] | None, t_ns: int) -> None:
        self.latency_ns = int(latency_ns.sum())
        latency_ms = latency_ns.astype(np.float64) / NS_PER_MS
        bins = (latency_ms / _HIST_MS).astype(np.int64)
        self._has_distance |= dist is not None
        targets = self._targets(t_ns)
        for frame_type, rows in by_type:
            every = slice(None) if rows is None else rows
            n = len(latency_ms) if rows is None else int(rows.sum())
            self.counts[frame_type] = n
            latency_sum = float(latency_ms[every].sum())
            seen, times = _counts(bins[every])
            near = None if dist is None else np.bincount(dist[every], minlength=_N_DIST)
            for bucket in targets:
                stats = bucket.of(frame_type)
                stats.delivered += n
                stats.latency[seen] += times
                stats.latency_sum_ms += latency_sum
                if near is not None:
                    stats.dist_delivered += near

    def _heard_at_itc(self, rows: npt.NDArray[np.intp], senders: list[str],
                      sent_ns: list[int]) -> None:
        """The newest beacon sent of each vehicle that reached the ITC (copies `rows`)."""
        heard = self._heard_sent_ns
        for i in rows.tolist():
            sender, sent = senders[i], sent_ns[i]
            if sent > heard.get(sender, -1):
                heard[sender] = sent

    def _dropped(self, rec: r.Dropped, t_ns: int) -> None:
        self.counts = {}
        if not rec.frame_type:
            return
        # Drops by frame type and reason, counted once.
        self.by_reason = Counter(zip(rec.frame_type, rec.reason, strict=True))
        dist = _distance_bins(rec.distance_m) if rec.distance_m else None
        on_air = None
        if dist is not None:
            reasons = np.asarray(rec.reason, dtype=object)
            on_air = ~np.isin(reasons, NOT_THE_CHANNEL)
        targets = self._targets(t_ns)
        for frame_type, rows in _by_type(rec.frame_type):
            causes = {why: n for (kind, why), n in self.by_reason.items() if kind == frame_type}
            self.counts[frame_type] = sum(causes.values())
            lost = sum(n for why, n in causes.items() if why not in NOT_THE_CHANNEL)
            far = None
            if dist is not None and on_air is not None:
                keep = on_air if rows is None else rows & on_air
                far = np.bincount(dist[keep], minlength=_N_DIST)
            for bucket in targets:
                stats = bucket.of(frame_type)
                stats.by_cause.update(causes)
                stats.lost += lost
                if far is not None:
                    stats.dist_lost += far

    def _age(self, rec: r.GroundTruth, t_ns: int) -> None:
        if not self._has_sent:
            return  # older logs: no true send times
        ages, unheard = [], 0
        for vid, dist in zip(rec.ids, rec.dist_to_stop_m, strict=True):
            if 0 <= dist <= self._zone_m:
                sent = self._heard_sent_ns.get(vid)
                if sent is None:
                    unheard += 1
                else:
                    ages.append((t_ns - sent) / NS_PER_MS)
        for bucket in self._targets(t_ns):
            _hist_add(bucket.aoi, np.asarray(ages, dtype=np.float64))
            bucket.aoi_unheard += unheard

    # -- the summary ---------------------------------------------------------------------
    def figures(self) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        """Flat figures (for the run and each segment): pdr, latency percentiles and the
        age of information, over all frame types and per type."""
        return self._flat(self._run), [self._flat(b) for b in self._buckets]

    def _flat(self, b: _Bucket) -> dict[str, Any]:
        out: dict[str, Any] = {}
        total = _TypeStats()
        for frame_type, s in sorted(b.types.items()):
            out[f"pdr_{frame_type}"] = _pdr(s.delivered, s.lost)
            out[f"latency_p99_ms_{frame_type}"] = _percentile(s.latency, 99)
            total.delivered += s.delivered
            total.lost += s.lost
            total.latency += s.latency
        out["pdr"] = _pdr(total.delivered, total.lost)
        out["latency_p50_ms"] = _percentile(total.latency, 50)
        out["latency_p99_ms"] = _percentile(total.latency, 99)
        known = self._has_sent
        out["aoi_p50_ms"] = _percentile(b.aoi, 50) if known else None
        out["aoi_p99_ms"] = _percentile(b.aoi, 99) if known else None
        out["aoi_unheard"] = b.aoi_unheard if known else None
        return out

    def details(self) -> dict[str, Any]:
        """Per frame type over the run: PDR against distance, latency, drops by cause."""
        by_type = {}
        for frame_type, s in sorted(self._run.types.items()):
            bins = []
            if self._has_distance:
                for i in range(_N_DIST):
                    copies = int(s.dist_delivered[i] + s.dist_lost[i])
                    if copies:
                        bins.append({"from_m": i * BIN_M,
                                     "to_m": (i + 1) * BIN_M if i < _N_DIST - 1 else None,
                                     "copies": copies,
                                     "pdr": _pdr(int(s.dist_delivered[i]), int(s.dist_lost[i]))})
            by_type[frame_type] = {
                "delivered": s.delivered, "lost_on_air": s.lost, "pdr": _pdr(s.delivered, s.lost),
                "pdr_by_distance": bins,
                "latency_ms": {f"p{q}": _percentile(s.latency, q) for q in (50, 90, 99, 100)}
                | {"mean": round(s.latency_sum_ms / s.delivered, 3) if s.delivered else None},
                "dropped_by_cause": dict(sorted(s.by_cause.items())),
            }
        return {"by_type": by_type, "distance_bin_m": BIN_M}


def _pdr(delivered: int, lost: int) -> float | None:
    return delivered / (delivered + lost) if delivered + lost else None
