"""Misbehaviour detection scored against the ground truth of who attacked (docs/detection.md).

Both come from `/agents/log`: the attackers' own entries (topic `attack`: when each
attacker's attack started and ended, and a Sybil's ghosts) and the ITC's verdicts (topic
`detection`: a sender `heard`, `flagged` with the checks that failed, `cleared`, `lost`).
Per attack:

- an attacker is *heard* if the ITC heard it, or one of its ghosts, during its window,
  and *detected* if the ITC flagged it or one of its ghosts during its window;
- `tp_rate`: detected / heard (null when none was heard);
- time to detection: from when the ITC first heard it in its window (or the window's
  start, if heard before) to its first flag in the window, s; mean and largest.

For the run: `honest_senders`, those heard that were never an attacker nor a ghost;
`honest_flagged`, those of them flagged at least once; `fp_rate`, their share. With one
attack per run (experiments/attacks.toml) these are the attack's false positives.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from comms.wire import AgentLog

ATTACK_TOPIC = "attack"  # agents.attacks.LOG_TOPIC
DETECTION_TOPIC = "detection"  # itc.misbehaviour.LOG_TOPIC


@dataclass
class _Attacker:
    start_ns: int
    end_ns: float = math.inf  # no end logged: it left in its window, or the run ended
    identities: set[str] = field(default_factory=set)  # its id and its ghosts'


@dataclass
class _Attack:
    kind: str
    attackers: dict[str, _Attacker] = field(default_factory=dict)


@dataclass
class _Sender:
    heard: list[list[float]] = field(default_factory=list)  # [from, to) intervals, ns
    flags: list[tuple[int, tuple[str, ...]]] = field(default_factory=list)  # (t, checks)
    beacons: int = 0
    failed: int = 0


class Detection:
    """An accumulator of the detection entries and the attackers' ground truth."""

    def __init__(self) -> None:
        self.mode: str | None = None  # set by the ITC's "on" entry: detection ran
        self._attacks: dict[str, _Attack] = {}
        self._senders: dict[str, _Sender] = {}

    @property
    def on(self) -> bool:
        return self.mode is not None

    def add(self, entry: AgentLog) -> None:
        if entry.topic == ATTACK_TOPIC:
            self._add_attack(entry)
        elif entry.topic == DETECTION_TOPIC:
            self._add_verdict(entry.data)

    def _add_attack(self, entry: AgentLog) -> None:
        data = entry.data
        attack = self._attacks.setdefault(str(data["attack"]), _Attack(str(data["kind"])))
        t_ns = int(data["t_ns"])
        if data["event"] == "start":
            ghosts = [str(g) for g in data.get("ghosts", [])]
            attack.attackers[entry.agent_id] = _Attacker(t_ns, identities={entry.agent_id,
                                                                            *ghosts})
        elif entry.agent_id in attack.attackers:
            attack.attackers[entry.agent_id].end_ns = t_ns

    def _add_verdict(self, data: dict[str, Any]) -> None:
        event = data["event"]
        if event == "on":
            self.mode = str(data["mode"])
            return
        sender = self._senders.setdefault(str(data["sender"]), _Sender())
        t_ns = int(data["t_ns"])
        if event == "heard":
            sender.heard.append([t_ns, math.inf])
        elif event == "lost":
            if sender.heard:
                sender.heard[-1][1] = t_ns
            sender.beacons += int(data.get("beacons", 0))
            sender.failed += int(data.get("failed", 0))
        elif event == "flagged":
            sender.flags.append((t_ns, tuple(data.get("checks", ()))))

    # -- scoring --------------------------------------------------------------------
    def _first_heard(self, ids: set[str], start: float, end: float) -> float | None:
        """When the ITC first heard one of ids in [start, end): the window's start if it
        was heard already then."""
        times = [max(a, start) for vid in ids if vid in self._senders
                 for a, b in self._senders[vid].heard if a < end and b > start]
        return min(times, default=None)

    def _flags_in(self, ids: set[str], start: float,
                  end: float) -> list[tuple[int, tuple[str, ...]]]:
        return sorted(f for vid in ids if vid in self._senders
                      for f in self._senders[vid].flags if start <= f[0] < end)

    def _attack_summary(self, attack: _Attack) -> dict[str, Any]:
        heard = detected = 0
        delays_s: list[float] = []
        checks: Counter[str] = Counter()
        for attacker in attack.attackers.values():
            first = self._first_heard(attacker.identities, attacker.start_ns, attacker.end_ns)
            if first is None:
                continue
            heard += 1
            flags = self._flags_in(attacker.identities, attacker.start_ns, attacker.end_ns)
            if flags:
                detected += 1
                delays_s.append(max(flags[0][0] - first, 0.0) / 1e9)
                for _, failed in flags:
                    checks.update(failed)
        return {
            "kind": attack.kind,
            "attackers": len(attack.attackers),
            "heard": heard,
            "detected": detected,
            "tp_rate": detected / heard if heard else None,
            "mean_time_to_detect_s": sum(delays_s) / len(delays_s) if delays_s else None,
            "max_time_to_detect_s": max(delays_s, default=None),
            "checks": dict(sorted(checks.items())),
        }

    def summary(self) -> dict[str, Any]:
        """The detection figures of the run (call only when `on`)."""
        attackers = {vid for a in self._attacks.values() for att in a.attackers.values()
                     for vid in att.identities}
        honest = {vid: s for vid, s in self._senders.items()
                  if vid not in attackers and s.heard}
        flagged = [s for s in honest.values() if s.flags]
        honest_checks: Counter[str] = Counter(c for s in flagged for _, f in s.flags
                                              for c in f)
        attacks = {name: self._attack_summary(a) for name, a in sorted(self._attacks.items())}
        heard = sum(a["heard"] for a in attacks.values())
        detected = sum(a["detected"] for a in attacks.values())
        return {
            "mode": self.mode,
            "senders_heard": sum(1 for s in self._senders.values() if s.heard),
            "honest_senders": len(honest),
            "honest_flagged": len(flagged),
            "fp_rate": len(flagged) / len(honest) if honest else None,
            "tp_rate": detected / heard if heard else None,
            "honest_checks": dict(sorted(honest_checks.items())),
            "beacons_checked": sum(s.beacons for s in self._senders.values()),
            "beacons_failed": sum(s.failed for s in self._senders.values()),
            "attacks": attacks,
        }
