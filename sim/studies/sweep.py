"""Sweeps: a grid of runs over configuration fields, run in parallel OS processes.

A sweep file names the sweep, gives base values and a grid (dotted config keys, as
with --set); every combination of the grid is one run. Every combination is
resolved and validated before anything runs. libsumo is a process-wide singleton,
so each run is its own worker process (sim.studies.runs): a crash or a kill is a failed
process, reported with its log, retried once, and never stops the other runs. A run
whose summary.json is present and names it is done and skipped. The summaries are
collected into results.parquet and results.csv: one row per run and volume segment,
the run's config as columns.

Where the worker processes are started is the backend: `local` (threads of this
process, `workers` at a time) or `ray` (one Ray task per run, sim.studies.sweep_ray). Either
way a run is made by `Workers.execute` and the tables are written here.
"""

from __future__ import annotations

import functools
import itertools
import json
import os
import re
import sys
import time
import tomllib
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from sim.config import ConfigError, build_config, flatten, parse_value, set_dotted
from sim.provenance import UNKNOWN, source_commit
from sim.studies.runs import (
    LOG_DIR,
    Backend,
    Outcomes,
    PlannedRun,
    RunOutcome,
    Started,
    SweepError,
    Workers,
    default_workers,
    finished_summary,
    worker_command,
    worker_main,
)

__all__ = ["LOG_DIR", "PlannedRun", "RunOutcome", "SweepError", "Workers", "default_workers",
           "finished_summary", "worker_command", "worker_main"]

RESULTS_PARQUET = "results.parquet"
RESULTS_CSV = "results.csv"
RUNS_PARQUET = "runs.parquet"  # one row per run: the whole run's figures and its config
RUNS_CSV = "runs.csv"
BACKENDS = ("local", "ray")  # where the worker processes run: this machine, or Ray tasks
_SWEEP_KEYS = {"name", "description", "base", "grid", "cases"}
_CASE_KEYS = {"name", "family", "intensity", "set"}
CASE_COLUMNS = ("case", "case_family", "case_intensity")  # of each run's row, with cases
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


# -- the sweep file -------------------------------------------------------------------

def assign(data: dict[str, Any], key: str, value: Any) -> None:
    """Set a dotted key in a nested dict (sim.config.set_dotted, a SweepError if it fails)."""
    try:
        set_dotted(data, key, value)
    except ConfigError as exc:
        raise SweepError(str(exc)) from None


@dataclass(frozen=True)
class Case:
    """One alternative of a study: config values (a fault profile, say) with a name, the
    family of cases it belongs to and its intensity in that family (for a figure against
    intensity and the "where it breaks" table of `vtl report`)."""

    name: str
    values: dict[str, Any]
    family: str = ""
    intensity: float | None = None


@dataclass(frozen=True)
class SweepSpec:
    """A sweep as written: its name, base values, grid axes (dotted keys) and cases."""

    name: str
    base: dict[str, Any]
    grid: dict[str, tuple[Any, ...]]
    source: str = "<sweep>"  # the file it came from, for error messages
    cases: tuple[Case, ...] = ()

    def combinations(self) -> Iterator[tuple[Case | None, dict[str, Any]]]:
        """Every case with every combination of the grid, in the order written."""
        keys = list(self.grid)
        for case in self.cases or (None,):
            for values in itertools.product(*(self.grid[k] for k in keys)):
                yield case, dict(zip(keys, values, strict=True))


def parse_sweep(data: dict[str, Any], source: str, default_name: str) -> SweepSpec:
    unknown = sorted(set(data) - _SWEEP_KEYS)
    if unknown:
        raise SweepError(f"{source}: unknown sweep key {unknown[0]!r}; a sweep has "
                         "name, base (config values) and grid (lists of values)")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not _NAME.match(name):
        raise SweepError(f"{source}: name must be a word of letters, digits, '-', '_' or "
                         f"'.', got {name!r}")
    base = data.get("base", {})
    grid = data.get("grid", {})
    for table, value in (("base", base), ("grid", grid)):
        if not isinstance(value, dict):
            raise SweepError(f"{source}: {table} must be a table of config keys")
    axes: dict[str, tuple[Any, ...]] = {}
    for key, values in flatten(grid):
        if not isinstance(values, list):
            raise SweepError(f"{source}: grid {key} must be a list of values, got {values!r}")
        if not values:
            raise SweepError(f"{source}: grid {key} is an empty list: the sweep has no runs")
        axes[key] = tuple(values)
    if not axes:
        raise SweepError(f"{source}: the grid is empty; give at least one key with a list "
                         "of values, e.g. seed = [1, 2]")
    return SweepSpec(name=name, base=dict(flatten(base)), grid=axes, source=source,
                     cases=_cases(data.get("cases", []), source))


