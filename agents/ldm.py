"""What a car knows of its neighbours: the newest beacon it heard from each.

A local dynamic map (after ETSI EN 302 895's LDM, the store of received CAMs), in two
forms with one meaning:

- `DictNeighbours`: one car's own, fed its beacons one by one (a car on its own, tests).
- `BeaconTable`: a host's, for all its cars at once: at 802.11p's broadcast every car
  hears every car, n^2 receptions a step, so the host files each delivered beacon into
  the rows of its receivers with numpy instead of one Python call per reception, and
  each car reads its own row (`TableNeighbours`). A row holds only what that car
  received: the honesty rule is kept, and one host or many give the same rows.

A neighbour is known from the newest beacon heard from it (by sequence number) while
that beacon is in the car's zone (on an approach lane, 0 <= dist_to_stop_m <= zone_m)
and younger than the timeout at the time the car asks (`expire`). The car in the zone
asks who is there only to elect and to hand over, rarely: the table keeps the columns
of the senders heard lately (`compact`) and finds the zone's cars when asked. Newest is
by sequence number: a copy that arrives after a newer one from the same sender (a
reordering fault) is not taken.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from comms.frames import Beacon

_NONE = -1  # no beacon heard (seq), or a lane off the approaches (lane code)
_GROW = 64  # rows and columns are added this many at a time


Neighbour = tuple[float, str, str]  # (dist_to_stop_m, vehicle id, approach edge)


def _cells(table: npt.NDArray) -> npt.NDArray:
    """A table's cells as one flat view (writes go to the table itself)."""
    if not table.flags.c_contiguous:
        raise ValueError("a beacon table's columns must be C-ordered")
    return table.reshape(-1)


class DictNeighbours:
    """One car's neighbours, fed one beacon at a time."""

    def __init__(self, zone_m: float, edge_of_lane: dict[str, str], timeout_ns: int) -> None:
        self._zone_m = zone_m
        self._edge_of_lane = edge_of_lane
        self._timeout_ns = timeout_ns
        self._heard: dict[str, Beacon] = {}  # the newest beacon, while in the zone
        self._newest_seq: dict[str, int] = {}  # of every sender heard

    def heard(self, b: Beacon) -> None:
        """A car's beacon (an EV's is not a neighbour's: the caller keeps those)."""
        sender = b.sender_id
        if b.seq <= self._newest_seq.get(sender, -1):
            return
        self._newest_seq[sender] = b.seq
        if 0 <= b.dist_to_stop_m <= self._zone_m and b.lane_id in self._edge_of_lane:
            self._heard[sender] = b
        else:
            self._heard.pop(sender, None)  # only the zone's cars take part

    def expire(self, t_ns: int) -> None:
        """Forget the neighbours whose newest beacon is older than the timeout at t_ns."""
        timeout = self._timeout_ns
        for vid in [v for v, b in self._heard.items() if t_ns - b.send_t_ns > timeout]:
            del self._heard[vid]

    def in_zone(self) -> list[Neighbour]:
        return [(b.dist_to_stop_m, vid, self._edge_of_lane[b.lane_id])
                for vid, b in self._heard.items()]

    def __contains__(self, vehicle_id: object) -> bool:
        return vehicle_id in self._heard

    def __len__(self) -> int:
        return len(self._heard)


