"""Detection scored against who attacked, on a hand-made log (docs/detection.md)."""

from __future__ import annotations

import pytest

from comms.wire import AgentLog
from logs import records as rec
from logs.detection import Detection
from logs.metrics import Metrics
from tests.logs import hand_made_run

S = 1_000_000_000


def attack(vid: str, event: str, t_s: float, name: str = "pos#0", kind: str = "const_pos",
           ghosts: tuple[str, ...] = ()) -> AgentLog:
    data: dict[str, object] = {"attack": name, "kind": kind, "event": event,
                               "t_ns": round(t_s * S)}
    if ghosts:
        data["ghosts"] = list(ghosts)
    return AgentLog(agent_id=vid, topic="attack", data=data)


def verdict(event: str, sender: str = "", t_s: float = 0.0, **more: object) -> AgentLog:
    data: dict[str, object] = {"event": event, "sender": sender, "t_ns": round(t_s * S), **more}
    if event == "on":
        data = {"event": "on", "mode": "ignore"}
    return AgentLog(agent_id="itc", topic="detection", data=data)


def entries() -> list[AgentLog]:
    """Two const_pos attackers (a1 from 10 s, flagged at 12 s; a2 from 10 s to 20 s,
    flagged only at 25 s, after its window), one grid_sybil attacker s1 whose ghost s1~1
    is flagged, one attacker never heard (a3), and three honest senders, h1 flagged."""
    return [
        verdict("on"),
        verdict("heard", "a1", 1), verdict("heard", "a2", 1), verdict("heard", "h1", 1),
        verdict("heard", "h2", 1), verdict("heard", "h3", 2),
        attack("a1", "start", 10), attack("a2", "start", 10), attack("a3", "start", 10),
        attack("s1", "start", 14, name="sybil#1", kind="grid_sybil", ghosts=("s1~1", "s1~2")),
        verdict("heard", "s1", 14), verdict("heard", "s1~1", 14), verdict("heard", "s1~2", 14),
        verdict("flagged", "a1", 12, checks=["position_speed"]),
        verdict("flagged", "s1~1", 15.5, checks=["overlap"]),
        verdict("flagged", "h1", 16, checks=["overlap"]),
        attack("a2", "end", 20),
        verdict("lost", "h2", 22, beacons=200, failed=0),
        verdict("flagged", "a2", 25, checks=["speed_consistency"]),
        verdict("lost", "a1", 30, beacons=290, failed=170),
    ]


def summary() -> dict:
    detection = Detection()
    for entry in entries():
        detection.add(entry)
    assert detection.on
    return detection.summary()


def test_true_positives_per_attack_against_the_attackers_windows() -> None:
    s = summary()
    pos = s["attacks"]["pos#0"]
    assert pos == {"kind": "const_pos", "attackers": 3, "heard": 2, "detected": 1,
                   "tp_rate": 0.5, "mean_time_to_detect_s": 2.0, "max_time_to_detect_s": 2.0,
                   "checks": {"position_speed": 1}}  # a2's flag came after its window
    sybil = s["attacks"]["sybil#1"]
    assert sybil["detected"] == 1 and sybil["tp_rate"] == 1.0  # by its ghost
    assert sybil["mean_time_to_detect_s"] == pytest.approx(1.5)
    assert s["tp_rate"] == pytest.approx(2 / 3)


def test_false_positives_over_the_honest_senders() -> None:
    s = summary()
    assert s["senders_heard"] == 8
    assert s["honest_senders"] == 3 and s["honest_flagged"] == 1
    assert s["fp_rate"] == pytest.approx(1 / 3)
    assert s["honest_checks"] == {"overlap": 1}
    assert (s["beacons_checked"], s["beacons_failed"]) == (490, 170)


def test_without_detection_the_summary_has_no_detection_keys() -> None:
    metrics = Metrics()
    for topic, record, t_ns in hand_made_run.records():
        metrics(topic, record, t_ns)
    metrics("/agents/log", rec.AgentLogs(logs=[attack("v1", "start", 0.1)]), 1)
    out = metrics.summary()
    assert not {"detection", "detection_tp_rate", "detection_fp_rate"} & out.keys()


def test_the_run_summary_carries_the_detection_figures() -> None:
    metrics = Metrics()
    for topic, record, t_ns in hand_made_run.records():
        metrics(topic, record, t_ns)
    metrics("/agents/log", rec.AgentLogs(logs=entries()), 4 * hand_made_run.STEP_NS)
    out = metrics.summary()
    assert out["detection"] == summary()
    assert out["detection_fp_rate"] == pytest.approx(1 / 3)
    assert out["detection_tp_rate"] == pytest.approx(2 / 3)
