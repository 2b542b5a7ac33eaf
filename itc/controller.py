"""The controller interface and the registry of controllers by name (docs/design.md §7).

A controller is pure logic: each step it gets the ITC's view (what arrived over
the channel) and decides frames to send and, for a physical light, the light
state. It never imports libsumo or zenoh; it owns its own state.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from comms.frames import Frame
from comms.junction_map import JunctionMap
from comms.radio import Radio
from itc.config import ItcConfig
from itc.view import ItcView


@dataclass
class Decision:
    frames: list[Frame] = field(default_factory=list)
    light_state: str | None = None  # None: leave the light as it is
    log: dict[str, object] | None = None  # a record of what was decided and why
    platoons_ended: list[dict[str, object]] = field(default_factory=list)  # for the metrics


class Controller(Protocol):
    name: str

    def step(self, view: ItcView, radio: Radio, xy: tuple[float, float]) -> Decision: ...


ControllerFactory = Callable[[JunctionMap, ItcConfig, int], Controller]  # (map, config, step_ns)

_REGISTRY: dict[str, ControllerFactory] = {}

# Controllers of an unsignalled junction: vehicles cross only on a reservation.
RESERVATION_CONTROLLERS = frozenset({"vtl-ev"})


def needs_reservation(name: str) -> bool:
    return name in RESERVATION_CONTROLLERS


def register(name: str) -> Callable[[ControllerFactory], ControllerFactory]:
    def add(factory: ControllerFactory) -> ControllerFactory:
        _REGISTRY[name] = factory
        return factory

    return add


def controller_names() -> tuple[str, ...]:
    _load_builtins()
    return tuple(sorted(_REGISTRY))


def make_controller(name: str, jmap: JunctionMap, config: ItcConfig, step_ns: int) -> Controller:
    _load_builtins()
    if name not in _REGISTRY:
        known = ", ".join(sorted(_REGISTRY))
        raise ValueError(f"unknown controller {name!r}; choose one of: {known}")
    return _REGISTRY[name](jmap, config, step_ns)


def _load_builtins() -> None:
    from itc import actuated, etlsa, fixed, vtl_ev, vtl_pic  # noqa: F401  (they register themselves)
