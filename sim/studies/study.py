"""A study's report: whole-run figures against any swept field, and where each controller
breaks.

A study is a sweep with [[cases]] (sim.studies.sweep): each case has a family (say
"iid loss") and an intensity in it. Its runs table (runs.parquet: one row per run) gives,
per family, each metric against the intensity, one line per controller with the mean
over seeds and its 95 % interval (Student's t), the clean runs (the family's intensity
0, or the case of family "clean") at intensity 0 of every family; and the "where it
breaks" table: per controller and family, the first intensity at which a collision
appears (in any seed), and the first at which the throughput (mean over seeds) falls
below BREAK_THROUGHPUT of the clean runs'. Where the study sweeps a mode (security.mode,
detection.mode), each controller's lines and rows are split by it. A study of attacks
(its runs count what got through: logs.attack_outcomes) adds "What each attack does":
per attack, controller and mode, the delays, throughput, collisions and what its hosts
accepted of the lies, beside the clean runs of the same controller and mode.
`plot_against` draws a metric against any column for any sweep (`vtl report --x FIELD`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from sim.studies.common import ReportError, legend, pyplot, t95

BREAK_THROUGHPUT = 0.9  # below this share of the clean channel's throughput: broken
CLEAN = "clean"
MODE_COLUMNS = ("security.mode", "detection.mode")  # swept modes split a controller's line


@dataclass(frozen=True)
class Metric:
    column: str
    title: str
    unit: str


STUDY_METRICS = (
    Metric("throughput_pcu_ln_h", "Throughput", "pcu/lane/h"),
    Metric("mean_total_delay_s_nonev", "Total delay of non-EVs", "s"),
    Metric("mean_wait_s_ev", "Waiting time of EVs", "s"),
    Metric("collisions", "Collisions", "per run"),
    Metric("failsafe_stops", "Fail-safe stops", "per run"),
    Metric("pdr", "Packet delivery ratio", "share"),
    Metric("latency_p99_ms", "Latency, 99th percentile", "ms"),
    Metric("aoi_p99_ms", "Age of information at the ITC, 99th pct.", "ms"),
    Metric("min_pet_s", "Smallest post-encroachment time", "s"),
    Metric("hard_brakes", "Hard-braking events", "per run"),
)


def mean_ci(values: Sequence[float]) -> tuple[float, float, int]:
    """Mean, the half-width of its 95 % interval (nan with one value), and the count."""
    v = np.asarray([x for x in values if x is not None and not math.isnan(x)], dtype=float)
    n = len(v)
    if n == 0:
        return math.nan, math.nan, 0
    return float(v.mean()), (t95(n) * float(v.std(ddof=1)) / math.sqrt(n) if n >= 2
                             else math.nan), n


def family_table(runs: pd.DataFrame, family: str) -> pd.DataFrame:
    """The runs of one family with the clean runs at intensity 0 (where the family has no
    case of its own at 0)."""
    own = runs[runs["case_family"] == family]
    if (own["case_intensity"] == 0).any():
        return own
    clean = runs[runs["case_family"] == CLEAN].copy()
    clean["case_intensity"] = 0.0
    return pd.concat([clean, own], ignore_index=True)


def plot_against(table: pd.DataFrame, x: str, metric: Metric, path: Path, title: str,
                 lines: str = "controller", xlabel: str | None = None) -> bool:
    """metric against x, a line per value of `lines`, mean and 95 % interval over the rows
    of each (x, line); False when there is nothing to draw."""
    if metric.column not in table.columns or x not in table.columns:
        return False
    plt = pyplot()
    figure, ax = plt.subplots(figsize=(6.0, 4.0))
    drawn = False
    for line, group in table.groupby(lines, dropna=False, sort=True):
        points = []
        for xv, cell in group.groupby(x, dropna=True, sort=True):
            mean, ci, n = mean_ci(cell[metric.column].tolist())
            if n:
                points.append((float(xv), mean, ci))
        if not points:
            continue
        xs, means, cis = (np.array(p) for p in zip(*points, strict=True))
        below = np.minimum(np.nan_to_num(cis), np.maximum(means, 0.0))
        ax.errorbar(xs, means, yerr=[below, np.nan_to_num(cis)], marker="o", capsize=3,
                    label=str(line))
        drawn = True
    if not drawn:
        plt.close(figure)
        return False
    legend(ax)
    ax.set_xlabel(xlabel or x)
    ax.set_ylabel(f"{metric.title} ({metric.unit})")
    ax.set_title(title, fontsize="medium")
    ax.grid(True, alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(figure)
    return True


@dataclass(frozen=True)
class Break:
    controller: str
    family: str
    first_collision: float | None  # the lowest intensity with a collision in any seed
    first_throughput_drop: float | None  # ... with throughput below BREAK_THROUGHPUT x clean
    clean_throughput: float
    worst_min_pet_s: float | None  # the smallest PET over the family's runs
    seeds: tuple[int, ...] = ()  # the seeds of the family's runs of this controller
    failsafe_stops: float | None = None  # the most in one run of the family


def seeds_text(seeds: Sequence[int]) -> str:
    """1, 2, 3 as "1-3"; 1, 3 as "1, 3"."""
    seeds = sorted(seeds)
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(str(s) for s in seeds)


def where_it_breaks(runs: pd.DataFrame) -> list[Break]:
    """Per controller and family (not the clean one): where it breaks, if it does."""
    out = []
    for family in sorted(f for f in runs["case_family"].dropna().unique() if f != CLEAN):
        table = family_table(runs, family)
        for controller, group in table.groupby("controller", sort=True):
            clean = mean_ci(group[group["case_intensity"] == 0][
                "throughput_pcu_ln_h"].tolist())[0]
            first_collision = first_drop = None
            for intensity, cell in group.groupby("case_intensity", sort=True):
                if first_collision is None and (cell["collisions"].fillna(0) > 0).any():
                    first_collision = float(intensity)
                throughput = mean_ci(cell["throughput_pcu_ln_h"].tolist())[0]
                if first_drop is None and throughput < BREAK_THROUGHPUT * clean:
                    first_drop = float(intensity)
            pets = (group["min_pet_s"].dropna().tolist() if "min_pet_s" in group.columns
                    else [])
            stops = (group["failsafe_stops"].dropna().tolist()
                     if "failsafe_stops" in group.columns else [])
            seeds = tuple(sorted(int(x) for x in group["seed"].dropna().unique())) \
                if "seed" in group.columns else ()
            out.append(Break(str(controller), str(family), first_collision, first_drop, clean,
                             min(pets) if pets else None, seeds,
                             float(max(stops)) if stops else None))
    return out


def breaks_markdown(breaks: list[Break]) -> str:
    head = ["family", "controller", "seeds", "throughput clean (pcu/lane/h)",
            "first collisions at", f"throughput < {BREAK_THROUGHPUT:.0%} of clean at",
            "smallest PET (s)", "fail-safe stops (most in a run)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def cell(value: float | None, never: str = "never") -> str:
        return never if value is None else f"{value:g}"

    for b in breaks:
        lines.append("| " + " | ".join([
            b.family, b.controller, seeds_text(b.seeds) or "-", f"{b.clean_throughput:.1f}",
            cell(b.first_collision), cell(b.first_throughput_drop),
            cell(b.worst_min_pet_s, "-"), cell(b.failsafe_stops, "-")]) + " |")
    return "\n".join(lines)


@dataclass(frozen=True)
class AttackColumn:
    column: str
    head: str
    relative: bool = False  # shown with its change against the clean runs'


ATTACK_COLUMNS = (
    AttackColumn("mean_total_delay_s_ev", "EV delay (s)", True),
    AttackColumn("mean_total_delay_s_nonev", "non-EV delay (s)", True),
    AttackColumn("throughput_pcu_ln_h", "throughput (pcu/lane/h)", True),
    AttackColumn("collisions", "collisions"),
    AttackColumn("spoofed_ev_accepted", "spoofed EV claims accepted (ITC)"),
    AttackColumn("replayed_accepted", "replayed frames accepted (ITC)"),
    AttackColumn("forged_rsu_accepted", "forged RSU frames accepted (ITC)"),
    AttackColumn("frames_rejected", "copies refused"),
)
OUTCOME_COLUMNS = ("spoofed_ev_accepted", "replayed_accepted", "forged_rsu_accepted")


def case_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Per case (in the study's order) and controller: the seeds; collisions and
    fail-safe stops summed over the seeds; the smallest post-encroachment time; the mean
    hard brakes, throughput (and its share of the clean runs' on the same seeds), EV wait
    and non-EV total delay."""
    rows = []
    clean = runs[runs["case_family"] == CLEAN]
    for (case, controller), cell in runs.groupby(["case", "controller"], sort=False):
        seeds = sorted(int(x) for x in cell["seed"].dropna().unique())
        base = clean[(clean["controller"] == controller) & clean["seed"].isin(seeds)]
        throughput = _mean_of(cell, "throughput_pcu_ln_h")
        ref = _mean_of(base, "throughput_pcu_ln_h")

        def total(column: str, cell: pd.DataFrame = cell) -> float:
            return float(cell[column].fillna(0).sum()) if column in cell.columns else math.nan

        rows.append({
            "case": case, "controller": controller, "seeds": seeds_text(seeds),
            "collisions": total("collisions"), "failsafe_stops": total("failsafe_stops"),
            "min_pet_s": (float(cell["min_pet_s"].min()) if "min_pet_s" in cell.columns
                          and cell["min_pet_s"].notna().any() else math.nan),
            "hard_brakes": _mean_of(cell, "hard_brakes"),
            "throughput_pcu_ln_h": throughput,
            "of_clean": throughput / ref if ref and not math.isnan(ref) else math.nan,
            "mean_wait_s_ev": _mean_of(cell, "mean_wait_s_ev"),
            "mean_total_delay_s_nonev": _mean_of(cell, "mean_total_delay_s_nonev"),
        })
    return pd.DataFrame(rows)


