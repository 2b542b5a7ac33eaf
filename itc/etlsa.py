"""`etlsa`: an adaptive physical light that learns the traffic from beacons alone.

After Bani Younes and Boukerche, "An efficient dynamic traffic light scheduling
algorithm considering emergency vehicles for intelligent transportation systems"
(Wireless Networks, 2017); what is reconstruction is said in docs/baselines.md.

Per flow (an inbound lane) the controller counts, from the beacons of vehicles in
the ready area, the vehicles there, the queued ones, their density and the longest
wait. When a green has run its time, the next green goes to the phase (signal
group N-S or E-W) of highest demand, unless a red phase starves; its length is
start-up lost time + saturation headway x the vehicles to serve, within
[G_min, G_max]. An EV in the ready area makes its phase next (a conflicting green
is cut at G_min, through yellow and all-red) and holds it until the EV has passed;
several EVs are served in the order they reached the ready area.
"""

from __future__ import annotations

from dataclasses import dataclass

from comms.frames import Beacon, EvAck, Frame, SignalState
from comms.junction_map import JunctionMap
from comms.radio import Radio
from comms.signal_groups import AXES, approach_state, axis_state
from comms.units import NS_PER_S, s_to_ns
from itc.config import EtlsaConfig, ItcConfig
from itc.controller import Decision
from itc.view import ItcView

HALT_MPS = 0.1  # SUMO's waiting threshold: a vehicle slower than this is waiting



@dataclass
class FlowStats:
    """What the beacons say about one inbound lane's part of the ready area."""

    lane_id: str
    axis: str
    vehicles: int = 0
    queued: int = 0
    longest_wait_s: float = 0.0
    density_veh_per_km: float = 0.0


@dataclass(frozen=True)
class PhaseDemand:
    axis: str
    density_veh_per_km: float  # sum over the phase's flows
    queued: int
    longest_wait_s: float
    to_serve: int  # vehicles in the ready area on the phase's fullest lane

    @property
    def any(self) -> bool:
        return self.density_veh_per_km > 0


@dataclass
class _Wait:
    """Time a vehicle has spent halted, summed over its beacons."""

    seq: int
    send_t_ns: int
    halted_ns: int = 0


@dataclass
class _Ev:
    ev_id: str
    edge: str  # its approach
    since_ns: int  # when it was first known in the ready area: the service order
    served_from_ns: int | None = None  # when its green began to be held


def phase_demands(flows: list[FlowStats], axes: tuple[str, ...]) -> dict[str, PhaseDemand]:
    out = {}
    for axis in axes:
        mine = [fl for fl in flows if fl.axis == axis]
        out[axis] = PhaseDemand(
            axis=axis,
            density_veh_per_km=sum(fl.density_veh_per_km for fl in mine),
            queued=sum(fl.queued for fl in mine),
            longest_wait_s=max((fl.longest_wait_s for fl in mine), default=0.0),
            to_serve=max((fl.vehicles for fl in mine), default=0),
        )
    return out


def green_time_s(cfg: EtlsaConfig, to_serve: int) -> float:
    """Start-up lost time + saturation headway x vehicles, within [G_min, G_max]."""
    wanted = cfg.startup_lost_s + cfg.sat_headway_s * to_serve
    return min(max(wanted, cfg.g_min_s), cfg.g_max_s)


def choose_next(cfg: EtlsaConfig, demands: dict[str, PhaseDemand], current: str,
                green_elapsed_s: float) -> tuple[str, str]:
    """(phase, reason) at the end of a green, without EVs; the current one means 'extend'."""
    others = [d for axis, d in demands.items() if axis != current]
    starving = [d for d in others if d.longest_wait_s >= cfg.max_wait_s]
    if starving:
        return max(starving, key=lambda d: d.longest_wait_s).axis, "starvation"
    if green_elapsed_s >= cfg.g_max_s and any(d.any for d in others):
        return max(others, key=_rank).axis, "max_green"
    best = max(demands.values(), key=lambda d: (*_rank(d), d.axis == current))
    if not best.any:
        return current, "no_demand"
    return best.axis, "demand"


def _rank(d: PhaseDemand) -> tuple[float, int, float]:
    return (d.density_veh_per_km, d.queued, d.longest_wait_s)


def transition_states(old: str, new: str) -> tuple[str, str]:
    """(yellow, all-red) between two greens: a link green alike in both stays green."""
    yellow, all_red = [], []
    for o, n in zip(old, new, strict=True):
        kept = o in "Gg" and o == n
        yellow.append(o if kept else "y" if o in "Gg" else "r")
        all_red.append(o if kept else "r")
    return "".join(yellow), "".join(all_red)


