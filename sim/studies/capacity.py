"""A saturation test's verdict: the demand each controller serves, and its capacity.

A saturation test is a sweep whose runs step a constant demand up, one volume per segment
(the `capacity` profiles, experiments/capacity.toml). A step is **served** when its
throughput over its second half (`throughput_2nd_half_pcu_ln_h`: the first is the change
from the step before, and the first step's the network filling up) is at least
(1 - SHORTFALL) of the demand the step really made (the pcu due to
depart in it per lane and hour: `demand_pcu_ln_h`, the seed's Poisson draw) and the
backlog (vehicles due that have not crossed the stop line, in the network or waiting to
enter) does not grow over the step's second half by more than GROWTH of that demand
(`backlog_growth_veh_ln_h`, a least-squares slope per lane and hour). A controller's
**capacity** is the highest step volume up to which every step is served, judged on the
means over seeds; per seed the same rule on that seed's steps. Its **saturation flow**
is its highest step throughput (mean over seeds): what it discharges once its queues grow.
Definitions: docs/metrics.md, capacity.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from sim.studies.common import legend, pyplot, t95

SHORTFALL = 0.05  # throughput below (1 - this) x the step's demand: not served
GROWTH = 0.05  # backlog growing over the second half by more than this x demand: not served
VOLUME = "pcu_per_lane_h"
DEMAND = "demand_pcu_ln_h"
GROWTH_COLUMN = "backlog_growth_veh_ln_h"
THROUGHPUT = "throughput_2nd_half_pcu_ln_h"
CAPACITY_FIGURE = "capacity.png"


def is_saturation_test(table: pd.DataFrame) -> bool:
    """Whether every run of the results steps its volume up (two segments at least, each
    higher than the one before) and has the columns the verdict needs."""
    if not {DEMAND, GROWTH_COLUMN, THROUGHPUT, "segment"} <= set(table.columns):
        return False
    for _, run in table.groupby("run_name"):
        volumes = run.sort_values("segment")[VOLUME].to_numpy(dtype=float)
        if len(volumes) < 2 or not (np.diff(volumes) > 0).all():
            return False
    return True


def served(throughput: float, demand: float, growth: float) -> bool:
    """The step's demand served: throughput close to it and a backlog that does not grow.
    Unknown figures (nan) serve nothing."""
    if any(math.isnan(v) for v in (throughput, demand, growth)):
        return False
    return throughput >= (1.0 - SHORTFALL) * demand and growth <= GROWTH * demand


def highest_served(steps: list[tuple[float, bool]]) -> float | None:
    """The highest volume up to which every step (volume, served), in volume order, is
    served; None when the first is not."""
    best = None
    for volume, ok in sorted(steps):
        if not ok:
            break
        best = volume
    return best


@dataclass(frozen=True)
class Step:
    """One step of one series, over its seeds."""

    volume: float  # the step's nominal demand, pcu/lane/h
    seeds: int
    demand: float  # mean realised demand, pcu/lane/h
    throughput: float  # mean, over the step's second half
    throughput_ci95: float  # half-width of its 95 % interval (nan with one seed)
    growth: float  # mean backlog growth over the second half, vehicles/lane/h
    served: bool  # on the means
    collisions: int  # over the seeds
    min_pet_s: float | None  # the smallest over the seeds
    max_ev_wait_s: float | None  # the largest mean EV wait of a seed (None: no EV)


@dataclass(frozen=True)
class Capacity:
    """A series' verdict (a controller, with whatever else varies in the sweep)."""

    label: str
    steps: tuple[Step, ...]
    capacity: float | None  # on the means over seeds; None: not even the first step
    per_seed: dict[int, float | None]
    saturation_flow: float  # the highest step throughput, mean over seeds

    @property
    def at_capacity(self) -> Step | None:
        return next((s for s in self.steps if s.volume == self.capacity), None)


def _mean(values: pd.Series) -> float:
    v = values.dropna().to_numpy(dtype=float)
    return float(v.mean()) if len(v) else math.nan


def _ci(values: pd.Series) -> float:
    v = values.dropna().to_numpy(dtype=float)
    return t95(len(v)) * float(v.std(ddof=1)) / math.sqrt(len(v)) if len(v) >= 2 else math.nan


def series_capacity(label: str, rows: pd.DataFrame) -> Capacity:
    """The verdict over one series' rows (one per run and step)."""
    steps = []
    for volume, cell in rows.groupby(VOLUME, sort=True):
        demand, throughput = _mean(cell[DEMAND]), _mean(cell[THROUGHPUT])
        growth = _mean(cell[GROWTH_COLUMN])
        pets = cell["min_pet_s"].dropna() if "min_pet_s" in cell.columns else pd.Series([])
        evs = (cell["mean_wait_s_ev"].dropna() if "mean_wait_s_ev" in cell.columns
               else pd.Series([]))
        steps.append(Step(
            float(volume), int(cell["seed"].nunique()), demand, throughput,
            _ci(cell[THROUGHPUT]), growth, served(throughput, demand, growth),
            int(cell["collisions"].fillna(0).sum()) if "collisions" in cell.columns else 0,
            float(pets.min()) if len(pets) else None, float(evs.max()) if len(evs) else None))
    per_seed = {}
    for seed, run in rows.groupby("seed", sort=True):
        per_seed[int(seed)] = highest_served([
            (float(r[VOLUME]), served(float(r[THROUGHPUT]), float(r[DEMAND]),
                                      float(r[GROWTH_COLUMN])))
            for _, r in run.fillna(math.nan).iterrows()])
    flows = [s.throughput for s in steps if not math.isnan(s.throughput)]
    return Capacity(label, tuple(steps), highest_served([(s.volume, s.served) for s in steps]),
                    per_seed, max(flows) if flows else math.nan)


