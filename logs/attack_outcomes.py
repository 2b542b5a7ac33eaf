"""What attackers got through (docs/attacks.md, "What a study counts"), from the records.

A sink like the metrics: fed the run's records, it counts, per kind of lie, the copies
that reached a receiver and those its host refused (a secured run's rejections,
/v2x/security); the rest were handed to the receiver's agent. The kinds of lie, told
apart by the ground truth, never by what a frame claims of itself:

- spoofed EV claims: frames that claim station type `ev` from a sender that did not
  depart as an EV (/sim/departed; a Sybil's ghost never did);
- forged road-side unit frames: frames that claim station type `rsu` from a vehicle
  or a ghost;
- replayed frames: copies of another station's frame that an attacker sent again
  (/v2x/relayed): the copies that left with the replay, not the original's.

A copy that reached its receiver and was not refused counts as accepted (a receiver that
left in between is not told apart; a beacon whose claimed role its host refused,
`role_refused`, counts as refused: it was handed over as a car's, its lie not believed);
those accepted by the ITC, whose decisions they sway, are counted apart too
(`<lie>_accepted_itc`). Nothing is counted, and the summary has none of these keys, in a
run without attackers (no `attack` log on /agents/log).
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import msgspec

from logs import records as r

ITC_ID = "itc"  # itc.agent.ITC_ID
ATTACK_LOG_TOPIC = "attack"  # agents.attacks.LOG_TOPIC (logs does not import agents)
GHOST_SEP = "~"  # agents.attacks.GHOST_SEP
LIES = ("spoofed_ev", "forged_rsu", "replayed")
Key = tuple[str, int]  # (sender, seq)


class AttackOutcomes:
    def __init__(self) -> None:
        self._ev: set[str] = set()  # the vehicles that departed as EVs
        self._vehicles: set[str] = set()
        self._attacked = False
        self._lie: dict[Key, str] = {}  # a lying frame's kind of lie
        self._replays: set[tuple[str, int, int]] = set()  # (sender, seq, sent_ns)
        self._delivered: Counter[str] = Counter()
        self._refused: Counter[str] = Counter()

    @property
    def reads_copies(self) -> bool:
        """Whether a record of copies delivered could count here (a lie was sent)."""
        return bool(self._lie)

    def __call__(self, topic: str, record: msgspec.Struct, t_ns: int) -> None:
        handler = getattr(self, "_on_" + type(record).__name__, None)
        if handler is not None:
            handler(record, t_ns)

    def _on_Departed(self, rec: r.Departed, t_ns: int) -> None:
        for spawn in rec.vehicles:
            self._vehicles.add(spawn.vehicle_id)
            if spawn.station_type == "ev":
                self._ev.add(spawn.vehicle_id)

    def _on_AgentLogs(self, rec: r.AgentLogs, t_ns: int) -> None:
        if not self._attacked:
            self._attacked = any(log.topic == ATTACK_LOG_TOPIC for log in rec.logs)

    def _on_Transmitted(self, rec: r.Transmitted, t_ns: int) -> None:
        if not self._attacked:
            return
        for frame in rec.frames:
            claim, sender = frame.station_type, frame.sender_id
            if claim == "ev" and sender not in self._ev:
                self._lie[(sender, frame.seq)] = "spoofed_ev"
            elif claim == "rsu" and (sender in self._vehicles or GHOST_SEP in sender):
                self._lie[(sender, frame.seq)] = "forged_rsu"

    def _on_Relayed(self, rec: r.Relayed, t_ns: int) -> None:
        for frame, sent_ns in zip(rec.frames, rec.sent_ns, strict=True):
            self._replays.add((frame.sender_id, frame.seq, sent_ns))
            self._lie.setdefault((frame.sender_id, frame.seq), "replayed")

    def _on_Delivered(self, rec: r.Delivered, t_ns: int) -> None:
        if not self._lie:
            return
        lie, replays = self._lie, self._replays
        sent = rec.sent_ns or [0] * len(rec.sender)
        for sender, seq, sent_ns, receiver in zip(rec.sender, rec.seq, sent, rec.receiver,
                                                  strict=True):
            kind = lie.get((sender, seq))
            if kind is None:
                continue
            if kind == "replayed" and (sender, seq, sent_ns) not in replays:
                continue  # the original's copy
            self._delivered[kind] += 1
            if receiver == ITC_ID:
                self._delivered[kind + "_itc"] += 1

    def _on_SecurityVerdicts(self, rec: r.SecurityVerdicts, t_ns: int) -> None:
        if not self._lie:
            return
        for sender, seq, receiver, verdict in zip(rec.sender, rec.seq, rec.receiver,
                                                  rec.verdict, strict=True):
            kind = self._lie.get((sender, seq))
            # A replay's copy is refused as a replay or stale: the original's is taken.
            if kind is not None and (kind != "replayed" or verdict in ("replay", "stale")):
                self._refused[kind] += 1
                if receiver == ITC_ID:
                    self._refused[kind + "_itc"] += 1

    def summary(self) -> dict[str, Any]:
        """Per kind of lie, the copies delivered and those accepted; nothing without
        attackers."""
        if not self._attacked:
            return {}
        out: dict[str, Any] = {}
        for kind in LIES:
            out[f"{kind}_delivered"] = self._delivered[kind]
            out[f"{kind}_accepted"] = self._accepted(kind)
            out[f"{kind}_accepted_itc"] = self._accepted(kind + "_itc")
        return out

    def _accepted(self, counter: str) -> int:
        return max(self._delivered[counter] - self._refused[counter], 0)
