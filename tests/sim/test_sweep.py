"""Sweeps: the sweep file, planning and validation, results tables, parallel runs."""

from __future__ import annotations

import io
import json
import re
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import pandas as pd
import pytest

from sim.cli import main
from sim.config import resolve_config
from sim.studies.sweep import (
    LOG_DIR,
    RESULTS_CSV,
    RESULTS_PARQUET,
    PlannedRun,
    ProgressDisplay,
    RunOutcome,
    SweepError,
    SweepProgress,
    SweepResult,
    load_sweep,
    parse_only,
    parse_sweep,
    plan,
    result_rows,
    run_sweep,
    select,
    write_results,
)

MINI = """\
name = "mini"
[base]
profile = "smoke"
drain_s = 0
[grid]
controller = ["fixed", "vtl-ev"]
seed = [1, 2]
"""
SMOKE_VOLUMES = [400.0, 800.0, 1600.0, 800.0, 400.0]


def write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


# -- the sweep file and its plan ------------------------------------------------------

def test_plan_is_every_combination_named_by_its_resolved_config(tmp_path: Path) -> None:
    spec = load_sweep(write(tmp_path, MINI))
    runs = plan(spec)
    assert spec.name == "mini"
    assert [(r.cfg.controller, r.cfg.seed) for r in runs] == [
        ("fixed", 1), ("fixed", 2), ("vtl-ev", 1), ("vtl-ev", 2)]
    expected = resolve_config(sets=["profile=smoke", "drain_s=0", "controller=vtl-ev", "seed=2"])
    assert runs[3].name == expected.run_name()
    assert runs[3].point == {"controller": "vtl-ev", "seed": 2}


def test_dotted_keys_and_tables_are_the_same_key(tmp_path: Path) -> None:
    spec = load_sweep(write(tmp_path, """\
        [base]
        channel.latency_ms = 5.0
        [base.itc.fixed]
        green_s = 20.0
        [grid]
        "channel.loss" = [0.0, 0.1]
        [grid.channel.frames.EvRequest]
        loss = [0.5]
        """))
    assert spec.name == "sweep"  # the file's stem when the file names none
    runs = plan(spec)
    assert [r.cfg.channel.loss for r in runs] == [0.0, 0.1]
    assert all(r.cfg.channel.latency_ms == 5.0 for r in runs)
    assert all(r.cfg.itc.fixed.green_s == 20.0 for r in runs)
    assert all(r.cfg.channel.frames["EvRequest"].loss == 0.5 for r in runs)


def test_grid_value_overrides_the_base(tmp_path: Path) -> None:
    runs = plan(load_sweep(write(tmp_path, "[base]\nseed = 9\n[grid]\nseed = [1, 2]\n")))
    assert [r.cfg.seed for r in runs] == [1, 2]


@pytest.mark.parametrize(("text", "mentions"), [
    ("[grid]\n", ["grid is empty"]),
    ("name = 'x'\n", ["grid is empty"]),
    ("[grid]\nseed = []\n", ["seed", "empty"]),
    ("[grid]\nseed = 3\n", ["seed", "list"]),
    ("[grid]\nchannel.los = [0.1]\n", ["channel.los"]),
    ("[grid]\nseed = [1, 'two']\n", ["seed", "two"]),
    ("[grid]\ncontroller = ['fixed', 'nope']\n", ["nope", "fixed"]),
    ("[base]\nnope = 1\n[grid]\nseed = [1]\n", ["nope"]),
    ("[base]\nchannel.loss = 1.5\n[grid]\nseed = [1]\n", ["channel.loss", "1.5"]),
    ("[grid]\nseed = [1]\n[extra]\nx = 1\n", ["extra"]),
    ("name = 'a b'\n[grid]\nseed = [1]\n", ["name"]),
    ("base = 3\n[grid]\nseed = [1]\n", ["base"]),
    ("[grid]\nvehicle_hosts = [1, 2]\n", ["same run"]),
    ("seed = = 1\n", ["not valid TOML"]),
])
def test_bad_sweep_file_is_one_sweep_error(tmp_path: Path, text: str,
                                           mentions: list[str]) -> None:
    path = write(tmp_path, text)
    with pytest.raises(SweepError) as info:
        plan(load_sweep(path))
    message = str(info.value)
    assert "\n" not in message
    for word in mentions:
        assert word in message, message


