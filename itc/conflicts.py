"""Where the paths of two conflicting movements meet inside the junction.

For each pair of foe movements (i, j) the zone is the stretch of i's path,
measured from i's stop line, along which i's centre line comes closer than
`width_m` to j's: the conflict area of a crossing, or everything from the merge
point on for a merge. Slots of foes then need to be disjoint only in their zones,
not over the whole junction. When the geometry is missing, the zone is the whole
path: the safe default. Foes whose paths never come that close have no zone and do not
conflict: SUMO calls movements into adjacent lanes of one exit foes (on the generated
junction, a right turn and the straight into the exit's other lane), but 3.2 m apart
all the way, cars that keep to their lanes (agents.junction_lane_change_mode) cannot
touch there.
"""

from __future__ import annotations

import math

from comms.junction_map import JunctionMap, Movement

Zone = tuple[float, float]  # (from, to) in m along the path from the stop line
CONFLICT_WIDTH_M = 2.5  # centre lines closer than this conflict (1.8 m wide cars)
_SAMPLE_M = 0.5  # resolution of the geometric test


def _resample(shape: tuple[tuple[float, float], ...]) -> list[tuple[float, float, float]]:
    """Points every _SAMPLE_M along a polyline, as (s, x, y)."""
    out: list[tuple[float, float, float]] = []
    s0 = 0.0
    for (x1, y1), (x2, y2) in zip(shape, shape[1:], strict=False):
        seg = math.hypot(x2 - x1, y2 - y1)
        n = max(1, math.ceil(seg / _SAMPLE_M))
        for k in range(n):
            f = k / n
            out.append((s0 + f * seg, x1 + f * (x2 - x1), y1 + f * (y2 - y1)))
        s0 += seg
    if shape:
        out.append((s0, shape[-1][0], shape[-1][1]))
    return out


def _zone(a: Movement, b: Movement, width_m: float) -> Zone | None:
    """a's zone for foe b; None when both shapes are known and never come closer than
    width_m (closeness is symmetric: then b has none for a either)."""
    if len(a.shape) < 2 or len(b.shape) < 2:
        return (0.0, a.length_m)
    pa, pb = _resample(a.shape), _resample(b.shape)
    close = [s for s, x, y in pa if any(math.hypot(x - u, y - v) < width_m for _, u, v in pb)]
    if not close:
        return None
    return (max(0.0, min(close)), min(a.length_m, max(close)))


def conflict_zones(jmap: JunctionMap, width_m: float) -> dict[tuple[int, int], Zone]:
    """Zone on movement i's path for each foe j whose path comes close to it; the foe
    pairs missing here do not conflict."""
    zones: dict[tuple[int, int], Zone] = {}
    for m in jmap.movements:
        for j in m.foes:
            zone = _zone(m, jmap.movements[j], width_m)
            if zone is not None:
                zones[(m.index, j)] = zone
    return zones
