"""`vtl-pic` on the intersection side: no controller, a listener at the junction.

In VTL-PIC the vehicles run the light themselves (agents/vtl_pic.py), and each car
obeys the light it has heard (agents/vehicle.py): nothing at the junction drives
anything. The road-side unit stays on the air as a monitor: it hears SignalState over
the same channel as everyone else and logs each change of the newest light it heard
(latest send time; of two sent at once, the smaller sender id, the rule by which two
leaders settle), so a log shows what the junction heard of the light. It sends
nothing and decides nothing.
"""

from __future__ import annotations

from comms.agent import StepInput, StepOutput
from comms.frames import SignalState
from comms.junction_map import JunctionMap
from comms.wire import AgentLog
from itc.agent import ITC_ID


class VirtualLightMonitor:
    """Logs the newest SignalState heard at the junction, each time it changes."""

    agent_id = ITC_ID
    listens: tuple[str, ...] = ("SignalState",)

    def __init__(self, jmap: JunctionMap) -> None:
        if not jmap.tls_id:
            raise ValueError(f"controller 'vtl-pic' needs a signal head at {jmap.junction_id}")
        self.jmap = jmap
        self._newest: tuple[int, str] | None = None  # (send time, sender) of what was heard
        self.heard: str | None = None

    def step(self, step: StepInput) -> StepOutput:
        out = StepOutput()
        frames = [f for f in step.inbox
                  if isinstance(f, SignalState) and f.tls_id == self.jmap.tls_id]
        if not frames:
            return out
        frame = min(frames, key=lambda f: (-f.send_t_ns, f.sender_id))
        if self._newest is not None and frame.send_t_ns < self._newest[0]:
            return out  # late: a newer light was heard already
        self._newest = (frame.send_t_ns, frame.sender_id)
        if frame.state != self.heard:
            self.heard = frame.state
            out.logs.append(AgentLog(agent_id=ITC_ID, topic="light_heard", data={
                "state": frame.state, "phase": frame.phase, "leader": frame.leader_id,
                "sender": frame.sender_id, "ends_t_ns": frame.next_change_t_ns,
            }))
        return out
