"""Misbehaviour detection at the ITC: F2MD's plausibility checks on the beacons it received.

Pure logic, fed only with what reached the ITC (docs/design.md §3) and the junction's
map: beacons in, verdicts out. Each check is one function that says whether a beacon is
plausible; `Detector` keeps what the checks need of each sender's past (its recent
beacons) and turns failed checks into verdicts on senders: a sender is flagged when one
of its beacons fails a check, and stays flagged for `flag_hold_s` after the last one that
failed. What the ITC does with a flagged sender is the view's (itc.view, `mode`).

The checks and their defaults follow F2MD (Kamel et al., "F2MD: a framework for
misbehavior detection", LegacyChecks and F2MDParameters; docs/detection.md): F2MD's
vehicles beacon at 1 Hz, ours at 10 Hz, so the consistency checks compare a beacon with
the sender's beacon of about one F2MD beacon interval earlier (`consistency_dt_s`), and
the beacon frequency check's interval is F2MD's share (0.9) of ours.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Annotated, Literal, get_args

import msgspec
import numpy as np

from comms.frames import Beacon
from comms.junction_map import JunctionMap
from comms.quantities import NonNegative, Positive, Probability
from comms.units import s_to_ns

DetectionMode = Literal["off", "record", "ignore", "obstacle"]
CheckName = Literal["range", "off_map", "speed", "position_consistency", "speed_consistency",
                    "position_speed", "position_heading", "beacon_frequency",
                    "sudden_appearance", "overlap"]
CHECKS: tuple[CheckName, ...] = get_args(CheckName)
Degrees = Annotated[float, msgspec.Meta(gt=0.0, le=180.0)]
LOG_TOPIC = "detection"  # the ITC's verdicts on /agents/log
_INTERNAL_WIDTH_M = 3.2  # a path across the junction: SUMO's default lane width
# An honest vehicle brakes at exactly its type's decel (4.5 m/s^2, F2MD's limit too): its
# speeds 1 s apart differ by 4.5 give or take float rounding, which must not fail it.
_ROUNDING_MPS = 1e-6


class DetectionConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Misbehaviour detection at the ITC (docs/detection.md); off by default."""

    # off: no checks; record: checks run and verdicts are recorded, the controller plans as
    # without them; ignore: a flagged sender's frames are not used to plan; obstacle: it is
    # planned for as an ordinary vehicle, never as an EV.
    mode: DetectionMode = "off"
    checks: tuple[CheckName, ...] = CHECKS  # the checks that run
    max_range_m: Positive = 420.0  # F2MD MAX_PLAUSIBLE_RANGE: a claim this far from the RSU
    max_off_road_m: NonNegative = 2.0  # F2MD MAX_DISTANCE_FROM_ROUTE, beyond a lane's edge
    max_speed_mps: Positive = 40.0  # F2MD MAX_PLAUSIBLE_SPEED
    max_accel_mps2: Positive = 3.0  # F2MD MAX_PLAUSIBLE_ACCEL
    max_decel_mps2: Positive = 4.5  # F2MD MAX_PLAUSIBLE_DECEL
    position_speed_tolerance_m: NonNegative = 4.0  # F2MD MAX_MGT_RNG
    max_heading_change_deg: Degrees = 90.0  # F2MD MAX_HEADING_CHANGE
    # The consistency checks compare a beacon with the sender's newest one generated at
    # least this much earlier (F2MD's beacon interval), and not more than max_... earlier
    # (F2MD MAX_TIME_DELTA): an older one says too little.
    consistency_dt_s: Positive = 1.0
    max_consistency_dt_s: Positive = 3.1
    # Two beacons of one sender generated closer than this: too many (F2MD
    # MAX_BEACON_FREQUENCY 0.9 s at 1 Hz: 0.9 of the 0.1 s of agents.beacon_hz 10).
    min_beacon_interval_s: NonNegative = 0.09
    # A sender first heard (or heard again after sudden_appearance_s) this close to the
    # RSU appeared from nowhere (F2MD MAX_SA_RANGE 210 m, MAX_SA_TIME 2.1 s); not checked
    # before the ITC has listened for sudden_appearance_s.
    sudden_appearance_m: NonNegative = 210.0
    sudden_appearance_s: Positive = 2.1
    # Two senders' footprints (length from the beacon, this width) overlap by more than
    # this share of the smaller one (F2MD: 0.5), compared at most overlap_max_dt_s apart
    # (the other's last beacon moved on at its speed to this one's time).
    vehicle_width_m: Positive = 1.8  # SUMO's passenger car
    overlap_share: Probability = 0.5
    overlap_max_dt_s: NonNegative = 0.5
    flag_hold_s: NonNegative = 10.0  # a flagged sender stays flagged this long after a failure

    def __post_init__(self) -> None:
        if self.max_consistency_dt_s < self.consistency_dt_s:
            raise ValueError(f"max_consistency_dt_s ({self.max_consistency_dt_s}) must be >= "
                             f"consistency_dt_s ({self.consistency_dt_s})")
        if len(set(self.checks)) != len(self.checks):
            raise ValueError("checks must not name a check twice")

    @property
    def on(self) -> bool:
        return self.mode != "off"


