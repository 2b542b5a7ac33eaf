"""End to end: the light-based baselines are safe, and ETLSA gives EVs priority."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Callable

import pytest

from tests.sim.conftest import CliRun

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("controller", ["fixed", "etlsa", "actuated"])
def test_no_collisions(controller: str, shared_run: Callable[..., CliRun]) -> None:
    run = shared_run("--controller", controller)
    assert run.summary["controller"] == controller
    assert run.summary["departed"] > 0
    assert run.summary["collisions"] == 0


def test_actuated_leaves_the_network_alone(shared_run: Callable[..., CliRun]) -> None:
    run = shared_run("--controller", "actuated")
    assert (run.run_dir / "actuated.add.xml").is_file()
    assert run.summary["frames_sent"] > 0  # beacons still fly; the ITC sends nothing


def test_etlsa_ev_waits_less_than_fixed(short_runs: dict[tuple[str, int], dict]) -> None:
    """On `short`, seed 1, as `vtl run` makes it (its 120 s drain): the runs of the session's
    sweep of `short` runs, whose fixed run test_vtl_ev_issue.py compares vtl-ev with."""
    fixed, etlsa = short_runs[("fixed", 1)], short_runs[("etlsa", 1)]
    assert fixed["mean_wait_s_ev"] is not None  # the seed has EVs
    assert etlsa["collisions"] == 0
    assert etlsa["mean_wait_s_ev"] < fixed["mean_wait_s_ev"]


def test_human_fleet_drives_sumos_human_driver(reference: CliRun,
                                               smoke_run: Callable[..., CliRun]) -> None:
    human = smoke_run("--seed", "1", "--fleet", "human")
    types = {t.get("id"): t for t in
             ET.parse(human.run_dir / "demand.rou.xml").getroot().iter("vType")}
    for vtype in types.values():  # cars and EVs alike
        assert (vtype.get("sigma"), vtype.get("speedDev"), vtype.get("actionStepLength")) == (
            "0.5", "0.1", "1")
    assert human.summary["collisions"] == 0 and human.summary["departed"] > 0
    # The same demand, driven differently.
    assert human.summary["departed"] == reference.summary["departed"]
    assert human.summary["mean_wait_s_nonev"] != reference.summary["mean_wait_s_nonev"]