class BeaconTable:
    """A host's table of the newest car beacon each of its cars heard from each sender:
    rows are its cars, columns the senders heard; per cell the beacon's seq, send time,
    distance to the stop line and lane."""

    def __init__(self) -> None:
        self._row_of: dict[str, int] = {}
        self._free_rows: list[int] = []
        self._col_of: dict[str, int] = {}
        self._senders: list[str] = []  # column -> sender ("" when free)
        self._free_cols: list[int] = []
        self._lane_code: dict[str, int] = {}
        self.lanes: list[str] = []  # lane code -> lane id
        self.seq = np.full((0, 0), _NONE, dtype=np.int64)
        self.send_t_ns = np.zeros((0, 0), dtype=np.int64)
        self.dist_m = np.zeros((0, 0), dtype=np.float64)
        self.lane = np.full((0, 0), _NONE, dtype=np.int32)
        self.horizon_ns = 0  # the longest timeout of its views: what compact() keeps

    # -- rows: the host's cars -------------------------------------------------------
    def view(self, agent_id: str, zone_m: float, edge_of_lane: dict[str, str],
             timeout_ns: int) -> TableNeighbours:
        """A new row for a car of the host (heard nothing yet), and its view of it."""
        if agent_id in self._row_of:
            raise ValueError(f"{agent_id} has a row of the beacon table already")
        row = self._free_rows.pop() if self._free_rows else self._new_row()
        self.seq[row] = _NONE
        self._row_of[agent_id] = row
        self.horizon_ns = max(self.horizon_ns, timeout_ns)
        return TableNeighbours(self, row, zone_m, edge_of_lane, timeout_ns)

    def drop(self, agent_id: str) -> None:
        """The car left the host: its row is free for another."""
        row = self._row_of.pop(agent_id, None)
        if row is not None:
            self._free_rows.append(row)

    def __contains__(self, agent_id: object) -> bool:
        return agent_id in self._row_of

    @property
    def members(self) -> dict[str, int]:
        return self._row_of

    def _new_row(self) -> int:
        rows, cols = self.seq.shape
        if len(self._row_of) + len(self._free_rows) == rows:
            self._resize(rows + _GROW, cols)
        return len(self._row_of) + len(self._free_rows)

    def _resize(self, rows: int, cols: int) -> None:
        def grown(a: npt.NDArray, fill: float) -> npt.NDArray:
            out = np.full((rows, cols), fill, dtype=a.dtype)
            out[:a.shape[0], :a.shape[1]] = a
            return out

        self.seq = grown(self.seq, _NONE)
        self.send_t_ns = grown(self.send_t_ns, 0)
        self.dist_m = grown(self.dist_m, 0.0)
        self.lane = grown(self.lane, _NONE)

    # -- filing what was heard --------------------------------------------------------
    def heard(self, b: Beacon, receivers: Sequence[str]) -> None:
        """A car's beacon delivered to these cars of the host."""
        self.file([b], [self._row_of[r] for r in receivers], [len(receivers)])

    def file(self, beacons: Sequence[Beacon], rows: Sequence[int] | npt.NDArray[np.int64],
             counts: Sequence[int]) -> None:
        """A step's car beacons, in delivery order, each delivered to `counts[i]` cars:
        their rows, one after the other in `rows` (-1 for a receiver without a row, which
        is skipped). Where a beacon is newer than what a car has of its sender (the
        newest of the step's, if it heard several), it is that car's newest."""
        n = len(beacons)
        if not n:
            return
        cols = np.empty(n, dtype=np.int64)
        seq = np.empty(n, dtype=np.int64)
        send_t = np.empty(n, dtype=np.int64)
        dist = np.empty(n, dtype=np.float64)
        lane = np.empty(n, dtype=np.int32)
        col_of, lane_code = self._col_of, self._lane_code
        for i, b in enumerate(beacons):
            col = col_of.get(b.sender_id)
            cols[i] = self._new_col(b.sender_id) if col is None else col
            code = lane_code.get(b.lane_id)
            if code is None:
                code = lane_code[b.lane_id] = len(self.lanes)
                self.lanes.append(b.lane_id)
            seq[i], send_t[i], dist[i], lane[i] = b.seq, b.send_t_ns, b.dist_to_stop_m, code
        r = np.asarray(rows, dtype=np.int64)
        which = np.repeat(np.arange(n), np.asarray(counts, dtype=np.int64))
        if (r < 0).any():
            keep = r >= 0
            r, which = r[keep], which[keep]
        c = cols[which]
        if len(np.unique(cols)) < n:
            # A sender twice in the step (two beacons, or one copy twice): the newest of
            # the step per (car, sender), the last of each group sorted by seq. With each
            # sender once, each (car, sender) is so already: no sort (a busy step's
            # thousands of copies).
            order = np.lexsort((seq[which], c, r))
            r, c, which = r[order], c[order], which[order]
            last = np.ones(len(r), dtype=bool)
            last[:-1] = (r[1:] != r[:-1]) | (c[1:] != c[:-1])
            r, c, which = r[last], c[last], which[last]
        # The cells by their flat index (views of the C-ordered tables): one index array
        # for the five reads and writes rather than a pair each.
        cell = r * self.seq.shape[1] + c
        flat = [_cells(a) for a in (self.seq, self.send_t_ns, self.dist_m, self.lane)]
        new_seq = seq[which]
        newer = new_seq > flat[0][cell]
        cell, which = cell[newer], which[newer]
        flat[0][cell] = new_seq[newer]
        flat[1][cell] = send_t[which]
        flat[2][cell] = dist[which]
        flat[3][cell] = lane[which]

    def _new_col(self, sender: str) -> int:
        if self._free_cols:
            col = self._free_cols.pop()
            self._senders[col] = sender
        else:
            rows, cols = self.seq.shape
            col = len(self._senders)
            if col == cols:
                self._resize(rows, cols + _GROW)
            self._senders.append(sender)
        self._col_of[sender] = col
        return col

    def compact(self, t_ns: int, horizon_ns: int) -> None:
        """Free the columns of senders no car has heard for longer than `horizon_ns`
        (at least the views' timeout: nothing in them could be known any more), so
        that the table holds the senders around now, not every one ever heard."""
        if not self._col_of:
            return
        cols = np.fromiter(self._col_of.values(), np.int64, len(self._col_of))
        heard = self.seq[:, cols] >= 0
        recent = heard & (t_ns - self.send_t_ns[:, cols] <= horizon_ns)
        stale = cols[~recent.any(axis=0)]
        for col in stale.tolist():
            del self._col_of[self._senders[col]]
            self._senders[col] = ""
            self.seq[:, col] = _NONE
            self._free_cols.append(col)

    def sender(self, col: int) -> str:
        return self._senders[col]

    def col(self, sender: str) -> int | None:
        return self._col_of.get(sender)


