"""`vtl-ev`: platoons, a conflict-aware reservation table and EV priority (no signal phases).

Each step, as a pipeline (the paper's Algorithm 2, without its known flaws):

1. tracks: the vehicles heard on the approaches within the zone, with their movement;
2. EVs: an EV (station type "ev" in its beacon, or an EvRequest) becomes active,
   is acknowledged, and ends with its EvClear, its leaving, or a timeout;
3. platoons: form, merge, cap and split (itc.platoons); committed platoons (a member
   crossed, or the leader can no longer stop) are frozen;
4. plan: platoons without a slot, changed ones, and ones that missed their slot get
   the earliest slot that is kinematically reachable by every member and does not
   overlap a conflicting movement's slot; EV paths first, then by distance;
5. announce: each platoon's Reservation is sent when it changes and repeated until the
   members' beacons confirm its revision; a slot that was sent binds (blocks
   conflicting movements) until every member confirmed a newer one.

The junction is unsignalled: its light, if it has one, shows green on every link for the
whole run (set by the run, sim.controllers) and the vehicles ignore SUMO's right of way
there, so SUMO arbitrates nothing and counts every collision.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from comms import kinematics as kin
from comms.frames import LATE_REPORT_MAX_NS, EvAck, Frame, Reservation
from comms.junction_map import JunctionMap
from comms.kinematics import VehicleLimits
from comms.radio import Radio
from comms.units import NS_PER_S, ns_to_s, s_to_ns
from itc.config import ItcConfig
from itc.controller import Decision
from itc.platoons import Platoon, PlatoonBook, Track
from itc.reservations import Motion, ReservationTable, Slot
from itc.view import ItcView

_EPS_S = 0.1  # smallest time-to-arrival used to derive a speed
_MOVE_EARLIER_S = 0.5  # an EV slot is moved earlier only for a gain of at least this
# An EV path waiting for its slot has an ideal that slides with the clock (a stopped
# leader's soonest arrival is always the same time from now), and it gets the ideal only
# once the platoons moved out of its way have confirmed their new slots. They are moved
# past the ideal by this much more: past it as it will be by then. Else each is moved
# again every step (0.1 s later each time), its slot of the step before still binding,
# and the EV path never gets its ideal (seen: an EV's lane 15 s behind its ideal).
_YIELD_MARGIN_S = 1.0
_VEHICLE_LENGTH_M = 5.0  # assumed when the crossed vehicle's beacon is no longer at hand
_MIN_GAP_M = 2.5  # SUMO's standstill gap: with the length, the spacing of platoon members




@dataclass
class _Ev:
    heard_ns: int  # last heard on its approach (beacon) or asking (EvRequest)
    seen_on_approach: bool = False


class VtlEvController:
    reacts_to: tuple[str, ...] = ("EvRequest", "EvClear")  # EV priority at once
    name = "vtl-ev"

    def __init__(self, jmap: JunctionMap, config: ItcConfig, step_ns: int,
                 fleet: VehicleLimits) -> None:
        """fleet: what the ITC knows of every vehicle that may come (kinematics.fleet_limits):
        the lowest acceleration, the hardest braking, the highest top speed; a vehicle's
        speed is capped by its approach's limit too (the map's)."""
        self.jmap = jmap
        self.cfg = config
        self._accel = fleet.accel_mps2  # a plan counts on no more acceleration than this
        self._brake = fleet.decel_mps2  # and on no harder braking (SUMO's, for a turn)
        road_mps = max((a.speed_mps for a in jmap.approaches), default=0.0)
        self._cap = fleet.cap_mps(road_mps)  # and on no vehicle faster than this
        self.book = PlatoonBook(config.max_platoon_size, config.merge_gap_m, config.split_gap_m)
        self.table = ReservationTable(jmap, s_to_ns(config.clearance_buffer_s), Motion(
            cap_mps=self._cap, accel_mps2=self._accel,
            late_ns=s_to_ns(config.window_late_s), vehicle_length_m=_VEHICLE_LENGTH_M,
            margin_m=config.zone_margin_m))
        self._by_lane = {(m.from_lane, m.to_edge): m.index for m in jmap.movements}
        # The member headway of each movement at its speed (a turn's is lower: table.cap_of):
        # the headway at the approach's limit plus the longer time a member's length and
        # gap take at the lower speed.
        spacing_m = _VEHICLE_LENGTH_M + _MIN_GAP_M
        self._headway = [config.member_headway_s + spacing_m * (
            1.0 / self.table.cap_of(m.index) - 1.0 / self._cap)
            for m in jmap.movements]
        # Revisions are unique and increasing per ITC: an instance numbers its grants from
        # its start time in ms x 1000, so that one made anew after a restart (its state
        # lost) still outnumbers every revision its predecessor sent.
        self._revision: int | None = None
        self._first_revision = 0
        self._last_sent: dict[str, tuple[int, int]] = {}  # platoon -> (revision, t_ns)
        self._evs: dict[str, _Ev] = {}
        self._acked: dict[str, int] = {}  # EV -> seq of the last EvRequest acknowledged
        self._crossing: set[str] = set()  # platoons of which a member crossed the line
        self._member_crossed: set[str] = set()
        self.ended: list[dict[str, object]] = []  # platoons ended since the last step
        self._tracks_now: dict[str, Track] = {}
        self._far_evs: dict[str, Track] = {}  # EVs heard beyond the zone, on a known path
        self._vehicle_rev: dict[str, int] = {}  # newest reservation revision each reports
        self._ended_evs: set[str] = set()
        self._detached: set[tuple[str, str]] = set()  # (vehicle, platoon it was late for)
        self._by_revision: dict[int, Slot] = {}  # the slots still in the table, by revision
        self._t_now = 0

    # -- 1. tracks ------------------------------------------------------------------
    def _movement(self, lane_id: str, next_edge: str) -> int | None:
        """The movement the vehicle takes from its lane; None on a lane that does not lead
        to its next edge: it must change lanes first, and SUMO may brake it hard to do so
        (seen: from 13.8 to 3.2 m/s in the last 20 m), so it is not planned until then."""
        return self._by_lane.get((lane_id, next_edge))

    def _tracks(self, view: ItcView) -> dict[str, Track]:
        """The vehicles in the zone, and apart (`_far_evs`) the EVs heard beyond it
        within `ev_lane_priority_m`."""
        tracks: dict[str, Track] = {}
        self._far_evs = {}
        for vid, heard in view.vehicles.items():
            b = heard.beacon
            if b.dist_to_stop_m < 0:
                self._member_crossed.add(vid)
                continue
            in_zone = b.dist_to_stop_m <= self.cfg.zone_radius_m
            if not in_zone and not (heard.is_ev
                                    and b.dist_to_stop_m <= self.cfg.ev_lane_priority_m):
                continue
            movement = self._movement(b.lane_id, b.next_edge_id)
            if movement is None:
                continue  # unknown intention: no slot, the vehicle stops (fail-safe)
            # The beacon may be old (lost ones since): where it is now, at that speed.
            age_s = max(heard.age_ns(view.t_ns), 0) / NS_PER_S
            dist_m = max(b.dist_to_stop_m - b.speed_mps * age_s, 0.0)
            soonest_ns = b.send_t_ns + s_to_ns(self._reach_from(b.dist_to_stop_m,
                                                                b.speed_mps, movement))
            track = Track(vid, b.lane_id, movement, dist_m, b.speed_mps,
                          b.length_m, heard.is_ev, b.reservation_rev, b.late_ns, soonest_ns)
            (tracks if in_zone else self._far_evs)[vid] = track
        return tracks

    # -- 2. EVs ---------------------------------------------------------------------
    def _update_evs(self, view: ItcView, tracks: dict[str, Track], radio: Radio,
                    xy: tuple[float, float], frames: list[Frame]) -> bool:
        """Returns True when an EV became active (everything not frozen is re-planned)."""
        t = view.t_ns
        became_active = False
        on_approach = {vid for vid, tr in tracks.items() if tr.is_ev} | self._far_evs.keys()
        requesting = {r.sender_id for r in view.new_ev_requests}
        # Seen approaching again, or a new request after its clear: a new passage.
        self._ended_evs -= on_approach | requesting
        candidates = (on_approach | set(view.ev_requests)) - self._ended_evs
        for ev_id in sorted(candidates):
            if ev_id not in self._evs:
                self._evs[ev_id] = _Ev(heard_ns=t)
                became_active = True
            seen = ev_id in tracks or ev_id in self._far_evs
            if seen:
                self._evs[ev_id].seen_on_approach = True
            if seen or ev_id in requesting:
                self._evs[ev_id].heard_ns = t
        for request in view.new_ev_requests:
            if self._acked.get(request.sender_id, -1) < request.seq:
                self._acked[request.sender_id] = request.seq
                frames.append(radio.frame(EvAck, t, xy, dest=(request.sender_id,),
                                          ev_id=request.sender_id, request_seq=request.seq))
        ended = {c.sender_id for c in view.ev_clears}
        for ev_id, ev in self._evs.items():
            left = ev.seen_on_approach and ev_id not in tracks and ev_id in self._member_crossed
            # Unheard that long, it is gone unseen (its clear lost). One still heard on its
            # approach keeps its priority however long it queues: ending it would re-plan
            # its platoon as an ordinary one, behind the whole table.
            timed_out = t - ev.heard_ns > s_to_ns(self.cfg.ev_timeout_s)
            if left or timed_out:
                ended.add(ev_id)
        for ev_id in ended:
            if self._evs.pop(ev_id, None) is not None or ev_id in view.ev_requests:
                self._ended_evs.add(ev_id)
        return became_active

    # -- 3. platoons ----------------------------------------------------------------
    def _frozen(self, tracks: dict[str, Track]) -> frozenset[str]:
        """Platoons whose slot can no longer move: crossing, or the leader cannot stop."""
        frozen = set()
        for pid, platoon in self.book.platoons.items():
            if pid not in self.table.current:
                continue
            leader = tracks.get(platoon.leader)
            committed = leader is not None and not kin.can_stop(
                leader.dist_m, leader.speed_mps, self.cfg.plan_decel_mps2)
            if pid in self._crossing or committed:
                frozen.add(pid)
        return frozenset(frozen)

    def _update_platoons(self, tracks: dict[str, Track], frozen: frozenset[str],
                         t_ns: int) -> None:
        self.book.update(tracks, frozen, self._may_join)
        for pid in self.book.platoons:
            slot = self.table.current.get(pid)
            if slot is not None and any(v in self._member_crossed for v in slot.members):
                self._crossing.add(pid)
        removed, self.book.removed = self.book.removed, []
        for pid in removed:
            slot = self.table.current.get(pid)
            members = slot.members if slot is not None else ()
            merged_into = self._merged_into([v for v in members if v in tracks])
            self.ended.append({"platoon": pid, "size": self.book.peak_size.pop(pid, 0),
                               "merged": merged_into is not None})
            if merged_into is not None:
                self.table.transfer(pid, merged_into)
            elif slot is not None and all(v in self._member_crossed for v in members):
                # All crossed: the junction is busy only until the last one is through.
                self.table.release(pid, keep_until_clear=False)
                self.table.held.append((pid, self._after_crossing(slot, t_ns)))
            else:
                self.table.release(pid, keep_until_clear=True)  # lost: keep its slot
            self._crossing.discard(pid)
            self._last_sent.pop(pid, None)
            self._detached = {(v, p) for v, p in self._detached if p != pid}

    def _after_crossing(self, slot: Slot, t_ns: int) -> Slot:
        """The block left by a platoon whose last member has just crossed the stop line."""
        path_m = self.jmap.movements[slot.movement].length_m + _VEHICLE_LENGTH_M
        through_s = kin.time_to_cover(path_m, 0.0, self._accel,
                                      self.table.cap_of(slot.movement))
        end = min(slot.clear_ns, t_ns + s_to_ns(through_s))
        return replace(slot, arrive_ns=min(slot.arrive_ns, t_ns), clear_ns=max(end, t_ns))

    def _merged_into(self, members: list[str]) -> str | None:
        for vid in members:
            platoon = self.book.platoon_of(vid)
            if platoon is not None:
                return platoon.platoon_id
        return None

    def _confirm(self, view: ItcView) -> None:
        """A held slot binds until every vehicle it was sent to reports a newer revision
        (revisions are unique and increasing) or it expires: an unheard member may still
        be following it."""
        for vid, heard in view.vehicles.items():
            rev = heard.beacon.reservation_rev
            if rev > self._vehicle_rev.get(vid, -1):
                self._vehicle_rev[vid] = rev
        self.table.prune(lambda slot: all(
            self._vehicle_rev.get(v, -1) > slot.revision for v in slot.members))

    def _missed(self, tracks: dict[str, Track], t_ns: int) -> set[str]:
        """Platoons whose leader did not cross within the late tolerance of its slot, or
        will not (held up on its way, say) while it can still stop: they are re-planned
        now, not once the time has passed and the leader may be too close to stop."""
        late = s_to_ns(self.cfg.late_tolerance_s)
        missed = set()
        for pid, platoon in self.book.platoons.items():
            slot = self.table.current.get(pid)
            if slot is None or pid in self._crossing:
                continue
            leader = tracks.get(platoon.leader)
            if t_ns > slot.arrive_ns + late or (
                    leader is not None and platoon.leader in slot.members
                    and self._late_and_can_stop(leader, slot, t_ns)):
                missed.add(pid)
        return missed

    def _reach_s(self, track: Track) -> float:
        """Soonest the vehicle can be at the stop line, from its beacon (planner's limits),
        braking for its movement's lower speed at the line if it turns."""
        return self._reach_from(track.dist_m, track.speed_mps, track.movement)

    def _reach_from(self, dist_m: float, speed_mps: float, movement: int) -> float:
        return kin.time_to_line(dist_m, speed_mps, self._accel, self._cap,
                                self.table.cap_of(movement), self._brake)

    def _soonest_ns(self, track: Track, due_ns: int, t_ns: int) -> int:
        """Soonest the vehicle can be at the stop line, for judging whether it is late.

        From its beacon's state when it sent it (`Track.soonest_ns`), not from the state
        predicted to now at constant speed: a car accelerating to its time from low speed
        is not where that prediction puts it, and the prediction made it look late by up
        to the beacon's age (seen at 20 % loss with `window_late_s` 0.2: on-time cars taken
        for 0.2 s late, their blocks grown with their low speed, their foes moved, and the
        moves chained every few seconds). Going all out from that state is the soonest it
        can arrive, however old the beacon. Its own late report (Beacon.late_ns, for a slot
        still in the table whose time for it is no later than due_ns: that time plus the
        lateness) counts when it says later: it knows its own limits."""
        soonest = track.soonest_ns if track.soonest_ns >= 0 else t_ns + s_to_ns(
            self._reach_s(track))
        reported = self._reported_ns(track)
        if reported is not None and reported[0] <= due_ns:
            soonest = max(soonest, reported[1])
        return soonest

    def _reported_ns(self, track: Track) -> tuple[int, int] | None:
        """(its time, the soonest it says it can be at the line) when the vehicle reports
        itself late for a slot still in the table; else None."""
        held = self._by_revision.get(track.reservation_rev)
        if (held is None or track.late_ns <= 0 or track.late_ns > LATE_REPORT_MAX_NS
                or track.vehicle_id not in held.members):
            # A report beyond any vehicle's lateness (one stopped at the line is late by
            # seconds) is a broken or lying radio's: it is judged by its state (the fuzzing
            # found one near 2^62 ns that made a slot whose times left the frames' domain).
            return None
        own_ns = held.member_time_ns(track.vehicle_id)
        return own_ns, own_ns + track.late_ns

    def _late(self, track: Track, due_ns: int, t_ns: int,
              tolerance_s: float | None = None) -> bool:
        """The vehicle cannot be at the line within the late tolerance (or `tolerance_s`) of
        its time any more: it is past it, or even full acceleration from its state now
        would not make it (its late report, or its track: `_soonest_ns`)."""
        tolerance_s = self.cfg.late_tolerance_s if tolerance_s is None else tolerance_s
        return self._soonest_ns(track, due_ns, t_ns) > due_ns + s_to_ns(tolerance_s)

    def _late_and_can_stop(self, track: Track, slot: Slot, t_ns: int) -> bool:
        """The member will miss its own time in the slot, and it can still stop before the
        line (`plan_decel_mps2`): it is re-planned now, while that is safe."""
        return (self._late(track, slot.member_time_ns(track.vehicle_id), t_ns)
                and kin.can_stop(track.dist_m, track.speed_mps, self.cfg.plan_decel_mps2))

    def _detach_late_members(self, tracks: dict[str, Track], t_ns: int) -> None:
        """Followers that will miss their own time, while they can still stop, get a platoon
        of their own (and so a slot of their own); in a crossing platoon the leader too."""
        for pid in sorted(self.book.platoons):
            slot = self.table.current.get(pid)
            platoon = self.book.platoons[pid]
            if slot is None:
                continue
            first_allowed = 0 if pid in self._crossing else 1  # a late leader: _missed
            gone = [v for v in platoon.members[first_allowed:] if v in tracks and (
                    v not in slot.members or self._late_and_can_stop(tracks[v], slot, t_ns))]
            if gone:
                first = platoon.members.index(gone[0])
                tail = platoon.members[first:]
                self.book.detach(pid, tail)
                self._detached.update((vid, pid) for vid in tail)

    def _may_join(self, platoon: Platoon, newcomers: list[str]) -> bool:
        """A vehicle detached from a platoon for being late does not join it again. A
        platoon holding a slot takes newcomers only if the slot can take them too: its
        leader, maybe slowing or stopped for its time, is not sent later by those behind
        (seen: a leader stopped 20 m out, sent 16 s later by two that joined)."""
        if any((vid, platoon.platoon_id) in self._detached for vid in newcomers):
            return False
        slot = self.table.current.get(platoon.platoon_id)
        return slot is None or self._fit(platoon, platoon.members + newcomers, slot.arrive_ns,
                                         self._tracks_now, self._t_now, []) is not None

    def _cover_committed_late(self, tracks: dict[str, Track], t_ns: int) -> None:
        """A member that will be later than its windows budget (`window_late_s`) and is
        not re-planned for it crosses so: one still within the late tolerance, or one that
        can no longer stop (the vehicle side commits, at speed). Its platoon's block grows
        to cover its real arrival, and the conflicting slots that now overlap it are moved
        in `_plan`."""
        cfg = self.cfg
        for pid, slot in list(self.table.current.items()):
            grown = slot
            for vid in slot.members:
                tr = tracks.get(vid)
                if tr is None or vid in self._member_crossed:
                    continue
                due_ns = slot.member_time_ns(vid)
                if not self._late(tr, due_ns, t_ns, cfg.window_late_s) or (
                        self._late(tr, due_ns, t_ns)
                        and kin.can_stop(tr.dist_m, tr.speed_mps, cfg.plan_decel_mps2)):
                    continue  # on time, or re-planned (_missed, _detach_late_members)
                # Late by what is known for sure (_soonest_ns); the block covers the later
                # of that and its arrival predicted from its state now (held up, it may be
                # slower than its beacon says).
                at_line = max(self._soonest_ns(tr, due_ns, t_ns),
                              t_ns + s_to_ns(self._reach_s(tr)))
                slow = min(grown.slow_mps, tr.speed_mps)
                path_m = self.jmap.movements[slot.movement].length_m + tr.length_m
                cross_s = kin.time_to_cover(path_m, slow, self._accel,
                                            self.table.cap_of(slot.movement))
                grown = replace(grown, last_arrive_ns=max(grown.last_arrive_ns, at_line),
                                slow_mps=slow, clear_ns=max(
                                    grown.clear_ns,
                                    at_line + s_to_ns(cfg.window_late_s + cross_s)))
            if grown != slot:
                self.table.current[pid] = grown

    # -- 4. plan --------------------------------------------------------------------
    def _earliest(self, platoon: Platoon, tracks: dict[str, Track], t_ns: int) -> int:
        cfg = self.cfg
        h = self._headway[platoon.movement]
        earliest_s = 0.0
        for j, vid in enumerate(platoon.members):
            tr = tracks[vid]
            reach = self._reach_s(tr)
            reported = self._reported_ns(tr)  # a late vehicle knows its soonest best
            if reported is not None:
                reach = max(reach, ns_to_s(reported[1] - t_ns))
            earliest_s = max(earliest_s, reach + cfg.plan_slack_s - j * h)
        start = t_ns + s_to_ns(earliest_s)
        ahead = self.book.lane_predecessor(platoon, tracks)
        if ahead is not None:
            slot = self.table.current.get(ahead.platoon_id)
            if slot is not None:
                start = max(start, slot.last_arrive_ns + self._lane_gap_ns(platoon, slot))
        return start

    def _lane_gap_ns(self, platoon: Platoon, ahead: Slot) -> int:
        """Least time between the last of the platoon ahead on the lane and this leader."""
        return s_to_ns(max(self._headway[platoon.movement], self._headway[ahead.movement]))

    def _make_slot(self, platoon: Platoon, members: list[str], tracks: dict[str, Track],
                   arrive_ns: int, t_ns: int) -> Slot:
        """The slot of `members` with the leader at the line at arrive_ns (revision unset)."""
        cfg = self.cfg
        cap = self.table.cap_of(platoon.movement)
        h_ns = s_to_ns(self._headway[platoon.movement])
        last_ns = arrive_ns + (len(members) - 1) * h_ns
        last = tracks[members[-1]]
        # Never early, a member reaches the line at no less than its floor (kinematics):
        # the slowest member's floor bounds every exit.
        slow = min(kin.line_speed_floor(tracks[v].dist_m, tracks[v].speed_mps,
                                        self._accel, self._brake, cap)
                   for v in members)
        path_m = self.jmap.movements[platoon.movement].length_m + last.length_m
        cross_s = kin.time_to_cover(path_m, slow, self._accel, cap)
        clear_ns = last_ns + s_to_ns(cfg.window_late_s + cross_s)
        return Slot(platoon.movement, arrive_ns, last_ns, clear_ns, h_ns, -1,
                    tuple(members), slow)

    def _find_slot(self, platoon: Platoon, tracks: dict[str, Track], t_ns: int,
                   extra: list[Slot], yielding: frozenset[str] = frozenset()) -> Slot:
        """The earliest reachable slot that overlaps no conflicting block (revision unset).

        With `yielding`, an EV path's ideal: the slots of those platoons, current and
        held, do not count. The ideal is only a wish that moves them away; it must not
        depend on where they were moved last step, or the two would chase each other.
        """
        arrive = self._earliest(platoon, tracks, t_ns)
        slot = self._make_slot(platoon, platoon.members, tracks, arrive, t_ns)
        for _ in range(1000):  # each pass moves past the conflicts found
            shift = self.table.conflict_shift(slot, platoon.platoon_id, yielding, extra,
                                              ignore_held=bool(yielding))
            if shift <= 0:
                break
            arrive += shift
            slot = self._make_slot(platoon, platoon.members, tracks, arrive, t_ns)
        return slot

    def _fit(self, platoon: Platoon, members: list[str], arrive_ns: int,
             tracks: dict[str, Track], t_ns: int, extra: list[Slot]) -> Slot | None:
        """The slot for `members` with the leader at arrive_ns, if it is still feasible:
        every member can reach its time, lane order holds, no conflicting block overlaps."""
        cfg = self.cfg
        h_ns = s_to_ns(self._headway[platoon.movement])
        held = self.table.current.get(platoon.platoon_id)
        for j, vid in enumerate(members):
            tr = tracks[vid]
            own_ns = arrive_ns + j * h_ns
            if held is not None and vid in held.members and own_ns >= held.member_time_ns(vid):
                # Driving to its time already (never early: its soonest arrival is about
                # its time to go): it keeps a time no earlier while it is not late for it.
                if self._late(tr, own_ns, t_ns):
                    return None
            elif t_ns + s_to_ns(self._reach_s(tr) + cfg.plan_slack_s) > own_ns:
                return None
        ahead = self.book.lane_predecessor(platoon, tracks)
        ahead_slot = self.table.current.get(ahead.platoon_id) if ahead is not None else None
        if ahead_slot is not None and arrive_ns < (ahead_slot.last_arrive_ns
                                                   + self._lane_gap_ns(platoon, ahead_slot)):
            return None
        slot = self._make_slot(platoon, members, tracks, arrive_ns, t_ns)
        if self.table.conflict_shift(slot, platoon.platoon_id, extra=extra) > 0:
            return None
        return slot

    def _replan(self, platoon: Platoon, tracks: dict[str, Track], t_ns: int,
                extra: list[Slot], keep_time: bool) -> None:
        """Keep the leader's time when the new membership still fits it; else the earliest."""
        slot = self.table.current.get(platoon.platoon_id)
        if keep_time and slot is not None:
            kept = self._fit(platoon, platoon.members, slot.arrive_ns, tracks, t_ns, extra)
            if kept is not None:
                if kept.members != slot.members or kept.clear_ns != slot.clear_ns:
                    self._grant(platoon, kept)
                return
        self._grant(platoon, self._find_slot(platoon, tracks, t_ns, extra))

    def _ev_paths(self, tracks: dict[str, Track]) -> list[Platoon]:
        """Platoons holding an active EV and those ahead of it on its lane, EVs by arrival.

        An EV heard beyond the zone (within `ev_lane_priority_m`) has all of its lane's
        platoons ahead of it: at high volumes the queue reaches out of the zone, and an
        EV that found it there waited behind it for as long as the lane took to be served
        in turn (seen: 40 s, 239 m from the line behind 27 stopped cars)."""
        seen = [tr for vid, tr in tracks.items() if vid in self._evs]
        seen += [tr for vid, tr in self._far_evs.items() if vid in self._evs]
        evs = sorted(seen, key=lambda tr: (self._reach_s(tr), tr.vehicle_id))
        path: list[Platoon] = []
        for ev in evs:
            own = self.book.platoon_of(ev.vehicle_id)
            if own is None and ev.vehicle_id not in self._far_evs:
                continue
            from_m = tracks[own.leader].dist_m if own is not None else ev.dist_m
            ahead = [p for p in self.book.platoons.values()
                     if p.lane_id == ev.lane_id and tracks[p.leader].dist_m <= from_m]
            for p in sorted(ahead, key=lambda p: tracks[p.leader].dist_m):
                if p not in path:
                    path.append(p)
        return path

    def _overlaps(self, slot: Slot, others: list[Slot]) -> bool:
        return any(self.table.shift_needed(slot, other) > 0 for other in others)

    def _unknown_slots(self, tracks: dict[str, Track]) -> bool:
        """Whether a vehicle reports holding a reservation this instance never granted
        (its predecessor's, before a restart): its slot, and so what it blocks, is not
        known, so nothing is granted until it has crossed or given the slot up."""
        return any(0 <= tr.reservation_rev < self._first_revision for tr in tracks.values())

    def _plan(self, tracks: dict[str, Track], t_ns: int, frozen: frozenset[str],
              missed: set[str]) -> None:
        if self._unknown_slots(tracks):
            return
        ev_path = [p for p in self._ev_paths(tracks) if p.platoon_id not in frozen]
        ev_ids = {p.platoon_id for p in ev_path}
        others = [p for p in self.book.ordered(tracks)
                  if p.platoon_id not in frozen and p.platoon_id not in ev_ids]
        current = self.table.current
        # 1. The EV paths' ideal slots: the others yield, frozen and held slots still bind.
        yielding = frozenset(p.platoon_id for p in others)
        ideal: list[Slot] = []
        for p in ev_path:
            ideal.append(self._find_slot(p, tracks, t_ns, ideal, yielding))
        margin = s_to_ns(_YIELD_MARGIN_S)
        ideal_kept = [replace(s, last_arrive_ns=s.last_arrive_ns + margin,
                              clear_ns=s.clear_ns + margin) for s in ideal]
        # 2. The others: new, changed, missed, or in the way of an EV path.
        for p in others:
            slot = current.get(p.platoon_id)
            if slot is None and not self._within_horizon(p, tracks):
                continue  # decided later, when the picture is fuller
            if (slot is None or p.platoon_id in missed or self._overlaps(slot, ideal)
                    or self._behind_order(p, slot, tracks)
                    or self.table.conflict_shift(slot, p.platoon_id) > 0):  # a block grew
                self._grant(p, self._find_slot(p, tracks, t_ns, ideal_kept))
            elif p.changed:
                self._replan(p, tracks, t_ns, ideal, keep_time=True)
            p.changed = False
        # 3. The EV paths: the earliest slot that is safe now, moved earlier as the
        #    slots the others gave up are confirmed away.
        for p in ev_path:
            slot = current.get(p.platoon_id)
            best = self._find_slot(p, tracks, t_ns, [])
            if (slot is None or p.platoon_id in missed
                    or best.arrive_ns < slot.arrive_ns - s_to_ns(_MOVE_EARLIER_S)):
                self._grant(p, best)
            elif p.changed:
                self._replan(p, tracks, t_ns, [], keep_time=True)
            p.changed = False

    def _within_horizon(self, platoon: Platoon, tracks: dict[str, Track]) -> bool:
        """A platoon gets its first slot once its leader could reach the line this soon."""
        return self._reach_s(tracks[platoon.leader]) <= self.cfg.grant_horizon_s

    def _behind_order(self, platoon: Platoon, slot: Slot, tracks: dict[str, Track]) -> bool:
        """The platoon ahead on the lane was moved: this slot now breaks the lane order."""
        ahead = self.book.lane_predecessor(platoon, tracks)
        ahead_slot = self.table.current.get(ahead.platoon_id) if ahead is not None else None
        return ahead_slot is not None and slot.arrive_ns < (
            ahead_slot.last_arrive_ns + self._lane_gap_ns(platoon, ahead_slot))

    def _reachable_late(self, slot: Slot, tracks: dict[str, Track], t_ns: int) -> bool:
        """Every member can still be as late as the slot asks (a vehicle that can no longer
        brake enough would cross early, into someone else's slot)."""
        decel = self.cfg.plan_decel_mps2
        for j, vid in enumerate(slot.members):
            tr = tracks.get(vid)
            if tr is None:
                continue
            latest_s = kin.latest_arrival(tr.dist_m, tr.speed_mps, decel)
            if slot.arrive_ns + j * slot.headway_ns > t_ns + s_to_ns(min(latest_s, 1e6)):
                return False
        return True

    def _grant(self, platoon: Platoon, slot: Slot) -> None:
        current = self.table.current.get(platoon.platoon_id)
        if current is not None and not self._reachable_late(slot, self._tracks_now, self._t_now):
            return  # the members cannot wait that long: the slot they have stays
        assert self._revision is not None
        self._revision += 1
        granted = replace(slot, revision=self._revision)
        self.table.grant(platoon.platoon_id, granted)
        self._by_revision[granted.revision] = granted

    # -- 5. announce ----------------------------------------------------------------
    def _announce(self, tracks: dict[str, Track], radio: Radio, xy: tuple[float, float],
                  t_ns: int) -> list[Frame]:
        frames: list[Frame] = []
        refresh = s_to_ns(self.cfg.reservation_refresh_s)
        for pid in sorted(self.book.platoons):
            platoon = self.book.platoons[pid]
            slot = self.table.current.get(pid)
            if slot is None:
                continue
            confirmed = all(tracks[v].reservation_rev == slot.revision for v in platoon.members)
            sent = self._last_sent.get(pid)
            if sent is not None and sent[0] == slot.revision and (
                    confirmed or t_ns - sent[1] < refresh):
                continue
            self._last_sent[pid] = (slot.revision, t_ns)
            leader = tracks[platoon.leader]
            to_go_s = max(ns_to_s(slot.arrive_ns - t_ns), _EPS_S)
            frames.append(radio.frame(
                Reservation, t_ns, xy, dest=slot.members,
                platoon_id=pid, arrive_t_ns=slot.arrive_ns, clear_t_ns=slot.clear_ns,
                target_speed_mps=min(leader.dist_m / to_go_s, self._cap),
                valid_until_ns=slot.clear_ns + s_to_ns(self.cfg.late_tolerance_s),
                revision=slot.revision, headway_ns=slot.headway_ns,
                late_tolerance_ns=s_to_ns(self.cfg.late_tolerance_s),
                min_line_speed_mps=slot.slow_mps,
            ))
        return frames

    # -- the step -------------------------------------------------------------------
    def step(self, view: ItcView, radio: Radio, xy: tuple[float, float]) -> Decision:
        t = view.t_ns
        if self._revision is None:
            self._revision = self._first_revision = round(t / 1e6) * 1000
        decision = Decision()
        tracks = self._tracks(view)
        self._tracks_now, self._t_now = tracks, t
        table = self.table
        self._by_revision = {s.revision: s for s in (*table.current.values(),
                                                     *(s for _, s in table.held))}
        ev_arrived = self._update_evs(view, tracks, radio, xy, decision.frames)
        self._detach_late_members(tracks, t)
        frozen = self._frozen(tracks)
        self._update_platoons(tracks, frozen, t)
        self.table.expire(t)
        self._confirm(view)
        self._cover_committed_late(tracks, t)
        self._plan(tracks, t, self._frozen(tracks), self._missed(tracks, t))
        decision.frames += self._announce(tracks, radio, xy, t)
        decision.platoons_ended, self.ended = self.ended, []
        if ev_arrived:
            decision.log = {"event": "ev_priority", "evs": sorted(self._evs)}
        return decision

    @property
    def platoons_formed(self) -> int:
        return self.book.formed