def cases_markdown(table: pd.DataFrame) -> str:
    head = ["case", "controller", "seeds", "collisions", "fail-safe stops",
            "smallest PET (s)", "hard brakes", "throughput (pcu/lane/h)", "of clean",
            "EV wait (s)", "non-EV total delay (s)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def num(value: float, form: str) -> str:
        return "-" if math.isnan(value) else format(value, form)

    for r in table.itertuples(index=False):
        lines.append("| " + " | ".join([
            str(r.case), str(r.controller), r.seeds, num(r.collisions, ".0f"),
            num(r.failsafe_stops, ".0f"), num(r.min_pet_s, ".3f"), num(r.hard_brakes, ".0f"),
            num(r.throughput_pcu_ln_h, ".1f"), num(r.of_clean, ".0%"),
            num(r.mean_wait_s_ev, ".2f"), num(r.mean_total_delay_s_nonev, ".1f")]) + " |")
    return "\n".join(lines)


def by_mode(runs: pd.DataFrame) -> pd.DataFrame:
    """The runs with each controller named with the modes the study sweeps (a mode that
    does not vary is left out): "vtl-ev (security.mode=signed)"."""
    swept = [c for c in MODE_COLUMNS if c in runs.columns and runs[c].nunique() > 1]
    if not swept:
        return runs
    runs = runs.copy()
    runs["controller"] = runs["controller"].astype(str) + " (" + runs[swept].astype(str).apply(
        lambda row: ", ".join(f"{c}={v}" for c, v in row.items()), axis=1) + ")"
    return runs


def attack_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Per case and controller (with its modes): the mean over seeds of each of
    ATTACK_COLUMNS (and the ITC's share of what was accepted), the seeds, and for the
    delays and throughput the change against the clean runs of that controller."""
    rows = []
    clean = runs[runs["case_family"] == CLEAN]
    for (case, controller), cell in runs.groupby(["case_family", "controller"], sort=False):
        base = clean[clean["controller"] == controller]
        row: dict[str, object] = {"case": case, "controller": controller,
                                  "seeds": int(cell["seed"].nunique())}
        for col in ATTACK_COLUMNS:
            mean = _mean_of(cell, col.column)
            row[col.column] = mean
            if col.column in OUTCOME_COLUMNS:
                row[f"{col.column}_itc"] = _mean_of(cell, f"{col.column}_itc")
            if col.relative:
                ref = _mean_of(base, col.column)
                row[f"{col.column}_change"] = (mean / ref - 1.0 if ref and not math.isnan(ref)
                                               and not math.isnan(mean) else math.nan)
        rows.append(row)
    return pd.DataFrame(rows)


def _mean_of(table: pd.DataFrame, column: str) -> float:
    if column not in table.columns:
        return math.nan
    return mean_ci(table[column].tolist())[0]


def attacks_markdown(table: pd.DataFrame) -> str:
    head = ["attack", "controller", *(c.head for c in ATTACK_COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def number(value: object) -> str:
        v = float(value)  # type: ignore[arg-type]
        return "-" if math.isnan(v) else f"{v:.0f}" if abs(v) >= 100 else f"{v:.3g}"

    for row in table.to_dict("records"):
        cells = [str(row["case"]), str(row["controller"])]
        for col in ATTACK_COLUMNS:
            text = number(row[col.column])
            if col.relative and not math.isnan(row[f"{col.column}_change"]):
                text += f" ({row[f'{col.column}_change']:+.0%})"
            if col.column in OUTCOME_COLUMNS and text != "-":
                text += f" ({number(row[f'{col.column}_itc'])})"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def study_report(runs: pd.DataFrame, out_dir: Path) -> tuple[list[Path], list[str]]:
    """The study's figures (a metric against each family's intensity) and its markdown."""
    if "case_family" not in runs.columns:
        raise ReportError("not a study: the runs have no cases ([[cases]] in the sweep file)")
    runs = by_mode(runs)
    figures = []
    families = sorted(f for f in runs["case_family"].dropna().unique() if f != CLEAN)
    for i, family in enumerate(families):
        table = family_table(runs, family)
        for metric in STUDY_METRICS:
            path = out_dir / f"study_{i}_{metric.column}.png"
            if plot_against(table, "case_intensity", metric, path,
                            f"{metric.title}: {family} (mean, 95 % CI over seeds)",
                            xlabel=family):
                figures.append(path)
    breaks = where_it_breaks(runs)
    text = ["## Where it breaks", "",
            f"Per controller and fault family: the lowest intensity at which a collision "
            f"appears in any seed, and the lowest at which the throughput (mean over seeds) "
            f"falls below {BREAK_THROUGHPUT:.0%} of the clean runs'; the smallest "
            "post-encroachment time over the family's runs and the most fail-safe stops "
            "in one of them (docs/metrics.md); the seeds each controller was run on.", "",
            breaks_markdown(breaks), ""]
    if "case" in runs.columns and not any(c in runs.columns for c in OUTCOME_COLUMNS):
        text += ["## Each case", "",
                 "Per case and controller: collisions and fail-safe stops summed over the "
                 "seeds, the smallest post-encroachment time of any of them, and the means "
                 "over the seeds of the hard brakes, the throughput (with its share of the "
                 "clean runs' on the same seeds), the EVs' wait and the non-EVs' total delay "
                 "(docs/metrics.md).", "",
                 cases_markdown(case_table(runs)), ""]
    if any(c in runs.columns for c in OUTCOME_COLUMNS):
        text += ["## What each attack does", "",
                 "Per attack (docs/attacks.md) and controller: the mean over seeds of each "
                 "figure, the delays and throughput with their change against the clean "
                 "runs of the same controller and mode; of the lies (logs.attack_outcomes), "
                 "the copies the receivers' hosts accepted, in brackets those the ITC "
                 "accepted; `-` where the run had no attacker (the clean runs, a jammer, "
                 "which is a fault) or no EV.", "",
                 attacks_markdown(attack_table(runs)), ""]
    text += [f"![{p.stem}]({p.name})" for p in figures] + [""]
    return figures, text
