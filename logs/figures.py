"""`vtl replay plot`: a run's pictures as PNG files, from its MCAP log alone.

- time_space_<approach>.png: one time-space diagram per approach (logs.time_space);
- pdr_distance.png: the delivery ratio of frame copies against the sender-receiver
  distance at send time, per frame type, over the number of copies per bin
  (logs.radio_stats);
- latency.png: the latency of delivered copies per frame type, as empirical CDFs.

Drawn with matplotlib's Agg canvas (no display, no pyplot state).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from logs.radio_stats import PdrCurve, RadioStats
from logs.reader import LogError, RunLog, iter_records
from logs.time_space import PAST_LINE_SHOWN_M, TimeSpace, TimeSpaceData

DPI = 120
BAND_HEIGHT_M = 8.0  # the light's bands, all of an approach's movements, around distance 0
# SUMO's link states: G priority green, g green that yields, y yellow, r red, u red-yellow,
# o / O off (blinking / no signal), s stop sign.
LIGHT_COLORS = {"G": "#1a9641", "g": "#a6d96a", "y": "#fdd835", "Y": "#fdd835",
                "r": "#d7191c", "R": "#d7191c", "u": "#fb8c00", "o": "#bdbdbd",
                "O": "#bdbdbd", "s": "#7b1fa2"}
LIGHT_NAMES = {"G": "green", "g": "green, yielding", "y": "yellow", "r": "red",
               "u": "red-yellow", "o": "off (blinking)", "O": "off", "s": "stop sign"}
CAR_COLOR = "#37474f"
EV_COLOR = "#e53935"
SLOT_COLOR = "#1e88e5"


@dataclass(frozen=True)
class Plots:
    files: list[Path]
    log: RunLog
    unplaced_copies: int  # copies with no distance (logs.radio_stats)
    wall_s: float


def plot_log(log_path: Path, out_dir: Path) -> Plots:
    """Read the log once and write every picture into out_dir."""
    start = time.perf_counter()
    log = RunLog(log_path)
    space, radio = TimeSpace(), RadioStats()
    for topic, record, t_ns in iter_records(log_path, log):
        space(topic, record, t_ns)
        radio(topic, record, t_ns)
    if space.setup is None:
        raise LogError(f"{log_path} holds no /run/setup record: not a vtl run log")
    if space.jmap is None:
        raise LogError(f"{log_path} has no /map/junction (a log of format 1, made before the "
                       "junction's map was recorded): make the run again with this vtl to "
                       "plot it")
    out_dir.mkdir(parents=True, exist_ok=True)
    data = space.data()
    files = [draw_time_space(data, approach, out_dir / f"time_space_{approach}.png")
             for approach in data.approaches]
    files.append(draw_pdr(radio.pdr_by_distance(), radio.bin_m, radio.unplaced,
                          out_dir / "pdr_distance.png"))
    files.append(draw_latency(radio.latency_ms(), out_dir / "latency.png"))
    return Plots(files, log, radio.unplaced, time.perf_counter() - start)


def _save(figure: Figure, path: Path) -> Path:
    figure.savefig(path, dpi=DPI, bbox_inches="tight")
    return path


def draw_time_space(data: TimeSpaceData, approach: str, path: Path) -> Path:
    figure = Figure(figsize=(14, 7), layout="constrained")
    ax = figure.add_subplot()
    mine = [t for t in data.trajectories if t.approach == approach]
    cars = [np.column_stack([t.t_s, t.dist_m]) for t in mine if not t.is_ev]
    evs = [np.column_stack([t.t_s, t.dist_m]) for t in mine if t.is_ev]
    ax.add_collection(LineCollection(cars, colors=CAR_COLOR, linewidths=0.7, alpha=0.8))
    ax.add_collection(LineCollection(evs, colors=EV_COLOR, linewidths=2.4, zorder=4))
    handles: list[Line2D | Patch] = [
        Line2D([], [], color=CAR_COLOR, lw=0.9, label=f"car ({len(cars)})"),
        Line2D([], [], color=EV_COLOR, lw=2.4, label=f"EV ({len(evs)})")]
    handles += _draw_bands(ax, data, approach)
    handles += _draw_slots(ax, data, approach)
    stops = [s for s in data.stops if s.approach == approach]
    if stops:
        ax.scatter([s.t_s for s in stops], [s.dist_m for s in stops], marker="X", s=70,
                   color="#ff9800", edgecolors="black", linewidths=0.6, zorder=6)
    handles.append(Line2D([], [], marker="X", ls="", color="#ff9800", markeredgecolor="black",
                          markersize=8, label=f"fail-safe stop ({len(stops)})"))
    top = max((max(t.dist_m) for t in mine if t.dist_m), default=100.0)
    if data.zone_radius_m is not None:
        ax.axhline(data.zone_radius_m, color=SLOT_COLOR, ls="--", lw=1.0)
        handles.append(Line2D([], [], color=SLOT_COLOR, ls="--",
                              label=f"control zone edge ({data.zone_radius_m:g} m)"))
        top = max(top, data.zone_radius_m)
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xlim(0.0, max(data.end_s, 1.0))
    ax.set_ylim(-PAST_LINE_SHOWN_M, top * 1.03)
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("distance to the stop line (m); negative: driven past it")
    ax.set_title(f"Time-space diagram of approach {approach}, controller {data.controller}")
    ax.grid(True, alpha=0.3)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9,
              title="stop line at 0 m")
    return _save(figure, path)


def _draw_bands(ax: Axes, data: TimeSpaceData, approach: str) -> list[Patch]:
    bands = [b for b in data.bands if b.approach == approach]
    if not bands:
        note = "no light recorded" + (" (vtl-ev runs no signal phases)"
                                      if data.controller == "vtl-ev" else "")
        return [Patch(color="white", label=note)]
    movements = sorted({(b.link_index, b.movement) for b in bands})
    row = {m: i for i, m in enumerate(movements)}
    height = BAND_HEIGHT_M / len(movements)
    for b in bands:
        y0 = -BAND_HEIGHT_M / 2 + row[(b.link_index, b.movement)] * height
        ax.broken_barh([(b.start_s, b.end_s - b.start_s)], (y0, height),
                       color=LIGHT_COLORS.get(b.state, "#9e9e9e"), zorder=2, lw=0)
    seen = sorted({b.state for b in bands}, key=lambda s: "GgyYurRoOs".find(s))
    label = f"light, {len(movements)} movements (" + ", ".join(m for _, m in movements) + ")"
    return [Patch(color="white", label=label)] + [
        Patch(color=LIGHT_COLORS.get(s, "#9e9e9e"), label=f"  {s}: {LIGHT_NAMES.get(s, s)}")
        for s in seen]


def _draw_slots(ax: Axes, data: TimeSpaceData, approach: str) -> list[Line2D]:
    slots = [s for s in data.slots if s.approach == approach]
    if not slots:
        return []
    earlier = [s.t_s for s in slots if not s.final]
    final_car = [s.t_s for s in slots if s.final and not s.is_ev]
    final_ev = [s.t_s for s in slots if s.final and s.is_ev]
    ax.scatter(earlier, np.zeros(len(earlier)), marker="|", s=90, color="#90a4ae",
               zorder=3)
    for times, color in ((final_car, SLOT_COLOR), (final_ev, EV_COLOR)):
        ax.scatter(times, np.zeros(len(times)), marker="v", s=40, color=color,
                   edgecolors="black", linewidths=0.5, zorder=5)
    return [Line2D([], [], marker="v", ls="", color=SLOT_COLOR, markeredgecolor="black",
                   label=f"granted slot, final revision ({len(final_car)})"),
            Line2D([], [], marker="v", ls="", color=EV_COLOR, markeredgecolor="black",
                   label=f"EV's granted slot, final ({len(final_ev)})"),
            Line2D([], [], marker="|", ls="", color="#90a4ae", markersize=10,
                   label=f"slot of an earlier revision ({len(earlier)})")]


def draw_pdr(curves: dict[str, PdrCurve], bin_m: float, unplaced: int, path: Path) -> Path:
    figure = Figure(figsize=(11, 8), layout="constrained")
    ratio_ax, count_ax = figure.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    for kind, curve in curves.items():
        centres = curve.bin_start_m + bin_m / 2
        line, = ratio_ax.plot(centres, curve.pdr, marker="o", ms=4,
                              label=f"{kind} ({int(curve.total.sum())} copies)")
        count_ax.stairs(curve.total, np.append(curve.bin_start_m, curve.bin_start_m[-1] + bin_m),
                        color=line.get_color())
    ratio_ax.set_ylim(-0.02, 1.02)
    ratio_ax.set_ylabel("delivery ratio (delivered / all copies)")
    ratio_ax.set_title("Packet delivery ratio against sender-receiver distance at send time")
    ratio_ax.grid(True, alpha=0.3)
    if curves:
        ratio_ax.legend(title="frame type", fontsize=9)
    else:
        ratio_ax.text(0.5, 0.5, "no frame copies recorded", ha="center",
                      transform=ratio_ax.transAxes)
    count_ax.set_yscale("log")
    count_ax.set_ylabel("copies per bin")
    count_ax.set_xlabel(f"distance between sender and receiver when sent (m), {bin_m:g} m bins"
                        + (f"; {unplaced} copies without a known distance" if unplaced else ""))
    count_ax.grid(True, alpha=0.3)
    return _save(figure, path)


def latency_summary(latency_ms: npt.NDArray[np.float64]) -> tuple[float, float, float]:
    """(median, 95th percentile, largest), ms."""
    return (float(np.median(latency_ms)), float(np.percentile(latency_ms, 95)),
            float(latency_ms.max()))


def draw_latency(latencies: dict[str, npt.NDArray[np.float64]], path: Path) -> Path:
    figure = Figure(figsize=(11, 6), layout="constrained")
    ax = figure.add_subplot()
    for kind, values in latencies.items():
        if values.size == 0:
            continue
        ordered = np.sort(values)
        share = np.arange(1, ordered.size + 1) / ordered.size
        median, p95, top = latency_summary(ordered)
        ax.step(np.concatenate([[ordered[0]], ordered]), np.concatenate([[0.0], share]),
                where="post", label=f"{kind}: {ordered.size} copies, median {median:.2f} ms, "
                                    f"95 % {p95:.2f} ms, max {top:.2f} ms")
    ax.set_xlabel("latency: arrival minus send time (ms)")
    ax.set_ylabel("share of delivered copies with at most this latency")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("Latency of delivered frame copies by frame type (empirical CDF)")
    ax.grid(True, alpha=0.3)
    if latencies:
        ax.legend(fontsize=9, loc="lower right")
        ax.margins(x=0.05)
    else:
        ax.text(0.5, 0.5, "no delivered copies recorded", ha="center", transform=ax.transAxes)
    return _save(figure, path)
