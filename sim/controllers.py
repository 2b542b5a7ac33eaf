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
from agents.junction import Crossing, JunctionKnowledge
from agents.vehicle import VehicleAgent, VehicleAgentConfig
from agents.vtl_pic import VtlPicVehicle
from comms.agent import Agent
from comms.junction_map import JunctionMap
from comms.kinematics import VehicleLimits
from comms.signal_groups import link_count
from comms.wire import Spawn
from itc.actuated import SumoActuated
from itc.agent import ItcAgent
from itc.config import ItcConfig
from itc.controller import Controller
from itc.etlsa import EtlsaController
from itc.fixed import FixedTimeController
from itc.vtl_ev import VtlEvController
from itc.vtl_pic import VirtualLightMonitor

# What the junction's signal head is: a physical light the ITC sets; SUMO's own program
# (controller `actuated`); none (dark: SUMO shows green on every link, so that it
# arbitrates nothing, and the vehicles cross by reservation); or the cars' own displays
# (virtual: each car obeys the light it heard itself; SUMO's head shows, lane by lane,
# the display of the car nearest the line, sim.sumo.driver).
SignalHead = Literal["itc", "sumo", "dark", "virtual"]


@dataclass(frozen=True)
class VehicleContext:
    """What a vehicle host knows before any vehicle comes: static map data and config."""

    jmap: JunctionMap
    agents: VehicleAgentConfig
    step_ns: int


VehicleFactory = Callable[[Spawn, int], Agent]  # (spawn, step of departure) -> its agent
# (the junction's map, the ITC's config, the step in ns, the fleet's limits) -> controller
ControllerFactory = Callable[[JunctionMap, ItcConfig, int, VehicleLimits], Controller]


def _fleet_blind(cls: Callable[[JunctionMap, ItcConfig, int], Controller]) -> ControllerFactory:
    """A controller that plans nothing on the vehicles' kinematics (a light)."""
    return lambda jmap, config, step_ns, _fleet: cls(jmap, config, step_ns)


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

    def static_light(self, jmap: JunctionMap) -> str:
        """What SUMO's signal head shows for the whole run, set at the start ("": it is
        set during the run, by the ITC or by SUMO's own program)."""
        if not jmap.tls_id:
            return ""
        if self.signal_head == "dark":
            return "G" * link_count(jmap)
        return ""

    def itc_agent(self, jmap: JunctionMap, config: ItcConfig, step_ns: int,
                  fleet: VehicleLimits, restarted: bool = False) -> Agent:
        """The agent of the road-side unit; `restarted`: made anew after an outage that
        lost its state (it then knows neither the light shown nor the slots granted)."""
        if self.controller is None:
            return VirtualLightMonitor(jmap)
        return ItcAgent(jmap, self.controller(jmap, config, step_ns, fleet), config,
                        restarted=restarted)

    def vehicle_factory(self, ctx: VehicleContext) -> VehicleFactory:
        """How a vehicle host makes the agent of each vehicle that departs."""
        junction = JunctionKnowledge.from_map(ctx.jmap)
        crossing = self.crossing

        def make(spawn: Spawn, k: int) -> Agent:
            if crossing == "virtual-light" and spawn.station_type != "ev":
                return VtlPicVehicle(spawn, ctx.agents, ctx.step_ns, k, junction, ctx.jmap,
                                     ctx.agents.vtl_pic)
            cls = EvAgent if spawn.station_type == "ev" else VehicleAgent
            return cls(spawn, ctx.agents, ctx.step_ns, k, junction, crossing)

        return make


CONTROLLERS: dict[str, ControllerSpec] = {spec.name: spec for spec in (
    ControllerSpec("fixed", "two-phase fixed-time light", "light", "itc",
                   _fleet_blind(FixedTimeController)),
    ControllerSpec("actuated", "SUMO's own gap-actuated light, no radio", "light", "sumo",
                   _fleet_blind(SumoActuated)),
    ControllerSpec("etlsa", "adaptive light from beacons, EV pre-emption", "light", "itc",
                   _fleet_blind(EtlsaController)),
    ControllerSpec("vtl-ev", "platoons and reservations with EV priority, no signal phases",
                   "reservation", "dark", VtlEvController),
    ControllerSpec("vtl-pic", "a virtual light run by an elected car, EV priority",
                   "virtual-light", "virtual", None),
)}


def controller_names() -> tuple[str, ...]:
    return tuple(sorted(CONTROLLERS))


def controller_spec(name: str) -> ControllerSpec:
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; choose one of: "
                         f"{', '.join(controller_names())}") from None
