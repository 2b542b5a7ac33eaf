"""How closely the vehicles keep their reservations: each one's arrival error at the stop
line, its speed there against the one its slot counted on, and how long it really spent in
each conflict zone; from a run's records alone (`vtl replay arrivals`).

The crossings and the zone stays are logs.safety's (the same definitions: a crossing's
time is interpolated between the steps, a stay runs from the front's entry to the rear's
exit). A crossing's error is its time less its own time in the reservation it held then
(the newest delivered and still valid: arrive_t + its place x headway): > 0 late, < 0
early. Grouped by turn (s, l, r) and by place (the platoon's leader or a follower).
This is what a reservation's window can be sized from: what the vehicles can be held to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from comms.units import NS_PER_S
from logs.safety import Crossing, Safety

PERCENTILES = (1, 5, 50, 95, 99)
SPEED_SHORT_SHARE = 0.05  # slower at the line than the slot counted on by more than 5 %
LEADERS, FOLLOWERS, ALL = "leader", "follower", "all"


@dataclass(frozen=True)
class ArrivalGroup:
    """The crossings of one turn and place that held a reservation."""

    turn: str  # "s", "l", "r", or "all"
    place: str  # LEADERS, FOLLOWERS or ALL
    crossings: int
    error_s: dict[str, float]  # "min", "p1", ..., "p99", "max" of the arrival error
    early: int  # before their own time by more than a millisecond
    late_100ms: int  # later than their own time by more than 0.1 s
    speed_short: int  # slower at the line than the slot counted on, by SPEED_SHORT_SHARE
    mean_stay_s: float | None  # mean time in one of its conflict zones (turn only)


def _errors_s(crossings: list[Crossing]) -> np.ndarray:
    return np.array([(c.t_ns - c.own_ns) / NS_PER_S for c in crossings
                     if c.own_ns is not None], dtype=float)


def _group(turn: str, place: str, crossings: list[Crossing],
           stays_s: list[float] | None) -> ArrivalGroup:
    errors = _errors_s(crossings)
    if len(errors):
        stats = {"min": float(errors.min()), **{
            f"p{q}": float(np.percentile(errors, q)) for q in PERCENTILES},
            "max": float(errors.max())}
    else:
        stats = {}
    short = sum(c.min_line_speed_mps is not None
                and c.speed_mps < (1.0 - SPEED_SHORT_SHARE) * c.min_line_speed_mps
                for c in crossings)
    return ArrivalGroup(turn, place, len(errors), stats, int((errors < -1e-3).sum()),
                        int((errors > 0.1).sum()), short,
                        float(np.mean(stays_s)) if stays_s else None)


def arrival_groups(safety: Safety, t0_s: float = 0.0,
                   t1_s: float = math.inf) -> list[ArrivalGroup]:
    """Per turn and place, the crossings in [t0_s, t1_s) that held a reservation."""
    jmap = safety.jmap
    if jmap is None:
        return []
    turn_of = {m.index: m.turn.lower() for m in jmap.movements}
    held = [c for c in safety.crossings if c.own_ns is not None and c.movement is not None
            and t0_s <= c.t_ns / NS_PER_S < t1_s]
    stays: dict[str, list[float]] = {}
    for (movement, _foe), _vid, enter_ns, exit_ns in safety.stays:
        if t0_s <= enter_ns / NS_PER_S < t1_s:
            stays.setdefault(turn_of[movement], []).append((exit_ns - enter_ns) / NS_PER_S)
    out = []
    for turn in (*sorted({turn_of[c.movement] for c in held if c.movement is not None}), ALL):
        of_turn = [c for c in held if turn == ALL or turn_of[c.movement or 0] == turn]
        turn_stays = (stays.get(turn) if turn != ALL
                      else [s for values in stays.values() for s in values])
        out.append(_group(turn, ALL, of_turn, turn_stays))
        for place, keep in ((LEADERS, lambda c: c.place == 0),
                            (FOLLOWERS, lambda c: (c.place or 0) > 0)):
            out.append(_group(turn, place, [c for c in of_turn if keep(c)], None))
    return out


def group_dict(group: ArrivalGroup) -> dict[str, object]:
    return {"turn": group.turn, "place": group.place, "crossings": group.crossings,
            "error_s": {k: round(v, 3) for k, v in group.error_s.items()},
            "early": group.early, "late_100ms": group.late_100ms,
            "speed_short": group.speed_short,
            "mean_stay_s": None if group.mean_stay_s is None else round(group.mean_stay_s, 3)}


def arrivals_table(groups: list[ArrivalGroup]) -> str:
    head = (f"{'turn':>4}  {'place':>8}  {'n':>5}  {'min s':>7}  "
            + "  ".join(f"{'p' + str(q) + ' s':>7}" for q in PERCENTILES)
            + f"  {'max s':>7}  {'early':>5}  {'>0.1s':>5}  {'slow':>4}  {'stay s':>6}")
    lines = [head]
    for g in groups:
        if not g.crossings:
            continue
        e = g.error_s
        lines.append(
            f"{g.turn:>4}  {g.place:>8}  {g.crossings:>5}  {e['min']:>7.3f}  "
            + "  ".join(f"{e[f'p{q}']:>7.3f}" for q in PERCENTILES)
            + f"  {e['max']:>7.3f}  {g.early:>5}  {g.late_100ms:>5}  {g.speed_short:>4}  "
            + (f"{g.mean_stay_s:>6.2f}" if g.mean_stay_s is not None else f"{'-':>6}"))
    return "\n".join(lines)
