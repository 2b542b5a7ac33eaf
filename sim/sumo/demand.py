"""Traffic demand: seeded Poisson arrivals per inbound lane, written as a SUMO routes file.

Arrivals follow SUMO's ``randomTrips.py --binomial`` idea: every simulation step
each inbound lane releases a vehicle with probability ``rate * step_s``, which
for small steps is a Poisson process of that rate. The rate follows the volume
profile. Each vehicle is an EV with probability ``ev_share`` and picks a
movement its departure lane allows, so it never has to change lanes to turn.

Vehicle ids ("v0001", ...) are numbered in departure order for every type alike:
controllers must learn that a vehicle is an EV from the radio, not from its id.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated
from xml.sax.saxutils import quoteattr

import msgspec
import numpy as np

from comms.junction_map import JunctionMap, Movement
from comms.kinematics import VehicleLimits
from comms.quantities import Fraction, NonNegative, Positive
from sim.profiles import VolumeProfile

CAR_TYPE_ID = "car"
EV_TYPE_ID = "ev"
_CLASSES = ("left", "straight", "right")  # column order of the turn-split tables
_TURN_CLASS = {"l": "left", "L": "left", "s": "straight", "r": "right", "R": "right"}
_IPF_ITERATIONS = 200  # plenty: a 4x3 table converges to 1e-12 in a few dozen
_MIN_STEP_S = 0.001  # s, SUMO's smallest step; depart times are written with 1 ms precision


ActionStep = Annotated[float, msgspec.Meta(ge=0.0, le=10.0)]  # s; 0: every step


class VehicleTypeConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Parameters of one autonomous vehicle type (SUMO Krauss car following)."""

    length_m: Positive = 5.0  # m, a typical passenger car (SUMO's default)
    min_gap_m: NonNegative = 2.5  # m, standstill gap to the leader (SUMO's default)
    accel_mps2: Positive = 2.6  # m/s^2, comfortable acceleration (SUMO's passenger default)
    decel_mps2: Positive = 4.5  # m/s^2, comfortable braking (SUMO's passenger default)
    emergency_decel_mps2: float = 9.0  # m/s^2, physical braking limit (SUMO's default)
    max_speed_mps: Positive = 16.67  # m/s, 60 km/h: above the 50 km/h limit, so the limit binds
    speed_factor: Positive = 1.0  # multiplier on the lane limit; 1 = drive exactly at the limit
    tau_s: Positive = 1.0  # s, desired time headway (SUMO's default)
    sigma: Fraction = 0.0  # driver imperfection: none for an autonomous vehicle
    # Spread of the vehicles' speed factors (SUMO speedDev): 0, every vehicle of the type
    # drives the same speed; SUMO draws each vehicle's factor from its seeded generator.
    speed_dev: Fraction = 0.0
    # How often a driver decides (SUMO actionStepLength; a reaction time): 0 = every
    # simulation step, as an automated vehicle does. A multiple of the step when set.
    action_step_s: ActionStep = 0.0
    pcu: Positive = 1.0  # passenger-car units of one vehicle

    def __post_init__(self) -> None:
        if not self.emergency_decel_mps2 >= self.decel_mps2:
            raise ValueError(
                f"emergency_decel_mps2 must be >= decel_mps2 ({self.decel_mps2}), "
                f"got {self.emergency_decel_mps2}"
            )

    def limits(self) -> VehicleLimits:
        """The type's acceleration, braking and top speed, as SUMO drives it."""
        return VehicleLimits(accel_mps2=self.accel_mps2, decel_mps2=self.decel_mps2,
                             max_speed_mps=self.max_speed_mps)


def _default_ev() -> VehicleTypeConfig:
    # 80 km/h headroom so a controller may let an EV go faster than cars; with
    # speed_factor 1 it still keeps the lane limit unless told otherwise.
    return VehicleTypeConfig(max_speed_mps=22.22)


class DemandConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Who arrives and where they go."""

    ev_share: Fraction = 0.01  # fraction of arrivals that are EVs: the paper's 1 %
    turn_left: Fraction = 0.2  # fraction turning left, before renormalising per lane
    turn_straight: Fraction = 0.6  # fraction going straight
    turn_right: Fraction = 0.2  # fraction turning right
    car: VehicleTypeConfig = msgspec.field(default_factory=VehicleTypeConfig)
    ev: VehicleTypeConfig = msgspec.field(default_factory=_default_ev)

    def __post_init__(self) -> None:
        total = self.turn_left + self.turn_straight + self.turn_right
        if abs(total - 1.0) > 1e-9:
            raise ValueError(f"turn_left + turn_straight + turn_right must be 1, got {total!r}")

    @property
    def mean_pcu(self) -> float:
        """Expected pcu of one arrival, to turn pcu/h into vehicles/h."""
        return self.ev_share * self.ev.pcu + (1.0 - self.ev_share) * self.car.pcu


class DemandStats(msgspec.Struct, frozen=True, kw_only=True):
    """What `generate_demand` wrote."""

    vehicles: int  # all vehicles, EVs included
    evs: int
    segment_vehicles: tuple[int, ...]  # departures per profile segment, EVs included
    segment_evs: tuple[int, ...]  # EV departures per profile segment
    turn_counts: dict[str, int]  # vehicles per SUMO link direction ("l", "s", "r", ...)


class _Arrival(msgspec.Struct, frozen=True):
    step: int
    movement: Movement
    is_ev: bool


def _lane_index(lane_id: str) -> int:
    return int(lane_id.rsplit("_", 1)[1])


def _lane_choices(cfg: DemandConfig, jmap: JunctionMap) -> list[tuple[list[Movement], np.ndarray]]:
    """Per inbound lane with any weighted movement: its movements and cumulative probabilities."""
    choices = []
    for approach in jmap.approaches:
        lane_moves = [
            [m for m in jmap.movements if m.from_lane == lane] for lane in approach.lane_ids
        ]
        split = _balanced_turn_split(cfg, lane_moves)
        for moves, class_p in zip(lane_moves, split, strict=True):
            p = np.array([_movement_probability(m, moves, class_p) for m in moves])
            if p.sum() > 0:
                # Only movements that can be drawn, so rounding in the cumsum never picks a 0.
                kept = [m for m, pm in zip(moves, p, strict=True) if pm > 0]
                choices.append((kept, np.cumsum(p[p > 0] / p.sum())))
    return choices


def _turn_classes(moves: list[Movement]) -> set[str]:
    return {_TURN_CLASS[m.turn] for m in moves if m.turn in _TURN_CLASS}


def _balanced_turn_split(cfg: DemandConfig, lane_moves: list[list[Movement]]) -> np.ndarray:
    """Probability of each turn class (left, straight, right) on each lane of one approach.

    Every lane gets the same demand, yet turns are only allowed from some lanes
    (left from the leftmost, right from the rightmost). Renormalising the turn
    shares lane by lane would skew the approach's split (0.2/0.6/0.2 would become
    0.125/0.75/0.125 on two lanes), so the lane-by-class table is balanced by
    iterative proportional fitting: rows (lanes) to equal totals, columns (classes)
    to the configured shares. Where no exact balance exists it ends as close as it
    gets; rows with no allowed class are all zero (that lane gets no demand).
    """
    shares = np.array([cfg.turn_left, cfg.turn_straight, cfg.turn_right], dtype=float)
    allowed = np.array([[c in _turn_classes(moves) for c in _CLASSES] for moves in lane_moves])
    table = allowed * shares[None, :]
    rows = table.sum(axis=1) > 0
    if not rows.any():
        return table
    col_target = shares * table.any(axis=0)
    col_target = col_target / col_target.sum()
    for _ in range(_IPF_ITERATIONS):
        table[rows] /= table[rows].sum(axis=1, keepdims=True) * rows.sum()
        cols = table.sum(axis=0)
        table = np.divide(table * col_target, cols, out=np.zeros_like(table), where=cols > 0)
    table[rows] /= table[rows].sum(axis=1, keepdims=True)
    return table


def _movement_probability(move: Movement, lane_moves: list[Movement], class_p: np.ndarray) -> float:
    """A class's probability on a lane, split equally among its movements (say two target lanes)."""
    turn_class = _TURN_CLASS.get(move.turn)
    if turn_class is None:
        return 0.0  # U-turns and unusual directions get no demand
    same_class = [m for m in lane_moves if _TURN_CLASS.get(m.turn) == turn_class]
    return float(class_p[_CLASSES.index(turn_class)]) / len(same_class)


def _departure_probabilities(
    cfg: DemandConfig, profile: VolumeProfile, step_s: float
) -> np.ndarray:
    """Per step: probability that one lane releases a vehicle in that step."""
    n_steps = int(np.floor(profile.duration_s / step_s + 1e-9))
    t_s = np.arange(n_steps) * step_s
    ends = np.array(profile.segment_ends_s)
    segment = np.minimum(np.searchsorted(ends, t_s, side="right"), len(ends) - 1)
    pcu_per_h = np.array([s.pcu_per_lane_h for s in profile.segments])[segment]
    p = pcu_per_h / 3600.0 / cfg.mean_pcu * step_s
    if p.size and p.max() > 1.0:
        raise ValueError(f"step_s too long: {step_s} s gives a departure probability above 1")
    return p


