"""The report of a sweep: the paper's figures (metric against traffic volume per
controller, 95 % confidence intervals over seeds), the queue over time, and a
markdown report with the table; for a saturation test (a demand stepped up), each
controller's capacity and throughput against demand (sim.studies.capacity).

Input is what `vtl sweep` wrote: results.parquet (or results.csv), one row per run
and volume segment, and each run's run.mcap for the queue over time. A run's
segments of equal volume (the ramp goes up and down again) are averaged first, so
each seed counts once per volume; the interval is Student's t over the seeds.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
import pandas as pd

from comms.units import NS_PER_S
from logs.reader import LogError, RunLog, iter_records
from logs.records import GroundTruth, RunSetup
from sim.config import RunConfig
from sim.pipeline.run import MCAP_FILE
from sim.provenance import UNKNOWN
from sim.studies.common import ReportError, legend, pyplot, t95
from sim.studies.sweep import (
    RESULTS_CSV,
    RESULTS_PARQUET,
    RUNS_CSV,
    RUNS_PARQUET,
    commits_text,
)

__all__ = ["ReportError", "make_report", "t95"]

REPORT_FILE = "report.md"
TABLE_FILE = "table.csv"
QUEUE_FIGURE = "queue_over_time.png"
VOLUME = "pcu_per_lane_h"
QUEUE_SAMPLE_NS = NS_PER_S  # as logs.metrics: the queue is sampled each simulated second
CONFIG_FIELDS = frozenset(f.name for f in msgspec.structs.fields(RunConfig))


@dataclass(frozen=True)
class MetricFigure:
    """One figure of the paper: a metric against traffic volume."""

    column: str
    file: str
    title: str
    unit: str


FIGURES = (
    MetricFigure("mean_wait_s_nonev", "wait_nonev.png", "Mean waiting time of non-EVs", "s"),
    MetricFigure("mean_wait_s_ev", "wait_ev.png", "Mean waiting time of EVs", "s"),
    # The delay in full: a vehicle that slows down for its slot loses time without waiting.
    MetricFigure("mean_time_loss_s_nonev", "time_loss_nonev.png", "Mean time loss of non-EVs",
                 "s"),
    MetricFigure("mean_time_loss_s_ev", "time_loss_ev.png", "Mean time loss of EVs", "s"),
    # Waiting and time loss start at entry: where queues reach the network's edge, part of
    # a controller's delay is spent outside it, waiting to enter.
    MetricFigure("mean_depart_delay_s_nonev", "enter_delay_nonev.png",
                 "Mean delay before entering, non-EVs", "s"),
    MetricFigure("mean_depart_delay_s_ev", "enter_delay_ev.png",
                 "Mean delay before entering, EVs", "s"),
    # Time loss plus the wait to enter, over all the demand, those never let in included.
    MetricFigure("mean_total_delay_s_nonev", "total_delay_nonev.png",
                 "Mean total delay of non-EVs (all demand)", "s"),
    MetricFigure("mean_total_delay_s_ev", "total_delay_ev.png",
                 "Mean total delay of EVs (all demand)", "s"),
    MetricFigure("mean_queue_veh", "queue.png", "Mean queue length", "vehicles"),
    # Of the queue, those standing (< 0.1 m/s): the queue above counts everyone in the zone
    # not yet across the line, moving or not.
    MetricFigure("mean_halting_veh", "halting.png", "Mean halting vehicles in the zone",
                 "vehicles"),
    MetricFigure("throughput_pcu_ln_h", "throughput.png", "Throughput", "pcu/lane/h"),
)
# Table only: how many vehicles got into the network. Every controller gets the same
# demand for a seed, so fewer means vehicles held outside it, whose wait the waiting
# times do not count (docs/metrics.md).
ENTERED = MetricFigure("departed", "", "Vehicles entered", "per segment")
NEVER_ENTERED = MetricFigure("never_entered", "", "Never entered", "per segment")
# Table only: the waiting time as SUMO's tripinfo has it (the paper's scripts read it),
# of the vehicles that arrived only, beside the project's over all the demand.
TRIPINFO_WAITS = (
    MetricFigure("mean_wait_s_nonev_arrived", "", "Mean wait of non-EVs that arrived "
                 "(tripinfo)", "s"),
    MetricFigure("mean_wait_s_ev_arrived", "", "Mean wait of EVs that arrived (tripinfo)",
                 "s"),
)
COLUMNS = (*FIGURES, *TRIPINFO_WAITS, ENTERED, NEVER_ENTERED)


# -- the table ---------------------------------------------------------------------

def load_results(sweep_dir: Path) -> pd.DataFrame:
    parquet, csv = sweep_dir / RESULTS_PARQUET, sweep_dir / RESULTS_CSV
    try:
        if parquet.is_file():
            table = pd.read_parquet(parquet)
        elif csv.is_file():
            table = pd.read_csv(csv)
        else:
            raise ReportError(f"no {RESULTS_PARQUET} or {RESULTS_CSV} in {sweep_dir}: "
                              "give the output directory of a `vtl sweep`")
    except (OSError, ValueError) as exc:
        raise ReportError(f"cannot read the results in {sweep_dir}: {exc}") from None
    missing = {"run_name", "controller", "seed", VOLUME} - set(table.columns)
    if missing:
        raise ReportError(f"results in {sweep_dir} lack the columns {sorted(missing)}")
    if table.empty:
        raise ReportError(f"results in {sweep_dir} have no rows: no run has finished")
    return table


def is_config_column(column: str) -> bool:
    return column.startswith("config.") or column.split(".")[0] in CONFIG_FIELDS


def series_columns(table: pd.DataFrame) -> list[str]:
    """What tells the lines of a figure apart: the controller and any other config field
    that varies across the runs, except the seed (the intervals are over seeds)."""
    varying = [c for c in table.columns if is_config_column(c)
               and c not in ("controller", "seed") and table[c].nunique(dropna=False) > 1]
    return ["controller", *varying]


def series_label(key: tuple, columns: Sequence[str]) -> str:
    if len(columns) == 1:
        return str(key[0])
    return ", ".join([str(key[0]), *(f"{c}={_value_label(v)}" for c, v in zip(
        columns[1:], key[1:], strict=True))])


def _value_label(value: object) -> str:
    """A config value as a legend shows it: 1000 for 1000.0, a list as 400/800/400."""
    if isinstance(value, str) and value.startswith("["):
        text = value
        try:
            value = json.loads(text)
        except ValueError:
            return text
    if isinstance(value, list | tuple):
        return "/".join(_value_label(v) for v in value) if value else "[]"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def aggregate(table: pd.DataFrame) -> pd.DataFrame:
    """Per series and volume: for each figure's metric its mean over seeds, the half-width
    of its 95 % confidence interval and the number of seeds it is over."""
    series = series_columns(table)
    metrics = [f.column for f in COLUMNS if f.column in table.columns]
    per_run = (table.groupby(["run_name", *series, "seed", VOLUME], dropna=False)[metrics]
               .mean().reset_index())
    rows = []
    for key, group in per_run.groupby([*series, VOLUME], dropna=False, sort=True):
        row = dict(zip([*series, VOLUME], key, strict=True))
        for metric in metrics:
            values = group[metric].dropna().to_numpy(dtype=float)
            n = len(values)
            row[f"{metric}_mean"] = values.mean() if n else math.nan
            row[f"{metric}_ci95"] = (t95(n) * values.std(ddof=1) / math.sqrt(n)
                                     if n >= 2 else math.nan)
            row[f"{metric}_n"] = n
        rows.append(row)
    return pd.DataFrame(rows)


# -- figures -----------------------------------------------------------------------

def figure_title(fig: MetricFigure, agg: pd.DataFrame) -> str:
    """The title says what the bars are: no interval where no cell has two seeds."""
    seeds = agg[f"{fig.column}_n"].max() if f"{fig.column}_n" in agg.columns else 0
    return (f"{fig.title} (mean, 95 % CI over seeds)" if seeds >= 2
            else f"{fig.title} (one seed: no interval)")


def plot_metric(agg: pd.DataFrame, series: list[str], fig: MetricFigure, path: Path) -> None:
    plt = pyplot()
    figure, ax = plt.subplots(figsize=(6.0, 4.0))
    drawn = False
    for key, group in agg.groupby(series, dropna=False, sort=True):
        key = key if isinstance(key, tuple) else (key,)
        group = group.sort_values(VOLUME)
        mean = group[f"{fig.column}_mean"].to_numpy(dtype=float)
        if np.isnan(mean).all():
            continue
        ci = np.nan_to_num(group[f"{fig.column}_ci95"].to_numpy(dtype=float))
        # Waits, queues and throughput are never negative: the drawn interval stops at 0
        # (the table keeps the symmetric t interval).
        below = np.minimum(ci, np.nan_to_num(mean))
        ax.errorbar(group[VOLUME], mean, yerr=[below, ci], marker="o", capsize=3,
                    label=series_label(key, series))
        drawn = True
    if not drawn:
        ax.text(0.5, 0.5, "no values (e.g. no EV in these runs)", ha="center",
                va="center", transform=ax.transAxes)
    else:
        legend(ax)
    ax.set_xlabel("traffic volume (pcu/lane/h)")
    ax.set_ylabel(f"{fig.title[:1].lower()}{fig.title[1:]} ({fig.unit})")  # keeps "EV"
    ax.set_title(figure_title(fig, agg))
    ax.grid(True, alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(figure)


@dataclass(frozen=True)
class QueueSeries:
    """The queue of one run each simulated second (as logs.metrics counts it)."""

    t_s: np.ndarray
    queue_veh: np.ndarray
    segments_s: tuple[float, ...]
    segments_pcu_per_lane_h: tuple[float, ...]
    cut_off: bool = False  # the file ends early (its writer died): the series up to there


def queue_series(mcap_path: Path) -> QueueSeries:
    """Recompute the queue from the run's ground truth: vehicles on the approaches within
    the control zone that have not crossed the stop line, each simulated second."""
    log = RunLog(mcap_path)
    setup: RunSetup | None = None
    t_s: list[float] = []
    queue: list[int] = []
    try:
        for _, record, t_ns in iter_records(mcap_path, log,
                                            only={"/run/setup", "/sim/ground_truth"}):
            if isinstance(record, RunSetup):
                setup = record
            elif (isinstance(record, GroundTruth) and setup is not None
                  and t_ns % QUEUE_SAMPLE_NS == 0):
                zone = setup.zone_radius_m
                t_s.append(t_ns / NS_PER_S)
                queue.append(sum(1 for d in record.dist_to_stop_m if 0 <= d <= zone))
    except (LogError, OSError):
        log.truncated = True  # the series up to where it could be read
    if setup is None:
        raise ReportError(f"{mcap_path} holds no /run/setup record: not a vtl run log")
    return QueueSeries(np.array(t_s), np.array(queue, dtype=float), tuple(setup.segments_s),
                       tuple(setup.segments_pcu_per_lane_h), log.truncated)


@dataclass
class QueueFigure:
    """What the queue-over-time figure drew from, and which runs' logs it could not use."""

    drawn: int = 0
    missing: list[str] = field(default_factory=list)  # runs without a run.mcap
    cut_off: list[str] = field(default_factory=list)  # runs whose run.mcap ends early


