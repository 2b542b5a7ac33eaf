"""A study's report: metrics against a family's intensity, and where each controller breaks
(from a hand-made runs table: no runs)."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest

from sim.studies.study import (
    STUDY_METRICS,
    breaks_markdown,
    case_table,
    cases_markdown,
    family_table,
    plot_against,
    seeds_text,
    where_it_breaks,
)
from sim.studies.sweep import Case, parse_sweep, plan


def _runs() -> pd.DataFrame:
    rows = []
    for seed in (1, 2, 3):
        for controller, breaks_at in (("solid", None), ("fragile", 0.3)):
            rows.append(dict(controller=controller, seed=seed, case="clean", case_family="clean",
                             case_intensity=0.0, throughput_pcu_ln_h=500.0, collisions=0,
                             min_pet_s=2.0, failsafe_stops=0))
            for loss in (0.1, 0.3, 0.5):
                bad = breaks_at is not None and loss >= breaks_at
                rows.append(dict(controller=controller, seed=seed, case=f"loss {loss}",
                                 case_family="loss",
                                 case_intensity=loss,
                                 throughput_pcu_ln_h=500.0 - (300 if bad else 10 * loss),
                                 collisions=1 if bad and seed == 2 else 0,
                                 min_pet_s=0.5 if bad else 1.5,
                                 failsafe_stops=seed * 10 if bad else 0))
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
    assert breaks["fragile"].failsafe_stops == 30 and breaks["solid"].failsafe_stops == 0
    assert breaks["solid"].seeds == (1, 2, 3)


def test_the_breaks_table_says_which_seeds_each_controller_had() -> None:
    runs = _runs()
    runs = runs[(runs["controller"] == "solid") | (runs["seed"] == 1)]  # fragile: seed 1
    text = breaks_markdown(where_it_breaks(runs))
    rows = {line.split(" | ")[1]: line.split(" | ") for line in text.splitlines()[2:]}
    assert rows["solid"][2] == "1-3" and rows["fragile"][2] == "1"
    assert rows["fragile"][4] == "never"  # seed 2's collision is not in seed 1's runs
    assert seeds_text([1, 3]) == "1, 3" and seeds_text([2, 3]) == "2, 3"


def test_each_case_sums_safety_over_seeds_against_the_clean_runs_of_the_same_seeds() -> None:
    runs = _runs()
    runs.loc[(runs["controller"] == "solid") & (runs["case"] == "clean") & (runs["seed"] == 3),
             "throughput_pcu_ln_h"] = 200.0  # seed 3's clean run served less
    runs = runs[(runs["controller"] == "fragile") | (runs["seed"] != 3) | (runs["case"] == "clean")]
    table = case_table(runs).set_index(["case", "controller"])
    assert list(table.index.get_level_values(0).unique()) == [
        "clean", "loss 0.1", "loss 0.3", "loss 0.5"]  # the study's order
    fragile = table.loc[("loss 0.3", "fragile")]
    assert fragile["seeds"] == "1-3" and fragile["collisions"] == 1  # seed 2's
    assert fragile["failsafe_stops"] == 60 and fragile["min_pet_s"] == 0.5
    assert fragile["of_clean"] == pytest.approx(0.4)
    solid = table.loc[("loss 0.1", "solid")]  # seeds 1-2 only: against their clean runs
    assert solid["seeds"] == "1, 2" and solid["of_clean"] == pytest.approx(499 / 500)
    text = cases_markdown(case_table(runs))
    assert "| loss 0.3 | fragile | 1-3 | 1 | 60 | 0.500 | - | 200.0 | 40% |" in text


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


def _attack_runs() -> pd.DataFrame:
    """A tiny attack study: clean and fake_ev, unsecured and signed, two seeds."""
    rows = []
    for mode in ("off", "signed"):
        for seed in (1, 2):
            base = dict(controller="vtl-ev", seed=seed, **{"security.mode": mode},
                        collisions=0, frames_rejected=0 if mode == "off" else 10 * seed)
            rows.append(base | dict(case="clean", case_family="clean", case_intensity=0.0,
                                    mean_total_delay_s_ev=10.0, mean_total_delay_s_nonev=20.0,
                                    throughput_pcu_ln_h=400.0))
            spoofed = 30 * seed if mode == "off" else 0
            rows.append(base | dict(
                case="fake_ev", case_family="fake_ev", case_intensity=1.0,
                mean_total_delay_s_ev=15.0 if mode == "off" else 10.0,
                mean_total_delay_s_nonev=30.0 if mode == "off" else 20.0,
                throughput_pcu_ln_h=300.0 if mode == "off" else 400.0,
                collisions=1 if mode == "off" and seed == 2 else 0,
                spoofed_ev_accepted=spoofed, spoofed_ev_accepted_itc=spoofed / 3,
                replayed_accepted=0, replayed_accepted_itc=0, forged_rsu_accepted=0,
                forged_rsu_accepted_itc=0))
    return pd.DataFrame(rows)


def test_each_attack_is_told_against_the_clean_runs_of_its_controller_and_mode() -> None:
    from sim.studies.study import attack_table, by_mode

    table = attack_table(by_mode(_attack_runs())).set_index(["case", "controller"])
    off = table.loc[("fake_ev", "vtl-ev (security.mode=off)")]
    signed = table.loc[("fake_ev", "vtl-ev (security.mode=signed)")]
    assert off["mean_total_delay_s_nonev"] == 30.0
    assert off["mean_total_delay_s_nonev_change"] == pytest.approx(0.5)  # 30 against 20
    assert off["throughput_pcu_ln_h_change"] == pytest.approx(-0.25)
    assert off["collisions"] == 0.5 and off["spoofed_ev_accepted"] == 45.0
    assert off["spoofed_ev_accepted_itc"] == 15.0 and off["seeds"] == 2
    assert signed["spoofed_ev_accepted"] == 0.0 and signed["throughput_pcu_ln_h_change"] == 0
    assert signed["frames_rejected"] == 15.0
    clean = table.loc[("clean", "vtl-ev (security.mode=off)")]
    assert math.isnan(clean["spoofed_ev_accepted"])  # no attacker: nothing to count


def test_a_study_of_attacks_reports_what_each_does(tmp_path: Path) -> None:
    from sim.studies.study import study_report

    _, text = study_report(_attack_runs(), tmp_path)
    markdown = "\n".join(text)
    assert "## What each attack does" in markdown
    section = markdown.split("## What each attack does")[1]
    row = next(ln for ln in section.splitlines()
               if ln.startswith("| fake_ev | vtl-ev (security.mode=off)"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2:] == ["15 (+50%)", "30 (+50%)", "300 (-25%)", "0.5", "45 (15)", "0 (0)",
                         "0 (0)", "0"]
    # the modes split the breaks table's lines too
    breaks = markdown.split("## What each attack does")[0]
    assert "| fake_ev | vtl-ev (security.mode=signed) | 1, 2 | 400.0 | never | never |" in breaks
    assert "| fake_ev | vtl-ev (security.mode=off) | 1, 2 | 400.0 | 1 | 1 |" in breaks
    without = _attack_runs().drop(columns=[c for c in _attack_runs().columns
                                           if c.endswith("_accepted") or c.endswith("_itc")])
    assert "What each attack does" not in "\n".join(study_report(without, tmp_path)[1])
