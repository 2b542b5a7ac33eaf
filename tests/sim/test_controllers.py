"""The one registry of controllers: every controller described once, chosen by name."""

from __future__ import annotations

import pytest

from agents.ev import EvAgent
from agents.vehicle import VehicleAgent, VehicleAgentConfig
from agents.vtl_pic import VtlPicVehicle
from itc.agent import ItcAgent
from itc.config import ItcConfig
from itc.etlsa import EtlsaController
from itc.fixed import FixedTimeController
from itc.vtl_ev import VtlEvController
from itc.vtl_pic import VirtualLightMonitor
from sim.controllers import CONTROLLERS, VehicleContext, controller_names, controller_spec
from tests import factories as f

STEP = f.STEP_NS
CTX = VehicleContext(jmap=f.junction_map(), agents=VehicleAgentConfig(), step_ns=STEP)


def test_every_controller_of_the_comparison_is_registered_once() -> None:
    assert controller_names() == ("actuated", "etlsa", "fixed", "vtl-ev", "vtl-pic")
    assert all(name == spec.name for name, spec in CONTROLLERS.items())


def test_an_unknown_name_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match="unknown controller 'nope'.*actuated, etlsa, fixed"):
        controller_spec("nope")


@pytest.mark.parametrize(("name", "controller"), [
    ("fixed", FixedTimeController), ("etlsa", EtlsaController), ("vtl-ev", VtlEvController)])
def test_the_itc_runs_the_controller_of_its_spec(name: str, controller: type) -> None:
    agent = controller_spec(name).itc_agent(f.junction_map(), ItcConfig(), STEP, f.FLEET)
    assert isinstance(agent, ItcAgent)
    assert isinstance(agent.controller, controller)


def test_vtl_pic_has_no_itc_controller_only_the_monitor() -> None:
    agent = controller_spec("vtl-pic").itc_agent(f.junction_map(), ItcConfig(), STEP, f.FLEET)
    assert isinstance(agent, VirtualLightMonitor)


@pytest.mark.parametrize(("name", "car", "reserved"), [
    ("fixed", VehicleAgent, False), ("etlsa", VehicleAgent, False),
    ("actuated", VehicleAgent, False), ("vtl-ev", VehicleAgent, True),
    ("vtl-pic", VtlPicVehicle, False)])
def test_vehicles_get_the_agents_of_how_they_cross(name: str, car: type, reserved: bool,
                                                   ) -> None:
    make = controller_spec(name).vehicle_factory(CTX)
    agent = make(f.spawn("v1"), 3)
    assert type(agent) is car
    ev = make(f.spawn("ev1", station="ev"), 3)
    assert type(ev) is EvAgent
    assert ev.reservation_required is reserved


def test_only_the_reservation_controller_runs_on_a_dark_junction() -> None:
    dark = [n for n in controller_names() if not controller_spec(n).needs_light]
    assert dark == ["vtl-ev"]
