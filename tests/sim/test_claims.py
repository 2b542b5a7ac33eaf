"""The paper's claims judged on hand-made results (sim.studies.claims)."""

from __future__ import annotations

import pandas as pd
import pytest

from sim.studies.claims import (
    FAILS,
    HOLDS,
    PAPER_CLAIMS,
    UNCLEAR,
    WHOLE,
    Claim,
    claims_table,
    interval,
    judge,
)

VOLUMES = (400.0, 800.0, 1600.0, 800.0, 400.0)


def results(waits: dict[str, dict[float, list[float]]]) -> pd.DataFrame:
    """A row per controller, seed and segment: the non-EV wait at each volume, per seed."""
    rows = []
    for controller, by_volume in waits.items():
        for segment, volume in enumerate(VOLUMES):
            for seed, wait in enumerate(by_volume[volume], start=1):
                rows.append({"run_name": f"{controller}-s{seed}", "controller": controller,
                             "seed": seed, "segment": segment, "pcu_per_lane_h": volume,
                             "mean_wait_s_nonev": wait})
    return pd.DataFrame(rows)


LESS = Claim("A waits less than B", "mean_wait_s_nonev", "a", ("b",))


def test_a_difference_clear_of_zero_at_every_level_holds() -> None:
    table = results({"a": {400.0: [1, 2, 1.5], 800.0: [3, 4, 3.5], 1600.0: [10, 12, 11]},
                     "b": {400.0: [5, 6, 5.5], 800.0: [9, 9, 10], 1600.0: [30, 33, 31]}})
    verdict = judge(LESS, table)
    assert [c.level for c in verdict.checks] == ["400", "800", "1600"]
    assert {c.outcome for c in verdict.checks} == {HOLDS}
    assert verdict.verdict == "holds"
    check = verdict.checks[0]
    assert check.difference.mean == pytest.approx(-4.0) and check.difference.n == 3


def test_the_other_side_at_one_level_and_noise_at_another_is_in_part() -> None:
    table = results({"a": {400.0: [1, 2, 1.5], 800.0: [3, 9, 5], 1600.0: [40, 42, 41]},
                     "b": {400.0: [5, 6, 5.5], 800.0: [6, 4, 5], 1600.0: [30, 33, 31]}})
    verdict = judge(LESS, table)
    assert [c.outcome for c in verdict.checks] == [HOLDS, UNCLEAR, FAILS]
    assert verdict.verdict == "holds in part"
    worse = judge(LESS, results({"a": {v: [9, 10, 11] for v in (400.0, 800.0, 1600.0)},
                                 "b": {v: [1, 2, 3] for v in (400.0, 800.0, 1600.0)}}))
    assert worse.verdict == "does not hold"
    why = verdict.why()
    assert why.startswith("holds: 400 pcu/lane/h vs b") and "fails: 1600 pcu/lane/h" in why
    flipped = judge(Claim("B waits less", "mean_wait_s_nonev", "b", ("a",)), table)
    assert [c.outcome for c in flipped.checks] == [FAILS, UNCLEAR, HOLDS]


def test_seeds_are_paired_a_constant_gap_holds_where_unpaired_intervals_overlap() -> None:
    # The seeds differ much more than the controllers do; on each seed a waits 1 s less.
    table = results({"a": {v: [10, 30, 50] for v in (400.0, 800.0, 1600.0)},
                     "b": {v: [11, 31.2, 50.9] for v in (400.0, 800.0, 1600.0)}})
    assert judge(LESS, table).verdict == "holds"


def test_a_bound_is_met_where_the_whole_interval_is_under_it_below_the_peak_only() -> None:
    near_zero = Claim("almost zero", "mean_wait_s_nonev", "a", bound=1.0, below_peak=True)
    table = results({"a": {400.0: [0.1, 0.2, 0.3], 800.0: [1.8, 2.2, 2.0],
                           1600.0: [50, 60, 70]}})
    verdict = judge(near_zero, table)
    assert [(c.level, c.outcome) for c in verdict.checks] == [("400", HOLDS),
                                                              ("800", FAILS)]
    assert verdict.verdict == "holds in part"


def test_a_single_seed_shows_nothing_and_a_missing_rival_is_not_measured() -> None:
    one = results({"a": {v: [1.0] for v in (400.0, 800.0, 1600.0)},
                   "b": {v: [9.0] for v in (400.0, 800.0, 1600.0)}})
    assert {c.outcome for c in judge(LESS, one).checks} == {UNCLEAR}
    alone = results({"a": {v: [1.0, 2.0] for v in (400.0, 800.0, 1600.0)}})
    assert judge(LESS, alone).verdict == "not measured"
    assert interval([]).n == 0


def test_the_whole_run_comes_from_the_runs_table_and_every_claim_has_a_row() -> None:
    waits = {c: {400.0: [1, 2, 3], 800.0: [2, 3, 4], 1600.0: [5, 6, 7]}
             for c in ("vtl-ev", "etlsa", "vtl-pic", "fixed", "actuated")}
    table = results(waits)
    runs = pd.DataFrame([{"controller": c, "seed": s, "mean_wait_s_nonev": base + s * 0.1}
                         for c, base in (("vtl-ev", 1.0), ("etlsa", 5.0)) for s in (1, 2, 3)])
    verdict = judge(PAPER_CLAIMS[0], table, runs)
    whole = [c for c in verdict.checks if c.level == WHOLE]
    assert len(whole) == 1 and whole[0].outcome == HOLDS
    assert whole[0].difference.mean == pytest.approx(-4.0)
    text = claims_table(table, runs)
    assert len(text.splitlines()) == 2 + len(PAPER_CLAIMS)
    assert "| VTL+EV's non-EVs wait less than ETLSA's | VTL+EV: 1.2 ± 0.2 s; ETLSA 5.2 " in text
    # equal at every volume, lower over the whole run: in part
    assert "| holds in part | holds: whole run vs ETLSA (by -4.0 ± 0.0 s). not shown: 400" in text
    # nothing but noise: the data do not say
    assert "| ETLSA's non-EVs wait less than VTL-PIC's | ETLSA at 400 pcu/lane/h" in text
    assert judge(PAPER_CLAIMS[1], table, runs).verdict == "not shown"
