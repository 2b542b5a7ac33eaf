"""`vtl replay arrivals`: how closely vehicles kept their reservations, from the log alone."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from comms.units import NS_PER_S
from logs.arrivals import ALL, FOLLOWERS, LEADERS, arrivals_table
from logs.replay import _fed, arrivals_from_log
from logs.safety import SLOT_OUTSIDE, SLOT_WITHIN, Safety
from sim.cli import main


def test_arrival_errors_agree_with_the_slot_verdicts(lossy_vtl_ev_log: Path) -> None:
    safety = Safety()
    _fed(lossy_vtl_ev_log, safety)
    held = [c for c in safety.crossings if c.own_ns is not None]
    assert held, "the run's vehicles crossed with reservations"
    for c in held:
        error_s = (c.t_ns - c.own_ns) / NS_PER_S
        if c.slot == SLOT_WITHIN:
            assert error_s >= 0 and c.window_miss_s == 0.0
        else:  # before its time, or after its window: the miss is the error less the window
            assert c.slot == SLOT_OUTSIDE and c.window_miss_s is not None
            assert (c.window_miss_s == pytest.approx(error_s) if error_s < 0
                    else 0 < c.window_miss_s < error_s)
        assert c.place is not None and c.place >= 0


def test_arrival_groups_split_every_turn_into_leaders_and_followers(
        lossy_vtl_ev_log: Path) -> None:
    groups, _log = arrivals_from_log(lossy_vtl_ev_log)
    by_key = {(g.turn, g.place): g for g in groups}
    total = by_key[(ALL, ALL)]
    assert total.crossings > 0
    assert sum(by_key[(t, ALL)].crossings for t, p in by_key if p == ALL and t != ALL) == (
        total.crossings)
    for turn in {t for t, _ in by_key}:
        assert (by_key[(turn, LEADERS)].crossings + by_key[(turn, FOLLOWERS)].crossings
                == by_key[(turn, ALL)].crossings)
    stats = total.error_s
    assert stats["min"] <= stats["p50"] <= stats["max"]
    assert total.mean_stay_s is not None and total.mean_stay_s > 0
    assert arrivals_table(groups).splitlines()[0].split()[:3] == ["turn", "place", "n"]
    # A window that holds no crossing: no groups with figures, an empty table below its head
    empty, _ = arrivals_from_log(lossy_vtl_ev_log, t0_s=1e6)
    assert all(g.crossings == 0 for g in empty)


def test_the_arrivals_command_prints_json(lossy_vtl_ev_log: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", "arrivals", str(lossy_vtl_ev_log), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {(r["turn"], r["place"]) for r in rows} >= {(ALL, ALL), (ALL, LEADERS)}
