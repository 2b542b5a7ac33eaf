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
from comms.frames import Frame, frame_type_name
from comms.keyed_random import id_hash
from comms.wire import Delivery

TOPIC_SEP = ":"  # "Beacon:ev": a frame type, narrowed to one station type of sender
RECEIVER_LEFT = "receiver_left"  # the receiver's vehicle arrived before the frame did
# Reasons a copy was dropped, by code: the channel's, then the medium's own.
REASONS: tuple[str, ...] = (*DROP_REASONS, RECEIVER_LEFT)
_LEFT = REASONS.index(RECEIVER_LEFT)

IntArray = npt.NDArray[np.int64]


@dataclass
class _Listener:
    agent_id: str
    host: str
    hash: int
    serial: int  # index of agent_id in Medium._ids
    listens: frozenset[str]
    fixed_xy: tuple[float, float] | None


@dataclass(frozen=True)
class Copies:
    """Copies of frames, one row each: `frames[frame_i[n]]` to `receiver[n]`.

    `value[n]` is the arrival time (ns) of a delivered copy, or the reason code (an
    index into REASONS) of a dropped one.
    """

    frames: list[Frame]
    frame_i: IntArray
    receiver: npt.NDArray[np.object_]  # agent ids
    value: IntArray

    def __len__(self) -> int:
        return len(self.frame_i)

    def rows(self) -> list[tuple[Frame, str, int]]:
        frames = self.frames
        return [(frames[i], rx, v) for i, rx, v in zip(
            self.frame_i.tolist(), self.receiver.tolist(), self.value.tolist(), strict=True)]


@dataclass(frozen=True)
class CopyColumns:
    """Copies as record columns (for /v2x/delivered and /v2x/dropped)."""

    frame_type: list[str]
    sender: list[str]
    seq: list[int]
    receiver: list[str]
    send_t_ns: IntArray
    value: IntArray


def copy_columns(chunks: list[Copies]) -> CopyColumns:
    """The columns of many chunks of copies, in order, expanded from per-frame values."""
    types, senders, seqs, send_ts, receivers, values = [], [], [], [], [], []
    for c in chunks:
        if not len(c):
            continue
        types.append(np.array([frame_type_name(f) for f in c.frames], dtype=object)[c.frame_i])
        senders.append(np.array([f.sender_id for f in c.frames], dtype=object)[c.frame_i])
        seqs.append(np.fromiter((f.seq for f in c.frames), np.int64, len(c.frames))[c.frame_i])
        send_ts.append(
            np.fromiter((f.send_t_ns for f in c.frames), np.int64, len(c.frames))[c.frame_i])
        receivers.append(c.receiver)
        values.append(c.value)
    if not types:
        empty = np.zeros(0, dtype=np.int64)
        return CopyColumns([], [], [], [], empty, empty)
    return CopyColumns(
        frame_type=np.concatenate(types).tolist(), sender=np.concatenate(senders).tolist(),
        seq=np.concatenate(seqs).tolist(), receiver=np.concatenate(receivers).tolist(),
        send_t_ns=np.concatenate(send_ts), value=np.concatenate(values),
    )


@dataclass
class StepRadioLog:
    """What the medium did in one step, for the recorder and the metrics (columnar)."""

    delivered_chunks: list[Copies] = field(default_factory=list)  # value: arrival time
    dropped_chunks: list[Copies] = field(default_factory=list)  # value: reason code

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
        return [(frame, rx, REASONS[code])
                for c in self.dropped_chunks for frame, rx, code in c.rows()]


@dataclass(frozen=True)
class _InFlight:
    """Copies decided in one step that fall due in one later step (receivers by serial)."""

    frames: list[Frame]
    frame_i: IntArray
    receiver: IntArray
    arrival_t_ns: IntArray