# -- geometry -------------------------------------------------------------------------
def _direction(heading_deg: float) -> tuple[float, float]:
    """A unit vector (east, north) of a SUMO heading (0 = north, clockwise)."""
    rad = math.radians(heading_deg)
    return math.sin(rad), math.cos(rad)


def _dist(ax: float, ay: float, bx: float, by: float) -> float:
    return math.hypot(ax - bx, ay - by)


def footprint(x_m: float, y_m: float, heading_deg: float, length_m: float,
              width_m: float) -> list[tuple[float, float]]:
    """The rectangle a vehicle covers: its front at (x, y) (SUMO's position), its length
    behind it along its heading; corners counter-clockwise."""
    ex, ey = _direction(heading_deg)
    nx, ny = -ey, ex  # to its left
    h = width_m / 2
    bx, by = x_m - ex * length_m, y_m - ey * length_m
    return [(x_m - nx * h, y_m - ny * h), (x_m + nx * h, y_m + ny * h),
            (bx + nx * h, by + ny * h), (bx - nx * h, by - ny * h)]


Point = tuple[float, float]


def _clip(subject: list[Point], clip: list[Point]) -> list[Point]:
    """Sutherland-Hodgman: the part of convex `subject` inside convex `clip` (either
    orientation)."""
    sign = 1.0 if _signed_area(clip) >= 0 else -1.0
    out = subject
    for a, b in zip(clip, clip[1:] + clip[:1], strict=True):
        out = _clip_edge(out, a, b, sign)
        if not out:
            break
    return out


def _signed_area(poly: list[Point]) -> float:
    return sum(x0 * y1 - x1 * y0
               for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1], strict=True)) / 2


def _clip_edge(poly: list[Point], a: Point, b: Point, sign: float) -> list[Point]:
    """The part of poly on the inner side of the line a -> b."""
    ex, ey = b[0] - a[0], b[1] - a[1]

    def side(p: Point) -> float:
        return sign * (ex * (p[1] - a[1]) - ey * (p[0] - a[0]))

    kept: list[Point] = []
    for i, p in enumerate(poly):
        q = poly[i - 1]
        sp, sq = side(p), side(q)
        if (sp >= 0) != (sq >= 0):  # the edge q -> p crosses the line
            s = sq / (sq - sp)
            kept.append((q[0] + s * (p[0] - q[0]), q[1] + s * (p[1] - q[1])))
        if sp >= 0:
            kept.append(p)
    return kept


def overlap_share(a: list[Point], b: list[Point]) -> float:
    """The area two convex footprints share, as a share of the smaller one's."""
    smaller = min(abs(_signed_area(a)), abs(_signed_area(b)))
    if smaller <= 0:
        return 0.0
    common = _clip(a, b)
    return abs(_signed_area(common)) / smaller if len(common) >= 3 else 0.0


