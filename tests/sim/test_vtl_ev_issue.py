"""End to end, the issue's own check: `short` profile, seeds 1 and 2, against `fixed`.

`vtl run` as a user makes it (its default drain). What is asserted holds on both seeds;
the issue's EV target (mean wait below 0.5 s) does not and is not asserted: the EVs
that wait do so queued beyond the control zone at 1600 pcu/lane/h, where the demand is
about twice what the junction can serve (docs/vtl-ev.md, "What is not met").
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from sim.config import RunConfig
from tests.sim.conftest import CliRun

pytestmark = pytest.mark.slow

SEEDS = (1, 2)


def _short(smoke_run: Callable[..., CliRun], controller: str, seed: int,
           *extra: str) -> dict:
    return smoke_run("--controller", controller, "--profile", "short", "--seed", str(seed),
                     "--set", f"drain_s={RunConfig().drain_s}", *extra).summary


@pytest.fixture(scope="module")
def runs(smoke_run: Callable[..., CliRun]) -> dict[tuple[str, int], dict]:
    return {(controller, seed): _short(smoke_run, controller, seed)
            for controller in ("vtl-ev", "fixed") for seed in SEEDS}


@pytest.mark.parametrize("seed", SEEDS)
def test_vtl_ev_beats_fixed_with_the_same_seed(runs: dict, seed: int) -> None:
    vtl, fixed = runs[("vtl-ev", seed)], runs[("fixed", seed)]
    assert vtl["collisions"] == 0
    assert vtl["max_platoon_size"] > 1  # platoons of more than one vehicle form
    assert vtl["mean_wait_s_nonev"] < fixed["mean_wait_s_nonev"]
    assert vtl["throughput_pcu_ln_h"] >= fixed["throughput_pcu_ln_h"]
    first = vtl["segments"][0]
    assert first["pcu_per_lane_h"] == 400.0
    assert first["mean_wait_s_nonev"] < 1.0  # at 400 pcu/lane/h


@pytest.mark.parametrize("seed", SEEDS)
def test_no_collision_on_short_with_twenty_percent_loss(
        smoke_run: Callable[..., CliRun], seed: int) -> None:
    s = _short(smoke_run, "vtl-ev", seed, "--loss", "0.2")
    assert s["radio"]["dropped_by_reason"].get("loss", 0) > 0
    assert s["collisions"] == 0
    assert isinstance(s["failsafe_stops"], int)  # counted, the whole run and per segment
    assert all(isinstance(seg["failsafe_stops"], int) for seg in s["segments"])
