"""`fixed`: a fixed-time, two-phase signal plan (the reference without any radio input).

The cycle is N-S green, yellow, all-red, E-W green, yellow, all-red. The ITC
shows it on the junction's physical light and broadcasts it as SignalState.
"""

from __future__ import annotations

from dataclasses import dataclass

from comms.frames import SignalState
from comms.junction_map import JunctionMap
from comms.radio import Radio
from comms.signal_groups import AXES, axis_state
from comms.units import s_to_ns
from itc.config import ItcConfig
from itc.controller import Decision
from itc.view import ItcView


@dataclass(frozen=True)
class Interval:
    state: str
    duration_ns: int


class FixedTimeController:
    name = "fixed"

    def __init__(self, jmap: JunctionMap, config: ItcConfig, step_ns: int) -> None:
        if not jmap.tls_id:
            raise ValueError(f"controller 'fixed' needs a traffic light at {jmap.junction_id}")
        plan = config.fixed
        self.tls_id = jmap.tls_id
        self.intervals: list[Interval] = []
        for axis in AXES:
            self.intervals += [
                Interval(axis_state(jmap, axis, "G"), s_to_ns(plan.green_s)),
                Interval(axis_state(jmap, axis, "y"), s_to_ns(plan.yellow_s)),
            ]
            if plan.all_red_s > 0:
                self.intervals.append(
                    Interval(axis_state(jmap, None, "r"), s_to_ns(plan.all_red_s))
                )
        self.cycle_ns = sum(i.duration_ns for i in self.intervals)
        self.spat_every_ns = s_to_ns(config.spat_interval_s)
        self._shown: int | None = None
        self._last_spat_ns: int | None = None

    def interval_at(self, t_ns: int) -> tuple[int, int]:
        """(interval index, time of its end) at t_ns."""
        offset = t_ns % self.cycle_ns
        elapsed = 0
        for i, interval in enumerate(self.intervals):
            elapsed += interval.duration_ns
            if offset < elapsed:
                return i, t_ns - offset + elapsed
        raise AssertionError("unreachable: offset is below the cycle length")

    def step(self, view: ItcView, radio: Radio, xy: tuple[float, float]) -> Decision:
        index, ends_ns = self.interval_at(view.t_ns)
        state = self.intervals[index].state
        decision = Decision()
        changed = index != self._shown
        if changed:
            self._shown = index
            decision.light_state = state
            decision.log = {"interval": index, "state": state, "ends_t_ns": ends_ns}
        last = self._last_spat_ns
        spat_due = last is None or view.t_ns - last >= self.spat_every_ns
        if changed or spat_due:
            self._last_spat_ns = view.t_ns
            decision.frames.append(radio.frame(
                SignalState, view.t_ns, xy,
                tls_id=self.tls_id, state=state, phase=index, next_change_t_ns=ends_ns,
            ))
        return decision
