"""The saturation test's verdict: which steps a controller serves, its capacity, the report."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest

from sim.profiles import get_profile
from sim.studies.capacity import (
    CAPACITY_FIGURE,
    capacities,
    highest_served,
    is_saturation_test,
    served,
)
from sim.studies.report import make_report, series_columns, series_label
from sim.studies.sweep import write_results
from tests.sim.test_report import PNG_MAGIC, synthetic

STEPS = (400.0, 500.0, 600.0, 700.0)
SERVES = {"fixed": 520.0, "vtl-ev": 650.0}  # the flow each discharges at most, pcu/lane/h


def saturation(seeds: int = 3, late_seed_dip: bool = False) -> pd.DataFrame:
    """A stepped-up sweep's results: each controller passes min(demand, its flow) and its
    backlog grows by the rest; the realised demand is the step's +- a few pcu by seed.
    late_seed_dip: seed 1 of vtl-ev falls short at 500 and recovers at 600."""
    rows = []
    for controller, flow in SERVES.items():
        for seed in range(1, seeds + 1):
            name = f"{controller}-capacity-s{seed}-inproc-0"
            for i, volume in enumerate(STEPS):
                demand = volume + (seed - 2) * 4.0
                through = min(demand, flow)
                if late_seed_dip and controller == "vtl-ev" and seed == 1 and volume == 500:
                    through = 0.9 * demand
                rows.append({"run_name": name, "segment": i, "pcu_per_lane_h": volume,
                             "demand_pcu_ln_h": demand, "throughput_2nd_half_pcu_ln_h": through,
                             "backlog_growth_veh_ln_h": demand - through,
                             "mean_wait_s_ev": 0.2 * seed if volume < 600 else math.nan,
                             "collisions": 0, "min_pet_s": 2.0 + 0.1 * seed + i,
                             "controller": controller, "seed": seed,
                             "profile": "capacity"})
    return pd.DataFrame(rows)


def test_the_capacity_profiles_step_up_in_whole_cycles_of_the_fixed_light() -> None:
    cycle_s = 2 * (30.0 + 3.0 + 2.0)
    for name, step_s in (("capacity", 280.0), ("capacity-short", 140.0)):
        profile = get_profile(name)
        volumes = [s.pcu_per_lane_h for s in profile.segments]
        assert volumes == sorted(set(volumes)) and len(volumes) >= 5
        assert all(s.duration_s == step_s for s in profile.segments)
        assert step_s % cycle_s == 0


def test_a_step_is_served_with_its_throughput_close_to_demand_and_no_growing_backlog() -> None:
    assert served(throughput=960.0, demand=1000.0, growth=10.0)
    assert not served(throughput=940.0, demand=1000.0, growth=10.0)  # short by 6 %
    assert not served(throughput=1000.0, demand=1000.0, growth=60.0)  # growing by 6 %
    assert not served(throughput=math.nan, demand=1000.0, growth=0.0)  # unknown
    # The highest step up to which all are served: one that fails ends it.
    assert highest_served([(600.0, True), (400.0, True), (500.0, False)]) == 400.0
    assert highest_served([(400.0, False), (500.0, True)]) is None


def test_only_a_stepped_up_sweep_is_a_saturation_test() -> None:
    assert is_saturation_test(saturation())
    ramp = synthetic()  # 400 -> 800 -> 1600 -> 800 -> 400, and no demand column
    assert not is_saturation_test(ramp)
    ramp["demand_pcu_ln_h"] = ramp["backlog_growth_veh_ln_h"] = 0.0
    assert not is_saturation_test(ramp)  # it comes down again


def test_each_controllers_capacity_is_its_highest_step_served_on_the_seed_means() -> None:
    table = saturation(late_seed_dip=True)
    series = series_columns(table)
    fixed, vtl = capacities(table, series, series_label)
    assert (fixed.label, fixed.capacity, vtl.label, vtl.capacity) == (
        "fixed", 500.0, "vtl-ev", 600.0)
    # Seed 1 of vtl-ev fell short at 500: on its own, its capacity is 400; the mean of
    # the three seeds at 500 (96.7 % of demand) is still served.
    assert vtl.per_seed == {1: 400.0, 2: 600.0, 3: 600.0}
    assert fixed.saturation_flow == pytest.approx(520.0)
    assert [s.served for s in fixed.steps] == [True, True, False, False]
    at = vtl.at_capacity
    assert at is not None and at.volume == 600.0 and at.max_ev_wait_s is None
    assert fixed.at_capacity is not None and fixed.at_capacity.max_ev_wait_s == pytest.approx(0.6)
    assert vtl.steps[0].min_pet_s == pytest.approx(2.1)


def test_the_report_of_a_saturation_test_says_the_capacities_and_draws_them(
        tmp_path: Path) -> None:
    write_results(saturation(), tmp_path)
    report = make_report(tmp_path, timeseries=False)
    figure = report.out_dir / CAPACITY_FIGURE
    assert figure in report.figures and figure.read_bytes()[:8] == PNG_MAGIC
    text = report.markdown.read_text()
    assert "## Capacity (saturation test)" in text
    lines = [ln for ln in text.splitlines() if ln.startswith("| fixed | 500 | 1: ")]
    assert len(lines) == 1
    cells = [c.strip() for c in lines[0].strip("|").split("|")]
    assert cells[:5] == ["fixed", "500", "1: 500, 2: 500, 3: 500", "520.0", "0"]
    assert cells[5] == "2.10"  # the smallest PET over every step and seed
    assert cells[6] == "0.60"  # the worst seed's EV wait at 500


def test_the_report_of_another_sweep_has_no_capacity(tmp_path: Path) -> None:
    write_results(synthetic(seeds=1), tmp_path)
    report = make_report(tmp_path, timeseries=False)
    assert "Capacity" not in report.markdown.read_text()
    assert not (report.out_dir / CAPACITY_FIGURE).exists()
