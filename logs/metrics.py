"""Run metrics (docs/design.md §9), computed from the recorded records alone.

The same accumulator is fed live by the recorder during a run and by
`logs.replay` from the MCAP file, so the summary of a run and the summary
recomputed from its log are the same by construction. Definitions:

- waiting time: time a vehicle spends at speed < 0.1 m/s from departure to
  arrival (or to the end of the run); mean over the vehicles due to depart in a
  segment (its departure time, not when it could enter: it belongs to that segment's
  demand; in older logs, when it entered), EVs and non-EVs apart (null when none).
  `_arrived`: over those that arrived only, as SUMO's tripinfo has it.
- time loss: SUMO's timeLoss of a vehicle when last seen (time lost against driving
  at the highest speed its lanes allow it; a halted step counts almost in full, so it
  is hardly ever below the waiting time); mean over the same vehicles as the waiting
  time. A vehicle that slows down for its slot instead of stopping loses time without
  waiting: the two together say how much of a delay is spent at a standstill (null in
  logs made before it).
- depart delay: SUMO's departDelay of a vehicle, how long after its departure time it
  could enter the network (its entry lane was full until then); mean over the same
  vehicles. Waiting time and time loss start only once a vehicle is in the network, so
  where queues reach back to the network's edge a controller's delay is partly here.
  `mean_waiting_to_enter_veh`: the vehicles due to depart that could not yet enter,
  sampled with the queue; `waiting_to_enter_at_end`: those still outside when the run
  ended, counted in no mean (both null in logs made before they were recorded).
- total delay: of every vehicle due to depart in a segment, its time loss plus its
  depart delay, and for one that never entered, the time it had waited when the run
  ended (so a lower bound, as is the time loss of those still in the network). The one
  delay figure that counts all of the demand; null without the time loss, the depart
  delays or the run's end. `never_entered`: those vehicles, per segment of their
  departure time and for the whole run (null without the run's end).
- queue: vehicles on the approaches within the control zone that have not
  crossed the stop line, sampled each simulated second; `mean_halting_veh`
  counts those of them at speed < 0.1 m/s.
- platoons (vtl-ev): platoons that reached the junction or dissolved as a unit (not
  those that merged into another), with their mean and largest size; fail-safe stops:
  a vehicle without a valid reservation halted before the stop line (once per episode).
- demand (per segment): the pcu due to depart in it (entered or not) per inbound lane
  per hour, the demand the seed's Poisson draw really made (null without the run's end).
- backlog: vehicles due to depart that have not crossed the stop line (in the network
  on an approach, or still waiting to enter), sampled with the queue. Per segment,
  `backlog_growth_veh_ln_h`: how fast it grew over the segment's second half (its mean
  over the 10 s before the end less that over the 10 s before the middle), vehicles per
  inbound lane per hour: about 0 where the demand is served, demand less throughput
  where it is not (docs/metrics.md, capacity).
- throughput: pcu crossing the stop line per inbound lane per hour of the
  segment (`throughput_2nd_half_pcu_ln_h`: of its second half only, where a step of a
  saturation test has settled). Crossings, collisions and frames are assigned to the segment of
  their time; those after the profile's end (the drain) count for the whole
  run only. Whole-run throughput is over the profile's duration.
- a log that stops early (the run was interrupted, or its file cut off): each figure
  covers the time recorded. A segment it never reached has null everywhere, one it
  reached in part its throughput over that part; `complete` is false.
"""

from __future__ import annotations

import copy
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import msgspec

from comms.security.policy import ACCEPTED, REJECTIONS
from comms.units import NS_PER_S, s_to_ns
from logs import records as r
from logs.attack_outcomes import AttackOutcomes
from logs.copy_block import CopyBlock
from logs.detection import Detection
from logs.link import Link
from logs.safety import Safety

HALT_SPEED_MPS = 0.1  # SUMO's waiting-time threshold
QUEUE_SAMPLE_NS = NS_PER_S  # the queue is sampled once per simulated second
_RESERVATION = "Reservation"  # the frames whose copies the safety checks read one by one
BACKLOG_WINDOW_S = 10.0  # the backlog's growth compares its means over this long

