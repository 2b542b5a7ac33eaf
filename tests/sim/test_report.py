"""The sweep report: aggregation over seeds, the markdown table, the figures."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import pandas as pd
import pytest

from sim.cli import main
from sim.studies.report import (
    FIGURES,
    QUEUE_FIGURE,
    REPORT_FILE,
    ReportError,
    aggregate,
    figure_title,
    make_report,
    queue_series,
    series_columns,
    series_label,
    t95,
)
from sim.studies.sweep import SweepResult, write_results, write_run_table
from tests.sim.test_sweep import mini_sweep

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
VOLUMES = [400.0, 800.0, 1600.0, 800.0, 400.0]


def synthetic(controllers: tuple[str, ...] = ("fixed", "vtl-ev"), seeds: int = 3,
              loss: tuple[float, ...] = (0.0,)) -> pd.DataFrame:
    """Results as a sweep writes them, with queue = seed + segment and no EV waits."""
    rows = []
    for c in controllers:
        for p in loss:
            for seed in range(1, seeds + 1):
                name = f"{c}-smoke-s{seed}-inproc-{p}"
                for i, v in enumerate(VOLUMES):
                    rows.append({"run_name": name, "segment": i, "pcu_per_lane_h": v,
                                 "mean_wait_s_nonev": 1.0 * seed, "mean_wait_s_ev": math.nan,
                                 "mean_time_loss_s_nonev": 2.0 * seed,
                                 "mean_time_loss_s_ev": math.nan,
                                 "mean_depart_delay_s_nonev": 0.5 * seed,
                                 "mean_depart_delay_s_ev": math.nan,
                                 "mean_total_delay_s_nonev": 3.0 * seed,
                                 "mean_total_delay_s_ev": math.nan,
                                 "never_entered": 0,
                                 "mean_queue_veh": float(seed + i),
                                 "mean_halting_veh": float(seed),
                                 "throughput_pcu_ln_h": 100.0 + (c == "vtl-ev") * 50,
                                 "controller": c, "seed": seed, "profile": "smoke",
                                 "channel.loss": p})
    return pd.DataFrame(rows)


def parse_markdown_table(text: str) -> list[dict[str, str]]:
    lines = [ln for ln in text.splitlines() if ln.startswith("|")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    return [dict(zip(head, [c.strip() for c in ln.strip("|").split("|")], strict=True))
            for ln in lines[2:]]


def test_t95_is_students_t() -> None:
    assert math.isnan(t95(1))
    assert t95(2) == pytest.approx(12.706)
    assert t95(5) == pytest.approx(2.776)
    assert t95(1000) == pytest.approx(1.96)


def test_series_are_the_controller_and_what_else_varies_but_the_seed() -> None:
    assert series_columns(synthetic()) == ["controller"]
    assert series_columns(synthetic(loss=(0.0, 0.2))) == ["controller", "channel.loss"]


def test_aggregate_averages_equal_volumes_then_seeds() -> None:
    agg = aggregate(synthetic())
    assert len(agg) == 2 * 3  # controllers x distinct volumes
    row = agg[(agg.controller == "fixed") & (agg.pcu_per_lane_h == 400.0)].iloc[0]
    # queue of seed s at 400: segments 0 and 4 -> s + 2; seeds 1..3 -> 3, 4, 5
    assert row["mean_queue_veh_mean"] == pytest.approx(4.0)
    assert row["mean_queue_veh_ci95"] == pytest.approx(4.303 * 1.0 / math.sqrt(3))
    assert row["mean_queue_veh_n"] == 3
    assert math.isnan(row["mean_wait_s_ev_mean"]) and row["mean_wait_s_ev_n"] == 0
    assert row["throughput_pcu_ln_h_ci95"] == pytest.approx(0.0)


def test_report_from_results_alone(tmp_path: Path) -> None:
    write_results(synthetic(seeds=1), tmp_path)
    report = make_report(tmp_path, timeseries=False)
    assert report.out_dir == tmp_path / "report"
    assert [p.name for p in report.figures] == [f.file for f in FIGURES]
    for path in report.figures:
        assert path.read_bytes()[:8] == PNG_MAGIC
    rows = parse_markdown_table(report.markdown.read_text())
    assert len(rows) == 6
    first = rows[0]
    assert (first["controller"], first["pcu/lane/h"], first["seeds"]) == ("fixed", "400", "1")
    assert first["Mean queue length (vehicles)"] == "3.00"  # one seed: no interval
    assert first["Mean waiting time of EVs (s)"] == "-"


def test_a_cell_over_fewer_seeds_than_its_row_says_how_many(tmp_path: Path) -> None:
    table = synthetic(seeds=3)
    older = table.seed == 3  # a run from before time loss was recorded
    table.loc[older, "mean_time_loss_s_nonev"] = math.nan
    write_results(table, tmp_path)
    rows = parse_markdown_table(make_report(tmp_path, timeseries=False).markdown.read_text())
    first = rows[0]
    assert first["seeds"] == "3"
    assert first["Mean time loss of non-EVs (s)"].endswith("(n=2)")
    assert "(n=" not in first["Mean queue length (vehicles)"]
    assert first["Mean waiting time of EVs (s)"] == "-"  # none at all: no count to give


def test_report_of_a_directory_without_results_is_one_line(
        capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    with pytest.raises(ReportError, match="results.parquet"):
        make_report(tmp_path)
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vtl: error:") and len(err.strip().splitlines()) == 1


# -- end to end -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def mini(tmp_path_factory: pytest.TempPathFactory) -> SweepResult:
    return mini_sweep(tmp_path_factory.mktemp("sweep"))[0]


@pytest.mark.slow
def test_report_makes_its_figures_and_its_table_matches_the_results(
        mini: SweepResult, capsys: pytest.CaptureFixture[str]) -> None:
    out = mini.out_dir / "my-report"
    assert main(["report", str(mini.out_dir), "--out", str(out)]) == 0
    assert f"{len(FIGURES) + 1} figures" in capsys.readouterr().out  # + queue over time
    for name in [f.file for f in FIGURES] + [QUEUE_FIGURE]:
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5000, name
    rows = parse_markdown_table((out / REPORT_FILE).read_text())
    results = pd.read_parquet(mini.out_dir / "results.parquet")
    assert len(rows) == 2 * 3  # controllers x distinct volumes
    for row in rows:
        mine = results[(results.controller == row["controller"])
                       & (results.pcu_per_lane_h == float(row["pcu/lane/h"]))]
        per_seed = mine.groupby("seed").mean_queue_veh.mean()
        assert row["seeds"] == "2"
        mean, half = row["Mean queue length (vehicles)"].split(" ± ")
        assert float(mean) == pytest.approx(per_seed.mean(), abs=0.006)
        expected_half = 12.706 * per_seed.std(ddof=1) / math.sqrt(2)
        assert float(half) == pytest.approx(expected_half, abs=0.006)
        per_seed = mine.groupby("seed").throughput_pcu_ln_h.mean()
        mean = row["Throughput (pcu/lane/h)"].split(" ± ")[0]
        assert float(mean) == pytest.approx(per_seed.mean(), abs=0.006)
        per_seed = mine.groupby("seed").departed.mean()  # vehicles that got in
        mean = row["Vehicles entered (per segment)"].split(" ± ")[0]
        assert float(mean) == pytest.approx(per_seed.mean(), abs=0.006) and float(mean) > 0


@pytest.mark.slow
def test_report_names_the_runs_whose_logs_it_could_not_use(
        mini: SweepResult, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sweep = tmp_path / "copy"
    shutil.copytree(mini.out_dir, sweep, ignore=shutil.ignore_patterns("report*"))
    gone, cut = (o.run.name for o in mini.outcomes[:2])
    (sweep / gone / "run.mcap").unlink()
    data = (sweep / cut / "run.mcap").read_bytes()
    (sweep / cut / "run.mcap").write_bytes(data[: len(data) // 2])
    assert main(["report", str(sweep)]) == 0
    err = capsys.readouterr().err
    assert f"warning: {gone} has no run.mcap" in err
    assert f"warning: the run.mcap of {cut} is cut off" in err
    text = (sweep / "report" / REPORT_FILE).read_text()
    assert "of 3 runs" in text and gone in text and cut in text


@pytest.mark.slow
def test_queue_over_time_is_the_summarys_queue(mini: SweepResult) -> None:
    run = mini.outcomes[0].run
    summary = json.loads((mini.out_dir / run.name / "summary.json").read_text())
    series = queue_series(mini.out_dir / run.name / "run.mcap")
    assert series.t_s[0] == pytest.approx(1.0) and series.t_s[-1] == pytest.approx(50.0)
    assert series.queue_veh.mean() == pytest.approx(summary["mean_queue_veh"])
    assert list(series.segments_pcu_per_lane_h) == VOLUMES


def test_series_labels_say_config_values_briefly() -> None:
    columns = ["controller", "volumes_pcu_per_lane_h", "channel.loss"]
    assert series_label(("vtl-ev", "[400.0, 1000.0, 400.0]", 0.1), columns) == (
        "vtl-ev, volumes_pcu_per_lane_h=400/1000/400, channel.loss=0.1")
    assert series_label(("fixed", (400.0, 800.0), 0.0), columns) == (
        "fixed, volumes_pcu_per_lane_h=400/800, channel.loss=0")
    assert series_label(("etlsa",), ["controller"]) == "etlsa"
    assert series_label(("fixed", "[]", 0.0), columns) == (
        "fixed, volumes_pcu_per_lane_h=[], channel.loss=0")


def test_one_seed_has_no_interval_and_smoke_runs_are_said_not_to_be_results(
        tmp_path: Path) -> None:
    write_results(synthetic(seeds=1), tmp_path)
    report = make_report(tmp_path, timeseries=False)
    assert "they are not results" in report.markdown.read_text()
    wait = FIGURES[0]
    assert figure_title(wait, report.table) == f"{wait.title} (one seed: no interval)"
    assert figure_title(wait, aggregate(synthetic(seeds=2))) == (
        f"{wait.title} (mean, 95 % CI over seeds)")


def test_runs_made_before_the_depart_delay_are_named(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    table = synthetic(seeds=2)
    old = table["run_name"].iloc[0]
    table.loc[table["run_name"] == old, "mean_depart_delay_s_nonev"] = math.nan
    write_results(table, tmp_path)
    assert main(["report", str(tmp_path), "--no-timeseries"]) == 0
    assert "warning: 1 run was made with older metrics" in capsys.readouterr().err
    text = (tmp_path / "report" / REPORT_FILE).read_text()
    assert f"or without the total delay): {old}." in text
    between = synthetic(seeds=2)  # a depart delay, but no total delay yet
    between.loc[between["run_name"] == old, "never_entered"] = math.nan
    write_results(between, tmp_path)
    assert make_report(tmp_path, timeseries=False).older == (old,)
    write_results(synthetic(seeds=2), tmp_path)  # all of today: nothing to say
    assert make_report(tmp_path, timeseries=False).older == ()


def test_runs_made_by_several_versions_of_the_code_are_said_to_be(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    table = synthetic(seeds=2)
    write_results(table, tmp_path)
    names = sorted(table["run_name"].unique())
    commits = ["a" * 40] * (len(names) - 1) + ["b" * 40 + "+dirty"]
    write_run_table(pd.DataFrame({"run_name": names, "vtl_commit": commits}), tmp_path)
    assert main(["report", str(tmp_path), "--no-timeseries"]) == 0
    assert (f"the runs were made by 2 versions of the code (commit aaaaaaa x "
            f"{len(names) - 1}, commit bbbbbbb+dirty x 1)") in capsys.readouterr().err
    assert "Made by 2 versions of the code" in (tmp_path / "report" / REPORT_FILE).read_text()
    write_run_table(pd.DataFrame({"run_name": names, "vtl_commit": ["a" * 40] * len(names)}),
                    tmp_path)
    assert make_report(tmp_path, timeseries=False).commits is None


@pytest.mark.slow
def test_the_results_page_holds_the_claims_and_each_sweeps_report(
        mini: SweepResult, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    docs = tmp_path / "docs"
    assert main(["results", "--paper", str(mini.out_dir), "--out", str(docs)]) == 0
    page = (docs / "results.md").read_text()
    assert "## The paper's comparison (`experiments/paper.toml`)" in page
    assert "| VTL+EV's non-EVs wait less than ETLSA's | " in page  # every claim has a row
    assert "| not measured |" in page  # the mini sweep has no ETLSA
    assert "Not made for this page yet." in page  # the servable ramp, among others
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", page)
    assert links and all(link.startswith("results/paper/") for link in links)
    assert all((docs / link).read_bytes().startswith(PNG_MAGIC) for link in links)
    assert "Mean wait of non-EVs that arrived (tripinfo)" in page  # both definitions
    assert main(["results", "--out", str(docs)]) == 2
    assert "no sweep given" in capsys.readouterr().err
