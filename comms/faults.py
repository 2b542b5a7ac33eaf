"""The fault models of a profile (comms.fault_profile), carried out on copies and agents.

`FaultEngine` is pure in the way the channel is: every random draw is keyed by (run
seed, the fault's place in the profile, what the draw is for, sender, sequence number,
receiver) or by (seed, fault, agent, step), and burst-loss states evolve in simulated
time along keyed sojourns, so the same profile and seed give the same fates whatever
the process layout or the order in which copies are decided. The medium hands it each
step's copies of one frame type (`CopyBatch`) after the base channel has decided them;
the run asks it which agents are silent, paused, restarted, where their position fixes
are off and how their clocks run.
"""

from __future__ import annotations

import functools
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import ParamSpec, TypeVar

import numpy as np
import numpy.typing as npt

from comms.fault_profile import (
    AnyFault,
    ChannelFault,
    ChannelLoad,
    ClockOffset,
    Corrupt,
    DistancePdr,
    Duplicate,
    GilbertElliott,
    Gnss,
    IidLoss,
    Latency,
    NodeFault,
    RadioOff,
    Region,
    Reorder,
    RsuOutage,
    fault_names,
)
from comms.keyed_random import id_hash, uniform
from comms.targets import in_share, selects
from comms.units import NS_PER_MS, NS_PER_S, s_to_ns

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
U64 = npt.NDArray[np.uint64]
Mask = npt.NDArray[np.bool_]
Polyline = Sequence[tuple[float, float]]

P = ParamSpec("P")
R = TypeVar("R")

_PURPOSE_BASE = 1000  # keyed-random purposes of fault i: _PURPOSE_BASE + 16 * i + sub
NO_COPY = -1  # dup_arrival_ns of a copy that is not duplicated


@dataclass
class CopyBatch:
    """Copies of one frame type decided in one step, as columns; the engine edits the
    outcome columns (`reason`, `arrival_ns`, `dup_arrival_ns`, `damage`: the code of the
    fault that corrupted a copy, 0 for none) in place."""

    frame_type: str
    send_t_ns: I64  # true send times
    sender: npt.NDArray[np.object_]
    sender_station: npt.NDArray[np.object_]
    receiver: npt.NDArray[np.object_]
    receiver_station: npt.NDArray[np.object_]
    sender_hash: U64
    seq: U64
    receiver_hash: U64
    tx_xy: F64  # n x 2
    rx_xy: F64
    reason: npt.NDArray[np.int8]  # 0: delivered, else a drop code
    arrival_ns: I64
    dup_arrival_ns: I64 = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    damage: I64 = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self) -> None:
        n = len(self.reason)
        if len(self.dup_arrival_ns) != n:
            self.dup_arrival_ns = np.full(n, NO_COPY, dtype=np.int64)
        if len(self.damage) != n:
            self.damage = np.zeros(n, dtype=np.int64)

    @property
    def distance_m(self) -> F64:
        d = self.rx_xy - self.tx_xy
        return np.hypot(d[:, 0], d[:, 1])

    def keys(self) -> tuple[U64, U64, U64]:
        return self.sender_hash, self.seq, self.receiver_hash


# -- geometry ---------------------------------------------------------------------------

