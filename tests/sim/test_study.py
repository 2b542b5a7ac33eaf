"""A study's report: metrics against a family's intensity, and where each controller breaks
(from a hand-made runs table: no runs)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from sim.studies.study import STUDY_METRICS, family_table, plot_against, where_it_breaks
from sim.studies.sweep import Case, parse_sweep, plan


def _runs() -> pd.DataFrame:
    rows = []
    for seed in (1, 2, 3):
        for controller, breaks_at in (("solid", None), ("fragile", 0.3)):
            rows.append(dict(controller=controller, seed=seed, case_family="clean",
                             case_intensity=0.0, throughput_pcu_ln_h=500.0, collisions=0,
                             min_pet_s=2.0))
            for loss in (0.1, 0.3, 0.5):
                bad = breaks_at is not None and loss >= breaks_at
                rows.append(dict(controller=controller, seed=seed, case_family="loss",
                                 case_intensity=loss,
                                 throughput_pcu_ln_h=500.0 - (300 if bad else 10 * loss),
                                 collisions=1 if bad and seed == 2 else 0,
                                 min_pet_s=0.5 if bad else 1.5))
    return pd.DataFrame(rows)


def test_a_family_gets_the_clean_runs_at_intensity_zero() -> None:
    table = family_table(_runs(), "loss")
    assert sorted(table["case_intensity"].unique()) == [0.0, 0.1, 0.3, 0.5]
    assert len(table[table["case_intensity"] == 0]) == 6  # 2 controllers x 3 seeds


def test_where_it_breaks_names_the_first_intensity_of_each_kind() -> None:
    breaks = {b.controller: b for b in where_it_breaks(_runs())}
    assert breaks["solid"].first_collision is None
    assert breaks["solid"].first_throughput_drop is None
    assert breaks["fragile"].first_collision == 0.3  # one seed's collision is enough
    assert breaks["fragile"].first_throughput_drop == 0.3  # 200 < 0.9 x 500
    assert breaks["fragile"].worst_min_pet_s == 0.5 and breaks["solid"].clean_throughput == 500


def test_a_metric_is_drawn_against_the_intensity(tmp_path: Path) -> None:
    metric = next(m for m in STUDY_METRICS if m.column == "throughput_pcu_ln_h")
    path = tmp_path / "t.png"
    assert plot_against(family_table(_runs(), "loss"), "case_intensity", metric, path, "t")
    assert path.stat().st_size > 1000
    missing = next(m for m in STUDY_METRICS if m.column == "aoi_p99_ms")
    assert not plot_against(_runs(), "case_intensity", missing, tmp_path / "x.png", "x")


def test_cases_cross_the_grid_and_name_the_runs_columns() -> None:
    spec = parse_sweep({"grid": {"seed": [1, 2]}, "cases": [
        {"name": "clean", "family": "clean", "intensity": 0},
        {"name": "lossy", "family": "loss", "intensity": 0.2, "set": {"channel": {"loss": 0.2}}},
    ]}, "s.toml", "s")
    assert spec.cases == (Case("clean", {}, "clean", 0.0),
                          Case("lossy", {"channel.loss": 0.2}, "loss", 0.2))
    runs = plan(spec)
    assert len(runs) == 4
    assert [(r.point["case"], r.cfg.channel.loss) for r in runs] == [
        ("clean", 0.0), ("clean", 0.0), ("lossy", 0.2), ("lossy", 0.2)]
    assert runs[3].point["case_intensity"] == 0.2


@pytest.mark.parametrize(("cases", "message"), [
    ([{"family": "x"}], "needs a name"),
    ([{"name": "a"}, {"name": "a"}], "needs a name of its own"),
    ([{"name": "a", "intensity": "high"}], "intensity must be a number"),
    ([{"name": "a", "colour": 1}], "unknown key 'colour'"),
])
def test_bad_cases_are_one_line_errors(cases: list, message: str) -> None:
    from sim.studies.sweep import SweepError

    with pytest.raises(SweepError, match=message):
        parse_sweep({"grid": {"seed": [1]}, "cases": cases}, "s.toml", "s")
