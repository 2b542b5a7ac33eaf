"""The reservation table: who occupies which part of the junction when.

A slot is a platoon's passage on one movement: its leader reaches the stop line
at `arrive_ns`, its last member at `last_arrive_ns` (each member is budgeted to be up
to `late_ns` late: `itc.window_late_s`, from the measured arrival errors). For each
pair of conflicting movements the table knows the zone where their paths meet
(itc.conflicts); two slots conflict when their times in
that zone overlap, with `clearance_buffer_ns` between them. Times in a zone are
bounded pessimistically: the earliest entry at the speed cap, the latest exit starting
from the slot's slow speed (on a turn, accelerating no faster than the turn's lower
speed limit). Non-conflicting movements share time freely.

Besides the current slots, the table keeps blocks that must still be honoured:
slots already sent but not yet confirmed by every member, and slots of platoons
that are crossing or lost, until their clear time has passed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from comms.junction_map import JunctionMap
from comms.kinematics import time_to_cover
from comms.units import s_to_ns
from itc.conflicts import CONFLICT_WIDTH_M, Zone, conflict_zones


@dataclass(frozen=True)
class Slot:
    movement: int
    arrive_ns: int  # leader at the stop line
    last_arrive_ns: int  # last member at the stop line
    clear_ns: int  # the platoon has left the junction (the lateness its windows budget included)
    headway_ns: int
    revision: int
    members: tuple[str, ...] = ()  # at grant, front first: member i's time is arrive + i*headway
    slow_mps: float = 0.0  # the lowest speed at the line the plan allows for

    def member_time_ns(self, vehicle_id: str) -> int:
        return self.arrive_ns + self.members.index(vehicle_id) * self.headway_ns


@dataclass(frozen=True)
class Motion:
    """What the table assumes of every vehicle in a zone."""

    cap_mps: float  # nobody is faster: earliest entry
    accel_mps2: float  # from the slow speed on: latest exit
    late_ns: int
    vehicle_length_m: float
    margin_m: float  # added before and after a zone


@dataclass
class ReservationTable:
    jmap: JunctionMap
    clearance_buffer_ns: int
    motion: Motion
    zone_width_m: float = CONFLICT_WIDTH_M
    current: dict[str, Slot] = field(default_factory=dict)  # platoon id -> slot
    held: list[tuple[str, Slot]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.zones = conflict_zones(self.jmap, self.zone_width_m)
        # SUMO's foes whose paths come close: only those need disjoint times.
        self._foes = [frozenset(j for j in m.foes if (m.index, j) in self.zones)
                      for m in self.jmap.movements]
        self._caps = [min(self.motion.cap_mps, m.speed_mps) if m.speed_mps > 0
                      else self.motion.cap_mps for m in self.jmap.movements]

    def cap_of(self, movement: int) -> float:
        """Top speed at the line and through the junction on a movement: the cap, or the
        lower speed limit of a turn's internal lanes (SUMO holds a vehicle to it)."""
        return self._caps[movement]

    # -- time in a zone -------------------------------------------------------------
    def window(self, slot: Slot, zone: Zone) -> tuple[int, int]:
        """(earliest entry, latest exit) of the slot's platoon in a zone of its path."""
        m = self.motion
        # Entry at the approach's cap even on a turn: SUMO lets a car reach the line up to
        # ~6 % above the turn's limit (seen: 6.9 m/s on a 6.51 m/s right turn).
        enter_s = max(zone[0] - m.margin_m, 0.0) / m.cap_mps
        exit_m = zone[1] + m.vehicle_length_m + m.margin_m
        exit_s = time_to_cover(exit_m, slot.slow_mps, m.accel_mps2, self._caps[slot.movement])
        return (slot.arrive_ns + s_to_ns(enter_s),
                slot.last_arrive_ns + m.late_ns + s_to_ns(exit_s))

    def shift_needed(self, slot: Slot, other: Slot) -> int:
        """How much later `slot` must be to clear `other`; 0 when they do not conflict."""
        if other.movement not in self._foes[slot.movement]:
            return 0
        mine = self.window(slot, self.zones[(slot.movement, other.movement)])
        theirs = self.window(other, self.zones[(other.movement, slot.movement)])
        buf = self.clearance_buffer_ns
        if mine[0] < theirs[1] + buf and theirs[0] < mine[1] + buf:
            return theirs[1] + buf - mine[0]
        return 0

    # -- blocks -----------------------------------------------------------------------
    def blocks(self, exclude: str | None = None,
               ignore_current: frozenset[str] = frozenset(),
               ignore_held: bool = False) -> list[Slot]:
        """Binding slots, without the platoon `exclude` and the current slots in ignore;
        with ignore_held, the held slots of the platoons in ignore go too (for a wish,
        never for a grant: a held slot may still be driven on)."""
        out = [s for pid, s in self.current.items()
               if pid != exclude and pid not in ignore_current]
        out += [s for pid, s in self.held
                if pid != exclude and not (ignore_held and pid in ignore_current)]
        return out

    def conflict_shift(self, slot: Slot, exclude: str,
                       ignore_current: frozenset[str] = frozenset(),
                       extra: list[Slot] | tuple[Slot, ...] = (),
                       ignore_held: bool = False) -> int:
        """The largest shift needed to clear every binding block (0: the slot is free)."""
        blocks = self.blocks(exclude, ignore_current, ignore_held) + list(extra)
        return max((self.shift_needed(slot, b) for b in blocks), default=0)

    # -- bookkeeping ------------------------------------------------------------------
    def grant(self, platoon_id: str, slot: Slot) -> None:
        """Make `slot` the platoon's current one; the old one stays held until confirmed."""
        old = self.current.get(platoon_id)
        if old is not None:
            self.held.append((platoon_id, old))
        self.current[platoon_id] = slot

    def release(self, platoon_id: str, keep_until_clear: bool) -> None:
        """The platoon is gone; its slot keeps blocking until its clear time if asked."""
        slot = self.current.pop(platoon_id, None)
        if slot is not None and keep_until_clear:
            self.held.append((platoon_id, slot))

    def confirm(self, platoon_id: str) -> None:
        """Every member holds the current revision: older slots of the platoon can go."""
        self.held = [(pid, s) for pid, s in self.held if pid != platoon_id]

    def prune(self, superseded: Callable[[Slot], bool]) -> None:
        """Drop held slots that no vehicle can still be following (`superseded` says so)."""
        self.held = [(pid, s) for pid, s in self.held if not superseded(s)]

    def transfer(self, from_id: str, to_id: str) -> None:
        """A platoon merged into another: its slots keep binding under the new id."""
        slot = self.current.pop(from_id, None)
        moved = [(to_id, s) for pid, s in self.held if pid == from_id]
        self.held = [(pid, s) for pid, s in self.held if pid != from_id] + moved
        if slot is not None:
            self.held.append((to_id, slot))

    def expire(self, t_ns: int) -> None:
        """Forget held blocks whose clear time has passed."""
        self.held = [(pid, s) for pid, s in self.held
                     if s.clear_ns + self.clearance_buffer_ns > t_ns]