def in_polygon(xy: F64, polygon: Polyline) -> Mask:
    """Ray casting, for many points at once."""
    x, y = xy[:, 0], xy[:, 1]
    inside = np.zeros(len(xy), dtype=bool)
    pts = list(polygon)
    for (x1, y1), (x2, y2) in zip(pts, pts[1:] + pts[:1], strict=True):
        crosses = (y1 > y) != (y2 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        inside ^= crosses & (x < x_at)
    return inside


def distance_to_polyline(xy: F64, line: Polyline) -> F64:
    best = np.full(len(xy), np.inf)
    for (x1, y1), (x2, y2) in zip(line, line[1:], strict=False):
        dx, dy = x2 - x1, y2 - y1
        length2 = dx * dx + dy * dy
        t = np.clip(((xy[:, 0] - x1) * dx + (xy[:, 1] - y1) * dy) / (length2 or 1.0), 0, 1)
        best = np.minimum(best, np.hypot(xy[:, 0] - (x1 + t * dx), xy[:, 1] - (y1 + t * dy)))
    return best


def segment_crossings(a: F64, b: F64, polygon: Polyline) -> tuple[I64, F64]:
    """For segments a -> b (n x 2): how many polygon edges each crosses, and the length
    of it inside the polygon (m)."""
    pts = list(polygon)
    ts = []
    d = b - a
    for (x1, y1), (x2, y2) in zip(pts, pts[1:] + pts[:1], strict=True):
        ex, ey = x2 - x1, y2 - y1
        denom = d[:, 0] * ey - d[:, 1] * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((x1 - a[:, 0]) * ey - (y1 - a[:, 1]) * ex) / denom
            u = ((x1 - a[:, 0]) * d[:, 1] - (y1 - a[:, 1]) * d[:, 0]) / denom
        hit = (denom != 0) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
        ts.append(np.where(hit, t, np.nan))
    t_all = np.sort(np.column_stack(ts), axis=1)  # NaN last
    walls = np.sum(~np.isnan(t_all), axis=1).astype(np.int64)
    # Inside length: walk the crossings, alternating from whether the start is inside.
    bounds = np.column_stack([np.zeros(len(a)), np.nan_to_num(t_all, nan=1.0),
                              np.ones(len(a))])
    pieces = np.diff(bounds, axis=1)  # lengths (fractions) between crossings
    start_in = in_polygon(a, polygon)
    parity = (np.arange(pieces.shape[1])[None, :] % 2 == 0) == start_in[:, None]
    inside = np.sum(pieces * parity, axis=1) * np.hypot(d[:, 0], d[:, 1])
    return walls, inside


class RegionTest:
    """Whether positions lie in a region (a circle, a polygon, an approach's band)."""

    def __init__(self, region: Region, approaches: dict[str, list[Polyline]]) -> None:
        self.region = region
        if region.approach and region.approach not in approaches:
            raise ValueError(f"region approach {region.approach!r} is not an approach of the "
                             f"junction; choose from {', '.join(sorted(approaches))}")
        self._lines = approaches.get(region.approach, [])

    def __call__(self, xy: F64) -> Mask:
        r = self.region
        if r.circle_m is not None:
            x, y, radius = r.circle_m
            return np.hypot(xy[:, 0] - x, xy[:, 1] - y) <= radius
        if r.polygon_m:
            return in_polygon(xy, r.polygon_m)
        near = np.full(len(xy), np.inf)
        for line in self._lines:
            near = np.minimum(near, distance_to_polyline(xy, line))
        return near <= r.approach_width_m / 2.0


# -- Gilbert-Elliott --------------------------------------------------------------------

class GilbertElliottTrack:
    """Good/bad states of many links in continuous simulated time: each link starts in a
    state drawn from the chain's stationary distribution and stays in each state for a
    keyed exponential sojourn (mean mean_burst_s when bad; when good, the mean that gives
    the long-run share mean_loss of bad time). Querying in increasing time per link is
    all it needs: the states depend on (seed, link, sojourn index) alone."""

    def __init__(self, seed: int, purpose: int, mean_loss: float, mean_burst_s: float) -> None:
        self.seed, self.purpose = seed, purpose
        self.mean_loss = mean_loss
        self.mean_bad_ns = mean_burst_s * NS_PER_S
        self.mean_good_ns = self.mean_bad_ns * (1.0 - mean_loss) / mean_loss
        self._cycle_ns = self.mean_bad_ns + self.mean_good_ns  # a good and a bad sojourn
        self._keys = np.zeros(0, dtype=np.uint64)  # sorted
        self._index = np.zeros(0, dtype=np.int64)  # sojourns so far
        self._end_ns = np.zeros(0, dtype=np.float64)  # end of the current sojourn
        self._bad = np.zeros(0, dtype=bool)

    def _add(self, new: U64) -> None:
        """Start the chains of links new to the track (unique keys, none of them known)."""
        bad = uniform(self.seed, self.purpose, new, np.uint64(0)) < self.mean_loss
        end = self._sojourn(new, np.zeros(len(new), dtype=np.int64), bad)
        keys_all = np.concatenate([self._keys, new])
        order = np.argsort(keys_all, kind="stable")
        self._keys = keys_all[order]
        self._index = np.concatenate([self._index, np.zeros(len(new), dtype=np.int64)])[order]
        self._end_ns = np.concatenate([self._end_ns, end])[order]
        self._bad = np.concatenate([self._bad, bad])[order]

    def _sojourn(self, keys: U64, index: I64, bad: Mask) -> F64:
        u = uniform(self.seed, self.purpose + 1, keys, index.astype(np.uint64))
        mean = np.where(bad, self.mean_bad_ns, self.mean_good_ns)
        return -np.log1p(-u) * mean

    def bad(self, keys: U64, t_ns: I64) -> Mask:
        """The state of each link at its time (times per link must not go back)."""
        if not len(keys):
            return np.zeros(0, dtype=bool)
        pos = np.searchsorted(self._keys, keys)
        known = self._keys[np.minimum(pos, len(self._keys) - 1)] == keys if len(self._keys) \
            else np.zeros(len(keys), dtype=bool)
        if not known.all():
            self._add(np.unique(keys[~known]))
            pos = np.searchsorted(self._keys, keys)
        # Advance the links to the latest time asked of each.
        latest = np.full(len(self._keys), -np.inf)
        np.maximum.at(latest, pos, t_ns.astype(np.float64))
        behind = np.flatnonzero(self._end_ns < latest)
        # A link seen last step is a sojourn or two behind; a link new to the track starts
        # at time 0 and may be hundreds behind: each group takes its sojourns in blocks.
        gap_cycles = (latest[behind] - self._end_ns[behind]) / self._cycle_ns
        far = gap_cycles > 1.0
        self._advance(behind[~far], latest, 2)
        if far.any():
            self._advance(behind[far], latest, int(2.0 * gap_cycles[far].max()) + 4)
        return self._bad[pos]

    def _advance(self, links: I64, latest: F64, block: int) -> None:
        """Move the links' chains on, `block` sojourns at a time, until each one's current
        sojourn ends at or after its latest time: the same states and sums, to the bit, as
        taking the sojourns one by one (the ends are summed in the same order)."""
        step = np.arange(1, block + 1)
        flips = step % 2 == 1  # the state of sojourn index + j: flipped when j is odd
        while len(links):
            bad = self._bad[links, None] ^ flips
            u = uniform(self.seed, self.purpose + 1, self._keys[links, None],
                        (self._index[links, None] + step).astype(np.uint64))
            lengths = -np.log1p(-u) * np.where(bad, self.mean_bad_ns, self.mean_good_ns)
            ends = np.cumsum(np.column_stack([self._end_ns[links], lengths]), axis=1)[:, 1:]
            reached = ends >= latest[links, None]
            done = reached.any(axis=1)
            j = np.where(done, reached.argmax(axis=1), block - 1)
            rows = np.arange(len(links))
            self._index[links] += j + 1
            self._bad[links] = bad[rows, j]
            self._end_ns[links] = ends[rows, j]
            links = links[~done]


# -- latency ----------------------------------------------------------------------------

def latency_ms(fault: Latency, u: F64, u2: F64) -> F64:
    """Latencies (ms) of the fault's distribution at uniform draws u (u2: a second)."""
    d = fault.distribution
    if d == "constant":
        return np.full(len(u), fault.latency_ms)
    if d == "uniform":
        return fault.low_ms + u * (fault.high_ms - fault.low_ms)
    if d == "normal":
        if fault.sd_ms == 0:
            return np.full(len(u), fault.mean_ms)
        from scipy import stats  # here: scipy.stats takes seconds to import, runs without
        # latency faults (and the log's writer, which imports the medium) need not pay it.
        # Cut at 0: the normal conditioned on being >= 0, by its inverse CDF.
        lower = stats.norm.cdf(-fault.mean_ms / fault.sd_ms)
        return fault.mean_ms + fault.sd_ms * stats.norm.ppf(lower + u * (1.0 - lower))
    if d == "gamma":
        from scipy import stats
        return np.asarray(stats.gamma.ppf(u, fault.shape, scale=fault.scale_ms), dtype=float)
    return fault.scale_ms * ((1.0 - u) ** (-1.0 / fault.shape) - 1.0)  # pareto (Lomax)


# -- the engine -------------------------------------------------------------------------

def _timed(method: Callable[P, R]) -> Callable[P, R]:
    """The engine's time in `method` added to its busy_ns (the engine is never reentered:
    its public methods do not call each other)."""
    @functools.wraps(method)
    def timed(*args: P.args, **kwargs: P.kwargs) -> R:
        start = time.perf_counter_ns()
        try:
            return method(*args, **kwargs)
        finally:
            args[0].busy_ns += time.perf_counter_ns() - start  # type: ignore[attr-defined]
    return timed


@dataclass(frozen=True)
class Transition:
    name: str
    kind: str
    event: str  # "start" or "end"


class FaultEngine:
    def __init__(self, faults: Sequence[AnyFault], seed: int, base_reason: int,
                 approaches: dict[str, list[Polyline]] | None = None) -> None:
        """base_reason: the drop code of the first fault (the codes before it are the
        channel's and the medium's own); approaches: each approach's lane centre lines,
        for regions of the kind `approach`."""
        self.faults = tuple(faults)
        self.names = fault_names(self.faults)
        self.seed = seed
        self.codes = {i: base_reason + i for i in range(len(self.faults))}
        approaches = approaches or {}
        self._regions = {i: RegionTest(f.region, approaches) for i, f in enumerate(self.faults)
                         if isinstance(f, ChannelFault) and f.region is not None}
        self._ge = {i: GilbertElliottTrack(seed, self._purpose(i), f.mean_loss, f.mean_burst_s)
                    for i, f in enumerate(self.faults) if isinstance(f, GilbertElliott)}
        self._load_window: dict[int, deque[tuple[int, F64]]] = {
            i: deque() for i, f in enumerate(self.faults) if isinstance(f, ChannelLoad)}
        self._active: set[int] = set()
        self._kinds = frozenset(type(f) for f in self.faults)
        self.busy_ns = 0  # wall time spent in the engine's public methods (vtl bench)

    def _purpose(self, i: int, sub: int = 0) -> int:
        return _PURPOSE_BASE + 16 * i + sub

    @staticmethod
    def _on(fault: AnyFault, t_ns: I64) -> Mask:
        return (t_ns >= s_to_ns(fault.t0_s)) & (t_ns < (
            np.iinfo(np.int64).max if fault.t1_s is None else s_to_ns(fault.t1_s)))

    @property
    def empty(self) -> bool:
        return not self.faults

    # -- the channel --------------------------------------------------------------------
    @_timed
    def observe(self, t_ns: int, tx_xy: F64) -> None:
        """The transmitters of a step (every frame sent): what loads the channel."""
        for i, window in self._load_window.items():
            fault = self.faults[i]
            assert isinstance(fault, ChannelLoad)
            window.append((t_ns, tx_xy))
            while window and window[0][0] <= t_ns - fault.window_ms * NS_PER_MS:
                window.popleft()

    @_timed
    def apply(self, batch: CopyBatch) -> None:
        """Every fault in profile order on the copies still delivered."""
        for i, fault in enumerate(self.faults):
            hit = (batch.reason == 0) & self._on(fault, batch.send_t_ns)
            if isinstance(fault, NodeFault):
                if isinstance(fault, RadioOff | RsuOutage):
                    silent = (self._node_hit(fault, i, batch.sender, batch.sender_station)
                              | self._node_hit(fault, i, batch.receiver,
                                               batch.receiver_station))
                    batch.reason[hit & silent] = self.codes[i]
                continue
            hit &= self._targets(fault, i, batch)
            if hit.any():
                self._channel(fault, i, batch, hit)

    def _targets(self, fault: ChannelFault, i: int, b: CopyBatch) -> Mask:
        hit = np.ones(len(b.reason), dtype=bool)
        if fault.frame_types and b.frame_type not in fault.frame_types:
            return ~hit
        if fault.senders:
            hit &= selects(fault.senders, b.sender, b.sender_station)
        if fault.receivers:
            hit &= selects(fault.receivers, b.receiver, b.receiver_station)
        if fault.direction == "to_itc":
            hit &= b.receiver_station == "rsu"
        elif fault.direction == "from_itc":
            hit &= b.sender_station == "rsu"
        region = self._regions.get(i)
        if region is not None:
            where = {"sender": region(b.tx_xy), "receiver": region(b.rx_xy)}
            if fault.region_of == "either":
                hit &= where["sender"] | where["receiver"]
            else:
                hit &= where[fault.region_of]
        return hit

    def _draw(self, i: int, sub: int, b: CopyBatch, hit: Mask) -> F64:
        keys = b.keys()
        return uniform(self.seed, self._purpose(i, sub), *(k[hit] for k in keys))

    def _channel(self, fault: ChannelFault, i: int, b: CopyBatch, hit: Mask) -> None:
        code = self.codes[i]
        idx = np.flatnonzero(hit)
        if isinstance(fault, IidLoss):
            b.reason[idx[self._draw(i, 1, b, hit) < fault.loss]] = code
        elif isinstance(fault, GilbertElliott):
            link = b.receiver_hash[hit] if fault.per == "receiver" else (
                b.sender_hash[hit] * np.uint64(0x9E3779B97F4A7C15) ^ b.receiver_hash[hit])
            b.reason[idx[self._ge[i].bad(link, b.send_t_ns[hit])]] = code
        elif isinstance(fault, DistancePdr):
            d = b.distance_m[hit]
            attenuation = np.zeros(len(idx))
            for obstacle in fault.obstacles:
                walls, inside = segment_crossings(b.tx_xy[hit], b.rx_xy[hit], obstacle.polygon_m)
                attenuation += walls * obstacle.db_per_wall + inside * obstacle.db_per_m
            d_eff = d * 10.0 ** (attenuation / 20.0)
            with np.errstate(over="ignore"):
                pdr = 1.0 / (1.0 + np.exp((d_eff - fault.midpoint_m) / fault.width_m))
            b.reason[idx[self._draw(i, 1, b, hit) >= pdr]] = code
        elif isinstance(fault, ChannelLoad):
            busy = self._busy(fault, i, b.rx_xy[hit])
            lost = self._draw(i, 1, b, hit) < np.minimum(1.0, fault.loss_per_busy * busy)
            b.reason[idx[lost]] = code
            delay_ms = fault.delay_ms_per_busy * busy / np.maximum(1.0 - busy, 1e-3)
            kept = idx[~lost]
            b.arrival_ns[kept] += np.round(delay_ms[~lost] * NS_PER_MS).astype(np.int64)
        elif isinstance(fault, Latency):
            ms = latency_ms(fault, self._draw(i, 1, b, hit), self._draw(i, 2, b, hit))
            b.arrival_ns[idx] = b.send_t_ns[idx] + np.round(ms * NS_PER_MS).astype(np.int64)
        elif isinstance(fault, Duplicate):
            twice = idx[self._draw(i, 1, b, hit) < fault.probability]
            b.dup_arrival_ns[twice] = b.arrival_ns[twice] + round(fault.delay_ms * NS_PER_MS)
        elif isinstance(fault, Reorder):
            held = idx[self._draw(i, 1, b, hit) < fault.probability]
            b.arrival_ns[held] += round(fault.delay_ms * NS_PER_MS)
        elif isinstance(fault, Corrupt):
            b.damage[idx[self._draw(i, 1, b, hit) < fault.probability]] = code

    def _busy(self, fault: ChannelLoad, i: int, rx_xy: F64) -> F64:
        """Channel busy ratio at each receiver: airtime of its neighbours' frames in the
        window over the window (at most 1)."""
        airtime_s = fault.frame_bytes * 8 / (fault.bitrate_mbps * 1e6)
        heard = np.zeros(len(rx_xy))
        for _, tx_xy in self._load_window[i]:
            if len(tx_xy):
                d = np.hypot(rx_xy[:, None, 0] - tx_xy[None, :, 0],
                             rx_xy[:, None, 1] - tx_xy[None, :, 1])
                heard += np.sum(d <= fault.sense_range_m, axis=1)
        return np.minimum(heard * airtime_s / (fault.window_ms / 1000.0), 1.0)

    # -- the nodes ----------------------------------------------------------------------
    def _node_hit(self, fault: NodeFault, i: int, ids: npt.NDArray[np.object_],
                  stations: npt.NDArray[np.object_]) -> Mask:
        return selects(fault.agents, ids, stations) & in_share(ids, fault.share,
                                                               self.seed + i)

    def _agents(self, kinds: tuple[type, ...], t_ns: int, ids: Sequence[str],
                stations: Sequence[str]) -> dict[int, Mask]:
        """Per active fault of these kinds, which of the agents it targets now."""
        out: dict[int, Mask] = {}
        if not any(issubclass(kind, kinds) for kind in self._kinds):
            return out  # no fault of these kinds in the profile
        id_arr, st_arr = np.array(ids, dtype=object), np.array(stations, dtype=object)
        for i, fault in enumerate(self.faults):
            if isinstance(fault, kinds) and self._on(fault, np.array([t_ns]))[0]:
                out[i] = self._node_hit(fault, i, id_arr, st_arr)  # type: ignore[arg-type]
        return out

    @_timed
    def paused(self, t_ns: int, ids: Sequence[str], stations: Sequence[str]) -> set[str]:
        """The agents that do not run now (a road-side unit out)."""
        return {ids[j] for mask in self._agents((RsuOutage,), t_ns, ids, stations).values()
                for j in np.flatnonzero(mask).tolist()}

    @_timed
    def restarts(self, t_prev_ns: int, t_ns: int, ids: Sequence[str],
                 stations: Sequence[str]) -> set[str]:
        """The agents whose outage with a restart ended in (t_prev, t]: they come back
        with their state lost."""
        out: set[str] = set()
        id_arr, st_arr = np.array(ids, dtype=object), np.array(stations, dtype=object)
        for i, fault in enumerate(self.faults):
            ends = (isinstance(fault, RsuOutage) and fault.restart and fault.t1_s is not None
                    and t_prev_ns < s_to_ns(fault.t1_s) <= t_ns)
            if ends:
                mask = self._node_hit(fault, i, id_arr, st_arr)  # type: ignore[arg-type]
                out |= {ids[j] for j in np.flatnonzero(mask).tolist()}
        return out

    @_timed
    def position_errors(self, k: int, t_ns: int, ids: Sequence[str],
                        stations: Sequence[str]) -> tuple[F64, F64]:
        """Each agent's position fix error (m, east and north) now."""
        ex, ey = np.zeros(len(ids)), np.zeros(len(ids))
        active = self._agents((Gnss,), t_ns, ids, stations)
        if not active:
            return ex, ey
        hashes = np.fromiter((id_hash(v) for v in ids), np.uint64, len(ids))
        for i, mask in active.items():
            fault = self.faults[i]
            assert isinstance(fault, Gnss)
            if fault.bias_m:
                angle = 2 * np.pi * uniform(self.seed, self._purpose(i, 1), hashes[mask])
                ex[mask] += fault.bias_m * np.sin(angle)
                ey[mask] += fault.bias_m * np.cos(angle)
            if fault.noise_m:
                step = np.uint64(k)
                u1 = uniform(self.seed, self._purpose(i, 2), hashes[mask], step)
                u2 = uniform(self.seed, self._purpose(i, 3), hashes[mask], step)
                radius = fault.noise_m * np.sqrt(-2.0 * np.log1p(-u1))  # Box-Muller
                ex[mask] += radius * np.cos(2 * np.pi * u2)
                ey[mask] += radius * np.sin(2 * np.pi * u2)
        return ex, ey

    @_timed
    def clock_offsets_ns(self, t_ns: int, ids: Sequence[str],
                         stations: Sequence[str]) -> dict[str, int]:
        out: dict[str, int] = {}
        for i, mask in self._agents((ClockOffset,), t_ns, ids, stations).items():
            fault = self.faults[i]
            assert isinstance(fault, ClockOffset)
            for j in np.flatnonzero(mask).tolist():
                out[ids[j]] = out.get(ids[j], 0) + round(fault.offset_ms * NS_PER_MS)
        return out

    @_timed
    def transitions(self, t_ns: int) -> list[Transition]:
        """The faults that started or ended at or before t_ns since the last call."""
        now = {i for i, f in enumerate(self.faults) if self._on(f, np.array([t_ns]))[0]}
        out = [Transition(self.names[i], self.faults[i].kind, "start")
               for i in sorted(now - self._active)]
        out += [Transition(self.names[i], self.faults[i].kind, "end")
                for i in sorted(self._active - now)]
        self._active = now
        return out


def approach_lines(lanes: Iterable[tuple[str, Polyline]]) -> dict[str, list[Polyline]]:
    """(edge id, lane centre line) pairs grouped by edge."""
    out: dict[str, list[Polyline]] = {}
    for edge, line in lanes:
        out.setdefault(edge, []).append(line)
    return out


