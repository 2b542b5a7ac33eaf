"""Secured runs end to end (docs/security.md): honest agents' frames are all accepted, the
traffic and its results are those of the unsecured run, modelled and signed agree, and a
run without security keeps its name and its summary."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from comms.security.policy import REJECTIONS
from logs.packing import PACKED
from logs.reader import iter_records
from logs.records import SecurityVerdicts
from sim.config import resolve_config
from sim.pipeline.redrive import redrive
from tests.sim.conftest import CliRun, comparable

pytestmark = pytest.mark.slow

SECURITY_KEYS = ("security_verdicts", "frames_accepted", "frames_rejected", "frames_signed",
                 "signatures_checked", *(f"frames_rejected_{v}" for v in REJECTIONS))


def _without_security(summary: dict) -> dict:
    return {k: v for k, v in comparable(summary).items() if k not in SECURITY_KEYS}


def test_a_signed_vtl_ev_run_accepts_every_honest_frame(
        shared_run: Callable[..., CliRun]) -> None:
    signed = shared_run("--controller", "vtl-ev", "--set", 'security.mode="signed"')
    s = signed.summary
    assert s["collisions"] == 0
    assert s["frames_rejected"] == 0
    assert s["frames_accepted"] == s["frames_delivered"] > 1000
    assert s["frames_signed"] == s["frames_sent"]
    assert s["security_verdicts"]["accepted"] == s["frames_accepted"]
    # Signing changes nothing an agent sees: the run is the unsecured run.
    off = shared_run("--controller", "vtl-ev")
    assert "security_verdicts" not in off.summary
    assert _without_security(s) == _without_security(off.summary)
    # Its frames with their envelopes packed, none written as it is.
    assert signed.as_it_is() == dict.fromkeys(PACKED, 0)
    # Every step's verdicts are in the log, and its frames carry their envelopes.
    records = [r for topic, r, _ in iter_records(signed.mcap, only={"/v2x/security"})
               if topic == "/v2x/security"]
    assert records and all(isinstance(r, SecurityVerdicts) for r in records)
    assert sum(r.verdicts.get("accepted", 0) for r in records) == s["frames_accepted"]
    # The ITC, re-driven from the log, sends what it sent (its host's envelopes aside).
    assert redrive(signed.mcap, "itc").identical


def test_modelled_and_signed_runs_give_the_same_verdicts(
        shared_run: Callable[..., CliRun]) -> None:
    signed = shared_run("--controller", "vtl-ev", "--set", 'security.mode="signed"').summary
    modelled = shared_run("--controller", "vtl-ev", "--set", 'security.mode="modelled"').summary
    for key in SECURITY_KEYS:
        assert modelled[key] == signed[key], key
    assert _without_security(modelled) == _without_security(signed)


def test_security_off_keeps_the_run_name() -> None:
    default = resolve_config()
    off = resolve_config(sets=['security.mode="off"', "security.time_tolerance_s=9"])
    assert off.run_name() == default.run_name()
    assert resolve_config(sets=['security.mode="signed"']).run_name() != default.run_name()
    modelled = resolve_config(sets=['security.mode="modelled"']).run_name()
    assert modelled not in (default.run_name(),
                            resolve_config(sets=['security.mode="signed"']).run_name())