def test_missing_and_unreadable_files_are_named(tmp_path: Path) -> None:
    with pytest.raises(SweepError, match="not found.*missing.toml"):
        load_sweep(tmp_path / "missing.toml")
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(SweepError, match="binary.toml"):
        load_sweep(binary)
    with pytest.raises(SweepError, match="cannot be read"):
        load_sweep(tmp_path)  # a directory


@pytest.mark.parametrize("text", [
    "[grid]\nseed = []\n",
    "[grid]\ncontroller = ['fixed', 'nope']\n",
    "[base]\nchannel.los = 0.1\n[grid]\nseed = [1, 2]\n",
])
def test_cli_bad_sweep_is_one_line_and_runs_nothing(
        capsys: pytest.CaptureFixture[str], tmp_path: Path, text: str) -> None:
    out = tmp_path / "out"
    code = main(["sweep", str(write(tmp_path, text)), "--out", str(out), "-q"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("vtl: error:") and "Traceback" not in err
    assert not out.exists()


def test_cli_workers_must_be_positive(capsys: pytest.CaptureFixture[str],
                                      tmp_path: Path) -> None:
    with pytest.raises(SystemExit):
        main(["sweep", str(write(tmp_path, MINI)), "--workers", "0"])
    assert "at least 1" in capsys.readouterr().err


def test_cli_list_prints_the_runs_without_running(capsys: pytest.CaptureFixture[str],
                                                  tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["sweep", str(write(tmp_path, MINI)), "--out", str(out), "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 4
    assert all(line.startswith("todo  ") for line in lines)
    assert not out.exists()


def test_only_chooses_runs_by_grid_values_and_case_names(tmp_path: Path) -> None:
    spec = load_sweep(write(tmp_path, MINI))
    runs = plan(spec)
    points = [(r.cfg.controller, r.cfg.seed) for r in select(runs, parse_only(["seed=2"], spec))]
    assert points == [("fixed", 2), ("vtl-ev", 2)]
    only = parse_only(["controller=vtl-ev,fixed", "seed=1"], spec)
    assert [(r.cfg.controller, r.cfg.seed) for r in select(runs, only)] == [
        ("fixed", 1), ("vtl-ev", 1)]
    assert select(runs, parse_only(["seed=1", "seed=2"], spec)) == runs
    assert select(runs, {}) == runs
    study = parse_sweep({"grid": {"seed": [1]}, "cases": [
        {"name": "clean"}, {"name": "iid 10 %", "set": {"channel.loss": 0.1}},
        {"name": "loss 20 %, seen", "set": {"channel.loss": 0.2}}]}, "s", "s")
    chosen = select(plan(study), parse_only(["case=iid 10 %"], study))
    assert [r.cfg.channel.loss for r in chosen] == [0.1]
    chosen = select(plan(study), parse_only(["case=loss 20 %, seen"], study))  # one name
    assert [r.cfg.channel.loss for r in chosen] == [0.2]
    chosen = select(plan(study), parse_only(["case=clean,iid 10 %"], study))
    assert [r.cfg.channel.loss for r in chosen] == [0.0, 0.1]


@pytest.mark.parametrize(("text", "says"), [
    ("seed", "expected KEY=VALUE"),
    ("seed=", "expected KEY=VALUE"),
    ("sed=1", "not a grid axis of"),
    ("seed=3", "'3' is not one of its values (1, 2)"),
    ("controller=vtl-pic", "is not one of its values (fixed, vtl-ev)"),
    ("case=clean", "not a grid axis"),  # a sweep without cases has no case axis
])
def test_only_with_a_bad_choice_is_one_line(capsys: pytest.CaptureFixture[str],
                                            tmp_path: Path, text: str, says: str) -> None:
    spec = load_sweep(write(tmp_path, MINI))
    with pytest.raises(SweepError, match=re.escape(says)):
        parse_only([text], spec)
    out = tmp_path / "out"
    assert main(["sweep", str(tmp_path / "sweep.toml"), "--out", str(out), "--only", text,
                 "-q"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and says in err, err
    assert not out.exists()


def test_cli_list_with_only_prints_the_chosen_runs(capsys: pytest.CaptureFixture[str],
                                                    tmp_path: Path) -> None:
    sweep_file = write(tmp_path, MINI)
    assert main(["sweep", str(sweep_file), "--list", "--only", "controller=vtl-ev"]) == 0
    names = [line.split()[1] for line in capsys.readouterr().out.splitlines()]
    assert names == [r.name for r in plan(load_sweep(sweep_file)) if r.cfg.controller == "vtl-ev"]


def test_experiment_files_parse() -> None:
    root = Path(__file__).resolve().parents[2] / "experiments"
    paper = load_sweep(root / "paper.toml")
    assert paper.name == "paper"
    assert paper.base["profile"] == "paper"
    assert set(paper.grid["controller"]) == {"vtl-ev", "vtl-pic", "etlsa", "fixed", "actuated"}
    assert len(paper.grid["seed"]) == 5
    assert len(plan(load_sweep(root / "mini.toml"))) == 4
    runs_configs = {"crowd.toml"}  # a run's config (vtl run / vtl bench --config)
    for path in sorted(root.glob("*.toml")):  # every study ready to run: each plans
        if path.name in runs_configs:
            assert resolve_config(path).profile == "crowd"
        else:
            assert plan(load_sweep(path)), path.name
    servable = plan(load_sweep(root / "servable.toml"))
    assert len(servable) == 25 and {r.cfg.profile for r in servable} == {"servable"}


# -- results tables and progress ------------------------------------------------------

def fake_summary(run: PlannedRun, queue: float) -> dict:
    segments = [{"segment": i, "pcu_per_lane_h": v, "mean_queue_veh": queue + i,
                 "mean_wait_s_ev": None, "radio": {"ignored": 1}}
                for i, v in enumerate(SMOKE_VOLUMES)]
    return {"run_name": run.name, "segments": segments}


def test_result_rows_are_segments_with_the_config_as_columns(tmp_path: Path) -> None:
    (run, _, _, _) = plan(load_sweep(write(tmp_path, MINI)))
    rows = result_rows(run, fake_summary(run, 2.0))
    assert [r["segment"] for r in rows] == [0, 1, 2, 3, 4]
    assert [r["pcu_per_lane_h"] for r in rows] == SMOKE_VOLUMES
    assert all(r["run_name"] == run.name for r in rows)
    assert rows[1]["mean_queue_veh"] == 3.0
    assert rows[0]["controller"] == "fixed"
    assert rows[0]["channel.latency_ms"] == run.cfg.channel.latency_ms
    assert rows[0]["drain_s"] == 0.0
    assert "radio" not in rows[0]


def test_results_are_written_atomically_in_both_forms(tmp_path: Path) -> None:
    table = pd.DataFrame({"a": [1, 2], "b": [None, 0.5]})
    write_results(table, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [RESULTS_CSV, RESULTS_PARQUET]
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / RESULTS_PARQUET), table)
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / RESULTS_CSV), table)


def test_progress_lines_when_not_a_tty(tmp_path: Path) -> None:
    (run, *_) = plan(load_sweep(write(tmp_path, MINI)))
    stream = io.StringIO()
    display = ProgressDisplay("mini", stream)
    state = SweepProgress(total=4, workers=2)
    display(state, None)
    state.done, state.run_walls = 1, [10.0]
    display(state, RunOutcome(run, True, attempts=1, wall_s=10.0))
    state.done, state.failed = 2, 1
    display(state, RunOutcome(run, False, attempts=2, error="killed by SIGKILL; log x.log"))
    lines = stream.getvalue().splitlines()
    assert lines[0] == "sweep mini: 0/4 runs, 2 workers"
    assert lines[1] == f"sweep mini: 1/4 runs  ~15s left  done {run.name} in 10s"
    assert f"run {run.name} failed after 2 attempts: killed by SIGKILL" in lines[2]
    assert lines[3].startswith("sweep mini: 2/4 runs (1 failed)")


# -- end to end -----------------------------------------------------------------------

_MINI_CACHE: dict[str, tuple[SweepResult, float]] = {}


def mini_sweep(root: Path) -> tuple[SweepResult, float]:
    """The mini sweep (2 controllers x 2 seeds, smoke, no drain) with 2 workers, made once
    per test session (test_report uses it too): its result and wall time."""
    if "mini" not in _MINI_CACHE:
        start = time.perf_counter()
        result = run_sweep(parse_sweep(tomllib.loads(MINI), "mini.toml", "mini"), root / "mini",
                           workers=2)
        _MINI_CACHE["mini"] = (result, time.perf_counter() - start)
    return _MINI_CACHE["mini"]


@pytest.fixture(scope="module")
def mini(tmp_path_factory: pytest.TempPathFactory) -> SweepResult:
    return mini_sweep(tmp_path_factory.mktemp("sweep"))[0]


@pytest.mark.slow
def test_sweep_makes_every_run_and_the_tables(mini: SweepResult) -> None:
    assert not mini.failed
    assert [o.skipped for o in mini.outcomes] == [False] * 4
    for name in (RESULTS_PARQUET, RESULTS_CSV):
        assert (mini.out_dir / name).is_file()
    assert not list(mini.out_dir.glob(".*.tmp"))
    table = pd.read_parquet(mini.out_dir / RESULTS_PARQUET)
    assert len(table) == 4 * 5
    assert sorted(set(zip(table.controller, table.seed, strict=True))) == [
        ("fixed", 1), ("fixed", 2), ("vtl-ev", 1), ("vtl-ev", 2)]
    assert table.groupby("run_name").pcu_per_lane_h.apply(list).tolist() == [SMOKE_VOLUMES] * 4
    # Per segment, the vehicles due in it that never got in: the run's, all told.
    for outcome in mini.outcomes:
        summary = json.loads((mini.out_dir / outcome.run.name / "summary.json").read_text())
        rows = table[table.run_name == outcome.run.name]
        assert rows.never_entered.sum() == summary["never_entered"]
    assert (table.profile == "smoke").all() and (table.drain_s == 0).all()
    csv = pd.read_csv(mini.out_dir / RESULTS_CSV)
    assert len(csv) == len(table) and list(csv.columns) == list(table.columns)
    for outcome in mini.outcomes:  # the rows are the runs' own summaries
        summary = json.loads((mini.out_dir / outcome.run.name / "summary.json").read_text())
        rows = table[table.run_name == outcome.run.name].sort_values("segment")
        assert rows.departed.tolist() == [s["departed"] for s in summary["segments"]]
        assert rows.mean_queue_veh.tolist() == pytest.approx(
            [s["mean_queue_veh"] for s in summary["segments"]])


@pytest.mark.slow
def test_sweep_run_again_skips_everything(mini: SweepResult,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    logs = {p: p.stat().st_mtime_ns for p in (mini.out_dir / LOG_DIR).iterdir()}
    before = pd.read_parquet(mini.out_dir / RESULTS_PARQUET)
    sweep_file = write(mini.out_dir.parent, MINI, "again.toml")
    assert main(["sweep", str(sweep_file), "--out", str(mini.out_dir), "-q"]) == 0
    assert "4 runs (0 made, 4 skipped, 0 failed); 20 result rows" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in (mini.out_dir / LOG_DIR).iterdir()} == logs
    pd.testing.assert_frame_equal(pd.read_parquet(mini.out_dir / RESULTS_PARQUET), before)


@pytest.mark.slow
def test_a_sweep_of_chosen_runs_still_collects_every_finished_run(
        mini: SweepResult, capsys: pytest.CaptureFixture[str]) -> None:
    before = pd.read_parquet(mini.out_dir / RESULTS_PARQUET)
    sweep_file = write(mini.out_dir.parent, MINI, "only.toml")
    assert main(["sweep", str(sweep_file), "--out", str(mini.out_dir), "-q",
                 "--only", "seed=1"]) == 0
    assert ("2 runs chosen of 4 (0 made, 2 skipped, 0 failed); 20 result rows"
            in capsys.readouterr().out)
    pd.testing.assert_frame_equal(pd.read_parquet(mini.out_dir / RESULTS_PARQUET), before)


@pytest.mark.slow
def test_a_sweep_says_which_runs_it_skipped_were_made_by_other_code(
        mini: SweepResult, capsys: pytest.CaptureFixture[str]) -> None:
    from sim.provenance import source_commit

    path = mini.out_dir / mini.outcomes[0].run.name / "summary.json"
    text = path.read_text()
    summary = json.loads(text)
    assert summary["versions"]["vtl_commit"] == source_commit()  # the worker's own code
    runs = pd.read_parquet(mini.out_dir / "runs.parquet")
    assert set(runs["vtl_commit"]) == {source_commit()}
    sweep_file = write(mini.out_dir.parent, MINI, "other.toml")
    try:
        summary["versions"]["vtl_commit"] = "f" * 40
        path.write_text(json.dumps(summary))
        assert main(["sweep", str(sweep_file), "--out", str(mini.out_dir)]) == 0
        err = capsys.readouterr().err
        assert ("warning: 1 of the runs skipped was made by other code than this "
                "(commit fffffff x 1)") in err
        runs = pd.read_parquet(mini.out_dir / "runs.parquet")
        assert sorted(runs["vtl_commit"]) == sorted([source_commit()] * 3 + ["f" * 40])
    finally:
        path.write_text(text)
        assert main(["sweep", str(sweep_file), "--out", str(mini.out_dir), "-q"]) == 0
    assert "made by other code" not in capsys.readouterr().err


KILLER = """\
import io, json, os, signal, sys, threading, time
from pathlib import Path

from sim.studies.sweep import worker_main

text = sys.stdin.read()
cfg = json.loads(text)
marker = Path(sys.argv[-1]) / f"killed-seed{cfg['seed']}"
if cfg["seed"] == 2 or (cfg["seed"] == 3 and not marker.exists()):
    marker.write_text("")
    # killed in the middle of its work, whatever the machine's speed (a smoke run can
    # end within a second on an idle machine: this one never ends by itself)
    threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGKILL)).start()
    time.sleep(60)
sys.stdin = io.StringIO(text)
sys.exit(worker_main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_a_killed_worker_is_reported_retried_and_the_others_complete(tmp_path: Path) -> None:
    killer = write(tmp_path, KILLER, "killer.py")
    spec = parse_sweep({"base": {"profile": "smoke", "drain_s": 0},
                        "grid": {"seed": [1, 2, 3]}}, "kill.toml", "kill")
    stream = io.StringIO()
    result = run_sweep(spec, tmp_path / "kill", workers=2, progress=ProgressDisplay("kill", stream),
                       command=[sys.executable, str(killer)])
    by_seed = {o.run.cfg.seed: o for o in result.outcomes}
    assert by_seed[1].ok and by_seed[1].attempts == 1
    assert by_seed[3].ok and by_seed[3].attempts == 2  # killed once, then made
    failed = by_seed[2]
    assert not failed.ok and failed.attempts == 2
    assert "killed by SIGKILL" in failed.error and str(failed.log_path) in failed.error
    assert failed.log_path is not None and failed.log_path.read_text().count("attempt") == 2
    assert f"run {failed.run.name} failed after 2 attempts" in stream.getvalue()
    assert sorted(set(result.results.seed)) == [1, 3]
    table = pd.read_parquet(tmp_path / "kill" / RESULTS_PARQUET)
    assert len(table) == 2 * 5


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_time_left_counts_each_run_at_its_controllers_mean(tmp_path: Path) -> None:
    """A slow controller's runs made first must not make the fast ones look slow."""
    runs = plan(load_sweep(write(tmp_path, MINI)))  # fixed s1, fixed s2, vtl-ev s1, vtl-ev s2
    state = SweepProgress(total=4, workers=2, pending={r.name: r.cfg.controller for r in runs})
    by = {(r.cfg.controller, r.cfg.seed): r for r in runs}
    assert state.left_s is None  # nothing made yet: no estimate
    state.made(RunOutcome(by["vtl-ev", 1], True, attempts=1, wall_s=100.0))
    # Left: fixed x2 and vtl-ev x1, none of fixed made: all at the mean so far (100 s).
    assert state.left_s == 150.0
    state.made(RunOutcome(by["fixed", 1], True, attempts=1, wall_s=10.0))
    # Left: fixed s2 at 10 s, vtl-ev s2 at 100 s, on 2 workers: the longer one bounds it.
    assert state.left_s == 100.0
    state.made(RunOutcome(by["vtl-ev", 2], False, attempts=2, error="x"))  # failed: not timed
    assert (state.done, state.failed, state.run_walls) == (3, 1, [100.0, 10.0])
    assert state.left_s == 10.0
    state.made(RunOutcome(by["fixed", 2], True, attempts=1, wall_s=12.0))
    assert state.left_s == 0.0 and state.pending == {}


def test_progress_bar_on_a_tty(tmp_path: Path) -> None:
    (run, *_) = plan(load_sweep(write(tmp_path, MINI)))
    stream = _Tty()
    display = ProgressDisplay("mini", stream)
    state = SweepProgress(total=4, workers=2, done=2, run_walls=[5.0, 5.0])
    display(state, RunOutcome(run, True, attempts=1, wall_s=5.0))
    display.close()
    text = stream.getvalue()
    assert text.startswith("\r[" + "#" * 15 + "-" * 15 + "] 2/4 runs  ~5s left")
    assert text.endswith("\n")


GRACEFUL = """\
import pathlib, signal, sys, time
out = pathlib.Path(sys.argv[-1])
def done(*_):
    (out / "closed").write_text("files finished")
    sys.exit(130)
signal.signal(signal.SIGTERM, done if "graceful" in sys.argv else signal.SIG_IGN)
(out / "started").write_text("")
time.sleep(60)
"""


@pytest.mark.parametrize("mode", ["graceful", "stubborn"])
def test_stop_asks_workers_to_finish_then_kills_the_stubborn(
        tmp_path: Path, mode: str, monkeypatch: pytest.MonkeyPatch) -> None:
    import threading

    import sim.studies.runs as runs_module

    monkeypatch.setattr(runs_module, "STOP_GRACE_S", 1.0)
    worker = write(tmp_path, GRACEFUL, "worker.py")
    (run, *_) = plan(parse_sweep({"grid": {"seed": [1]}}, "s.toml", "s"))
    pool = runs_module.Workers([sys.executable, str(worker), mode], tmp_path)
    outcomes: list[RunOutcome] = []
    thread = threading.Thread(target=lambda: outcomes.append(pool.execute(run)))
    thread.start()
    deadline = time.monotonic() + 30
    while not (tmp_path / "started").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    start = time.monotonic()
    pool.stop()
    thread.join(timeout=30)
    assert not thread.is_alive() and not outcomes[0].ok
    assert outcomes[0].attempts == 2 and "attempt 2" not in outcomes[0].log_path.read_text()
    if mode == "graceful":  # SIGTERM first: the run could close its files
        assert (tmp_path / "closed").read_text() == "files finished"
        assert "exit status 130" in outcomes[0].error
    else:  # it ignored SIGTERM: killed once the grace was over
        assert not (tmp_path / "closed").exists()
        assert "SIGKILL" in outcomes[0].error and time.monotonic() - start >= 1.0
