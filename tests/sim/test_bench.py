"""`vtl bench`: the three rtf figures, the stages of the step and the hosts' work, from
one go. What it measures is the machine's; what is checked is that the figures are
there and hold together."""

from __future__ import annotations

import json

import pytest

from sim.cli import main
from sim.pipeline.timing import STAGES

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("layout", ["inproc", "procs"])
def test_bench_prints_the_figures_as_json(layout: str,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--profile", "smoke", "--layout", layout, "--json"]) == 0
    b = json.loads(capsys.readouterr().out)
    assert b["layout"] == layout and b["steps"] == 500  # 50 s of 0.1 s steps
    assert b["rtf_bare_sumo"] > 0 and b["rtf_sumo_driver"] > 0 and b["rtf_run"] > 0
    assert b["run_vs_bare"] == pytest.approx(b["rtf_run"] / b["rtf_bare_sumo"])
    stages = b["stages_ms_per_step"]
    assert set(STAGES) <= set(stages)
    whole = sum(v for k, v in stages.items() if ":" not in k)
    assert whole * b["steps"] / 1e3 == pytest.approx(b["wall_s"], rel=1e-6)
    truth = stages["truth: SUMO step"] + stages["truth: truth read"]
    assert truth <= stages["truth"] * 1.001  # both within the stage
    assert stages["air, transmit: the fault engine"] == 0  # no fault profile: no engine
    assert {h["host"] for h in b["hosts"]} == {"itc", "vehicles"}
    assert all(h["agents_ms_per_step"] > 0 for h in b["hosts"])
    if layout == "procs":  # a process of its own reports its CPU time and memory
        assert all(h["cpu_s"] > 0 and h["peak_rss_mb"] > 0 for h in b["hosts"])
    assert b["vehicle_steps"] > 0 and b["frames_per_s"] > 0
    crowd = b["by_crowd"]  # the same steps, by vehicles in the network
    assert sum(c["steps"] for c in crowd) == b["steps"]  # each step in one bin
    assert sum(c["mean_vehicles"] * c["steps"] for c in crowd) == pytest.approx(
        b["vehicle_steps"])
    for c in crowd:
        assert c["vehicles_from"] <= c["mean_vehicles"] < (c["vehicles_to"] or float("inf"))
    assert b["mcap_mb"] > 0 and b["peak_rss_mb"] > 0
