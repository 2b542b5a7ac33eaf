"""The air: one medium per run, inside the driver process.

Who is on the air is said by the run alone (`join` when a vehicle departs or a
road-side unit is set up, `leave` when a vehicle arrives), from the simulation and
the scenario; hosts only say what their agents listen to (`listen`). Hosts hand it the
frames their agents transmitted in step k; it decides every (frame, receiver) fate
with the channel model, using the ground-truth positions of sender and receivers at
send time (a road-side unit's from the scenario), never the position a frame's header
claims: that is the frame's content, which a sender may get wrong or forge. It keeps
the surviving copies until the first step whose time is >= their arrival time (never
before step k+1). Because every fate is keyed and everything is sorted, the outcome
does not depend on how agents are spread over hosts or processes.

A receiver is whoever listens to the frame's topic when the frame is sent: an
agent listens to nothing until its host says which topics it listens to, and says
so again whenever that changes (`listen`), so a copy is decided, kept and recorded
only for current listeners. A topic is a frame type name (`Beacon`: every such frame)
or a frame type and a sender's station type (`Beacon:ev`: only the EVs' beacons). A
copy already on its way is delivered even if its receiver stops listening. A fate is
keyed by (sender, seq, receiver) alone, so who else listens never changes the fate of
a copy.

Copies are kept in columns (numpy arrays of frame index, receiver, arrival time),
never as one Python object each: a step can hold many thousands of them.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from comms.channel import DELIVERED, DROP_REASONS, ChannelModel
from comms.faults import NO_COPY, CopyBatch, FaultEngine
from comms.frames import Frame, frame_type_name
from comms.keyed_random import id_hash
from comms.wire import Deliveries, Delivery, damage, encode

TOPIC_SEP = ":"  # "Beacon:ev": a frame type, narrowed to one station type of sender
RECEIVER_LEFT = "receiver_left"  # the receiver's vehicle arrived before the frame did
# Reasons a copy was dropped, by code: the channel's, then the medium's own.
REASONS: tuple[str, ...] = (*DROP_REASONS, RECEIVER_LEFT)
_LEFT = REASONS.index(RECEIVER_LEFT)

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


@dataclass
class _Listener:
    agent_id: str
    host: str
    hash: int
    serial: int  # index of agent_id in Medium._ids
    listens: frozenset[str]
    fixed_xy: tuple[float, float] | None
    station: str  # car, ev or rsu: what faults may target
    reacts: frozenset[str] = frozenset()  # frame types it takes at arrival, within a step


@dataclass(frozen=True)
class Copies:
    """Copies of frames, one row each: `frames[frame_i[n]]` to `receiver[n]`, which is
    `receivers[receiver_i[n]]` (the receivers as indices into a table, not one string each).

    `value[n]` is the arrival time (ns) of a delivered copy, or the reason code (an
    index into the medium's reasons) of a dropped one. `send_t_ns[i]` is frame i's true
    send time (what its header says may be off: a skewed clock); `distance_m[n]` how far
    apart sender and receiver were when it was sent.
    """

    frames: list[Frame]
    frame_i: IntArray
    receivers: npt.NDArray[np.object_]  # agent ids
    receiver_i: npt.NDArray[np.intp]
    value: IntArray
    send_t_ns: IntArray
    distance_m: FloatArray

    def __len__(self) -> int:
        return len(self.frame_i)

    @property
    def receiver(self) -> npt.NDArray[np.object_]:
        return self.receivers[self.receiver_i]

    def rows(self) -> list[tuple[Frame, str, int]]:
        frames = self.frames
        return [(frames[i], rx, v) for i, rx, v in zip(
            self.frame_i.tolist(), self.receiver.tolist(), self.value.tolist(), strict=True)]


@dataclass
class StepRadioLog:
    """What the medium did in one step, for the recorder and the metrics (columnar)."""

    delivered_chunks: list[Copies] = field(default_factory=list)  # value: arrival time
    dropped_chunks: list[Copies] = field(default_factory=list)  # value: reason code
    reasons: tuple[str, ...] = REASONS  # a reason code's name (the medium's, faults' too)

    @property
    def n_delivered(self) -> int:
        return sum(len(c) for c in self.delivered_chunks)

    @property
    def n_dropped(self) -> int:
        return sum(len(c) for c in self.dropped_chunks)

    @property
    def delivered(self) -> list[tuple[Frame, str, int]]:
        """(frame, receiver, arrival_t_ns) per copy, one Python tuple each: for tests."""
        return [row for c in self.delivered_chunks for row in c.rows()]

    @property
    def dropped(self) -> list[tuple[Frame, str, str]]:
        """(frame, receiver, reason) per copy, one Python tuple each: for tests."""
        return [(frame, rx, self.reasons[code])
                for c in self.dropped_chunks for frame, rx, code in c.rows()]


@dataclass(frozen=True)
class _InFlight:
    """Copies decided in one step that fall due in one later step (receivers by serial);
    `damage` is 0 for an intact copy, else the code of the fault that corrupted it."""

    frames: list[Frame]
    send_t_ns: IntArray  # per frame
    frame_i: IntArray
    receiver: IntArray
    arrival_t_ns: IntArray
    distance_m: FloatArray
    damage: IntArray


class Medium:
    def __init__(self, model: ChannelModel, step_ns: int,
                 faults: FaultEngine | None = None) -> None:
        """faults: a fault profile's engine, built with base_reason = len(REASONS)."""
        self.model = model
        self.step_ns = step_ns
        self.faults = faults if faults is not None and not faults.empty else None
        self.reasons: tuple[str, ...] = (*REASONS, *(faults.names if faults else ()))
        self._listeners: dict[str, _Listener] = {}
        # Per frame type: its listeners by id, each with the station types it takes
        # (None: all of them).
        self._by_type: dict[str, list[tuple[_Listener, frozenset[str] | None]]] = {}
        self._pending: dict[int, list[_InFlight]] = defaultdict(list)
        self._now: list[_InFlight] = []  # copies due within the step they were sent in
        self._ids: list[str] = []  # every agent id ever joined, by serial
        self._serial_of: dict[str, int] = {}

    # -- membership -------------------------------------------------------------
    def join(
        self,
        agent_id: str,
        host: str,
        listens: tuple[str, ...] = (),
        fixed_xy: tuple[float, float] | None = None,
        station: str = "",
    ) -> None:
        """On the air from now on, hosted by `host`; fixed_xy for a road-side unit (from
        the scenario), None for a vehicle (its position comes with each step's truth);
        station: car, ev or rsu (default: rsu when fixed, else car)."""
        serial = self._serial_of.setdefault(agent_id, len(self._ids))
        if serial == len(self._ids):
            self._ids.append(agent_id)
        station = station or ("rsu" if fixed_xy is not None else "car")
        self._listeners[agent_id] = _Listener(
            agent_id, host, id_hash(agent_id), serial, frozenset(listens), fixed_xy, station
        )
        self._by_type.clear()

    def listen(self, agent_id: str, listens: tuple[str, ...],
               reacts: tuple[str, ...] = ()) -> bool:
        """From now on the agent receives these frame types (its copies in flight still
        arrive), those of `reacts` at their arrival within a step; False if it is not on
        the air."""
        listener = self._listeners.get(agent_id)
        if listener is None:
            return False
        listener.reacts = frozenset(reacts)
        if listener.listens != frozenset(listens):
            listener.listens = frozenset(listens)
            self._by_type.clear()
        return True

    def is_member(self, agent_id: str) -> bool:
        return agent_id in self._listeners

    def leave(self, agent_id: str) -> None:
        if self._listeners.pop(agent_id, None) is not None:
            self._by_type.clear()

    def _listeners_of(self, frame_type: str) -> list[tuple[_Listener, frozenset[str] | None]]:
        if frame_type not in self._by_type:
            found = []
            for lst in sorted(self._listeners.values(), key=lambda lst: lst.agent_id):
                stations = _stations(lst.listens, frame_type)
                if stations is None or stations:
                    found.append((lst, stations))
            self._by_type[frame_type] = found
        return self._by_type[frame_type]

    # -- transmission -----------------------------------------------------------
    def transmit(
        self,
        k: int,
        frames: list[Frame],
        positions: dict[str, tuple[float, float]],
        log: StepRadioLog,
        send_t_ns: dict[str, int] | None = None,
    ) -> None:
        """Decide the fates of the frames sent in step k: positions are the vehicles' at
        t_k (ground truth); every sender must be on the air. A frame was sent at t_k, or
        at the time send_t_ns gives for its sender: never the time its header claims."""
        log.reasons = self.reasons
        frames = sorted(frames, key=lambda f: (f.sender_id, f.seq))
        t_k = k * self.step_ns
        sent = np.fromiter(((send_t_ns or {}).get(f.sender_id, t_k) for f in frames),
                           np.int64, len(frames))
        if self.faults is not None:  # what loads the channel: every frame on the air
            self.faults.observe(t_k, np.array([self._position(f.sender_id, positions)
                                               for f in frames], dtype=np.float64
                                              ).reshape(-1, 2))
        by_type: dict[str, list[int]] = defaultdict(list)
        for i, frame in enumerate(frames):
            by_type[frame_type_name(frame)].append(i)
        for frame_type, idx in sorted(by_type.items()):
            self._transmit_group(k, frame_type, [frames[i] for i in idx], sent[idx],
                                 positions, log)

    def _transmit_group(
        self,
        k: int,
        frame_type: str,
        frames: list[Frame],
        send_t: IntArray,
        positions: dict[str, tuple[float, float]],
        log: StepRadioLog,
    ) -> None:
        listeners, stations = [], []
        for lst, only in self._listeners_of(frame_type):
            if (xy := lst.fixed_xy or positions.get(lst.agent_id)) is not None:
                listeners.append((lst, xy))
                stations.append(only)
        if not listeners or not frames:
            return
        frame_i, listener_i = _pairs(frames, [lst.agent_id for lst, _ in listeners], stations)
        if frame_i.size == 0:
            return
        # Per-frame and per-listener columns, expanded to the pairs by indexing.
        sender_hash = np.fromiter((id_hash(f.sender_id) for f in frames), np.uint64, len(frames))
        seq = np.fromiter((f.seq for f in frames), np.uint64, len(frames))
        tx_xy = np.array([self._position(f.sender_id, positions) for f in frames],
                         dtype=np.float64)
        rx_hash = np.fromiter((lst.hash for lst, _ in listeners), np.uint64, len(listeners))
        rx_xy = np.array([xy for _, xy in listeners], dtype=np.float64)
        pair_tx, pair_rx = tx_xy[frame_i], rx_xy[listener_i]
        fates = self.model.fates(
            frame_type,
            sender_hash=sender_hash[frame_i],
            seq=seq[frame_i],
            send_t_ns=send_t[frame_i],
            tx_xy=pair_tx,
            receiver_hash=rx_hash[listener_i],
            rx_xy=pair_rx,
        )
        reason, arrival = fates.reason, fates.arrival_t_ns
        distance = np.hypot(pair_rx[:, 0] - pair_tx[:, 0], pair_rx[:, 1] - pair_tx[:, 1])
        ids = np.array([lst.agent_id for lst, _ in listeners], dtype=object)
        damage = np.zeros(len(reason), dtype=np.int64)
        dup = None
        if self.faults is not None:
            batch = CopyBatch(
                frame_type=frame_type, send_t_ns=send_t[frame_i],
                sender=np.array([f.sender_id for f in frames], dtype=object)[frame_i],
                sender_station=np.array([self._station(f.sender_id) for f in frames],
                                        dtype=object)[frame_i],
                receiver=ids[listener_i],
                receiver_station=np.array([lst.station for lst, _ in listeners],
                                          dtype=object)[listener_i],
                sender_hash=sender_hash[frame_i], seq=seq[frame_i],
                receiver_hash=rx_hash[listener_i], tx_xy=pair_tx, rx_xy=pair_rx,
                reason=reason, arrival_ns=arrival)
            self.faults.apply(batch)
            reason, arrival = batch.reason, batch.arrival_ns
            damage, dup = batch.damage, batch.dup_arrival_ns
        frame_i = frame_i.astype(np.int64)
        ok = reason == DELIVERED
        if not ok.all():
            lost = ~ok
            log.dropped_chunks.append(Copies(frames, frame_i[lost], ids, listener_i[lost],
                                             reason[lost].astype(np.int64), send_t,
                                             distance[lost]))
        if not ok.any():
            return
        serials = np.fromiter((lst.serial for lst, _ in listeners), np.int64, len(listeners))
        receiver = serials[listener_i]
        keep = ok
        rows_f, rows_rx, rows_at = frame_i[keep], receiver[keep], arrival[keep]
        rows_d, rows_damage = distance[keep], damage[keep]
        if dup is not None and (twice := keep & (dup != NO_COPY)).any():
            rows_f = np.concatenate([rows_f, frame_i[twice]])
            rows_rx = np.concatenate([rows_rx, receiver[twice]])
            rows_at = np.concatenate([rows_at, dup[twice]])
            rows_d = np.concatenate([rows_d, distance[twice]])
            rows_damage = np.concatenate([rows_damage, damage[twice]])
        due_step = np.maximum(k + 1, -(-rows_at // self.step_ns))  # ceil without floats
        now = rows_at < (k + 1) * self.step_ns
        if now.any():  # receivers that react to it at once take it within this step
            reactive = np.array([frame_type in lst.reacts for lst, _ in listeners], dtype=bool)
            by_serial = np.zeros(int(serials.max()) + 1, dtype=bool)
            by_serial[serials] = reactive
            now &= by_serial[rows_rx]
            if now.any():
                self._now.append(_InFlight(frames, send_t, rows_f[now], rows_rx[now],
                                           rows_at[now], rows_d[now], rows_damage[now]))
        for step in np.unique(due_step[~now]).tolist():
            rows = ~now & (due_step == step)
            self._pending[step].append(_InFlight(
                frames, send_t, rows_f[rows], rows_rx[rows], rows_at[rows], rows_d[rows],
                rows_damage[rows]))

    def _station(self, agent_id: str) -> str:
        member = self._listeners.get(agent_id)
        return member.station if member is not None else "car"

    def _position(self, sender_id: str, positions: dict[str, tuple[float, float]],
                  ) -> tuple[float, float]:
        """Where a sender really is: a road-side unit's place, a vehicle's ground truth."""
        member = self._listeners.get(sender_id)
        if member is not None and member.fixed_xy is not None:
            return member.fixed_xy
        xy = positions.get(sender_id)
        if xy is None:
            raise ValueError(f"a frame from {sender_id}, which has no position on the air "
                             "(not a member, or no ground truth this step)")
        return xy

    # -- delivery ---------------------------------------------------------------
    def due(self, k: int, log: StepRadioLog) -> dict[str, Deliveries]:
        """The deliveries of step k per host, each sorted by (arrival, sender, seq).

        A copy a fault corrupted is handed over as damaged bytes, which the receiver's
        host cannot decode: it is recorded as dropped, by that fault."""
        return self._deliver(self._pending.pop(k, []), log)

    def events(self, log: StepRadioLog) -> dict[str, Deliveries]:
        """The copies that arrived within the step they were sent in, for receivers that
        react to them at once, per host; none are left for later."""
        batches, self._now = self._now, []
        return self._deliver(batches, log)

    @property
    def has_events(self) -> bool:
        return bool(self._now)

    def _deliver(self, batches: list[_InFlight], log: StepRadioLog,
                 ) -> dict[str, Deliveries]:
        log.reasons = self.reasons
        if not batches:
            return {}
        frames: list[Frame] = []
        frame_parts, send_parts = [], []
        for b in batches:
            frame_parts.append(b.frame_i + len(frames))
            frames.extend(b.frames)
            send_parts.append(b.send_t_ns)
        send_t = np.concatenate(send_parts)
        frame_i = np.concatenate(frame_parts)
        serial = np.concatenate([b.receiver for b in batches])
        arrival = np.concatenate([b.arrival_t_ns for b in batches])
        distance = np.concatenate([b.distance_m for b in batches])
        damage = np.concatenate([b.damage for b in batches])
        # Sort keys as ranks: frames by (sender, seq), receivers by id.
        by_sender = sorted(range(len(frames)), key=lambda i: (frames[i].sender_id, frames[i].seq))
        frame_rank = np.empty(len(frames), dtype=np.int64)
        frame_rank[by_sender] = np.arange(len(frames))
        receivers, pos = _unique_small(serial)
        names = [self._ids[s] for s in receivers.tolist()]
        name_rank = np.empty(len(names), dtype=np.int64)
        name_rank[sorted(range(len(names)), key=names.__getitem__)] = np.arange(len(names))
        order = _order(arrival, frame_rank[frame_i], len(frames), name_rank[pos], len(names))
        frame_i, arrival, pos = frame_i[order], arrival[order], pos[order]
        distance, damage = distance[order], damage[order]
        # Receivers that left since the frame was sent.
        hosts = sorted({lst.host for n in names if (lst := self._listeners.get(n)) is not None})
        host_of_name = np.array([hosts.index(lst.host) if (lst := self._listeners.get(n))
                                 else -1 for n in names], dtype=np.int64)
        host_of = host_of_name[pos]
        rx_names = np.array(names, dtype=object)
        left = host_of < 0
        if left.any():
            log.dropped_chunks.append(Copies(frames, frame_i[left], rx_names, pos[left],
                                             np.full(int(left.sum()), _LEFT, dtype=np.int64),
                                             send_t, distance[left]))
        damaged = ~left & (damage != 0)
        if damaged.any():
            log.dropped_chunks.append(Copies(frames, frame_i[damaged], rx_names, pos[damaged],
                                             damage[damaged], send_t, distance[damaged]))
        whole = ~left & (damage == 0)
        log.delivered_chunks.append(Copies(frames, frame_i[whole], rx_names, pos[whole],
                                           arrival[whole], send_t, distance[whole]))
        # Each host's receivers in name order; a copy's receiver as its index there.
        by_name = np.argsort(name_rank)
        local = np.zeros(len(names), dtype=np.int64)
        out = {}
        here = ~left
        for h, host in enumerate(hosts):
            members = by_name[host_of_name[by_name] == h]
            local[members] = np.arange(len(members))
            rows = here & (host_of == h)
            out[host] = Deliveries(
                receivers=tuple(names[p] for p in members.tolist()),
                items=_deliveries(frames, frame_i[rows], arrival[rows], local[pos[rows]],
                                  damage[rows] != 0))
        return out

    @property
    def in_flight(self) -> int:
        return sum(len(b.frame_i) for v in self._pending.values() for b in v)


def _unique_small(values: IntArray) -> tuple[IntArray, IntArray]:
    """`np.unique(values, return_inverse=True)` of small non-negative ints (receivers'
    serials), without a sort of the values: through a table as long as the largest."""
    if not len(values):
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    present = np.zeros(int(values.max()) + 1, dtype=bool)
    present[values] = True
    unique = np.flatnonzero(present)
    index = np.zeros(len(present), dtype=np.int64)
    index[unique] = np.arange(len(unique))
    return unique, index[values]


def _order(arrival: IntArray, frame_rank: IntArray, n_frames: int, name_rank: IntArray,
           n_names: int) -> IntArray:
    """The copies sorted by (arrival, frame rank, receiver rank), ties in their order:
    `np.lexsort((name_rank, frame_rank, arrival))`, as one stable sort of one key where
    the three fit in 63 bits (a step's arrivals lie within a few steps)."""
    if not len(arrival):
        return np.zeros(0, dtype=np.int64)
    first = int(arrival.min())
    span = int(arrival.max()) - first + 1
    if span * n_frames * n_names >= 2**63:
        return np.lexsort((name_rank, frame_rank, arrival))
    key = ((arrival - first) * n_frames + frame_rank) * n_names + name_rank
    return np.argsort(key, kind="stable")


def _deliveries(frames: list[Frame], frame_i: IntArray, arrival: IntArray,
                receivers: IntArray, damaged: npt.NDArray[np.bool_],
                ) -> tuple[Delivery, ...]:
    """One host's sorted copies as Deliveries (receivers by their index among the host's):
    copies of one frame arriving at once travel together (a damaged copy alone, as the
    bytes its receiver got)."""
    start = np.ones(len(frame_i), dtype=bool)
    start[1:] = ((frame_i[1:] != frame_i[:-1]) | (arrival[1:] != arrival[:-1])
                 | damaged[1:] | damaged[:-1])
    starts = np.flatnonzero(start).tolist()
    ends = [*starts[1:], len(frame_i)]
    to = receivers.tolist()
    first_frame, first_arrival = frame_i[starts].tolist(), arrival[starts].tolist()
    out = []
    for s, e, i, a in zip(starts, ends, first_frame, first_arrival, strict=True):
        if damaged[s]:
            out.append(Delivery(arrival_t_ns=a, to=tuple(to[s:e]),
                                damaged=damage(encode(frames[i]))))
        else:
            out.append(Delivery(arrival_t_ns=a, to=tuple(to[s:e]),
                                frame=frames[i]))  # type: ignore[arg-type]
    return tuple(out)


def _stations(listens: frozenset[str], frame_type: str) -> frozenset[str] | None:
    """The station types whose frames of this type a listen set takes: None for all."""
    if frame_type in listens:
        return None
    prefix = frame_type + TOPIC_SEP
    return frozenset(t[len(prefix):] for t in listens if t.startswith(prefix))


def _pairs(frames: list[Frame], listener_ids: list[str],
           stations: list[frozenset[str] | None] | None = None,
           ) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """(frame index, listener index) of every copy to decide, frame by frame, listeners in
    the given order: everyone but the sender, or only the addressees of an addressed frame;
    a listener narrowed to some station types (`stations`) only gets frames of those."""
    column = {agent_id: j for j, agent_id in enumerate(listener_ids)}
    mask = np.ones((len(frames), len(listener_ids)), dtype=bool)
    for i, frame in enumerate(frames):
        if frame.dest:
            mask[i] = False
            addressees = [j for d in frame.dest if (j := column.get(d)) is not None]
            mask[i, addressees] = True
        sender = column.get(frame.sender_id)
        if sender is not None:
            mask[i, sender] = False
    narrowed: dict[frozenset[str], list[int]] = {}
    for col, only in enumerate(stations or ()):
        if only is not None:
            narrowed.setdefault(only, []).append(col)
    for only, cols in narrowed.items():
        others = np.fromiter((f.station_type not in only for f in frames), bool, len(frames))
        mask[np.ix_(others, np.asarray(cols, dtype=np.intp))] = False
    frame_i, listener_i = np.nonzero(mask)  # row-major: the order of the frames, then listeners
    return frame_i, listener_i