class RoadMap:
    """Where vehicles can be: the centre lines of the junction's lanes and of its paths
    across it, each with its half width, and the box around them (beyond it the map
    cannot tell)."""

    def __init__(self, jmap: JunctionMap) -> None:
        segments: list[tuple[float, float, float, float, float]] = []
        for lane in jmap.lanes:
            segments += _segments(lane.shape, lane.width_m / 2)
        if jmap.lanes:  # without lanes the map knows no roads at all: no box
            for m in jmap.movements:
                segments += _segments(m.shape, _INTERNAL_WIDTH_M / 2)
        self._seg = np.array(segments, dtype=float).reshape(-1, 5)
        if len(self._seg):
            xs = np.concatenate([self._seg[:, 0], self._seg[:, 2]])
            ys = np.concatenate([self._seg[:, 1], self._seg[:, 3]])
            pad = float(self._seg[:, 4].max())
            self.box = (float(xs.min()) - pad, float(ys.min()) - pad,
                        float(xs.max()) + pad, float(ys.max()) + pad)
        else:
            self.box = (math.inf, math.inf, -math.inf, -math.inf)

    def covers(self, x_m: float, y_m: float) -> bool:
        x0, y0, x1, y1 = self.box
        return x0 <= x_m <= x1 and y0 <= y_m <= y1

    def off_road_m(self, x_m: float, y_m: float) -> float:
        """How far outside the nearest lane's edges a point is (0 on a lane)."""
        return float(self.off_road_many(np.array([x_m]), np.array([y_m]))[0])

    def off_road_many(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """off_road_m of many points at once."""
        if not len(self._seg) or not len(x_m):
            return np.zeros(len(x_m))
        ax, ay, bx, by, half = (self._seg[:, i] for i in range(5))
        dx, dy = bx - ax, by - ay
        length2 = np.where(dx * dx + dy * dy > 0, dx * dx + dy * dy, 1.0)
        px, py = x_m[:, None], y_m[:, None]
        s = np.clip(((px - ax) * dx + (py - ay) * dy) / length2, 0.0, 1.0)
        d = np.hypot(ax + s * dx - px, ay + s * dy - py) - half
        return np.maximum(d.min(axis=1), 0.0)


def _segments(shape: Sequence[tuple[float, float]],
              half_m: float) -> list[tuple[float, float, float, float, float]]:
    if len(shape) == 1:
        return [(shape[0][0], shape[0][1], shape[0][0], shape[0][1], half_m)]
    return [(a[0], a[1], b[0], b[1], half_m) for a, b in zip(shape, shape[1:], strict=False)]


# -- the checks: True when the beacon is plausible ------------------------------------
def range_plausible(b: Beacon, rsu_xy: tuple[float, float], cfg: DetectionConfig) -> bool:
    """Its claimed position is within a radio's plausible range of the RSU."""
    return _dist(b.pos_x_m, b.pos_y_m, *rsu_xy) <= cfg.max_range_m


def on_map(b: Beacon, road: RoadMap, cfg: DetectionConfig,
           off_road_m: float | None = None) -> bool:
    """Its claimed position is on a road of the junction's map, or beyond the map
    (`off_road_m`: road.off_road_m of its position, if known already)."""
    if not road.covers(b.pos_x_m, b.pos_y_m):
        return True
    if off_road_m is None:
        off_road_m = road.off_road_m(b.pos_x_m, b.pos_y_m)
    return off_road_m <= cfg.max_off_road_m


def speed_plausible(b: Beacon, cfg: DetectionConfig) -> bool:
    """Its claimed speed is one a vehicle can have."""
    return abs(b.speed_mps) <= cfg.max_speed_mps


def _dt_s(b: Beacon, ref: Beacon) -> float:
    return (b.send_t_ns - ref.send_t_ns) / 1e9


def position_consistent(b: Beacon, ref: Beacon, cfg: DetectionConfig) -> bool:
    """It moved no further since `ref` than the highest plausible speed takes it."""
    moved_m = _dist(b.pos_x_m, b.pos_y_m, ref.pos_x_m, ref.pos_y_m)
    return moved_m <= cfg.max_speed_mps * _dt_s(b, ref)


def speed_consistent(b: Beacon, ref: Beacon, cfg: DetectionConfig) -> bool:
    """Its speed changed since `ref` by no more than plausible acceleration or braking."""
    dv, dt = b.speed_mps - ref.speed_mps, _dt_s(b, ref)
    limit = cfg.max_accel_mps2 * dt if dv >= 0 else cfg.max_decel_mps2 * dt
    return abs(dv) <= limit + _ROUNDING_MPS


def position_speed_consistent(b: Beacon, ref: Beacon, cfg: DetectionConfig) -> bool:
    """The distance it moved since `ref` is what its claimed speeds cover, within the
    tolerance: between the lower speed's distance and the higher's (as straight lines:
    a turn covers a little less)."""
    moved_m = _dist(b.pos_x_m, b.pos_y_m, ref.pos_x_m, ref.pos_y_m)
    dt = _dt_s(b, ref)
    low, high = sorted((abs(b.speed_mps), abs(ref.speed_mps)))
    tol = cfg.position_speed_tolerance_m
    return low * dt - tol <= moved_m <= high * dt + tol


def position_heading_consistent(b: Beacon, ref: Beacon, cfg: DetectionConfig) -> bool:
    """Its heading points no more than the highest plausible change away from the way it
    moved since `ref` (not judged when it hardly moved: below 1 m or 1 m/s, F2MD's)."""
    dx, dy = b.pos_x_m - ref.pos_x_m, b.pos_y_m - ref.pos_y_m
    if math.hypot(dx, dy) < 1.0 or abs(b.speed_mps) < 1.0:
        return True
    moved_deg = math.degrees(math.atan2(dx, dy))
    delta = abs(moved_deg - b.heading_deg) % 360.0
    return min(delta, 360.0 - delta) <= cfg.max_heading_change_deg


def frequency_plausible(b: Beacon, others_t_ns: Sequence[int], cfg: DetectionConfig) -> bool:
    """No other beacon of its sender was generated closer to it than the beacon interval
    allows (`others_t_ns`: their generation times)."""
    least_ns = s_to_ns(cfg.min_beacon_interval_s)
    return all(abs(b.send_t_ns - t) >= least_ns for t in others_t_ns)


def appeared_plausibly(b: Beacon, rsu_xy: tuple[float, float], cfg: DetectionConfig) -> bool:
    """A sender's first beacon: it was not first heard where it should have been heard
    before (inside the sudden-appearance radius)."""
    return _dist(b.pos_x_m, b.pos_y_m, *rsu_xy) >= cfg.sudden_appearance_m


def moved_to(other: Beacon, t_ns: int) -> tuple[float, float]:
    """Where a beacon's sender is at t_ns, had it gone on at its speed and heading."""
    ex, ey = _direction(other.heading_deg)
    dt = (t_ns - other.send_t_ns) / 1e9
    return other.pos_x_m + ex * other.speed_mps * dt, other.pos_y_m + ey * other.speed_mps * dt


def _circles_meet(x1: float, y1: float, h1: float, l1: float, x2: float, y2: float,
                  h2: float, l2: float, width_m: float) -> bool:
    """Whether the circles around two footprints meet (if not, they cannot overlap)."""
    e1, n1 = _direction(h1)
    e2, n2 = _direction(h2)
    c1 = (x1 - e1 * l1 / 2, y1 - n1 * l1 / 2)
    c2 = (x2 - e2 * l2 / 2, y2 - n2 * l2 / 2)
    reach = math.hypot(l1 / 2, width_m / 2) + math.hypot(l2 / 2, width_m / 2)
    return _dist(*c1, *c2) < reach


def overlaps(b: Beacon, other: Beacon, cfg: DetectionConfig) -> bool:
    """The two senders' footprints overlap by more than the allowed share (the other's
    moved on to b's time)."""
    ox, oy = moved_to(other, b.send_t_ns)
    if not _circles_meet(b.pos_x_m, b.pos_y_m, b.heading_deg, b.length_m, ox, oy,
                         other.heading_deg, other.length_m, cfg.vehicle_width_m):
        return False  # the cheap test first: most pairs are far apart
    mine = footprint(b.pos_x_m, b.pos_y_m, b.heading_deg, b.length_m, cfg.vehicle_width_m)
    theirs = footprint(ox, oy, other.heading_deg, other.length_m, cfg.vehicle_width_m)
    return overlap_share(mine, theirs) > cfg.overlap_share


# -- the detector ---------------------------------------------------------------------
@dataclass
class _Sender:
    history: deque[Beacon] = field(default_factory=deque)  # by generation time
    seqs: set[int] = field(default_factory=set)  # the sequence numbers in the history
    beacons: int = 0  # checked
    failed: int = 0  # of those, failed a check


@dataclass
class Verdicts:
    """What one step's checks concluded: events for the record, in order."""

    events: list[dict[str, object]] = field(default_factory=list)


class Detector:
    """Runs the configured checks on each beacon the ITC received and keeps who is
    flagged. Events (for the record, docs/detection.md): `heard` (a sender's first beacon
    checked), `flagged` (with the checks its beacon failed), `cleared` (its hold ran out),
    `lost` (unheard for max_consistency_dt_s; with how many of its beacons were checked
    and failed)."""

    def __init__(self, cfg: DetectionConfig, jmap: JunctionMap) -> None:
        self.cfg = cfg
        self.rsu_xy = (jmap.center_x_m, jmap.center_y_m)
        self.road = RoadMap(jmap)
        self._on = frozenset(cfg.checks)
        self._senders: dict[str, _Sender] = {}
        self._last_heard_ns: dict[str, int] = {}  # every sender ever heard
        self._flagged_until: dict[str, int] = {}
        # Since when it has heard beacons in every step: None after a step without any
        # (its start, a restart, its radio out, an empty junction)
        self._since_ns: int | None = None
        self._hold_ns = s_to_ns(cfg.flag_hold_s)
        self._ref_ns = s_to_ns(cfg.consistency_dt_s)
        self._keep_ns = s_to_ns(cfg.max_consistency_dt_s)
        self._sa_ns = s_to_ns(cfg.sudden_appearance_s)
        self._overlap_ns = s_to_ns(cfg.overlap_max_dt_s)
        self._interval_ns = s_to_ns(cfg.min_beacon_interval_s)

    @property
    def flagged(self) -> frozenset[str]:
        return frozenset(self._flagged_until)

    def check(self, t_ns: int, beacons: Sequence[Beacon]) -> Verdicts:
        """Check the beacons received at t_ns and update the flags. First every check of
        one sender's own claims, then the overlaps, with the senders not flagged by then:
        a flagged sender's claims are no evidence against another (a car driving through
        the place a liar claims to stand is not flagged for it), and the order in which
        beacons arrived changes nothing."""
        if not beacons:
            self._since_ns = None
        elif self._since_ns is None:
            self._since_ns = t_ns
        out = Verdicts()
        checked: list[tuple[Beacon, list[str]]] = []
        off_road = self.road.off_road_many(np.array([b.pos_x_m for b in beacons]),
                                           np.array([b.pos_y_m for b in beacons])) \
            if "off_map" in self._on else np.zeros(len(beacons))
        for b, off_road_m in zip(beacons, off_road.tolist(), strict=True):
            sender = self._senders.get(b.sender_id)
            if sender is None:
                sender = self._senders[b.sender_id] = _Sender()
                out.events.append({"event": "heard", "sender": b.sender_id, "t_ns": t_ns})
            if b.seq in sender.seqs:
                continue  # a copy of one already checked
            checked.append((b, self._failed(t_ns, b, sender, off_road_m)))
            self._last_heard_ns[b.sender_id] = t_ns
            _insert(sender.history, b)
            sender.seqs.add(b.seq)
        trusted = self._senders.keys() - self._flagged_until.keys() - {
            b.sender_id for b, failed in checked if failed}
        near = self._near_pairs([b for b, _ in checked]) if "overlap" in self._on else {}
        for b, failed in checked:
            if any(other.sender_id in trusted and overlaps(b, other, self.cfg)
                   for other in near.get(id(b), ())):
                failed.append("overlap")
            sender = self._senders[b.sender_id]
            sender.beacons += 1
            sender.failed += bool(failed)
            if failed:
                self._flag(t_ns, b.sender_id, failed, out)
        self._expire(t_ns, out)
        return out

    def _near_pairs(self, new: list[Beacon]) -> dict[int, list[Beacon]]:
        """For each new beacon (by id()), the newest beacons of other senders close enough
        in time and space that their footprints might overlap: within their lengths, a
        width and what the other moves meanwhile (a cheap test on all pairs at once, before
        the footprints' on the few)."""
        others = [s.history[-1] for s in self._senders.values() if s.history]
        if not new or len(others) < 2:
            return {}
        ox, oy, ol, ov, ot = (np.array(col, dtype=float) for col in zip(
            *((o.pos_x_m, o.pos_y_m, o.length_m, abs(o.speed_mps), o.send_t_ns)
              for o in others), strict=True))
        bx, by, bl, bt = (np.array(col, dtype=float)[:, None] for col in zip(
            *((b.pos_x_m, b.pos_y_m, b.length_m, b.send_t_ns) for b in new), strict=True))
        dt_s = np.abs(ot - bt) / 1e9
        reach = bl + ol + self.cfg.vehicle_width_m + ov * dt_s
        close = ((np.abs(ox - bx) <= reach) & (np.abs(oy - by) <= reach)
                 & (dt_s <= self.cfg.overlap_max_dt_s))
        out: dict[int, list[Beacon]] = {}
        for i, j in zip(*np.nonzero(close), strict=True):
            b, other = new[i], others[j]
            if other.sender_id != b.sender_id:
                out.setdefault(id(b), []).append(other)
        return out

    def _failed(self, t_ns: int, b: Beacon, sender: _Sender, off_road_m: float) -> list[str]:
        """The checks of its own claims that b failed (all but the overlap)."""
        on, cfg = self._on, self.cfg
        failed = []
        if "range" in on and not range_plausible(b, self.rsu_xy, cfg):
            failed.append("range")
        if "off_map" in on and not on_map(b, self.road, cfg, off_road_m):
            failed.append("off_map")
        if "speed" in on and not speed_plausible(b, cfg):
            failed.append("speed")
        ref = self._reference(sender, b)
        if ref is not None:
            for name, check in (("position_consistency", position_consistent),
                                ("speed_consistency", speed_consistent),
                                ("position_speed", position_speed_consistent),
                                ("position_heading", position_heading_consistent)):
                if name in on and not check(b, ref, cfg):
                    failed.append(name)
        if "beacon_frequency" in on and not frequency_plausible(
                b, self._near_in_time(sender, b), cfg):
            failed.append("beacon_frequency")
        if "sudden_appearance" in on and self._appears(t_ns, b) and not appeared_plausibly(
                b, self.rsu_xy, cfg):
            failed.append("sudden_appearance")
        return failed

    def _near_in_time(self, sender: _Sender, b: Beacon) -> list[int]:
        """The generation times of its sender's beacons within the beacon interval of b's
        (the history is in order of generation time: from its newest back)."""
        out = []
        for h in reversed(sender.history):
            if h.send_t_ns < b.send_t_ns - self._interval_ns:
                break
            out.append(h.send_t_ns)
        return out

    def _reference(self, sender: _Sender, b: Beacon) -> Beacon | None:
        """The sender's newest beacon generated consistency_dt_s or more before b, if it is
        not older than max_consistency_dt_s."""
        for h in reversed(sender.history):
            dt = b.send_t_ns - h.send_t_ns
            if dt >= self._ref_ns:
                return h if dt <= self._keep_ns else None
        return None

    def _appears(self, t_ns: int, b: Beacon) -> bool:
        """Whether b is its sender's first beacon in sudden_appearance_s, after the ITC
        listened that long."""
        if self._since_ns is None:
            return False
        last = self._last_heard_ns.get(b.sender_id)
        return t_ns - self._since_ns >= self._sa_ns and (last is None
                                                         or t_ns - last > self._sa_ns)

    def _flag(self, t_ns: int, vid: str, failed: list[str], out: Verdicts) -> None:
        if vid not in self._flagged_until:
            out.events.append({"event": "flagged", "sender": vid, "t_ns": t_ns,
                               "checks": failed})
        self._flagged_until[vid] = t_ns + self._hold_ns

    def _expire(self, t_ns: int, out: Verdicts) -> None:
        for vid in [v for v, until in self._flagged_until.items() if until < t_ns]:
            del self._flagged_until[vid]
            out.events.append({"event": "cleared", "sender": vid, "t_ns": t_ns})
        for vid in [v for v, s in self._senders.items()
                    if t_ns - self._last_heard_ns.get(v, t_ns) > self._keep_ns]:
            s = self._senders.pop(vid)
            out.events.append({"event": "lost", "sender": vid, "t_ns": t_ns,
                               "beacons": s.beacons, "failed": s.failed})
        for s in self._senders.values():
            while s.history and t_ns - s.history[0].send_t_ns > self._keep_ns:
                s.seqs.discard(s.history.popleft().seq)


def _insert(history: deque[Beacon], b: Beacon) -> None:
    """Into the sender's history, by generation time (a late copy goes in its place)."""
    if not history or history[-1].send_t_ns <= b.send_t_ns:
        history.append(b)
        return
    items = sorted([*history, b], key=lambda h: h.send_t_ns)
    history.clear()
    history.extend(items)
