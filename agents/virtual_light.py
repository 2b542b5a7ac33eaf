"""The virtual traffic light of `vtl-pic`: a static two-phase cycle with EV pre-emption.

Pure logic, run by whichever vehicle is the elected leader. Its whole state is
what a SignalState frame carries (the link states shown, the phase, the time of
the next change), so a successor continues the light from the last frame it heard.

The light is a green `target` (an axis "NS"/"EW", or one approach's edge alone for
an EV), or a change towards it: yellow, then all-red. The phase number says both:
3 x (index of the target) + (0 green, 1 yellow, 2 all-red).
"""

from __future__ import annotations

import msgspec

from comms.frames import SignalState
from comms.junction_map import JunctionMap
from comms.quantities import NonNegative, Positive
from comms.signal_groups import AXES, all_red_towards, approach_state, axis_state, yellow_towards
from comms.units import s_to_ns

HELD = -1  # next_change_t_ns of a green held for an EV
_COLORS = "Gyr"



class VtlPicConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """VTL-PIC (Viriyasitavat and Tonguz 2012): the virtual light the vehicles run."""

    green_s: Positive = 30.0  # per phase, as `itc.fixed` (the paper's cycle not known to us)
    yellow_s: Positive = 3.0  # as `itc.fixed`
    all_red_s: NonNegative = 2.0  # as `itc.fixed`
    # Cars within this distance of their stop line take part. Any two of them are then
    # within 2 x (140 m + ~10 m to the junction centre) = 300 m, the radio range, so they
    # all hear each other (with 200 m, cars on opposite legs did not, and two lights ran).
    zone_m: Positive = 140.0
    spat_interval_s: Positive = 1.0  # the leader broadcasts SignalState this often and on changes
    # A light not heard for this long is dead (3 missed broadcasts): an election follows.
    light_timeout_s: Positive = 3.0
    # A vehicle that sees another as the rightful leader starts a light itself when none
    # has been heard for light_timeout_s + this (the other may not see it the same way).
    election_grace_s: NonNegative = 1.0
    # A car whose newest light came from a car still beaconing from the zone (its leader
    # is alive: the light is more likely lost on the way than gone) waits this much longer
    # before it elects; each election that was not needed starts a second light.
    election_hold_s: NonNegative = 6.0
    neighbour_timeout_s: Positive = 1.0  # forget a neighbour not heard for this long
    # A car takes the cars' beacons in only while its view can matter (docs/baselines.md):
    # from this far before the zone (or twice neighbour_timeout_s of travel at its own
    # speed, if farther; 20 m is 1.4 s at the 13.89 m/s limit, so its view is whole when
    # it enters the zone) up to its stop line, while it leads, and for listen_after_s
    # after it left the zone (a leader may still name it successor until its view of the
    # car times out, neighbour_timeout_s, and the hand-over takes the latency to arrive).
    listen_margin_m: NonNegative = 20.0
    listen_after_s: NonNegative = 2.0
    listen_all: bool = False  # take every beacon always (the rule off, to compare)
    ev_hold_max_s: Positive = 60.0  # an EV's green ends at the latest this long after its request


class LightPlan:
    """The static part: the greens of the junction and the order of the cycle."""

    def __init__(self, jmap: JunctionMap, cfg: VtlPicConfig) -> None:
        self.cfg = cfg
        self.tls_id = jmap.tls_id
        self.axes = tuple(a for a in AXES if any(ap.axis == a for ap in jmap.approaches))
        self.axis_of_edge = {ap.edge_id: ap.axis for ap in jmap.approaches}
        self.greens = {axis: axis_state(jmap, axis, "G") for axis in self.axes}
        self.greens |= {ap.edge_id: approach_state(jmap, ap.edge_id) for ap in jmap.approaches}
        self.keys = tuple(self.greens)

    def serves(self, target: str, edge: str) -> bool:
        """Whether the green of `target` is green for the approach `edge`."""
        return target == edge or self.axis_of_edge.get(edge) == target

    def after(self, target: str) -> str:
        """The green that follows `target` in the static cycle."""
        axis = self.axis_of_edge.get(target, target)  # after an EV's approach: the cross axis
        i = self.axes.index(axis)
        return self.axes[(i + 1) % len(self.axes)]


class VirtualLight:
    def __init__(self, plan: LightPlan, shown: str, color: str, target: str,
                 ends_ns: int) -> None:
        self.plan = plan
        self.shown = shown
        self.color = color
        self.target = target
        self.ends_ns = ends_ns

    @classmethod
    def fresh(cls, plan: LightPlan, t_ns: int, target: str) -> VirtualLight:
        """A new light: what the junction shows is unknown, so everything turns yellow first."""
        n = len(plan.greens[target])
        return cls(plan, "y" * n, "y", target, t_ns + s_to_ns(plan.cfg.yellow_s))

    @classmethod
    def adopt(cls, plan: LightPlan, frame: SignalState) -> VirtualLight | None:
        """Continue the light of a SignalState; None when it is not one of this plan."""
        index, color = divmod(frame.phase, 3)
        if not 0 <= index < len(plan.keys) or frame.tls_id != plan.tls_id:
            return None
        target = plan.keys[index]
        if len(frame.state) != len(plan.greens[target]):
            return None
        return cls(plan, frame.state, _COLORS[color], target, frame.next_change_t_ns)

    @property
    def phase(self) -> int:
        return 3 * self.plan.keys.index(self.target) + _COLORS.index(self.color)

    def advance(self, t_ns: int, ev_edge: str | None) -> bool:
        """Move the light on to t_ns; an EV's approach (ev_edge) pre-empts. True on a change."""
        cfg = self.plan.cfg
        if ev_edge is not None and ev_edge != self.target:
            self._to_yellow(t_ns, ev_edge)  # a conflicting green ends through yellow, all-red
            return True
        if self.color == "G":
            if self.target == ev_edge:
                return False  # the EV's green is held until it has passed
            if self.ends_ns != HELD and t_ns < self.ends_ns:
                return False
            self._to_yellow(t_ns, self.plan.after(self.target))
            return True
        if t_ns < self.ends_ns:
            return False
        if self.color == "y" and cfg.all_red_s > 0:
            self.shown = all_red_towards(self.shown, self.plan.greens[self.target])
            self.color, self.ends_ns = "r", t_ns + s_to_ns(cfg.all_red_s)
            return True
        self.shown = self.plan.greens[self.target]
        self.color = "G"
        held = self.target not in self.plan.axes  # an approach alone: an EV's green
        self.ends_ns = HELD if held else t_ns + s_to_ns(cfg.green_s)
        return True

    def end_green(self, t_ns: int) -> bool:
        """End a green now, through yellow and all-red, towards the next green of the cycle
        (the light lost to another one). False when it shows no green."""
        if self.color != "G":
            return False
        self._to_yellow(t_ns, self.plan.after(self.target))
        return True

    def _to_yellow(self, t_ns: int, target: str) -> None:
        self.shown = yellow_towards(self.shown, self.plan.greens[target])
        self.color, self.target = "y", target
        self.ends_ns = t_ns + s_to_ns(self.plan.cfg.yellow_s)