SUMMARY_KEYS = (
    "sim_time_s", "departed", "arrived", "mean_wait_s_ev", "mean_wait_s_nonev",
    "mean_time_loss_s_ev", "mean_time_loss_s_nonev",
    "mean_depart_delay_s_ev", "mean_depart_delay_s_nonev", "mean_waiting_to_enter_veh",
    "mean_total_delay_s_ev", "mean_total_delay_s_nonev", "never_entered",
    "mean_queue_veh", "mean_halting_veh", "throughput_pcu_ln_h", "collisions",
    "frames_sent", "frames_delivered", "frames_dropped", "wall_s", "rtf",
)


@dataclass
class _Bucket:
    """Counters of one segment (or of the whole run)."""

    departed: int = 0
    arrived: int = 0
    waits_ev: list[float] = field(default_factory=list)
    waits_nonev: list[float] = field(default_factory=list)
    arrived_waits_ev: list[float] = field(default_factory=list)  # of those that arrived
    arrived_waits_nonev: list[float] = field(default_factory=list)
    losses_ev: list[float] = field(default_factory=list)
    losses_nonev: list[float] = field(default_factory=list)
    delays_ev: list[float] = field(default_factory=list)
    delays_nonev: list[float] = field(default_factory=list)
    totals_ev: list[float] = field(default_factory=list)
    totals_nonev: list[float] = field(default_factory=list)
    never_entered: int = 0
    queue_samples: list[int] = field(default_factory=list)
    entering_samples: list[int] = field(default_factory=list)
    halting_samples: list[int] = field(default_factory=list)
    crossed_pcu: float = 0.0
    crossed_at: list[tuple[float, float]] = field(default_factory=list)  # (t s, pcu)
    demand_pcu: float = 0.0  # pcu due to depart in the bucket's time, entered or not
    backlog_samples: list[tuple[float, int]] = field(default_factory=list)  # (t s, vehicles)
    collisions: int = 0
    frames_sent: int = 0
    frames_delivered: int = 0
    frames_dropped: int = 0
    failsafe_stops: int = 0
    platoon_sizes: list[int] = field(default_factory=list)


@dataclass
class _Vehicle:
    segment: int
    is_ev: bool
    pcu: float
    wait_s: float = 0.0
    time_loss_s: float = 0.0
    depart_delay_s: float | None = None  # None: not in the log (older logs)
    approaching: bool = False
    arrived: bool = False  # left the network at its destination


def with_config(summary: dict, config: dict, versions: dict | None = None) -> dict:
    """A summary with the run's resolved configuration beside its figures (summary.json,
    `vtl replay metrics`), so that two runs can be told apart from their summaries; and
    the versions of the code that made it (sim.provenance), where known."""
    return {**summary, "config": config} | ({"versions": versions} if versions else {})


def _mean(values: list[float] | list[int]) -> float | None:
    return sum(values) / len(values) if values else None


def _per_lane_h(pcu: float, lanes: int, window_s: float) -> float | None:
    """pcu per lane per hour over `window_s`; None over no time."""
    return pcu * 3600.0 / (lanes * window_s) if lanes > 0 and window_s > 0 else None


def _growth_per_lane_h(samples: list[tuple[float, int]], half_s: float, end_s: float,
                       lanes: int) -> float | None:
    """How fast the backlog grew from a segment's middle to its end, vehicles per lane per
    hour: its mean over the BACKLOG_WINDOW_S before the end less its mean over the same
    time before the middle, over half the segment. Both windows sit at the same place in
    any cycle that divides the half (a fixed-time light's), so a queue that only rises and
    falls with the cycle does not count as growth. None where a window has no sample
    (a segment the log covers only in part)."""
    late = [v for t, v in samples if end_s - BACKLOG_WINDOW_S <= t < end_s]
    early = [v for t, v in samples if half_s - BACKLOG_WINDOW_S <= t < half_s]
    if not late or not early or lanes <= 0 or end_s <= half_s:
        return None
    per_s = (sum(late) / len(late) - sum(early) / len(early)) / (end_s - half_s)
    return per_s * 3600.0 / lanes


