"""The check of a step's answers (sim.pipeline.answers): a malformed frame is counted and
dropped alone, the host's other frames are kept and recorded as they were sent."""

from __future__ import annotations

import msgspec

from comms import wire
from sim.pipeline.answers import FOREIGN_SENDER, MALFORMED_FRAMES, collect_answers
from sim.pipeline.roster import FixedAgent, Roster
from tests import factories as f


def _roster() -> Roster:
    roster = Roster([FixedAgent("itc", "itc", (0.0, 0.0))], ["vehicles"])
    roster.admit([f.spawn("v1"), f.spawn("v2")])
    return roster


def _answer(frames: bytes) -> wire.Done:
    return wire.Done(host="vehicles", k=1, frames=msgspec.Raw(frames))


def test_a_frame_outside_the_domain_is_dropped_alone() -> None:
    good = [f.beacon("v1", seq=1), f.beacon("v2", seq=1)]
    bad = msgspec.structs.replace(f.beacon("v2", seq=2), length_m=1e308)
    frames = b"[" + b",".join(wire.encode(x) for x in (good[0], bad, good[1])) + b"]"
    answers = collect_answers({"vehicles": _answer(frames)}, _roster(), frozenset({"itc"}))
    assert answers.frames == good
    assert answers.rejected == {MALFORMED_FRAMES: 1}
    recorded = b"[" + b",".join(answers.frames_json) + b"]"
    assert wire.unpack_frames(recorded) == good  # the recorder's bytes: the kept frames


def test_a_list_that_is_no_list_is_one_malformed_answer() -> None:
    for frames in (b'{"a": 1}', b"[1, {", b"7"):
        answers = collect_answers({"vehicles": _answer(frames)}, _roster(), frozenset())
        assert answers.rejected == {MALFORMED_FRAMES: 1} and not answers.frames


def test_the_frames_of_a_whole_list_are_recorded_as_sent() -> None:
    frames = wire.encode_frames([f.beacon("v1", seq=1), f.beacon("itc", seq=1)])
    answers = collect_answers({"vehicles": _answer(frames)}, _roster(), frozenset())
    assert answers.rejected == {FOREIGN_SENDER: 1}
    assert wire.unpack_frames(b"[" + b",".join(answers.frames_json) + b"]") == answers.frames


def test_a_sybil_attackers_ghosts_speak_from_its_host_and_place() -> None:
    from agents.attacks import GridSybil, attack_key, ghosts_of

    attacks = (GridSybil(agents=("v1",), ghosts=2),)
    roster = Roster([FixedAgent("itc", "itc", (0.0, 0.0))], ["vehicles"],
                    ghosts_of=lambda spawn: ghosts_of(attacks, attack_key(1), spawn))
    roster.admit([f.spawn("v1"), f.spawn("v2")])
    frames = wire.encode_frames([f.beacon("v1~1"), f.beacon("v1~2"), f.beacon("v2~1")])
    answers = collect_answers({"vehicles": _answer(frames)}, roster, frozenset())
    assert [x.sender_id for x in answers.frames] == ["v1~1", "v1~2"]
    assert answers.rejected == {FOREIGN_SENDER: 1}  # v2 is no attacker: no ghosts
    assert roster.with_ghosts({"v1": (1.0, 2.0), "v2": (3.0, 4.0)}) == {
        "v1": (1.0, 2.0), "v2": (3.0, 4.0), "v1~1": (1.0, 2.0), "v1~2": (1.0, 2.0)}
    roster.forget(["v1"])
    assert not roster.hosts_agent("vehicles", "v1~1") and roster.with_ghosts({}) == {}


def test_relayed_frames_come_from_an_agent_of_the_host_and_may_name_anyone() -> None:
    ev = f.ev_request("e1", seq=4)
    done = wire.Done(host="vehicles", k=1, relayed={
        "v1": wire.pack_frames([ev]),  # its radio sends the EV's frame again
        "itc": wire.pack_frames([ev]),  # not an agent of this host
        "v2": msgspec.Raw(b"[1]")})  # malformed
    answers = collect_answers({"vehicles": wire.decode_done(wire.encode(done))}, _roster(),
                              frozenset())
    assert answers.relayed == [("v1", [ev])] and not answers.frames
    assert answers.rejected == {FOREIGN_SENDER: 1, MALFORMED_FRAMES: 1}
    plain = wire.encode(wire.Done(host="vehicles", k=1))
    assert b"relayed" not in plain  # none: not encoded