def _cases(data: Any, source: str) -> tuple[Case, ...]:
    """[[cases]] tables: name, family, intensity and `set` (config values)."""
    if not isinstance(data, list) or not all(isinstance(c, dict) for c in data):
        raise SweepError(f"{source}: cases must be [[cases]] tables")
    out, names = [], set()
    for i, case in enumerate(data):
        unknown = sorted(set(case) - _CASE_KEYS)
        if unknown:
            raise SweepError(f"{source}: cases[{i}]: unknown key {unknown[0]!r}; a case has "
                             "name, family, intensity and set (config values)")
        name = case.get("name")
        if not isinstance(name, str) or not name or name in names:
            raise SweepError(f"{source}: cases[{i}] needs a name of its own, got {name!r}")
        names.add(name)
        intensity = case.get("intensity")
        if intensity is not None and not isinstance(intensity, int | float):
            raise SweepError(f"{source}: case {name}: intensity must be a number")
        values = case.get("set", {})
        if not isinstance(values, dict):
            raise SweepError(f"{source}: case {name}: set must be a table of config keys")
        out.append(Case(name, dict(flatten(values)), str(case.get("family", "")),
                        None if intensity is None else float(intensity)))
    return tuple(out)


def load_sweep(path: Path) -> SweepSpec:
    """Read and check a sweep file (its runs are validated by `plan`)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SweepError(f"sweep file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepError(f"sweep file {path} cannot be read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"sweep file {path} is not valid TOML: {exc}") from None
    return parse_sweep(data, str(path), path.stem)


# -- the runs of a sweep ----------------------------------------------------------------

def _describe(point: dict[str, Any]) -> str:
    return ", ".join(f"{k}={json.dumps(v)}" for k, v in point.items())


def plan(spec: SweepSpec) -> list[PlannedRun]:
    """Resolve every combination; the first bad one is a one-line SweepError."""
    runs: list[PlannedRun] = []
    seen: dict[str, dict[str, Any]] = {}
    for case, grid_point in spec.combinations():
        data: dict[str, Any] = {}
        values = case.values if case is not None else {}
        for key, value in itertools.chain(spec.base.items(), values.items(),
                                          grid_point.items()):
            assign(data, key, value)
        point = dict(grid_point)
        if case is not None:
            point |= dict(zip(CASE_COLUMNS, (case.name, case.family, case.intensity),
                              strict=True))
        try:
            cfg = build_config(data)
        except ConfigError as exc:
            raise SweepError(f"{spec.source}: run {_describe(point)}: {exc}") from None
        name = cfg.run_name()
        if name in seen:
            raise SweepError(
                f"{spec.source}: runs {_describe(seen[name])} and {_describe(point)} are the "
                f"same run {name} (the keys that differ do not change the results)")
        seen[name] = point
        runs.append(PlannedRun(cfg, point))
    return runs


def parse_only(texts: Sequence[str], spec: SweepSpec) -> dict[str, tuple[Any, ...]]:
    """`--only KEY=VALUE[,VALUE...]` choices: each key a grid axis of the sweep (or `case`,
    a case's name), each value one of that axis's; a one-line SweepError otherwise."""
    axes: dict[str, tuple[Any, ...]] = dict(spec.grid)
    if spec.cases:
        axes["case"] = tuple(case.name for case in spec.cases)
    chosen: dict[str, tuple[Any, ...]] = {}
    for text in texts:
        key, sep, values_text = text.partition("=")
        key = key.strip()
        if not sep or not key or not values_text.strip():
            raise SweepError(f"--only {text!r}: expected KEY=VALUE[,VALUE...], e.g. "
                             "--only seed=1 or --only controller=vtl-ev,fixed")
        if key not in axes:
            raise SweepError(f"--only {key}: not a grid axis of {spec.source}; its axes are "
                             f"{', '.join(axes)}")
        allowed = axes[key]
        values = []
        # A case's name may hold a comma ("burst 20 %, 1 s"): a whole name is one value.
        items = [values_text] if key == "case" and values_text.strip() in allowed \
            else values_text.split(",")
        for item in items:
            value = item.strip() if key == "case" else parse_value(item.strip())
            match = [a for a in allowed if json.dumps(a) == json.dumps(value)]
            if not match:
                shown = ", ".join(str(a) for a in allowed)
                raise SweepError(f"--only {key}: {item.strip()!r} is not one of its values "
                                 f"({shown})")
            values.append(match[0])
        chosen[key] = tuple(chosen.get(key, ())) + tuple(values)
    return chosen


def select(runs: Sequence[PlannedRun], only: dict[str, tuple[Any, ...]]) -> list[PlannedRun]:
    """The planned runs whose grid point (and case) has one of the chosen values of every
    chosen key: all of them without a choice."""
    def chosen(run: PlannedRun) -> bool:
        return all(any(json.dumps(run.point.get(key)) == json.dumps(v) for v in values)
                   for key, values in only.items())
    return [run for run in runs if chosen(run)]


# -- progress ---------------------------------------------------------------------------

@dataclass
class SweepProgress:
    """What a progress display is told after each finished run."""

    total: int
    done: int = 0
    skipped: int = 0
    failed: int = 0
    workers: int = 1
    started_wall: float = field(default_factory=time.perf_counter)
    run_walls: list[float] = field(default_factory=list)
    # The runs still to make, by name, with their controller; walls of the runs made, by
    # controller: runs of one controller take alike, those of two may differ 10-fold.
    pending: dict[str, str] = field(default_factory=dict)
    walls_by_controller: dict[str, list[float]] = field(default_factory=dict)
    # Of the runs skipped (done before), those made by other code than this: their
    # count per commit (sim.provenance; "unknown" for runs that do not say).
    other_code: dict[str, int] = field(default_factory=dict)

    def made(self, outcome: RunOutcome) -> None:
        """Count a finished run (made, failed or skipped)."""
        self.done += 1
        self.failed += not outcome.ok
        self.skipped += outcome.skipped
        controller = self.pending.pop(outcome.run.name, outcome.run.cfg.controller)
        if outcome.ok and not outcome.skipped:
            self.run_walls.append(outcome.wall_s)
            self.walls_by_controller.setdefault(controller, []).append(outcome.wall_s)

    @property
    def left_s(self) -> float | None:
        """Time left: each run still to make takes the mean wall time of the runs of its
        controller made so far (of all runs made, for a controller not made yet), shared
        among the workers; at least the longest of them."""
        if not self.run_walls:
            return None
        overall = sum(self.run_walls) / len(self.run_walls)
        means = {c: sum(w) / len(w) for c, w in self.walls_by_controller.items()}
        unnamed = max(self.total - self.done - len(self.pending), 0)
        estimates = [means.get(c, overall) for c in self.pending.values()] + [overall] * unnamed
        if not estimates:
            return 0.0
        return max(sum(estimates) / self.workers, max(estimates))


def made_by(summary: dict) -> str:
    """The commit of the code that made a run (sim.provenance), from its summary."""
    versions = summary.get("versions")
    commit = versions.get("vtl_commit") if isinstance(versions, dict) else None
    return commit if isinstance(commit, str) and commit else UNKNOWN


def commits_text(counts: dict[str, int]) -> str:
    """Runs per commit, the most first: `commit 1a2b3c4 x 10, unknown x 2`."""
    return ", ".join(f"{'commit ' + c[:7] + c[40:] if c != UNKNOWN else c} x {k}"
                     for c, k in sorted(counts.items(), key=lambda ck: (-ck[1], ck[0])))


def _fmt_s(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    seconds = round(seconds)
    return f"{seconds // 60}m{seconds % 60:02d}s" if seconds >= 60 else f"{seconds}s"


class ProgressDisplay:
    """A bar rewritten in place on a terminal; one line per finished run otherwise."""

    BAR = 30

    def __init__(self, name: str, stream: Any = None) -> None:
        self.name = name
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def __call__(self, p: SweepProgress, outcome: RunOutcome | None) -> None:
        counts = f"{p.done}/{p.total} runs"
        extra = ", ".join(f"{n} {what}" for n, what in ((p.skipped, "skipped"),
                                                        (p.failed, "failed")) if n)
        if extra:
            counts += f" ({extra})"
        left = f"~{_fmt_s(p.left_s)} left" if p.done < p.total else (
            f"in {_fmt_s(time.perf_counter() - p.started_wall)}")
        if outcome is not None and not outcome.ok:
            self._line(f"sweep {self.name}: run {outcome.run.name} failed after "
                       f"{outcome.attempts} attempts: {outcome.error}")
        if outcome is None and p.other_code:
            n = sum(p.other_code.values())
            self._line(f"sweep {self.name}: warning: {n} of the runs skipped "
                       f"{'was' if n == 1 else 'were'} made by other code than this "
                       f"({commits_text(p.other_code)}); delete a run's directory to make "
                       "it again with this code")
        if self.tty:
            filled = round(self.BAR * p.done / p.total) if p.total else self.BAR
            bar = "#" * filled + "-" * (self.BAR - filled)
            print(f"\r[{bar}] {counts}  {left}\033[K", end="", file=self.stream, flush=True)
        elif outcome is None:
            print(f"sweep {self.name}: {counts}, {p.workers} workers", file=self.stream,
                  flush=True)
        else:
            what = "skipped" if outcome.skipped else ("done" if outcome.ok else "failed")
            took = "" if outcome.skipped else f" in {_fmt_s(outcome.wall_s)}"
            print(f"sweep {self.name}: {counts}  {left}  {what} {outcome.run.name}{took}",
                  file=self.stream, flush=True)

    def _line(self, text: str) -> None:
        print(("\r\033[K" if self.tty else "") + text, file=self.stream, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=self.stream, flush=True)


# -- the sweep --------------------------------------------------------------------------

@dataclass(frozen=True)
class SweepResult:
    out_dir: Path
    outcomes: tuple[RunOutcome, ...]
    results: pd.DataFrame

    @property
    def failed(self) -> tuple[RunOutcome, ...]:
        return tuple(o for o in self.outcomes if not o.ok)


def local_backend(todo: Sequence[PlannedRun], out_dir: Path, command: Sequence[str] | None,
                  workers: int | None, started: Started) -> Outcomes:
    """Each run a worker process of this machine, `workers` (default: its cores) at a time."""
    workers = max(1, workers or default_workers())
    started(workers)
    pool = Workers(command or worker_command(), out_dir)
    executor = ThreadPoolExecutor(max_workers=min(workers, len(todo)) or 1)
    try:
        futures = [executor.submit(pool.execute, run) for run in todo]
        for future in as_completed(futures):
            yield future.result()
    except BaseException:  # an interrupt, here or in the caller (GeneratorExit)
        pool.stop()
        raise
    finally:
        executor.shutdown(wait=True, cancel_futures=True)


def select_backend(name: str, ray_address: str | None = None) -> Backend:
    """The backend called `name`; a SweepError (one line) if it is unknown or not installed."""
    if name == "local":
        if ray_address is not None:
            raise SweepError("--ray-address is for --backend ray")
        return local_backend
    if name == "ray":
        from sim.studies.sweep_ray import ray_backend, require_ray

        require_ray()
        return functools.partial(ray_backend, address=ray_address)
    raise SweepError(f"unknown backend {name!r}; choose one of {', '.join(BACKENDS)}")


def run_sweep(
    spec: SweepSpec,
    out_dir: Path,
    workers: int | None = None,
    progress: Callable[[SweepProgress, RunOutcome | None], None] | None = None,
    command: Sequence[str] | None = None,
    backend: str = "local",
    ray_address: str | None = None,
    only: dict[str, tuple[Any, ...]] | None = None,
) -> SweepResult:
    """Run every planned run not yet done on the backend (of those chosen by `only`, see
    `select`), then collect the results of every finished run of the plan here."""
    make_runs = select_backend(backend, ray_address)
    runs = plan(spec)
    chosen = select(runs, only or {})
    out_dir.mkdir(parents=True, exist_ok=True)
    state = SweepProgress(total=len(chosen), workers=max(1, workers or default_workers()))
    outcomes: list[RunOutcome] = []
    todo: list[PlannedRun] = []
    here = source_commit()
    for run in chosen:
        if (done := finished_summary(out_dir, run)) is not None:
            outcomes.append(RunOutcome(run, True, skipped=True))
            state.made(outcomes[-1])
            if (commit := made_by(done)) != here:
                state.other_code[commit] = state.other_code.get(commit, 0) + 1
        else:
            todo.append(run)
    state.pending = {run.name: run.cfg.controller for run in todo}

    def started(n_workers: int) -> None:
        state.workers = n_workers
        if progress:
            progress(state, None)

    if not todo:
        started(state.workers)
    else:
        with closing(make_runs(todo, out_dir, command, workers, started)) as made:
            for outcome in made:
                outcomes.append(outcome)
                state.made(outcome)
                if progress:
                    progress(state, outcome)
    order = {run.name: i for i, run in enumerate(runs)}
    outcomes.sort(key=lambda o: order[o.run.name])
    results = collect(out_dir, runs)
    write_results(results, out_dir)
    write_run_table(collect(out_dir, runs, per_run=True), out_dir)
    return SweepResult(out_dir, tuple(outcomes), results)


# -- results ----------------------------------------------------------------------------

def _cell(value: Any) -> Any:
    """Config values as table cells: lists and tables as JSON text, scalars as they are."""
    return json.dumps(value) if isinstance(value, list | tuple | dict) else value


def result_rows(run: PlannedRun, summary: dict) -> list[dict[str, Any]]:
    """One row per volume segment: the segment's metrics, then the run's config (and its
    case's name, family and intensity, in a study of cases)."""
    config = {key: _cell(value) for key, value in flatten(run.cfg.to_dict())}
    config |= {key: run.point[key] for key in CASE_COLUMNS if key in run.point}
    rows = []
    for seg in summary["segments"]:
        row: dict[str, Any] = {"run_name": run.name}
        row |= {key: value for key, value in seg.items() if not isinstance(value, dict | list)}
        clash = set(row) & set(config)
        row |= {(f"config.{k}" if k in clash else k): v for k, v in config.items()}
        rows.append(row)
    return rows


def run_row(run: PlannedRun, summary: dict) -> dict[str, Any]:
    """One row of the whole run's figures, then the run's config (and case)."""
    config = {key: _cell(value) for key, value in flatten(run.cfg.to_dict())}
    config |= {key: run.point[key] for key in CASE_COLUMNS if key in run.point}
    row: dict[str, Any] = {"run_name": run.name, "vtl_commit": made_by(summary)}
    row |= {key: value for key, value in summary.items()
            if not isinstance(value, dict | list) and key != "run_name"}
    clash = set(row) & set(config)
    return row | {(f"config.{k}" if k in clash else k): v for k, v in config.items()}


def collect(out_dir: Path, runs: Sequence[PlannedRun], per_run: bool = False) -> pd.DataFrame:
    """The results of the finished runs of the sweep, in plan order: a row per run and
    segment, or (per_run) per run."""
    rows: list[dict[str, Any]] = []
    for run in runs:
        summary = finished_summary(out_dir, run)
        if summary is not None:
            rows.extend([run_row(run, summary)] if per_run else result_rows(run, summary))
    table = pd.DataFrame(rows)
    for column in table.columns:  # a metric that is null in some rows is still a number
        values = table[column]
        if values.dtype == object and all(v is None or _is_number(v) for v in values):
            table[column] = values.astype("float64")
    return table


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _atomic(path: Path, write: Callable[[Path], None]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_results(results: pd.DataFrame, out_dir: Path) -> None:
    """results.parquet and results.csv, each written to a temp file, then renamed."""
    _atomic(out_dir / RESULTS_PARQUET, lambda p: results.to_parquet(p, index=False))
    _atomic(out_dir / RESULTS_CSV, lambda p: results.to_csv(p, index=False))


def write_run_table(runs: pd.DataFrame, out_dir: Path) -> None:
    """runs.parquet and runs.csv: the whole runs' figures, a row each."""
    _atomic(out_dir / RUNS_PARQUET, lambda p: runs.to_parquet(p, index=False))
    _atomic(out_dir / RUNS_CSV, lambda p: runs.to_csv(p, index=False))


