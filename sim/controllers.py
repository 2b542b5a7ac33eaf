"""The controllers of the comparison, each described once: the one registry.

A `ControllerSpec` says everything the rest of the program needs to know about a
controller: the agent its ITC host runs, how its vehicles cross the junction (and so
which vehicle agents they get), what the junction's signal head is for, and whether it
needs a traffic light at all. Everything that used to be a special case by name (the
hosts, the config check, the scenario files) asks the spec instead.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from agents.ev import EvAgent
from agents.vehicle import VehicleAgent, VehicleAgentConfig
from agents.vtl_pic import VtlPicVehicle
from comms.agent import Agent
from comms.junction_map import JunctionMap
from comms.wire import Spawn
from itc.actuated import SumoActuated
from itc.agent import ItcAgent
from itc.config import ItcConfig
from itc.controller import Controller
from itc.etlsa import EtlsaController
from itc.fixed import FixedTimeController
from itc.vtl_ev import VtlEvController
from itc.vtl_pic import VirtualLightDisplay

# How the vehicles cross: by a light they see (SUMO makes them obey the junction's
# signal head), by a reservation from the ITC (an unsignalled junction: no valid slot,
# no crossing), or by the virtual light that the cars run among themselves.
Crossing = Literal["light", "reservation", "virtual-light"]
# What the junction's signal head is: a physical light the ITC sets; SUMO's own program
# (controller `actuated`); the display of the virtual light; dark (none: the ITC shows
# green on every link so that SUMO arbitrates nothing).
SignalHead = Literal["itc", "sumo", "display", "dark"]


@dataclass(frozen=True)
class VehicleContext:
    """What a vehicle host knows before any vehicle comes: static map data and config."""

    jmap: JunctionMap
    agents: VehicleAgentConfig
    step_ns: int

    @property
    def turns(self) -> dict[tuple[str, str], str]:
        return {(m.from_edge, m.to_edge): m.turn for m in self.jmap.movements}

    @property
    def line_speeds(self) -> dict[tuple[str, str], float]:
        return {(m.from_edge, m.to_edge): m.speed_mps for m in self.jmap.movements}

    @property
    def turn_lanes(self) -> frozenset[tuple[str, str]]:
        return frozenset((m.from_lane, m.to_edge) for m in self.jmap.movements)


VehicleFactory = Callable[[Spawn, int], Agent]  # (spawn, step of departure) -> its agent
ControllerFactory = Callable[[JunctionMap, ItcConfig, int], Controller]


@dataclass(frozen=True)
class ControllerSpec:
    name: str
    summary: str  # one line, for --help and docs
    crossing: Crossing
    signal_head: SignalHead
    controller: ControllerFactory | None  # the ITC's controller; None: the ITC displays

    @property
    def needs_light(self) -> bool:
        """Whether the junction must have a traffic light (a signal head SUMO shows)."""
        return self.signal_head != "dark"

    def itc_agent(self, jmap: JunctionMap, config: ItcConfig, step_ns: int) -> Agent:
        """The agent of the road-side unit."""
        if self.controller is None:
            return VirtualLightDisplay(jmap)
        return ItcAgent(jmap, self.controller(jmap, config, step_ns), config)

    def vehicle_factory(self, ctx: VehicleContext) -> VehicleFactory:
        """How a vehicle host makes the agent of each vehicle that departs."""
        turns, line_speeds, turn_lanes = ctx.turns, ctx.line_speeds, ctx.turn_lanes
        reservation = self.crossing == "reservation"
        virtual = self.crossing == "virtual-light"

        def make(spawn: Spawn, k: int) -> Agent:
            if virtual and spawn.station_type != "ev":
                return VtlPicVehicle(spawn, ctx.agents, ctx.step_ns, k, turns, ctx.jmap,
                                     ctx.agents.vtl_pic)
            cls = EvAgent if spawn.station_type == "ev" else VehicleAgent
            return cls(spawn, ctx.agents, ctx.step_ns, k, turns, reservation, line_speeds,
                       turn_lanes)

        return make


CONTROLLERS: dict[str, ControllerSpec] = {spec.name: spec for spec in (
    ControllerSpec("fixed", "two-phase fixed-time light", "light", "itc",
                   FixedTimeController),
    ControllerSpec("actuated", "SUMO's own gap-actuated light, no radio", "light", "sumo",
                   SumoActuated),
    ControllerSpec("etlsa", "adaptive light from beacons, EV pre-emption", "light", "itc",
                   EtlsaController),
    ControllerSpec("vtl-ev", "platoons and reservations with EV priority, no signal phases",
                   "reservation", "dark", VtlEvController),
    ControllerSpec("vtl-pic", "a virtual light run by an elected car, EV priority",
                   "virtual-light", "display", None),
)}


def controller_names() -> tuple[str, ...]:
    return tuple(sorted(CONTROLLERS))


def controller_spec(name: str) -> ControllerSpec:
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; choose one of: "
                         f"{', '.join(controller_names())}") from None
