"""The controller interface (docs/design.md §7); the registry by name is sim.controllers.

A controller is pure logic: each step it gets the ITC's view (what arrived over
the channel) and decides frames to send and, for a physical light, the light
state. It never imports libsumo or zenoh; it owns its own state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from comms.frames import Frame
from comms.radio import Radio
from itc.view import ItcView


@dataclass
class Decision:
    frames: list[Frame] = field(default_factory=list)
    light_state: str | None = None  # None: leave the light as it is
    log: dict[str, object] | None = None  # a record of what was decided and why
    platoons_ended: list[dict[str, object]] = field(default_factory=list)  # for the metrics


class Controller(Protocol):
    name: str
    # Frame types it answers at their arrival, within the step (an EvRequest's EvAck): the
    # ITC then runs it at that time too (optional attribute; default none).
    # reacts_to: tuple[str, ...]

    def step(self, view: ItcView, radio: Radio, xy: tuple[float, float]) -> Decision: ...
