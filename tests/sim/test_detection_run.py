"""Misbehaviour detection in a run (docs/detection.md): a smoke run of vtl-ev with
attackers and detection on flags them, and its summary reports the rates per attack
against the attackers' own record; in `record` mode the results are those of a run
without detection."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from logs.reader import iter_records
from logs.replay import metrics_from_log
from sim.pipeline.redrive import redrive
from tests.sim.conftest import CliRun, comparable

pytestmark = pytest.mark.slow

ATTACKS = """
[itc.detection]
mode = "obstacle"

[[attacks]]
kind = "const_pos"
share = 0.2
t0_s = 10.0

[[attacks]]
kind = "dos"
agents = ["v0003"]
"""
DETECTION_KEYS = ("detection", "detection_tp_rate", "detection_fp_rate")


@pytest.fixture(scope="module")
def attacked(smoke_run: Callable[..., CliRun], tmp_path_factory: pytest.TempPathFactory,
             ) -> CliRun:
    config = tmp_path_factory.mktemp("cfg") / "attacks.toml"
    config.write_text(ATTACKS)
    return smoke_run("--controller", "vtl-ev", "--config", str(config))


def _flagged(mcap: Path) -> dict[str, list[str]]:
    """Each sender the ITC flagged, with the checks of its first flag."""
    out: dict[str, list[str]] = {}
    for topic, record, _ in iter_records(mcap):
        if topic == "/agents/log":
            for entry in record.logs:  # type: ignore[attr-defined]
                if entry.topic == "detection" and entry.data["event"] == "flagged":
                    out.setdefault(entry.data["sender"], entry.data["checks"])
    return out


def test_the_attackers_are_flagged_and_the_rates_reported(attacked: CliRun) -> None:
    d = attacked.summary["detection"]
    assert d["mode"] == "obstacle"
    const_pos = d["attacks"]["const_pos#0"]
    assert const_pos["kind"] == "const_pos"
    assert const_pos["heard"] > 0 and const_pos["detected"] > 0
    assert 0 < const_pos["tp_rate"] <= 1
    assert const_pos["mean_time_to_detect_s"] is not None
    assert {"position_speed"} <= const_pos["checks"].keys()
    dos = d["attacks"]["dos#1"]
    assert (dos["heard"], dos["detected"], dos["tp_rate"]) == (1, 1, 1.0)
    assert dos["checks"] == {"beacon_frequency": 1}
    assert d["honest_senders"] > 0 and d["fp_rate"] is not None
    assert attacked.summary["detection_fp_rate"] == d["fp_rate"]
    assert _flagged(attacked.mcap)["v0003"] == ["beacon_frequency"]
    assert attacked.summary["collisions"] == 0


def test_the_rates_come_from_the_log_alone(attacked: CliRun) -> None:
    assert metrics_from_log(attacked.mcap)[0]["detection"] == attacked.summary["detection"]


def test_record_changes_no_result(shared_run: Callable[..., CliRun]) -> None:
    off = shared_run("--controller", "vtl-ev")
    recorded = shared_run("--controller", "vtl-ev", "--set", "itc.detection.mode=record")
    assert recorded.summary["detection"]["mode"] == "record"
    assert not set(DETECTION_KEYS) & off.summary.keys()
    without = {k: v for k, v in comparable(recorded.summary).items() if k not in DETECTION_KEYS}
    assert without == comparable(off.summary)
    assert off.run_dir.name != recorded.run_dir.name


def test_the_itc_with_detection_redrives_identically(attacked: CliRun) -> None:
    """Its verdicts (logs) and what it decided on them come again from its log alone."""
    result = redrive(attacked.mcap, "itc")
    assert result.outputs > 0
    assert result.identical, result.to_dict()
