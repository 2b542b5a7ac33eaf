"""The agent of an emergency vehicle: a vehicle that asks for priority.

Within `ev_request_dist_m` of the stop line it repeats EvRequest until an
EvAck for it arrives; once it has crossed it sends EvClear a few times (a single
clear may be lost).
"""

from __future__ import annotations

from agents.vehicle import VehicleAgent, every_n_steps
from comms.agent import StepInput, StepOutput
from comms.frames import EvAck, EvClear, EvRequest, Frame, StationType
from comms.units import s_to_ns
from comms.wire import VehicleState


class EvAgent(VehicleAgent):
    station_type: StationType = "ev"
    reacts: tuple[str, ...] = ("EvAck",)  # it stops asking as soon as the ack arrives

    def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        self.acked = False
        self._was_approaching = False
        self._last_request_k: int | None = None
        self._clears_left = self.config.ev_clear_repeats
        self._approach_lane = ""
        self._repeat_every = every_n_steps(self.config.ev_request_interval_s, self._step_ns)

    def receive(self, frame: Frame, state: VehicleState | None = None, t_ns: int = 0) -> None:
        if isinstance(frame, EvAck) and frame.ev_id == self.agent_id:
            self.acked = True
        else:
            super().receive(frame, state, t_ns)

    def step(self, step: StepInput) -> StepOutput:
        out = super().step(step)
        if step.state is not None and not step.event:  # it asks and clears on its steps
            self.priority(step, step.state, out)
        return out

    def priority(self, step: StepInput, state: VehicleState, out: StepOutput) -> None:
        approaching = state.dist_to_stop_m >= 0
        xy = (state.x_m, state.y_m)
        if approaching:
            self._was_approaching = True
            self._approach_lane = state.lane_id
            due = self._last_request_k is None or (
                step.k - self._last_request_k >= self._repeat_every
            )
            if (not self.acked and due and state.dist_to_stop_m <= self.config.ev_request_dist_m):
                self._last_request_k = step.k
                eta_s = state.dist_to_stop_m / max(state.speed_mps, 1.0)
                out.frames.append(self.radio.frame(
                    EvRequest, step.t_ns, xy,
                    lane_id=state.lane_id,
                    dist_to_stop_m=state.dist_to_stop_m,
                    next_edge_id=self.next_edge(state),
                    eta_ns=step.t_ns + s_to_ns(eta_s),
                ))
        elif self._was_approaching and self._clears_left > 0:
            due = step.k - (self._last_request_k or 0) >= self._repeat_every
            if due or self._clears_left == self.config.ev_clear_repeats:
                self._last_request_k = step.k
                self._clears_left -= 1
                out.frames.append(
                    self.radio.frame(EvClear, step.t_ns, xy, lane_id=self._approach_lane)
                )