class EtlsaController:
    """The light is a green `key` (a phase "NS"/"EW", or one approach's edge for an EV),
    then yellow and all-red towards `next_key`."""

    name = "etlsa"
    reacts_to: tuple[str, ...] = ("EvRequest", "EvClear")  # EV priority at once

    def __init__(self, jmap: JunctionMap, config: ItcConfig, step_ns: int) -> None:
        if not jmap.tls_id:
            raise ValueError(f"controller 'etlsa' needs a traffic light at {jmap.junction_id}")
        self.jmap = jmap
        self.cfg = config.etlsa
        self.tls_id = jmap.tls_id
        self.step_ns = step_ns
        self.axes = tuple(a for a in AXES if any(ap.axis == a for ap in jmap.approaches))
        self._axis_of_lane = {lane: ap.axis for ap in jmap.approaches for lane in ap.lane_ids}
        self._edge_of_lane = {lane: ap.edge_id for ap in jmap.approaches for lane in ap.lane_ids}
        self._axis_of_edge = {ap.edge_id: ap.axis for ap in jmap.approaches}
        self._greens = {axis: axis_state(jmap, axis, "G") for axis in self.axes}
        self._greens |= {ap.edge_id: approach_state(jmap, ap.edge_id) for ap in jmap.approaches}
        self._keys = tuple(self._greens)
        self.spat_every_ns = s_to_ns(config.spat_interval_s)
        self.key = self.axes[0]
        self.color = "G"
        self.next_key = self.key
        self.started_ns = 0
        self.ends_ns = s_to_ns(self.cfg.g_min_s)
        self._waits: dict[str, _Wait] = {}
        self.evs: dict[str, _Ev] = {}
        self._passed_evs: set[str] = set()
        self._shown: str | None = None
        self._last_spat_ns: int | None = None

    # -- what the beacons say -----------------------------------------------------
    def _in_area(self, b: Beacon) -> bool:
        """Whether a vehicle is in the ready area, before the stop line of an approach."""
        return 0 <= b.dist_to_stop_m <= self.cfg.ready_area_m and b.lane_id in self._axis_of_lane

    def _track_waits(self, view: ItcView) -> None:
        for vid in [v for v in self._waits if v not in view.vehicles]:
            del self._waits[vid]
        for vid, heard in view.vehicles.items():
            b = heard.beacon
            w = self._waits.get(vid)
            if w is None:
                self._waits[vid] = _Wait(b.seq, b.send_t_ns)
            elif b.seq > w.seq:
                # The current wait: halted time since the vehicle last moved.
                w.halted_ns = w.halted_ns + b.send_t_ns - w.send_t_ns if b.speed_mps < HALT_MPS \
                    else 0
                w.seq, w.send_t_ns = b.seq, b.send_t_ns

    def flows(self, view: ItcView) -> list[FlowStats]:
        stats = {lane: FlowStats(lane, axis) for lane, axis in self._axis_of_lane.items()}
        for vid, heard in view.vehicles.items():
            b = heard.beacon
            if not self._in_area(b):
                continue
            fl = stats[b.lane_id]
            fl.vehicles += 1
            fl.queued += b.speed_mps < self.cfg.queue_speed_mps
            w = self._waits.get(vid)
            if w is not None:
                fl.longest_wait_s = max(fl.longest_wait_s, w.halted_ns / NS_PER_S)
        for fl in stats.values():
            fl.density_veh_per_km = fl.vehicles / self.cfg.ready_area_m * 1000.0
        return sorted(stats.values(), key=lambda fl: fl.lane_id)

    def _update_evs(self, view: ItcView, radio: Radio, xy: tuple[float, float],
                    frames: list[Frame]) -> None:
        t = view.t_ns
        for clear in view.ev_clears:
            self._ev_passed(clear.sender_id)
        for vid, heard in view.vehicles.items():
            if not heard.is_ev or vid in self._passed_evs:
                continue
            if self._in_area(heard.beacon):
                edge = self._edge_of_lane[heard.beacon.lane_id]
                self.evs.setdefault(vid, _Ev(vid, edge, t)).edge = edge
            elif vid in self.evs:  # on the junction or beyond it: it has passed
                self._ev_passed(vid)
        for request in view.new_ev_requests:
            ev_id = request.sender_id
            req_edge = self._edge_of_lane.get(request.lane_id)
            if ev_id in self._passed_evs or req_edge is None:
                continue
            if request.dist_to_stop_m <= self.cfg.ready_area_m:
                self.evs.setdefault(ev_id, _Ev(ev_id, req_edge, t))
                frames.append(radio.frame(EvAck, t, xy, dest=(ev_id,), ev_id=ev_id,
                                          request_seq=request.seq))
        for ev in list(self.evs.values()):
            unheard = ev.ev_id not in view.vehicles and ev.ev_id not in view.ev_requests
            held_too_long = (ev.served_from_ns is not None
                             and t - ev.served_from_ns > s_to_ns(self.cfg.ev_hold_max_s))
            if unheard or held_too_long:
                self._ev_passed(ev.ev_id)

    def _ev_passed(self, ev_id: str) -> None:
        self.evs.pop(ev_id, None)
        self._passed_evs.add(ev_id)

    def first_ev(self) -> _Ev | None:
        return min(self.evs.values(), key=lambda e: (e.since_ns, e.ev_id), default=None)

    # -- the light ------------------------------------------------------------------
    def _advance(self, t: int, view: ItcView) -> dict[str, object] | None:
        """Move the light on; returns why it changed, or None."""
        cfg = self.cfg
        ev = self.first_ev()
        if self.color == "G":
            elapsed_s = (t - self.started_ns) / NS_PER_S
            if ev is not None:
                if ev.edge == self.key:
                    if ev.served_from_ns is None:
                        ev.served_from_ns = t
                    return None  # hold the EV's green until it has passed
                if elapsed_s >= cfg.g_min_s:
                    return self._to_yellow(t, ev.edge, {"reason": "ev", "ev": ev.ev_id})
                return None
            if t < self.ends_ns:
                return None
            demands = phase_demands(self.flows(view), self.axes)
            if self.key not in demands:  # an EV's approach had green: back to the phases
                best = max(demands.values(), key=_rank)
                axis = best.axis if best.any else self._axis_of_edge[self.key]
                return self._to_yellow(t, axis, {"reason": "ev_passed", **_scores(demands)})
            axis, reason = choose_next(cfg, demands, self.key, elapsed_s)
            if axis == self.key:
                if reason == "demand":  # serve what came meanwhile, no new start-up loss
                    more_s = cfg.sat_headway_s * demands[axis].to_serve
                    self.ends_ns = t + max(s_to_ns(min(more_s, cfg.g_max_s - elapsed_s)),
                                           self.step_ns)
                return None
            return self._to_yellow(t, axis, {"reason": reason, **_scores(demands)})
        if t < self.ends_ns:
            return None
        if self.color == "y" and cfg.all_red_s > 0:
            self.color, self.started_ns, self.ends_ns = "r", t, t + s_to_ns(cfg.all_red_s)
            return {"reason": "clearance"}
        if ev is not None and ev.edge != self.next_key:  # an EV came during the change
            return self._to_yellow(t, ev.edge, {"reason": "ev", "ev": ev.ev_id}, self.next_key)
        demands = phase_demands(self.flows(view), self.axes)
        to_serve = demands[self.next_key].to_serve if self.next_key in demands else 0
        green_s = green_time_s(cfg, to_serve)
        self.key, self.color = self.next_key, "G"
        self.started_ns, self.ends_ns = t, t + s_to_ns(green_s)
        return {"reason": "ev" if ev is not None else "green", "green_s": green_s,
                **_scores(demands)}

    def _to_yellow(self, t: int, next_key: str, why: dict[str, object],
                   from_key: str | None = None) -> dict[str, object]:
        """Start the change from the green of `from_key` (default: the current one)."""
        self.key = from_key or self.key
        self.color, self.next_key = "y", next_key
        self.started_ns, self.ends_ns = t, t + s_to_ns(self.cfg.yellow_s)
        return {**why, "next": next_key}

    @property
    def state(self) -> str:
        green = self._greens[self.key]
        if self.color == "G":
            return green
        yellow, all_red = transition_states(green, self._greens[self.next_key])
        return yellow if self.color == "y" else all_red

    @property
    def phase(self) -> int:
        """3 i + (0 green, 1 yellow, 2 all-red) of green i: NS, EW, then each approach alone."""
        return 3 * self._keys.index(self.key) + "Gyr".index(self.color)

    def step(self, view: ItcView, radio: Radio, xy: tuple[float, float]) -> Decision:
        t = view.t_ns
        decision = Decision()
        self._track_waits(view)
        self._update_evs(view, radio, xy, decision.frames)
        why = self._advance(t, view)
        state = self.state
        changed = state != self._shown
        if changed or why is not None:
            decision.log = {"state": state, "phase": self.phase, "ends_t_ns": self.ends_ns,
                            **(why or {})}
        if changed:
            self._shown = state
            decision.light_state = state
        last = self._last_spat_ns
        if changed or last is None or t - last >= self.spat_every_ns:
            self._last_spat_ns = t
            decision.frames.append(radio.frame(
                SignalState, t, xy, tls_id=self.tls_id, state=state, phase=self.phase,
                next_change_t_ns=self.ends_ns if self.ends_ns > t else -1,  # -1: held
            ))
        return decision


def _scores(demands: dict[str, PhaseDemand]) -> dict[str, object]:
    out: dict[str, object] = {}
    for axis, d in demands.items():
        out[f"density_{axis}"] = round(d.density_veh_per_km, 2)
        out[f"wait_{axis}"] = round(d.longest_wait_s, 1)
    return out