def _draw_arrivals(
    cfg: DemandConfig,
    profile: VolumeProfile,
    jmap: JunctionMap,
    rng: np.random.Generator,
    step_s: float,
) -> list[_Arrival]:
    """All arrivals in (step, lane) order, from one generator in a fixed draw order."""
    lanes = _lane_choices(cfg, jmap)
    p = _departure_probabilities(cfg, profile, step_s)
    hits = rng.random((p.size, len(lanes))) < p[:, None]
    steps, lane_idx = np.nonzero(hits)  # row-major: by step, then by lane
    is_ev = rng.random(steps.size) < cfg.ev_share
    turn_u = rng.random(steps.size)
    arrivals = []
    for step, lane, ev, u in zip(steps, lane_idx, is_ev, turn_u, strict=True):
        moves, cum = lanes[lane]
        pick = min(int(np.searchsorted(cum, u, side="right")), len(moves) - 1)
        arrivals.append(_Arrival(int(step), moves[pick], bool(ev)))
    return arrivals


def _vtype_xml(type_id: str, vclass: str, vt: VehicleTypeConfig) -> str:
    # speedDev 0 (the default): every vehicle of the type drives the same speed.
    # No bluelight device for the EV: its priority must come from the controllers.
    action = f' actionStepLength="{vt.action_step_s:g}"' if vt.action_step_s > 0 else ""
    return (
        f'    <vType id="{type_id}" vClass="{vclass}" guiShape="{vclass}" '
        f'carFollowModel="Krauss" length="{vt.length_m:g}" minGap="{vt.min_gap_m:g}" '
        f'accel="{vt.accel_mps2:g}" decel="{vt.decel_mps2:g}" '
        f'emergencyDecel="{vt.emergency_decel_mps2:g}" maxSpeed="{vt.max_speed_mps:g}" '
        f'speedFactor="{vt.speed_factor:g}" speedDev="{vt.speed_dev:g}" tau="{vt.tau_s:g}" '
        f'sigma="{vt.sigma:g}"{action}/>'
    )


def _vehicle_xml(vehicle_id: str, arrival: _Arrival, step_s: float) -> str:
    move = arrival.movement
    type_id = EV_TYPE_ID if arrival.is_ev else CAR_TYPE_ID
    edges = quoteattr(f"{move.from_edge} {move.to_edge}")
    return (
        f'    <vehicle id="{vehicle_id}" type="{type_id}" depart="{arrival.step * step_s:.3f}" '
        f'departLane="{_lane_index(move.from_lane)}" departPos="base" departSpeed="max">\n'
        f"        <route edges={edges}/>\n"
        "    </vehicle>"
    )


def _routes_xml(cfg: DemandConfig, arrivals: list[_Arrival], step_s: float) -> str:
    width = max(4, len(str(len(arrivals))))
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<routes>",
        _vtype_xml(CAR_TYPE_ID, "passenger", cfg.car),
        _vtype_xml(EV_TYPE_ID, "emergency", cfg.ev),
    ]
    lines += [_vehicle_xml(f"v{i + 1:0{width}d}", a, step_s) for i, a in enumerate(arrivals)]
    lines.append("</routes>")
    return "\n".join(lines) + "\n"


def _stats(arrivals: list[_Arrival], profile: VolumeProfile, step_s: float) -> DemandStats:
    n_seg = len(profile.segments)
    seg_all, seg_ev = [0] * n_seg, [0] * n_seg
    turns: dict[str, int] = {}
    for a in arrivals:
        seg = profile.segment_index_at(a.step * step_s)
        seg_all[seg] += 1
        seg_ev[seg] += a.is_ev
        turns[a.movement.turn] = turns.get(a.movement.turn, 0) + 1
    return DemandStats(
        vehicles=len(arrivals),
        evs=sum(seg_ev),
        segment_vehicles=tuple(seg_all),
        segment_evs=tuple(seg_ev),
        turn_counts=dict(sorted(turns.items())),
    )


def generate_demand(
    cfg: DemandConfig,
    profile: VolumeProfile,
    jmap: JunctionMap,
    seed: int,
    step_s: float,
    out_path: Path,
) -> DemandStats:
    """Draw the arrivals of one run and write them to the SUMO routes file `out_path`.

    The same arguments give the same file, byte for byte.
    """
    if not step_s >= _MIN_STEP_S:
        raise ValueError(f"step_s must be >= {_MIN_STEP_S}, got {step_s}")
    rng = np.random.Generator(np.random.PCG64(seed))
    arrivals = _draw_arrivals(cfg, profile, jmap, rng, step_s)
    Path(out_path).write_text(_routes_xml(cfg, arrivals, step_s), encoding="utf-8")
    return _stats(arrivals, profile, step_s)
