"""What attackers got through (logs.attack_outcomes), on hand-made records: lies told
apart by the ground truth, a replay's copies apart from the original's, the refused
copies taken off, the ITC's counted apart; nothing at all in a run without attackers."""

from __future__ import annotations

import msgspec

from comms.frames import SignalState
from comms.wire import AgentLog
from logs import records as r
from logs.attack_outcomes import AttackOutcomes
from tests import factories as f

S = 1_000_000_000


def _delivered(rows: list[tuple[str, int, str, int]]) -> r.Delivered:
    return r.Delivered(frame_type=["Beacon"] * len(rows), sender=[x[0] for x in rows],
                       seq=[x[1] for x in rows], receiver=[x[2] for x in rows],
                       latency_ns=[0] * len(rows), sent_ns=[x[3] for x in rows])


def _refused(rows: list[tuple[str, int, str, str]]) -> r.SecurityVerdicts:
    return r.SecurityVerdicts(verdicts={}, frame_type=["Beacon"] * len(rows),
                              sender=[x[0] for x in rows], seq=[x[1] for x in rows],
                              receiver=[x[2] for x in rows], verdict=[x[3] for x in rows])


def _feed(sink: AttackOutcomes, attacked: bool = True) -> None:
    sink("/sim/departed", r.Departed(vehicles=[f.spawn("v1"), f.spawn("e1", station="ev"),
                                               f.spawn("v2")]), S)
    if attacked:
        sink("/agents/log", r.AgentLogs(logs=[AgentLog(
            agent_id="v1", topic="attack", data={"kind": "fake_ev", "event": "start"})]), S)
    ev_beacon = f.beacon("e1", seq=3, t_ns=S, station="ev")
    sink("/v2x/tx", r.Transmitted(frames=[  # type: ignore[list-item]
        f.beacon("v1", seq=1, t_ns=S, station="ev"),  # a car claiming the EV role
        f.beacon("v1~1", seq=1, t_ns=S, station="ev"),  # its ghost, too
        f.ev_ack("e1", seq=2, t_ns=S),  # the ITC's (sender itc): a road-side unit's own
        ev_beacon,  # the EV's own
        _rsu_claim("v2", seq=5)]), S)
    sink("/v2x/relayed", r.Relayed(radio=["v1"], sent_ns=[2 * S], frames=[ev_beacon]), 2 * S)
    sink("/v2x/delivered", _delivered([
        ("v1", 1, "itc", S), ("v1", 1, "v2", S), ("v1~1", 1, "itc", S),  # spoofed: 3
        ("itc", 2, "e1", S),  # the ITC's: no lie
        ("e1", 3, "itc", S), ("e1", 3, "v2", S),  # the original's copies
        ("e1", 3, "itc", 2 * S), ("e1", 3, "v2", 2 * S), ("e1", 3, "v9", 2 * S),  # replays
        ("v2", 5, "v1", S), ("v2", 5, "itc", S)]), 2 * S)  # forged rsu: 2
    sink("/v2x/security", _refused([
        ("v1", 1, "itc", "role_refused"), ("v1~1", 1, "itc", "wrong_sender"),  # (taken as a car's)
        ("e1", 3, "itc", "replay"), ("e1", 3, "v2", "replay"),
        ("v2", 5, "itc", "no_permission")]), 3 * S)


def _rsu_claim(sender: str, seq: int) -> SignalState:
    """A vehicle's frame claiming the road-side unit's station type."""
    return msgspec.structs.replace(f.signal_state(seq=seq, t_ns=S), sender_id=sender)


def test_each_lie_is_counted_and_the_refused_copies_taken_off() -> None:
    sink = AttackOutcomes()
    _feed(sink)
    assert sink.summary() == {
        "spoofed_ev_delivered": 3, "spoofed_ev_accepted": 1, "spoofed_ev_accepted_itc": 0,
        "forged_rsu_delivered": 2, "forged_rsu_accepted": 1, "forged_rsu_accepted_itc": 0,
        "replayed_delivered": 3, "replayed_accepted": 1, "replayed_accepted_itc": 0}


def test_a_run_without_attackers_has_no_such_figures() -> None:
    sink = AttackOutcomes()
    _feed(sink, attacked=False)
    assert sink.summary() == {}