def plot_queue_over_time(sweep_dir: Path, table: pd.DataFrame, path: Path) -> QueueFigure:
    """Queue against time per series (mean over seeds, 95 % band); the runs it drew."""
    plt = pyplot()
    series = series_columns(table)
    runs = table.drop_duplicates("run_name")
    figure, ax = plt.subplots(figsize=(8.0, 4.0))
    done = QueueFigure()
    ramps: set[tuple[tuple[float, ...], tuple[float, ...]]] = set()  # the runs' segments
    boundaries: QueueSeries | None = None
    for key, group in runs.groupby(series, dropna=False, sort=True):
        key = key if isinstance(key, tuple) else (key,)
        frames = []
        for name in group["run_name"]:
            mcap = sweep_dir / name / MCAP_FILE
            if not mcap.is_file():
                done.missing.append(name)
            else:
                qs = queue_series(mcap)
                if qs.cut_off:
                    done.cut_off.append(name)
                boundaries = boundaries or qs
                ramps.add((qs.segments_s, qs.segments_pcu_per_lane_h))
                frames.append(pd.Series(qs.queue_veh, index=qs.t_s, name=name))
        if not frames:
            continue
        seeds = pd.concat(frames, axis=1)  # one column per seed, aligned on time
        n = seeds.count(axis=1).to_numpy()
        mean = seeds.mean(axis=1).to_numpy()
        half = np.array([t95(int(k)) for k in n]) * seeds.std(axis=1, ddof=1).to_numpy() / (
            np.sqrt(np.maximum(n, 1)))
        (line,) = ax.plot(seeds.index, mean, label=series_label(key, series), linewidth=1.2)
        ax.fill_between(seeds.index, np.maximum(mean - np.nan_to_num(half), 0.0),
                        mean + np.nan_to_num(half),  # a queue is never negative
                        color=line.get_color(), alpha=0.2, linewidth=0)
        done.drawn += len(frames)
    # Runs of other volumes (a sweep over them): their segments, but no one volume each.
    one_volume = len({volumes for _, volumes in ramps}) <= 1
    if len({durations for durations, _ in ramps}) > 1:
        boundaries = None
    if boundaries is not None and one_volume:
        ax.set_xlabel("simulated time (s); volume of each segment (pcu/lane/h) on top")
    else:
        ax.set_xlabel("simulated time (s); the runs' segment volumes differ (see the legend)")
    if done.drawn:
        legend(ax)
    if boundaries is not None:
        start = 0.0
        for duration, volume in zip(boundaries.segments_s, boundaries.segments_pcu_per_lane_h,
                                    strict=True):
            ax.axvline(start, color="grey", linestyle=":", linewidth=0.8)
            if one_volume:
                ax.text(start + duration / 2, 1.0, f"{volume:g}", ha="center", va="bottom",
                        transform=ax.get_xaxis_transform(), fontsize=8, color="grey")
            start += duration
        ax.axvline(start, color="grey", linestyle=":", linewidth=0.8)
    ax.set_ylabel("queue (vehicles)")
    ax.set_title("Queue length over the run (mean over seeds, 95 % band)", pad=14)
    ax.grid(True, alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(figure)
    return done


# -- the markdown report -----------------------------------------------------------

def fmt_cell(mean: float, ci: float, n: int | None = None) -> str:
    """mean ± CI half-width; with n, over that many seeds (fewer than the row's: a metric
    some runs lack, e.g. EV waits in runs without EVs, or time loss in older runs)."""
    if math.isnan(mean):
        return "-"
    cell = f"{mean:.2f}" if math.isnan(ci) else f"{mean:.2f} ± {ci:.2f}"
    return cell if n is None else f"{cell} (n={n})"


def markdown_table(agg: pd.DataFrame, series: list[str]) -> str:
    metrics = [f for f in COLUMNS if f"{f.column}_mean" in agg.columns]
    head = [*series, "pcu/lane/h", "seeds", *(f"{f.title} ({f.unit})" for f in metrics)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, row in agg.iterrows():
        seeds = max(int(row[f"{f.column}_n"]) for f in metrics)
        counts = [int(row[f"{f.column}_n"]) for f in metrics]
        cells = [*(str(row[c]) for c in series), f"{row[VOLUME]:g}", str(seeds),
                 *(fmt_cell(row[f"{f.column}_mean"], row[f"{f.column}_ci95"],
                            n if 0 < n < seeds else None) for f, n in zip(metrics, counts,
                                                                          strict=True))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


@dataclass(frozen=True)
class Report:
    out_dir: Path
    figures: tuple[Path, ...]
    markdown: Path
    table: pd.DataFrame  # the aggregated table the report shows
    queue: QueueFigure | None = None  # None: drawn without the logs (--no-timeseries)
    older: tuple[str, ...] = ()  # runs made before the depart delay (report.older_runs)
    commits: dict[str, int] | None = None  # runs per commit of the code, where several made them


def older_runs(table: pd.DataFrame) -> list[str]:
    """Runs whose results predate the depart delay or the total delay: none of their
    segments has a depart delay, or none says how many never entered."""
    older: set[str] = set()
    for column in ("mean_depart_delay_s_nonev", "never_entered"):
        if column not in table.columns:
            return sorted(table["run_name"].unique())
        known = table.groupby("run_name")[column].apply(lambda values: values.notna().any())
        older |= {name for name, has in known.items() if not has}
    return sorted(older)


def load_runs(sweep_dir: Path) -> pd.DataFrame | None:
    """The sweep's runs table (one row per run), or None when it has none (older)."""
    parquet, csv = sweep_dir / RUNS_PARQUET, sweep_dir / RUNS_CSV
    try:
        if parquet.is_file():
            return pd.read_parquet(parquet)
        if csv.is_file():
            return pd.read_csv(csv)
    except (OSError, ValueError) as exc:
        raise ReportError(f"cannot read the runs table in {sweep_dir}: {exc}") from None
    return None


def _study_sections(sweep_dir: Path, out_dir: Path, x: str | None,
                    figures: list[Path]) -> list[str]:
    """The study's part of report.md (and its figures, added to `figures`)."""
    from sim.studies.study import STUDY_METRICS, plot_against, study_report

    runs = load_runs(sweep_dir)
    if runs is None:
        if x is not None:
            raise ReportError(f"--x needs the runs table ({RUNS_PARQUET}), which sweeps make "
                              "since it was added: run the sweep again (it skips what is done)")
        return []
    text: list[str] = []
    if "case_family" in runs.columns:
        made, lines = study_report(runs, out_dir)
        figures.extend(made)
        text += lines
    if x is not None:
        if x not in runs.columns:
            raise ReportError(f"--x {x}: no such column in the runs table; sweep fields: "
                              + ", ".join(c for c in runs.columns if is_config_column(c)
                                          and runs[c].nunique() > 1))
        text += [f"## Against {x}", ""]
        for metric in STUDY_METRICS:
            path = out_dir / f"against_{metric.column}.png"
            if plot_against(runs, x, metric, path,
                            f"{metric.title} against {x} (mean, 95 % CI over seeds)"):
                figures.append(path)
                text.append(f"![{path.stem}]({path.name})")
        text.append("")
    return text


def _capacity_section(table: pd.DataFrame, series: list[str], out_dir: Path,
                      figures: list[Path]) -> list[str]:
    """A saturation test's capacities and its figure (added to `figures`); nothing for
    other sweeps."""
    from sim.studies.capacity import (
        CAPACITY_FIGURE,
        capacities,
        capacity_markdown,
        is_saturation_test,
        plot_capacity,
    )

    if not is_saturation_test(table):
        return []
    verdicts = capacities(table, series, series_label)
    plot_capacity(verdicts, out_dir / CAPACITY_FIGURE)
    figures.append(out_dir / CAPACITY_FIGURE)
    return capacity_markdown(verdicts)


def make_report(sweep_dir: Path, out_dir: Path | None = None, timeseries: bool = True,
                x: str | None = None) -> Report:
    """Figures, table.csv and report.md of the sweep in `sweep_dir` (into sweep_dir/report);
    a study's (cases) figures against each family's intensity and where it breaks; with
    `x`, every whole-run metric against that field too."""
    table = load_results(sweep_dir)
    out_dir = out_dir if out_dir is not None else sweep_dir / "report"
    out_dir.mkdir(parents=True, exist_ok=True)
    series = series_columns(table)
    agg = aggregate(table)
    figures = []
    for fig in FIGURES:
        if f"{fig.column}_mean" in agg.columns:
            plot_metric(agg, series, fig, out_dir / fig.file)
            figures.append(out_dir / fig.file)
    queue = None
    if timeseries:
        queue = plot_queue_over_time(sweep_dir, table, out_dir / QUEUE_FIGURE)
        figures.append(out_dir / QUEUE_FIGURE)
    agg.to_csv(out_dir / TABLE_FILE, index=False)
    runs = table["run_name"].nunique()
    seeds = sorted(table["seed"].unique().tolist())
    text = [
        f"# Sweep report: {sweep_dir.name}",
        "",
        f"{runs} runs from `{sweep_dir}`; lines: {', '.join(series)}; seeds "
        f"{', '.join(map(str, seeds))}. Each cell is the mean over seeds ± the half-width "
        "of its 95 % confidence interval (Student's t), (n=k) where only k seeds have a "
        "value; a run's segments of equal volume are averaged first. Definitions: "
        "docs/metrics.md. Every controller gets the same "
        "demand for a seed: where fewer vehicles entered, the others were held outside the "
        "network, and their wait is not in the waiting times (the delay before entering "
        "counts the time outside of those that got in).",
        "",
        markdown_table(agg, series),
        "",
    ]
    older = older_runs(table)
    if older:
        text += [f"Made with older metrics (counting vehicles by when they entered, not by "
                 f"their departure time, or without the total delay): "
                 f"{', '.join(older)}. Their segments are not comparable with the others'; "
                 "to compare like with like, delete their directories and run the sweep "
                 "again.", ""]
    commits = code_commits(sweep_dir)
    if commits is not None:
        text += [f"Made by {len(commits)} versions of the code "
                 f"({commits_text(commits)}): where a change between them changed a "
                 "controller's results, its runs are not comparable; the runs table "
                 "(runs.csv, column `vtl_commit`) says which made which.", ""]
    if "profile" in table.columns and (table["profile"] == "smoke").any():
        text += ["Runs of the `smoke` profile are here: its segments of 10 s are shorter "
                 "than a car takes to drive up to the junction, so their figures check a "
                 "set-up works, they are not results.", ""]
    if queue is not None:
        text += [f"The queue over time is recomputed from the ground truth in the run.mcap "
                 f"of {queue.drawn} runs.", ""]
        if queue.missing:
            text += [f"Not in it, without a run.mcap: {', '.join(queue.missing)}.", ""]
        if queue.cut_off:
            text += [f"In it up to where their run.mcap ends (cut off, or unreadable past "
                     f"there): "
                     f"{', '.join(queue.cut_off)}.", ""]
    text += _capacity_section(table, series, out_dir, figures)
    text += [f"![{p.stem}]({p.name})" for p in figures] + [""]
    text += _study_sections(sweep_dir, out_dir, x, figures)
    markdown = out_dir / REPORT_FILE
    markdown.write_text("\n".join(text))
    return Report(out_dir, tuple(figures), markdown, agg, queue, tuple(older), commits)


def code_commits(sweep_dir: Path) -> dict[str, int] | None:
    """Runs per commit of the code that made them (sim.provenance), where more than one
    made the sweep's runs (or some do not say); None where one made them all."""
    runs = load_runs(sweep_dir)
    if runs is None or "vtl_commit" not in runs.columns:
        return None
    counts = runs["vtl_commit"].fillna(UNKNOWN).value_counts()
    return {str(c): int(n) for c, n in counts.items()} if len(counts) > 1 else None
