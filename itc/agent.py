"""The ITC agent at the road-side unit: view in, controller decision, frames and light out.

An agent made anew after an outage that lost its state (`restarted`) does not know what
the junction's light shows: before it shows its controller's first state it takes the
junction through every link yellow, then all red (ItcConfig.restart_yellow_s and
restart_all_red_s), as a signal controller does when it starts up.
"""

from __future__ import annotations

from comms.agent import StepInput, StepOutput
from comms.frames import Beacon
from comms.junction_map import JunctionMap
from comms.radio import Radio
from comms.units import s_to_ns
from comms.wire import AgentLog, SetLight
from itc.config import ItcConfig
from itc.controller import Controller
from itc.misbehaviour import LOG_TOPIC, Detector
from itc.view import ItcView

ITC_ID = "itc"


class ItcAgent:
    agent_id = ITC_ID
    listens: tuple[str, ...] = ("Beacon", "EvRequest", "EvClear")

    def __init__(self, jmap: JunctionMap, controller: Controller, config: ItcConfig,
                 restarted: bool = False) -> None:
        self.jmap = jmap
        self.controller = controller
        self.radio = Radio(ITC_ID, "rsu")
        detection = config.detection
        # Misbehaviour detection (docs/detection.md): None when it is off
        self.detector = Detector(detection, jmap) if detection.on else None
        self.view = ItcView(view_timeout_ns=s_to_ns(config.view_timeout_s),
                            policy="record" if detection.mode == "off" else detection.mode)
        self._detection_logs: list[AgentLog] = (
            [AgentLog(agent_id=ITC_ID, topic=LOG_TOPIC,
                      data={"event": "on", "mode": detection.mode})]
            if self.detector is not None else [])
        self._xy = (jmap.center_x_m, jmap.center_y_m)
        self._heard: int | None = None
        self._shown_light: str | None = None
        self._wanted: str | None = None  # the controller's newest light state
        self._startup_ns = (s_to_ns(config.restart_yellow_s),
                            s_to_ns(config.restart_yellow_s + config.restart_all_red_s))
        self._startup_from: int | None = None if restarted else -1  # -1: no start-up

    def _light(self, t_ns: int) -> str | None:
        """What the light is to show: the controller's state, after the start-up of an
        agent made anew (yellow everywhere, then all red)."""
        wanted = self._wanted
        if wanted is None or self._startup_from == -1:
            return wanted
        if self._startup_from is None:
            self._startup_from = t_ns
        elapsed = t_ns - self._startup_from
        if elapsed < self._startup_ns[0]:
            return "y" * len(wanted)
        if elapsed < self._startup_ns[1]:
            return "r" * len(wanted)
        self._startup_from = -1
        return wanted

    @property
    def reacts(self) -> tuple[str, ...]:
        """What it takes at arrival, within a step: what its controller answers at once."""
        return tuple(getattr(self.controller, "reacts_to", ()))

    def _detect(self, step: StepInput) -> frozenset[str]:
        """The senders flagged after this step's beacons were checked (none when off)."""
        if self.detector is None:
            return frozenset()
        beacons = [f for f in step.inbox if isinstance(f, Beacon)]
        if beacons or not step.event:
            for event in self.detector.check(step.t_ns, beacons).events:
                self._detection_logs.append(AgentLog(agent_id=ITC_ID, topic=LOG_TOPIC,
                                                     data=event))
        return self.detector.flagged

    def step(self, step: StepInput) -> StepOutput:
        self.view.update(step.t_ns, step.inbox, self._detect(step))
        decision = self.controller.step(self.view, self.radio, self._xy)
        out = StepOutput(frames=list(decision.frames))
        if self._detection_logs:
            out.logs, self._detection_logs = self._detection_logs, []
        if decision.light_state is not None:
            self._wanted = decision.light_state
        light = self._light(step.t_ns)
        if light is not None and self.jmap.tls_id and light != self._shown_light:
            self._shown_light = light
            out.commands.append(SetLight(tls_id=self.jmap.tls_id, state=light))
        if decision.log is not None:
            out.logs.append(AgentLog(agent_id=ITC_ID, topic="decision", data=decision.log))
        for ended in decision.platoons_ended:
            out.logs.append(AgentLog(agent_id=ITC_ID, topic="platoon", data=ended))
        heard = len(self.view.vehicles)
        if heard != self._heard:  # log the view's size when it changes
            self._heard = heard
            evs = sum(1 for v in self.view.vehicles.values() if v.is_ev)
            out.logs.append(
                AgentLog(agent_id=ITC_ID, topic="view", data={"vehicles": heard, "evs": evs})
            )
        return out
