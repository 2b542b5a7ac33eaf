"""The contract between an agent host and its agents (vehicles, EVs, the ITC).

An agent sees, per step, only its own ground truth (if it is a vehicle) and
the frames the channel delivered to it; it answers with frames to transmit,
actuation commands for its own vehicle (or, for the ITC, its light), and
diagnostics. It never sees another vehicle's state or the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from comms.frames import Frame
from comms.wire import AgentLog, AnyCommand, VehicleState


@dataclass(slots=True)
class StepInput:
    k: int
    t_ns: int  # the agent's time: the step's, or, in an event, its frames' arrival
    state: VehicleState | None  # own ground truth; None for road-side units
    inbox: tuple[Frame, ...]  # in order of (arrival time, sender, seq)
    event: bool = False  # a reaction to frames within the step, not the step's own run


@dataclass(slots=True)
class StepOutput:
    frames: list[Frame] = field(default_factory=list)
    commands: list[AnyCommand] = field(default_factory=list)
    logs: list[AgentLog] = field(default_factory=list)
    # Frames of other stations its radio sends again as they were (an attacker's replay,
    # agents.attacks): not signed by its host, placed on the air where it is.
    relayed: list[Frame] = field(default_factory=list)


class Agent(Protocol):
    agent_id: str
    # Topics this agent's radio receives: frame type names ("Beacon"), or a type narrowed
    # to one station type of sender ("Beacon:ev"). An agent may change them in step():
    # the host reports the change and the air applies it from that step's frames on.
    listens: tuple[str, ...]
    # Frame types it reacts to at their arrival, within the step (optional; default none).
    # In an event its step() gets only those frames, with event=True and t_ns their
    # arrival; it should only react (no periodic sending: that belongs to its steps).
    # reacts: tuple[str, ...]

    def step(self, step: StepInput) -> StepOutput: ...