class TableNeighbours:
    """One car's row of its host's BeaconTable, read as DictNeighbours reads."""

    def __init__(self, table: BeaconTable, row: int, zone_m: float,
                 edge_of_lane: dict[str, str], timeout_ns: int) -> None:
        self._table = table
        self._row = row
        self._zone_m = zone_m
        self._edge_of_lane = edge_of_lane
        self._timeout_ns = timeout_ns
        self._now_ns: int | None = None  # set by expire(); None: nothing is forgotten
        self._edges: list[str | None] = []  # lane code -> its approach edge (None: off)

    def heard(self, b: Beacon) -> None:
        """A beacon handed to the car itself (the host files most of them directly)."""
        self._table.heard(b, (self._agent_id(),))

    def _agent_id(self) -> str:
        return next(a for a, r in self._table.members.items() if r == self._row)

    def expire(self, t_ns: int) -> None:
        self._now_ns = t_ns

    def _known(self) -> npt.NDArray[np.bool_]:
        """The columns of the neighbours known now: heard, in the zone, not too old."""
        t = self._table
        row = self._row
        lanes = t.lanes
        while len(self._edges) < len(lanes):
            self._edges.append(self._edge_of_lane.get(lanes[len(self._edges)]))
        on_approach = np.array([e is not None for e in self._edges] + [False], dtype=bool)
        lane = t.lane[row]
        dist = t.dist_m[row]
        known = ((t.seq[row] >= 0) & on_approach[lane] & (dist >= 0)
                 & (dist <= self._zone_m))
        if self._now_ns is not None:
            known &= self._now_ns - t.send_t_ns[row] <= self._timeout_ns
        return known

    def in_zone(self) -> list[Neighbour]:
        t = self._table
        cols = np.flatnonzero(self._known()).tolist()
        row = self._row
        dist, lane = t.dist_m[row], t.lane[row]
        out = []
        for col in cols:
            edge = self._edges[int(lane[col])]
            assert edge is not None
            out.append((float(dist[col]), t.sender(col), edge))
        return out

    def __contains__(self, vehicle_id: object) -> bool:
        col = self._table.col(vehicle_id) if isinstance(vehicle_id, str) else None
        return col is not None and bool(self._known()[col])

    def __len__(self) -> int:
        return int(self._known().sum())
