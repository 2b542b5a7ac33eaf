"""A step's answers, checked: what each host may send, command and listen to.

`collect_answers` is pure: given every host's Done of a step and the roster, it keeps
what each host may say (frames and listen sets of its own agents, commands for its own
vehicles, the light from the host of the road-side unit that drives it) and counts the
rest by reason. Recording and applying them are the pipeline's later, separate steps.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field

import msgspec
from msgspec import UNSET

from comms import wire
from comms.frames import AnyFrame, Frame
from comms.security.envelope import SecurityReport
from sim.pipeline.roster import Roster

log = logging.getLogger(__name__)

# Why an answer's part was not accepted (summary radio.rejected, /v2x/rejected).
MALFORMED_FRAMES = "malformed_frames"  # a frame (or a frame list) that does not decode
FOREIGN_SENDER = "foreign_sender"  # a frame whose sender is not an agent of that host
FOREIGN_COMMAND = "foreign_command"  # a command for a vehicle (or light) not the host's
FOREIGN_LISTENER = "foreign_listener"  # a listen set for an agent not the host's


@dataclass
class Answers:
    """The accepted parts of one step's answers, host by host in name order."""

    frames: list[Frame] = field(default_factory=list)
    frames_json: list[bytes] = field(default_factory=list)  # each host's, as array content
    commands: dict[str, list[wire.AnyCommand]] = field(default_factory=dict)  # by host
    listening: list[wire.Listening] = field(default_factory=list)
    logs: list[wire.AgentLog] = field(default_factory=list)
    rejected: Counter[str] = field(default_factory=Counter)
    security: list[SecurityReport] = field(default_factory=list)  # a secured run's verdicts
    # Frames of other stations an agent's radio sent again (an attacker's replay): by the
    # agent whose radio sent them, in host and agent order.
    relayed: list[tuple[str, list[Frame]]] = field(default_factory=list)

    def merge(self, other: Answers) -> None:
        """Add a later round's answers (an event tick's) to these."""
        self.frames.extend(other.frames)
        self.frames_json.extend(other.frames_json)
        for host, commands in other.commands.items():
            self.commands.setdefault(host, []).extend(commands)
        self.listening.extend(other.listening)
        self.logs.extend(other.logs)
        self.rejected.update(other.rejected)
        self.security.extend(other.security)
        self.relayed.extend(other.relayed)

    @property
    def all_commands(self) -> list[wire.AnyCommand]:
        return [c for host in sorted(self.commands) for c in self.commands[host]]


def collect_answers(dones: Mapping[str, wire.Done], roster: Roster,
                    light_hosts: frozenset[str]) -> Answers:
    """Every host's answer, checked against the roster; light_hosts may set a light."""
    out = Answers()
    for host in sorted(dones):
        done = dones[host]
        for change in done.listening:
            if roster.hosts_agent(host, change.agent_id):
                out.listening.append(change)
            else:
                out.rejected[FOREIGN_LISTENER] += 1
        _take_frames(host, done, roster, out)
        _take_relayed(host, done, roster, out)
        accepted = [c for c in done.commands if _may_command(host, c, roster, light_hosts)]
        out.rejected[FOREIGN_COMMAND] += len(done.commands) - len(accepted)
        if accepted:
            out.commands[host] = accepted
        out.logs.extend(done.logs)
        out.rejected.update(done.rejected)  # what its decoders refused (damaged frames)
        if done.security is not UNSET:  # a secured run: what its security did
            out.security.append(done.security)
    out.rejected = +out.rejected  # no zero counts
    return out


def _take_frames(host: str, done: wire.Done, roster: Roster, out: Answers) -> None:
    """The frames of one host's Done; a malformed frame or a foreign sender is rejected."""
    frames, whole = _decoded_frames(host, done, out)
    own = [f for f in frames if roster.hosts_agent(host, f.sender_id)]
    out.rejected[FOREIGN_SENDER] += len(frames) - len(own)
    if own:
        # As received when all are accepted: the recorder stores them without re-encoding.
        raw = bytes(done.frames).strip()[1:-1] if whole and len(own) == len(frames) else (
            wire.encode_frames(own)[1:-1])
        out.frames_json.append(raw)
        out.frames.extend(own)


def _take_relayed(host: str, done: wire.Done, roster: Roster, out: Answers) -> None:
    """The frames its agents' radios sent again, from agents of that host only; they may
    name any sender (they are another's frames, as they were)."""
    if done.relayed is UNSET:
        return
    for radio in sorted(done.relayed):
        frames, _ = _decoded_frames(host, done, out, done.relayed[radio])
        if not roster.hosts_agent(host, radio):
            out.rejected[FOREIGN_SENDER] += len(frames)
        elif frames:
            out.relayed.append((radio, list(frames)))


def _decoded_frames(host: str, done: wire.Done, out: Answers, raw: msgspec.Raw | None = None,
                    ) -> tuple[list[AnyFrame], bool]:
    """The frames of a Done (or its raw list `raw`) that decode, and whether all did. When
    the list does not decode as a whole, its frames are decoded one by one: a malformed
    frame (one outside the frames' domain, say) is counted and dropped alone, not with its
    host's others."""
    raw = done.frames if raw is None else raw
    try:
        return wire.unpack_frames(raw), True
    except msgspec.DecodeError as exc:  # ValidationError is one too
        log.warning("host %s sent malformed frames in step %d: %s", host, done.k, exc)
    try:
        items = wire.split_frames(raw)
    except msgspec.DecodeError:  # not even a list of JSON values
        out.rejected[MALFORMED_FRAMES] += 1
        return [], False
    frames = []
    for item in items:
        try:
            frames.append(wire.decode_frame(item))
        except msgspec.DecodeError:
            out.rejected[MALFORMED_FRAMES] += 1
    return frames, False


def _may_command(host: str, cmd: wire.AnyCommand, roster: Roster,
                 light_hosts: frozenset[str]) -> bool:
    if isinstance(cmd, wire.SetLight):
        return host in light_hosts
    return roster.hosts_agent(host, cmd.vehicle_id)