class Medium:
    def __init__(self, model: ChannelModel, step_ns: int) -> None:
        self.model = model
        self.step_ns = step_ns
        self._listeners: dict[str, _Listener] = {}
        # Per frame type: its listeners by id, each with the station types it takes
        # (None: all of them).
        self._by_type: dict[str, list[tuple[_Listener, frozenset[str] | None]]] = {}
        self._pending: dict[int, list[_InFlight]] = defaultdict(list)
        self._ids: list[str] = []  # every agent id ever joined, by serial
        self._serial_of: dict[str, int] = {}

    # -- membership -------------------------------------------------------------
    def join(
        self,
        agent_id: str,
        host: str,
        listens: tuple[str, ...] = (),
        fixed_xy: tuple[float, float] | None = None,
    ) -> None:
        """On the air from now on, hosted by `host`; fixed_xy for a road-side unit (from
        the scenario), None for a vehicle (its position comes with each step's truth)."""
        serial = self._serial_of.setdefault(agent_id, len(self._ids))
        if serial == len(self._ids):
            self._ids.append(agent_id)
        self._listeners[agent_id] = _Listener(
            agent_id, host, id_hash(agent_id), serial, frozenset(listens), fixed_xy
        )
        self._by_type.clear()

    def listen(self, agent_id: str, listens: tuple[str, ...]) -> bool:
        """From now on the agent receives these frame types (its copies in flight still
        arrive); False if it is not on the air."""
        listener = self._listeners.get(agent_id)
        if listener is None:
            return False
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
    ) -> None:
        """Decide the fates of the frames sent in step k: positions are the vehicles' at
        t_k (ground truth); every sender must be on the air."""
        frames = sorted(frames, key=lambda f: (f.sender_id, f.seq))
        by_type: dict[str, list[Frame]] = defaultdict(list)
        for frame in frames:
            by_type[frame_type_name(frame)].append(frame)
        for frame_type, group in sorted(by_type.items()):
            self._transmit_group(k, frame_type, group, positions, log)

    def _transmit_group(
        self,
        k: int,
        frame_type: str,
        frames: list[Frame],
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
        send_t = np.fromiter((f.send_t_ns for f in frames), np.int64, len(frames))
        tx_xy = np.array([self._position(f.sender_id, positions) for f in frames],
                         dtype=np.float64)
        rx_hash = np.fromiter((lst.hash for lst, _ in listeners), np.uint64, len(listeners))
        rx_xy = np.array([xy for _, xy in listeners], dtype=np.float64)
        fates = self.model.fates(
            frame_type,
            sender_hash=sender_hash[frame_i],
            seq=seq[frame_i],
            send_t_ns=send_t[frame_i],
            tx_xy=tx_xy[frame_i],
            receiver_hash=rx_hash[listener_i],
            rx_xy=rx_xy[listener_i],
        )
        frame_i = frame_i.astype(np.int64)
        ok = fates.reason == DELIVERED
        if not ok.all():
            lost = ~ok
            ids = np.array([lst.agent_id for lst, _ in listeners], dtype=object)
            log.dropped_chunks.append(Copies(frames, frame_i[lost], ids[listener_i[lost]],
                                             fates.reason[lost].astype(np.int64)))
        if not ok.any():
            return
        serials = np.fromiter((lst.serial for lst, _ in listeners), np.int64, len(listeners))
        arrival = fates.arrival_t_ns[ok]
        frame_i, receiver = frame_i[ok], serials[listener_i[ok]]
        due_step = np.maximum(k + 1, -(-arrival // self.step_ns))  # ceil without floats
        for step in np.unique(due_step).tolist():
            rows = due_step == step
            self._pending[step].append(
                _InFlight(frames, frame_i[rows], receiver[rows], arrival[rows]))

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
    def due(self, k: int, log: StepRadioLog) -> dict[str, list[Delivery]]:
        """The deliveries of step k per host, each list sorted by (arrival, sender, seq)."""
        batches = self._pending.pop(k, [])
        if not batches:
            return {}
        frames: list[Frame] = []
        frame_parts = []
        for b in batches:
            frame_parts.append(b.frame_i + len(frames))
            frames.extend(b.frames)
        frame_i = np.concatenate(frame_parts)
        serial = np.concatenate([b.receiver for b in batches])
        arrival = np.concatenate([b.arrival_t_ns for b in batches])
        # Sort keys as ranks: frames by (sender, seq), receivers by id.
        by_sender = sorted(range(len(frames)), key=lambda i: (frames[i].sender_id, frames[i].seq))
        frame_rank = np.empty(len(frames), dtype=np.int64)
        frame_rank[by_sender] = np.arange(len(frames))
        receivers, pos = np.unique(serial, return_inverse=True)
        names = [self._ids[s] for s in receivers.tolist()]
        name_rank = np.empty(len(names), dtype=np.int64)
        name_rank[sorted(range(len(names)), key=names.__getitem__)] = np.arange(len(names))
        order = np.lexsort((name_rank[pos], frame_rank[frame_i], arrival))
        frame_i, arrival, pos = frame_i[order], arrival[order], pos[order]
        # Receivers that left since the frame was sent.
        hosts = sorted({lst.host for n in names if (lst := self._listeners.get(n)) is not None})
        host_of = np.array([hosts.index(lst.host) if (lst := self._listeners.get(n)) else -1
                            for n in names], dtype=np.int64)[pos]
        rx_names = np.array(names, dtype=object)[pos]
        left = host_of < 0
        if left.any():
            log.dropped_chunks.append(Copies(frames, frame_i[left], rx_names[left],
                                             np.full(int(left.sum()), _LEFT, dtype=np.int64)))
            here = ~left
            frame_i, arrival, rx_names, host_of = (
                frame_i[here], arrival[here], rx_names[here], host_of[here])
        log.delivered_chunks.append(Copies(frames, frame_i, rx_names, arrival))
        return {host: _deliveries(frames, frame_i[rows], arrival[rows], rx_names[rows])
                for h, host in enumerate(hosts) if (rows := host_of == h).any()}

    @property
    def in_flight(self) -> int:
        return sum(len(b.frame_i) for v in self._pending.values() for b in v)


def _deliveries(frames: list[Frame], frame_i: IntArray, arrival: IntArray,
                receivers: npt.NDArray[np.object_]) -> list[Delivery]:
    """One host's sorted copies as Deliveries: copies of one frame arriving at once travel
    together."""
    start = np.ones(len(frame_i), dtype=bool)
    start[1:] = (frame_i[1:] != frame_i[:-1]) | (arrival[1:] != arrival[:-1])
    starts = np.flatnonzero(start).tolist()
    ends = [*starts[1:], len(frame_i)]
    names = receivers.tolist()
    first_frame, first_arrival = frame_i[starts].tolist(), arrival[starts].tolist()
    return [
        Delivery(arrival_t_ns=a, to=tuple(names[s:e]), frame=frames[i])  # type: ignore[arg-type]
        for s, e, i, a in zip(starts, ends, first_frame, first_arrival, strict=True)
    ]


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
