"""`actuated`: SUMO's own gap-based actuated light runs the junction; the ITC decides nothing.

The program itself is set up on the simulator side (sim/sumo/actuated.py): it is SUMO's
controller with SUMO's induction loops, a peer reference without any radio. The ITC
agent stays in the run (it still hears beacons, so radio load is comparable) but sends
no frame and no light command.
"""

from __future__ import annotations

from comms.junction_map import JunctionMap
from comms.radio import Radio
from itc.config import ItcConfig
from itc.controller import Decision
from itc.view import ItcView

NAME = "actuated"


class SumoActuated:
    name = NAME

    def __init__(self, jmap: JunctionMap, config: ItcConfig, step_ns: int) -> None:
        if not jmap.tls_id:
            raise ValueError(f"controller 'actuated' needs a traffic light at {jmap.junction_id}")

    def step(self, view: ItcView, radio: Radio, xy: tuple[float, float]) -> Decision:
        return Decision()