class Metrics:
    """A sink for recorded records; `summary()` gives the summary.json content."""

    def __init__(self) -> None:
        self.setup: r.RunSetup | None = None
        self._segment_end_ns: list[int] = []
        self._buckets: list[_Bucket] = []
        self._run = _Bucket()
        self._vehicles: dict[str, _Vehicle] = {}
        self._t_ns = 0
        self._wall_s: dict[int, float] = {}
        self._by_type: dict[str, Counter[str]] = {}
        self._drop_reasons: Counter[str] = Counter()
        self._rejected: Counter[str] = Counter()
        self._security: Counter[str] | None = None  # verdicts, in a secured run
        self._security_ops: Counter[str] = Counter()  # frames signed, signatures checked
        self._latency_sum_ns = 0
        self._has_time_loss = False  # logs made before it was recorded have none
        self._has_depart_delay = False  # nor these
        self._waiting_to_enter: int | None = None  # at the latest step (None: not recorded)
        self._not_entered: r.NotEntered | None = None  # recorded at the run's end
        self.link = Link()  # the radio's measures (logs.link)
        self.safety = Safety()  # from ground truth (logs.safety)
        self.detection = Detection()  # misbehaviour detection against who attacked
        self.outcomes = AttackOutcomes()  # what attackers got through (logs.attack_outcomes)

    # -- the sink ---------------------------------------------------------------
    def __call__(self, topic: str, record: msgspec.Struct, t_ns: int) -> None:
        self._t_ns = max(self._t_ns, t_ns)
        self.link(topic, record, t_ns)
        self.safety(topic, record, t_ns)
        self.outcomes(topic, record, t_ns)
        handler = getattr(self, "_on_" + type(record).__name__, None)
        if handler is not None:
            handler(record, t_ns)

    def _segment_of(self, t_ns: int) -> int | None:
        for i, end in enumerate(self._segment_end_ns):
            if t_ns < end:
                return i
        return None  # in the drain after the profile

    def _targets(self, t_ns: int) -> list[_Bucket]:
        seg = self._segment_of(t_ns)
        return [self._run] if seg is None else [self._run, self._buckets[seg]]

    def _on_RunSetup(self, rec: r.RunSetup, t_ns: int) -> None:
        self.setup = rec
        end = 0
        for duration_s in rec.segments_s:
            end += s_to_ns(duration_s)
            self._segment_end_ns.append(end)
        self._buckets = [_Bucket() for _ in rec.segments_s]

    def _on_Departed(self, rec: r.Departed, t_ns: int) -> None:
        assert self.setup is not None, "RunSetup must come first"
        delays = r.depart_delays(rec, t_ns)
        self._has_depart_delay = self._has_depart_delay or bool(delays)
        for i, spawn in enumerate(rec.vehicles):
            pcu = self.setup.pcu_by_type.get(spawn.type_id, 1.0)
            # A vehicle belongs to the segment of its departure time, the demand it is part
            # of, even when it could enter only later (older logs: when it entered). It was
            # inserted in the step that ends at t_ns, at that step's start.
            due_ns = (t_ns - self.setup.step_ns - s_to_ns(delays[i]) if delays
                      else t_ns)
            seg = self._segment_of(due_ns)
            self._vehicles[spawn.vehicle_id] = _Vehicle(
                -1 if seg is None else seg, spawn.station_type == "ev", pcu,
                depart_delay_s=delays[i] if delays else None,
            )
            for bucket in self._targets(due_ns):
                bucket.departed += 1
                bucket.demand_pcu += pcu

    def _on_GroundTruth(self, rec: r.GroundTruth, t_ns: int) -> None:
        assert self.setup is not None
        step_s = self.setup.step_ns / NS_PER_S
        crossed = 0.0
        queue = halting = approaching = 0
        zone = self.setup.zone_radius_m
        losses = rec.time_loss_s
        if losses:
            if len(losses) != len(rec.ids):
                raise ValueError(f"ground truth of step {rec.k}: {len(losses)} time losses "
                                 f"for {len(rec.ids)} vehicles")
            self._has_time_loss = True
        for i, (vid, speed, dist) in enumerate(zip(rec.ids, rec.speed_mps, rec.dist_to_stop_m,
                                                   strict=True)):
            vehicle = self._vehicles.get(vid)
            if vehicle is None:
                continue
            if losses:
                vehicle.time_loss_s = losses[i]
            if speed < HALT_SPEED_MPS:
                vehicle.wait_s += step_s
            if dist >= 0:
                vehicle.approaching = True
                approaching += 1
                if dist <= zone:
                    queue += 1
                    halting += speed < HALT_SPEED_MPS
            elif vehicle.approaching:
                vehicle.approaching = False
                crossed += vehicle.pcu
        targets = self._targets(t_ns)
        for bucket in targets:
            bucket.crossed_pcu += crossed
            if crossed:
                bucket.crossed_at.append((t_ns / NS_PER_S, crossed))
        self._waiting_to_enter = rec.waiting_to_enter
        if t_ns % QUEUE_SAMPLE_NS == 0:
            for bucket in targets:
                bucket.queue_samples.append(queue)
                bucket.halting_samples.append(halting)
                if rec.waiting_to_enter is not None:
                    bucket.entering_samples.append(rec.waiting_to_enter)
                    bucket.backlog_samples.append(
                        (t_ns / NS_PER_S, approaching + rec.waiting_to_enter))

    def _on_Arrived(self, rec: r.Arrived, t_ns: int) -> None:
        for bucket in self._targets(t_ns):
            bucket.arrived += len(rec.ids)
        for vid in rec.ids:
            if (vehicle := self._vehicles.get(vid)) is not None:
                vehicle.arrived = True

    def _on_Collisions(self, rec: r.Collisions, t_ns: int) -> None:
        for bucket in self._targets(t_ns):
            bucket.collisions += len(rec.collisions)

    def _on_Transmitted(self, rec: r.Transmitted, t_ns: int) -> None:
        for bucket in self._targets(t_ns):
            bucket.frames_sent += len(rec.frames)
        for frame_class, n in Counter(map(type, rec.frames)).items():
            self._type_counter(frame_class.__name__)["sent"] += n

    def _type_counter(self, frame_type: str) -> Counter[str]:
        return self._by_type.setdefault(frame_type, Counter())

    # The copies by frame type (and drop reason), and their latencies, the link measures
    # counted when they were fed the same record, just before.
    def take_block(self, topic: str, block: CopyBlock, t_ns: int) -> None:
        """A step's copies as a block (logs.copy_block), as the recorder hands them: the
        same as the block's record, the delivered ones counted from its columns; the
        record is made only for what reads copies one by one (the reservations held, the
        attackers' outcomes) and only when there is something of theirs to read."""
        if not block.delivered:
            self(topic, block.record(), t_ns)
            return
        self._t_ns = max(self._t_ns, t_ns)
        self.link.delivered_block(block, t_ns)
        if _RESERVATION in block.names or self.outcomes.reads_copies:
            record = block.record()
            self.safety(topic, record, t_ns)
            self.outcomes(topic, record, t_ns)
        self._count_delivered(len(block), True, t_ns)

    def _on_Delivered(self, rec: r.Delivered, t_ns: int) -> None:
        self._count_delivered(len(rec.sender), bool(rec.frame_type), t_ns)

    def _count_delivered(self, n: int, typed: bool, t_ns: int) -> None:
        for bucket in self._targets(t_ns):
            bucket.frames_delivered += n
        if not typed:
            return
        self._latency_sum_ns += self.link.latency_ns
        for frame_type, n in self.link.counts.items():
            self._type_counter(frame_type)["delivered"] += n

    def _on_Dropped(self, rec: r.Dropped, t_ns: int) -> None:
        for bucket in self._targets(t_ns):
            bucket.frames_dropped += len(rec.sender)
        if not rec.frame_type:
            return
        for (_, reason), n in self.link.by_reason.items():
            self._drop_reasons[reason] += n
        for frame_type, n in self.link.counts.items():
            self._type_counter(frame_type)["dropped"] += n

    def _on_SecurityVerdicts(self, rec: r.SecurityVerdicts, t_ns: int) -> None:
        if self._security is None:
            self._security = Counter()
        self._security.update(rec.verdicts)
        self._security_ops.update(signed=rec.signed, verified=rec.verified)

    def _security_summary(self) -> dict[str, Any]:
        """A secured run's verdicts (none in a run without security: its summary is as it
        was): every verdict's count, the copies accepted and rejected, each rejection's."""
        verdicts = self._security
        if verdicts is None:
            return {}
        out: dict[str, Any] = {
            "security_verdicts": {v: verdicts[v] for v in (ACCEPTED, *REJECTIONS)},
            "frames_accepted": verdicts[ACCEPTED],
            "frames_rejected": sum(verdicts[v] for v in REJECTIONS)}
        out |= {f"frames_rejected_{v}": verdicts[v] for v in REJECTIONS}
        out["frames_signed"] = self._security_ops["signed"]
        out["signatures_checked"] = self._security_ops["verified"]
        return out

    def _on_Rejected(self, rec: r.Rejected, t_ns: int) -> None:
        self._rejected[rec.reason] += rec.count

    def _on_AgentLogs(self, rec: r.AgentLogs, t_ns: int) -> None:
        for entry in rec.logs:
            self.detection.add(entry)
            if entry.topic == "failsafe":
                for bucket in self._targets(t_ns):
                    bucket.failsafe_stops += 1
            elif entry.topic == "platoon" and not entry.data.get("merged", False):
                for bucket in self._targets(t_ns):
                    bucket.platoon_sizes.append(int(entry.data["size"]))

    def _on_NotEntered(self, rec: r.NotEntered, t_ns: int) -> None:
        self._not_entered = rec
        assert self.setup is not None
        for is_ev, waited_s in zip((t == "ev" for t in rec.station_type), rec.waited_s,
                                   strict=True):
            # RunSetup.pcu_by_type is keyed by the built-in type ids, "car" and "ev"
            pcu = self.setup.pcu_by_type.get("ev" if is_ev else "car", 1.0)
            for bucket in self._targets(t_ns - s_to_ns(waited_s)):  # when it was due
                bucket.never_entered += 1
                bucket.demand_pcu += pcu
                (bucket.totals_ev if is_ev else bucket.totals_nonev).append(waited_s)

    def _on_Progress(self, rec: r.Progress, t_ns: int) -> None:
        self._wall_s[rec.segment] = rec.wall_s

    def _total_known(self) -> bool:
        """The total delay needs the time loss, the depart delays and who never entered."""
        if self._not_entered is None:
            return False
        return not self._vehicles or (self._has_time_loss and self._has_depart_delay)

    @property
    def complete(self) -> bool:
        """Whether the run's normal end was recorded (not interrupted or aborted, nor its
        log cut off)."""
        return r.RUN_ENDED in self._wall_s

    # -- the summary ------------------------------------------------------------
    def summary(self) -> dict:
        assert self.setup is not None, "no RunSetup record: not a vtl run log"
        setup = self.setup
        # The vehicles go into copies: the records' counters stay as they are, so a second
        # call gives the same summary.
        run, segments_b = copy.deepcopy(self._run), copy.deepcopy(self._buckets)
        for vehicle in self._vehicles.values():
            buckets = [run] + ([segments_b[vehicle.segment]] if vehicle.segment >= 0 else [])
            for bucket in buckets:
                (bucket.waits_ev if vehicle.is_ev else bucket.waits_nonev).append(vehicle.wait_s)
                if vehicle.arrived:
                    (bucket.arrived_waits_ev if vehicle.is_ev
                     else bucket.arrived_waits_nonev).append(vehicle.wait_s)
                if self._has_time_loss:
                    (bucket.losses_ev if vehicle.is_ev else bucket.losses_nonev).append(
                        vehicle.time_loss_s)
                if vehicle.depart_delay_s is not None:
                    (bucket.delays_ev if vehicle.is_ev else bucket.delays_nonev).append(
                        vehicle.depart_delay_s)
                    if self._has_time_loss:
                        (bucket.totals_ev if vehicle.is_ev else bucket.totals_nonev).append(
                            vehicle.time_loss_s + vehicle.depart_delay_s)
        profile_s = sum(setup.segments_s)
        # The time the log covers: all of it for a run that ended, else up to its last step.
        covered_s = self._t_ns / NS_PER_S if not self.complete else float("inf")
        out: dict[str, Any] = {"run_name": setup.run_name, "controller": setup.controller,
                               "seed": setup.seed, "complete": self.complete}
        out |= self._bucket_summary(run, self._t_ns / NS_PER_S, profile_s,
                                    self._wall_s.get(r.RUN_ENDED))
        link_run, link_segments = self.link.figures()
        out |= link_run
        safety_run, safety_segments = self.safety.summary(self._segment_end_ns)
        pet_by_zone = safety_run.pop("pet_by_zone")
        out |= safety_run
        # Throughput is over the profile's window: crossings in the drain do not count.
        in_window_pcu = sum(b.crossed_pcu for b in segments_b)
        lane_hours = setup.inbound_lanes * min(profile_s, covered_s) / 3600.0
        out["throughput_pcu_ln_h"] = in_window_pcu / lane_hours if lane_hours > 0 else None
        previous_wall = 0.0
        segments = []
        start_s = 0.0
        for i, bucket in enumerate(segments_b):
            wall = self._wall_s.get(i)
            seg_wall = None if wall is None else wall - previous_wall
            previous_wall = wall if wall is not None else previous_wall
            duration_s = setup.segments_s[i]
            seen_s = min(duration_s, max(0.0, covered_s - start_s))
            reached = covered_s >= start_s  # its first step is at its start
            start_s += duration_s
            seg = {"segment": i, "pcu_per_lane_h": setup.segments_pcu_per_lane_h[i]}
            half_s = start_s - duration_s / 2  # start_s is this segment's end by now
            part = (self._bucket_summary(bucket, seen_s, seen_s, seg_wall)
                    | {"throughput_2nd_half_pcu_ln_h": _per_lane_h(
                        sum(pcu for t, pcu in bucket.crossed_at if t > half_s),
                        setup.inbound_lanes, min(duration_s / 2, seen_s - duration_s / 2)),
                       "backlog_growth_veh_ln_h": _growth_per_lane_h(
                        bucket.backlog_samples, half_s, start_s, setup.inbound_lanes)}
                    | link_segments[i]
                    | {k: v for k, v in safety_segments[i].items() if k != "segment"})
            if not reached:  # nothing is known of it, not zero
                part = dict.fromkeys(part)
            seg |= part
            segments.append(seg)
        out["segments"] = segments
        out["unfinished"] = out["departed"] - out["arrived"]
        out["waiting_to_enter_at_end"] = self._waiting_to_enter
        out |= self._security_summary()
        if self.detection.on:  # a run without detection has no such keys
            detection = self.detection.summary()
            out["detection_tp_rate"] = detection["tp_rate"]
            out["detection_fp_rate"] = detection["fp_rate"]
            out["detection"] = detection
        out |= self.outcomes.summary()
        out["link"] = self.link.details()
        out["pet_by_zone"] = pet_by_zone
        out["radio"] = {
            "by_type": {k: dict(sorted(v.items())) for k, v in sorted(self._by_type.items())},
            "dropped_by_reason": dict(sorted(self._drop_reasons.items())),
            "rejected": dict(sorted(self._rejected.items())),
            "mean_latency_ms": (self._latency_sum_ns / run.frames_delivered / 1e6
                                if run.frames_delivered else None),
        }
        return out

    def _bucket_summary(
        self, b: _Bucket, sim_time_s: float, window_s: float, wall_s: float | None
    ) -> dict:
        setup = self.setup
        assert setup is not None
        lane_hours = setup.inbound_lanes * window_s / 3600.0
        return {
            "sim_time_s": round(sim_time_s, 9),
            "departed": b.departed,
            "arrived": b.arrived,
            "mean_wait_s_ev": _mean(b.waits_ev),
            "mean_wait_s_nonev": _mean(b.waits_nonev),
            # SUMO's tripinfo (the paper's scripts): of the vehicles that arrived only
            "mean_wait_s_ev_arrived": _mean(b.arrived_waits_ev),
            "mean_wait_s_nonev_arrived": _mean(b.arrived_waits_nonev),
            "mean_time_loss_s_ev": _mean(b.losses_ev),
            "mean_time_loss_s_nonev": _mean(b.losses_nonev),
            "mean_depart_delay_s_ev": _mean(b.delays_ev),
            "mean_depart_delay_s_nonev": _mean(b.delays_nonev),
            "mean_total_delay_s_ev": _mean(b.totals_ev) if self._total_known() else None,
            "mean_total_delay_s_nonev": (_mean(b.totals_nonev) if self._total_known()
                                         else None),
            "never_entered": b.never_entered if self._not_entered is not None else None,
            "evs": len(b.waits_ev),
            "mean_queue_veh": _mean(b.queue_samples),
            "mean_halting_veh": _mean(b.halting_samples),
            "mean_waiting_to_enter_veh": _mean(b.entering_samples),
            "throughput_pcu_ln_h": b.crossed_pcu / lane_hours if lane_hours > 0 else None,
            "demand_pcu_ln_h": (b.demand_pcu / lane_hours if lane_hours > 0
                                and self._not_entered is not None else None),
            "mean_backlog_veh": _mean([n for _, n in b.backlog_samples]),
            "collisions": b.collisions,
            "frames_sent": b.frames_sent,
            "frames_delivered": b.frames_delivered,
            "frames_dropped": b.frames_dropped,
            "wall_s": wall_s,
            "rtf": sim_time_s / wall_s if wall_s else None,
            "failsafe_stops": b.failsafe_stops,
            "platoons_formed": len(b.platoon_sizes),
            "mean_platoon_size": _mean(b.platoon_sizes),
            "max_platoon_size": max(b.platoon_sizes, default=None),
        }