def capacities(table: pd.DataFrame, series: list[str],
               label: Callable[[tuple, list[str]], str]) -> list[Capacity]:
    """Every series' verdict; `label(key, series)` names a series."""
    out = []
    for key, rows in table.groupby(series, dropna=False, sort=True):
        key = key if isinstance(key, tuple) else (key,)
        out.append(series_capacity(label(key, series), rows))
    return out


def _volume(value: float | None) -> str:
    return "below the first step" if value is None else f"{value:g}"


def capacity_markdown(verdicts: list[Capacity]) -> list[str]:
    """The report's section: each series' capacity, then its steps."""
    text = ["## Capacity (saturation test)", "",
            f"A step is served when its throughput over its second half is at least "
            f"{1 - SHORTFALL:.0%} of the "
            f"demand it really made and the backlog (vehicles due that have not crossed the "
            f"stop line) grows over its second half by at most {GROWTH:.0%} of that demand, "
            "on the means over seeds; the capacity is the highest step up to which every "
            "step is served, the saturation flow the highest step throughput "
            "(docs/metrics.md, capacity).", "",
            "| series | capacity (pcu/lane/h) | per seed | saturation flow (pcu/lane/h) | "
            "collisions | smallest PET (s) | EV wait at capacity, worst seed (s) |",
            "|---|---|---|---|---|---|---|"]
    for v in verdicts:
        pets = [s.min_pet_s for s in v.steps if s.min_pet_s is not None]
        at = v.at_capacity
        ev = "-" if at is None or at.max_ev_wait_s is None else f"{at.max_ev_wait_s:.2f}"
        seeds = ", ".join(f"{seed}: {_volume(c)}" for seed, c in v.per_seed.items())
        pet = f"{min(pets):.2f}" if pets else "-"
        text.append(f"| {v.label} | {_volume(v.capacity)} | {seeds} | "
                    f"{v.saturation_flow:.1f} | {sum(s.collisions for s in v.steps)} | "
                    f"{pet} | {ev} |")
    text += ["", "| series | step (pcu/lane/h) | seeds | demand | throughput, 2nd half | "
             "backlog growth (veh/lane/h) | served | collisions | smallest PET (s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for v in verdicts:
        for s in v.steps:
            through = (f"{s.throughput:.1f}" if math.isnan(s.throughput_ci95)
                       else f"{s.throughput:.1f} ± {s.throughput_ci95:.1f}")
            pet = "-" if s.min_pet_s is None else f"{s.min_pet_s:.2f}"
            text.append(f"| {v.label} | {s.volume:g} | {s.seeds} | {s.demand:.1f} | "
                        f"{through} | {s.growth:.1f} | {'yes' if s.served else 'no'} | "
                        f"{s.collisions} | {pet} |")
    return [*text, ""]


def plot_capacity(verdicts: list[Capacity], path: Path) -> None:
    """Throughput against the steps' realised demand per series (means over seeds, the
    throughput's 95 % interval), with the diagonal (all the demand served) and each
    series' capacity step marked."""
    plt = pyplot()
    figure, ax = plt.subplots(figsize=(6.0, 4.5))
    top = 0.0
    for v in verdicts:
        xs = np.array([s.demand for s in v.steps])
        ys = np.array([s.throughput for s in v.steps])
        ci = np.nan_to_num(np.array([s.throughput_ci95 for s in v.steps]))
        (line, *_) = ax.errorbar(xs, ys, yerr=[np.minimum(ci, np.nan_to_num(ys)), ci],
                                 marker="o", capsize=3, label=f"{v.label} "
                                 f"(capacity {_volume(v.capacity)})")
        at = v.at_capacity
        if at is not None:
            ax.axvline(at.demand, color=line.get_color(), linestyle=":", linewidth=0.9)
        top = max(top, float(np.nanmax(xs)), float(np.nanmax(ys + ci)))
    ax.plot([0, top], [0, top], color="grey", linewidth=0.8, linestyle="--",
            label="throughput = demand")
    legend(ax)
    ax.set_xlabel("demand of the step, as drawn (pcu/lane/h)")
    ax.set_ylabel("throughput over the step's second half (pcu/lane/h)")
    ax.set_title("Saturation test: throughput against demand (mean, 95 % CI over seeds)",
                 fontsize="medium")
    ax.set_xlim(0, top * 1.05)
    ax.set_ylim(0, top * 1.05)
    ax.grid(True, alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(figure)
