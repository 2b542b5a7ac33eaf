"""`vtl-pic` on the intersection side: no controller, only the display of the virtual light.

In VTL-PIC the vehicles run the light themselves (agents/vtl_pic.py). SUMO's
vehicles obey the signal at the junction, so that signal stands for the in-vehicle
display: the agent here is a radio listener at the junction that hears SignalState
over the same channel as everyone else and shows the newest one (latest send time;
of two sent at once, the smaller sender id, the same rule by which two leaders
settle). It sends nothing and decides nothing.
"""

from __future__ import annotations

from comms.agent import StepInput, StepOutput
from comms.frames import SignalState
from comms.junction_map import JunctionMap
from comms.wire import AgentLog, SetLight
from itc.agent import ITC_ID


class VirtualLightDisplay:
    """Shows the newest SignalState heard at the junction on SUMO's signal head."""

    agent_id = ITC_ID
    listens: tuple[str, ...] = ("SignalState",)

    def __init__(self, jmap: JunctionMap) -> None:
        if not jmap.tls_id:
            raise ValueError(f"controller 'vtl-pic' needs a signal head at {jmap.junction_id}")
        self.jmap = jmap
        self._xy = (jmap.center_x_m, jmap.center_y_m)
        self._newest: tuple[int, str] | None = None  # (send time, sender) of what is shown
        self.shown: str | None = None

    @property
    def fixed_xy(self) -> tuple[float, float] | None:
        return self._xy

    def step(self, step: StepInput) -> StepOutput:
        out = StepOutput()
        frames = [f for f in step.inbox
                  if isinstance(f, SignalState) and f.tls_id == self.jmap.tls_id]
        if not frames:
            return out
        frame = min(frames, key=lambda f: (-f.send_t_ns, f.sender_id))
        if self._newest is not None and frame.send_t_ns < self._newest[0]:
            return out  # late: a newer light is already shown
        self._newest = (frame.send_t_ns, frame.sender_id)
        if frame.state != self.shown:
            self.shown = frame.state
            out.commands.append(SetLight(tls_id=self.jmap.tls_id, state=frame.state))
            out.logs.append(AgentLog(agent_id=ITC_ID, topic="decision", data={
                "state": frame.state, "phase": frame.phase, "leader": frame.leader_id,
                "sender": frame.sender_id, "ends_t_ns": frame.next_change_t_ns,
            }))
        return out
