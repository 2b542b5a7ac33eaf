"""A car that claims to be an EV gets no priority from a secured ITC; a real EV does.

The ITC's host screens what its agent is handed (comms.security.layer): the car's
beacons claiming station type "ev" and its EvRequest carry a car's certificate, which
permits neither, so the ITC never sees them. Without security the same car gets the ack
and the priority: that is the attack the signatures stop.
"""

from __future__ import annotations

import msgspec
import pytest

from agents.host import AgentHost
from comms.frames import EvAck, Frame
from comms.security import policy as p
from comms.security.authority import Authority
from comms.security.layer import SecurityLayer
from comms.security.policy import SecurityConfig
from comms.wire import Delivery, Tick, unpack_frames
from itc.agent import ItcAgent
from itc.config import ItcConfig
from sim.controllers import controller_spec
from tests import factories as f

STEP = f.STEP_NS
WEST_XY = (-60.0, -1.6)
CONTROLLERS = ("etlsa", "vtl-ev")


def _ev_traffic(sender: str, k: int) -> list[Frame]:
    """What an EV (or a car posing as one) on W_in sends in step k: beacons claiming the
    EV role, and from 1 s on an EvRequest each 0.5 s."""
    t = k * STEP
    out: list[Frame] = [f.beacon(sender, seq=2 * k, t_ns=t, xy=WEST_XY, station="ev",
                                 lane_id="W_in_0", heading_deg=90.0, next_edge_id="E_out",
                                 speed_mps=0.0, dist_to_stop_m=50.0)]
    if k >= 10 and k % 5 == 0:
        out.append(msgspec.structs.replace(f.ev_request(sender, seq=2 * k + 1, t_ns=t),
                                           lane_id="W_in_0", dist_to_stop_m=50.0))
    return out


class _Junction:
    """The ITC's host of one controller, fed the traffic one vehicle host signs."""

    def __init__(self, controller: str, mode: str, station: str) -> None:
        spec = controller_spec(controller)
        jmap = f.junction_map()
        self.agent = spec.itc_agent(jmap, ItcConfig(), STEP, f.FLEET)
        assert isinstance(self.agent, ItcAgent)
        self.itc: SecurityLayer | None = None
        self.vehicles: SecurityLayer | None = None
        if mode != "off":
            authority = Authority(SecurityConfig(mode=mode), 1)  # type: ignore[arg-type]
            self.itc = SecurityLayer(authority.host(("itc",)))
            self.vehicles = SecurityLayer(authority.host(vehicles=True))
            self.vehicles.enrol("x9", station, 0)  # x9's certificate: a car's, or an EV's
        self.host = AgentHost("itc", fixed_agents=[self.agent], security=self.itc)
        self.acks: list[EvAck] = []
        self.verdicts: dict[str, int] = {}

    def run(self, steps: int) -> None:
        for k in range(steps):
            sent = _ev_traffic("x9", k)
            if self.vehicles is not None:
                sent = self.vehicles.sign("x9", sent)
            deliveries = tuple(Delivery(arrival_t_ns=(k + 1) * STEP - 98 * f.NS_PER_MS,
                                        to=(0,), frame=x) for x in sent)  # type: ignore[arg-type]
            done = self.host.handle(Tick(k=k + 1, t_ns=(k + 1) * STEP, receivers=("itc",),
                                         deliveries=deliveries))
            self.acks += [x for x in unpack_frames(done.frames) if isinstance(x, EvAck)]
            if not isinstance(done.security, msgspec.UnsetType):
                for verdict, n in done.security.verdicts.items():
                    self.verdicts[verdict] = self.verdicts.get(verdict, 0) + n

    @property
    def sees_an_ev(self) -> bool:
        view = self.agent.view
        return bool(view.ev_requests) or any(v.is_ev for v in view.vehicles.values())


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("mode", ["signed", "modelled"])
def test_a_car_claiming_the_ev_role_gets_no_ack_and_no_priority(controller: str,
                                                                mode: str) -> None:
    junction = _Junction(controller, mode, station="car")
    junction.run(40)
    assert junction.acks == []
    assert not junction.sees_an_ev
    # Every request is refused; every beacon's EV claim too, the beacon taken as a car's:
    # the ITC knows the car is there, and plans it as a car (SAE J3287's SSP check).
    assert junction.verdicts == {p.NO_PERMISSION: 6, p.ROLE_REFUSED: 40}
    assert "x9" in junction.agent.view.vehicles


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("mode", ["signed", "modelled"])
def test_a_real_ev_gets_its_ack_and_priority(controller: str, mode: str) -> None:
    junction = _Junction(controller, mode, station="ev")
    junction.run(40)
    assert [(a.ev_id, a.request_seq) for a in junction.acks][:1] == [("x9", 21)]
    assert junction.sees_an_ev
    assert junction.verdicts == {p.ACCEPTED: 46}


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_without_security_the_impostor_gets_priority(controller: str) -> None:
    """What the signatures stop: an unsecured ITC believes the claim."""
    junction = _Junction(controller, "off", station="car")
    junction.run(40)
    assert [a.ev_id for a in junction.acks][:1] == ["x9"]
    assert junction.sees_an_ev
