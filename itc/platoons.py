"""Platoon forming, merging, capping and splitting (the paper's Algorithm 1), kept over time.

Platoons live per inbound lane. A vehicle heard in the control zone joins the
platoon directly ahead of it on its lane when it takes the same movement, is
within `merge_gap_m` of that platoon's tail, and the platoon is below the cap;
otherwise it starts a platoon of its own. Adjacent platoons that meet the same
conditions merge. A member that falls `split_gap_m` behind the one ahead, or
changes lane or movement, is split off with everyone behind it. A member that
crossed the stop line, or is no longer heard, leaves its platoon. Every change is
reported so that the planner re-plans only what changed.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Track:
    """One vehicle as the ITC knows it from its last beacon."""

    vehicle_id: str
    lane_id: str
    movement: int  # index into JunctionMap.movements
    dist_m: float  # to the stop line
    speed_mps: float
    length_m: float
    is_ev: bool
    reservation_rev: int  # the reservation revision the vehicle says it holds
    late_ns: int = 0  # how late it says it will be for its time in that one (Beacon.late_ns)
    # Soonest it can be at the stop line (the planner's limits) from its beacon's state,
    # when it sent it: no prediction, so a lower bound however old the beacon (-1: unknown).
    soonest_ns: int = -1


@dataclass
class Platoon:
    platoon_id: str
    lane_id: str
    movement: int
    members: list[str]  # front first
    changed: bool = True  # membership changed since the last plan

    @property
    def leader(self) -> str:
        return self.members[0]


# May these vehicles join the end of this platoon? (the planner's say: would its slot hold)
JoinCheck = Callable[["Platoon", list[str]], bool]


def _always(_platoon: Platoon, _newcomers: list[str]) -> bool:
    return True


@dataclass
class PlatoonBook:
    max_size: int
    merge_gap_m: float
    split_gap_m: float
    platoons: dict[str, Platoon] = field(default_factory=dict)
    formed: int = 0  # platoons ever formed (for the summary)
    _platoon_of: dict[str, str] = field(default_factory=dict)
    _next_id: int = 0
    removed: list[str] = field(default_factory=list)  # platoons ended, until the caller takes them
    peak_size: dict[str, int] = field(default_factory=dict)  # largest size each platoon reached

    def platoon_of(self, vehicle_id: str) -> Platoon | None:
        pid = self._platoon_of.get(vehicle_id)
        return self.platoons.get(pid) if pid is not None else None

    def _new(self, lane_id: str, movement: int, members: list[str]) -> Platoon:
        pid = f"p{self._next_id}"
        self._next_id += 1
        self.formed += 1
        platoon = Platoon(pid, lane_id, movement, members)
        self.platoons[pid] = platoon
        for vid in members:
            self._platoon_of[vid] = pid
        return platoon

    def _remove(self, platoon: Platoon) -> None:
        del self.platoons[platoon.platoon_id]
        self.removed.append(platoon.platoon_id)
        for vid in platoon.members:
            if self._platoon_of.get(vid) == platoon.platoon_id:
                del self._platoon_of[vid]

    def detach(self, platoon_id: str, vehicle_ids: list[str]) -> None:
        """Take members out of their platoon; the next update places them anew."""
        platoon = self.platoons[platoon_id]
        platoon.members = [v for v in platoon.members if v not in vehicle_ids]
        platoon.changed = True
        for vid in vehicle_ids:
            self._platoon_of.pop(vid, None)
        if not platoon.members:
            self._remove(platoon)

    def update(self, tracks: dict[str, Track], frozen: frozenset[str] = frozenset(),
               may_join: JoinCheck = _always) -> None:
        """Bring platoons up to date with the tracks.

        `frozen` platoons take no new members; `may_join` can refuse a join or a merge
        (for instance when the platoon's granted slot could not take the newcomers).
        """
        self._drop_gone(tracks)
        self._split(tracks)
        self._attach_new(tracks, frozen, may_join)
        self._merge(tracks, frozen, may_join)
        for pid, platoon in self.platoons.items():
            self.peak_size[pid] = max(self.peak_size.get(pid, 0), len(platoon.members))

    def _drop_gone(self, tracks: dict[str, Track]) -> None:
        for platoon in list(self.platoons.values()):
            kept = [vid for vid in platoon.members if vid in tracks]
            if len(kept) != len(platoon.members):
                for vid in platoon.members:
                    if vid not in tracks:
                        self._platoon_of.pop(vid, None)
                platoon.members = kept
                platoon.changed = True
            if not platoon.members:
                self._remove(platoon)

    def _split(self, tracks: dict[str, Track]) -> None:
        for platoon in list(self.platoons.values()):
            members = sorted(platoon.members, key=lambda v: tracks[v].dist_m)
            if members != platoon.members:
                platoon.members = members
                platoon.changed = True
            leader = tracks[platoon.leader]
            if not self._same_path(platoon, leader):  # the leader changed lane or turn
                platoon.lane_id, platoon.movement = leader.lane_id, leader.movement
                platoon.changed = True
            for i in range(1, len(members)):
                ahead, me = tracks[members[i - 1]], tracks[members[i]]
                if self._gap(ahead, me) > self.split_gap_m or not self._same_path(platoon, me):
                    tail = members[i:]
                    platoon.members = members[:i]
                    platoon.changed = True
                    for vid in tail:
                        self._platoon_of.pop(vid, None)
                    # The tail re-joins as new vehicles and forms its own platoon(s).
                    break

    @staticmethod
    def _gap(ahead: Track, behind: Track) -> float:
        return behind.dist_m - ahead.dist_m - ahead.length_m

    @staticmethod
    def _same_path(platoon: Platoon, track: Track) -> bool:
        return track.lane_id == platoon.lane_id and track.movement == platoon.movement

    def _attach_new(self, tracks: dict[str, Track], frozen: frozenset[str],
                    may_join: JoinCheck) -> None:
        by_lane: dict[str, list[Track]] = defaultdict(list)
        for track in tracks.values():
            by_lane[track.lane_id].append(track)
        for lane_id in sorted(by_lane):
            ordered = sorted(by_lane[lane_id], key=lambda t: (t.dist_m, t.vehicle_id))
            for i, track in enumerate(ordered):
                if track.vehicle_id in self._platoon_of:
                    continue
                ahead = ordered[i - 1] if i > 0 else None
                target = self.platoon_of(ahead.vehicle_id) if ahead else None
                if (ahead is not None and target is not None
                        and target.platoon_id not in frozen
                        and target.members[-1] == ahead.vehicle_id
                        and self._same_path(target, track)
                        and len(target.members) < self.max_size
                        and self._gap(ahead, track) <= self.merge_gap_m
                        and may_join(target, [track.vehicle_id])):
                    target.members.append(track.vehicle_id)
                    target.changed = True
                    self._platoon_of[track.vehicle_id] = target.platoon_id
                else:
                    self._new(track.lane_id, track.movement, [track.vehicle_id])

    def _merge(self, tracks: dict[str, Track], frozen: frozenset[str],
               may_join: JoinCheck) -> None:
        by_lane: dict[str, list[Platoon]] = defaultdict(list)
        for platoon in self.platoons.values():
            by_lane[platoon.lane_id].append(platoon)
        for lane_id in sorted(by_lane):
            ordered = sorted(by_lane[lane_id], key=lambda p: tracks[p.leader].dist_m)
            i = 0
            while i + 1 < len(ordered):
                front, back = ordered[i], ordered[i + 1]
                if (front.platoon_id not in frozen and back.platoon_id not in frozen
                        and front.movement == back.movement
                        and len(front.members) + len(back.members) <= self.max_size
                        and self._gap(tracks[front.members[-1]], tracks[back.leader])
                        <= self.merge_gap_m
                        and may_join(front, list(back.members))):
                    front.members.extend(back.members)
                    front.changed = True
                    for vid in back.members:
                        self._platoon_of[vid] = front.platoon_id
                    back.members = []
                    self._remove(back)
                    del ordered[i + 1]
                else:
                    i += 1

    def ordered(self, tracks: dict[str, Track]) -> list[Platoon]:
        """All platoons, nearest leader to the stop line first (Algorithm 2's order)."""
        return sorted(self.platoons.values(),
                      key=lambda p: (tracks[p.leader].dist_m, p.platoon_id))

    def lane_predecessor(self, platoon: Platoon, tracks: dict[str, Track]) -> Platoon | None:
        """The platoon directly ahead on the same lane, if any."""
        mine = tracks[platoon.leader].dist_m
        best: Platoon | None = None
        for other in self.platoons.values():
            if other is platoon or other.lane_id != platoon.lane_id:
                continue
            d = tracks[other.leader].dist_m
            if d < mine and (best is None or d > tracks[best.leader].dist_m):
                best = other
        return best
