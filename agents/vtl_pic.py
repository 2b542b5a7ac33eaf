"""`vtl-pic`: vehicles elect a leader that runs a virtual traffic light for them.

After Viriyasitavat and Tonguz, "Priority Management of Emergency Vehicles at
Intersections Using Self-organized Traffic Control" (IEEE VTC Fall 2012); what is
reconstruction is said in docs/baselines.md. Every car keeps its own picture of
its neighbours from their beacons alone. When it is in the zone and hears no live
light, it runs the election on that picture: the approach whose front vehicle is
nearest its stop line gets green first, and the front vehicle of an approach that
gets red leads (ties by distance to the stop line, then id). The leader runs the
static cycle (`agents.virtual_light`), answers EvRequests with EvAck, pre-empts for
EVs, and broadcasts SignalState; it hands the role over when its own approach
turns green or when it leaves, to the front vehicle of a red approach, and lets go
once it hears the successor broadcast. When two lights are live (leaders that did not
hear each other), the leaders settle which stays (`settle`: a start-up yields, then a
light that lets something go wins, then the smaller id), and each car holds a green
that another live light does not show (agents.heard_lights).
"""

from __future__ import annotations

from dataclasses import dataclass

from agents.heard_lights import grants, shown_at, starting_up
from agents.junction import JunctionKnowledge
from agents.ldm import BeaconTable, DictNeighbours, TableNeighbours
from agents.vehicle import VehicleAgent, VehicleAgentConfig
from agents.virtual_light import LightPlan, VirtualLight, VtlPicConfig
from comms.agent import StepInput, StepOutput
from comms.frames import Beacon, EvAck, EvClear, EvRequest, Frame, SignalState
from comms.junction_map import JunctionMap
from comms.radio import Radio
from comms.units import s_to_ns
from comms.wire import AgentLog, Spawn, VehicleState


@dataclass(frozen=True, order=True)
class Candidate:
    """A car in the zone before its stop line, as the election sees it."""

    dist_to_stop_m: float
    vehicle_id: str
    edge: str


def front(candidates: list[Candidate]) -> Candidate | None:
    """Nearest the stop line; ties by id."""
    return min(candidates, default=None)


def elect(plan: LightPlan, candidates: list[Candidate]) -> tuple[str, str] | None:
    """(first green, leader): the front vehicle's axis gets green, a red approach's front leads."""
    first = front(candidates)
    if first is None:
        return None
    green = plan.axis_of_edge[first.edge]
    red = front([c for c in candidates if not plan.serves(green, c.edge)])
    return green, (red or first).vehicle_id


def successor(plan: LightPlan, candidates: list[Candidate], target: str, me: str,
              any_approach: bool) -> str | None:
    """Who takes the role over: the front of a red approach (or of any, when leaving)."""
    others = [c for c in candidates if c.vehicle_id != me]
    red = front([c for c in others if not plan.serves(target, c.edge)])
    if red is None and any_approach:
        red = front(others)
    return red.vehicle_id if red else None


KEEP, YIELD, END_GREEN, ANSWER = "keep", "yield", "end_green", "answer"


def settle(me: str, starting: bool, shown: str, other: SignalState) -> str:
    """What a leader does on hearing another car's light (not its own hand-over): two
    lights are live, and only one may stay.

    A light still in its start-up has let nothing go: it yields to any light past its
    start-up, and of two start-ups the smaller sender's stays. A light past its start-up
    never yields to a start-up; it answers at once (the newcomer then hears it and
    yields). Of two lights past their start-up, one that lets nothing go now yields to
    one that does: its cars are held at their lines already. Otherwise the smaller
    sender's stays; a larger one that shows a green the other does not show ends it
    through yellow and all-red first (its cars stop if they can), and yields once it
    lets nothing go.
    """
    other_starting = starting_up(other.state)
    if starting:
        return YIELD if not other_starting or other.sender_id < me else KEEP
    if other_starting:
        return ANSWER
    mine, theirs = grants(shown), grants(other.state)
    if mine != theirs:
        return YIELD if theirs else KEEP
    if other.sender_id > me:
        return KEEP
    return END_GREEN if mine and other.state != shown else YIELD


@dataclass
class _Ev:
    edge: str
    first_t_ns: int  # when its first request was heard: the service order and the timeout


class VtlPicRole:
    """The protocol of one car: pure, fed with received frames and its own state."""

    def __init__(self, agent_id: str, jmap: JunctionMap, cfg: VtlPicConfig,
                 start_t_ns: int) -> None:
        self.agent_id = agent_id
        self.cfg = cfg
        self.plan = LightPlan(jmap, cfg)
        self._edge_of_lane = {lane: ap.edge_id for ap in jmap.approaches for lane in ap.lane_ids}
        self._zone_m = cfg.zone_m
        self._neighbour_timeout_ns = s_to_ns(cfg.neighbour_timeout_s)
        # What it knows of the zone's cars: its own map, or its row of its host's table.
        self.neighbours: DictNeighbours | TableNeighbours = DictNeighbours(
            cfg.zone_m, self._edge_of_lane, self._neighbour_timeout_ns)
        self.light: VirtualLight | None = None  # set while this car leads
        self.successor: str | None = None
        self.evs: dict[str, _Ev] = {}
        self._done_evs: set[str] = set()
        self._ev_seq: dict[str, int] = {}
        self._new_requests: list[EvRequest] = []
        self._handed: SignalState | None = None  # a hand-over to this car, not yet taken
        self._last_light_ns = start_t_ns  # newest SignalState heard (or the car's start)
        self._light_from: str | None = None  # the sender of the newest SignalState heard
        self._last_spat_ns: int | None = None
        self._last_in_zone_ns: int | None = None  # the newest step it was in the zone
        self._starting = False  # its light is fresh and has shown no green yet
        self._end_green = False  # it lost to another light: end its green at once
        self._yielded_to: str | None = None  # the light it last yielded to (for the log)

    # -- listening ------------------------------------------------------------------
    def receive(self, frame: Frame) -> None:
        if isinstance(frame, Beacon):
            self.beacon(frame)
        elif isinstance(frame, SignalState):
            self._signal(frame)
        elif isinstance(frame, EvRequest | EvClear):
            if frame.seq <= self._ev_seq.get(frame.sender_id, -1):
                return  # older than what is known of this EV
            self._ev_seq[frame.sender_id] = frame.seq
            if isinstance(frame, EvClear):
                self._ev_done(frame.sender_id)
            elif frame.sender_id not in self._done_evs:
                edge = self._edge_of_lane.get(frame.lane_id)
                if edge is not None:
                    self.evs.setdefault(frame.sender_id, _Ev(edge, frame.send_t_ns)).edge = edge
                    self._new_requests.append(frame)

    def use_table(self, table: BeaconTable) -> None:
        """Know the zone's cars from its row of its host's beacon table (agents.ldm),
        which the host fills with the cars' beacons delivered to it."""
        self.neighbours = table.view(self.agent_id, self._zone_m, self._edge_of_lane,
                                     self._neighbour_timeout_ns)

    def beacon(self, b: Beacon) -> None:
        """A neighbour's beacon: the bulk of what a car hears, so kept short."""
        if b.station_type == "ev":
            if b.sender_id in self.evs and b.dist_to_stop_m < 0:
                self._ev_done(b.sender_id)  # its beacon shows it past the stop line
            return
        self.neighbours.heard(b)

    def _signal(self, s: SignalState) -> None:
        if s.tls_id != self.plan.tls_id or s.sender_id == self.agent_id:
            return
        if s.send_t_ns >= self._last_light_ns:
            self._last_light_ns = s.send_t_ns
            self._light_from = s.sender_id
        if self.light is None:
            if s.leader_id == self.agent_id:
                self._handed = s
            return
        if s.leader_id == self.agent_id:
            return  # the former leader repeating its hand-over to us
        if s.sender_id == self.successor and s.leader_id == s.sender_id:
            self._step_down()  # the successor runs the light now
            return
        verdict = settle(self.agent_id, self._starting, self.light.shown, s)
        if verdict == YIELD:
            self._step_down()
            self._yielded_to = s.sender_id
        elif verdict == END_GREEN:
            self._end_green = True
        elif verdict == ANSWER:
            self._last_spat_ns = None  # broadcast at its next step

    def _step_down(self) -> None:
        self.light = None
        self.successor = None
        self._starting = False
        self._end_green = False

    def _ev_done(self, ev_id: str) -> None:
        self.evs.pop(ev_id, None)
        self._done_evs.add(ev_id)

    # -- acting ---------------------------------------------------------------------
    def candidates(self, own: VehicleState) -> list[Candidate]:
        out = [Candidate(dist, vid, edge) for dist, vid, edge in self.neighbours.in_zone()]
        if self._in_zone(own):
            out.append(Candidate(own.dist_to_stop_m, self.agent_id,
                                 self._edge_of_lane[own.lane_id]))
        return out

    def _in_zone(self, own: VehicleState) -> bool:
        return 0 <= own.dist_to_stop_m <= self.cfg.zone_m and own.lane_id in self._edge_of_lane

    def wants_beacons(self, t_ns: int, own: VehicleState) -> bool:
        """Whether the cars' beacons can matter from now on: its view is used only in the
        zone and while leading, and must be whole by then (docs/baselines.md)."""
        cfg = self.cfg
        if cfg.listen_all or self.light is not None:
            return True
        if self._in_zone(own):
            return True
        if (self._last_in_zone_ns is not None
                and t_ns - self._last_in_zone_ns <= s_to_ns(cfg.listen_after_s)):
            return True  # a hand-over naming it may still come
        ahead_m = max(cfg.listen_margin_m, 2 * cfg.neighbour_timeout_s * own.speed_mps)
        return (0 <= own.dist_to_stop_m <= cfg.zone_m + ahead_m
                and own.lane_id in self._edge_of_lane)

    def first_ev(self) -> str | None:
        """The approach of the EV to serve: the first heard, ties by id."""
        if not self.evs:
            return None
        ev_id = min(self.evs, key=lambda e: (self.evs[e].first_t_ns, e))
        return self.evs[ev_id].edge

    def step(self, t_ns: int, own: VehicleState, radio: Radio,
             logs: list[AgentLog]) -> list[Frame]:
        if self._in_zone(own):
            self._last_in_zone_ns = t_ns
        self._forget(t_ns)
        requests, self._new_requests = self._new_requests, []
        handed, self._handed = self._handed, None
        if self._yielded_to is not None:
            logs.append(self._log("yield", {"to": self._yielded_to}))
            self._yielded_to = None
        if self.light is None and handed is not None:
            self.light = VirtualLight.adopt(self.plan, handed)
            if self.light is not None:
                self._last_spat_ns = None  # confirm at once
                logs.append(self._log("take_over", {"from": handed.sender_id}))
        if self.light is None:
            self._maybe_start(t_ns, own, logs)
        if self.light is None:
            return []
        frames: list[Frame] = [
            radio.frame(EvAck, t_ns, (own.x_m, own.y_m), dest=(r.sender_id,),
                        ev_id=r.sender_id, request_seq=r.seq)
            for r in requests
        ]
        light = self.light
        ended = self._end_green and light.end_green(t_ns)
        if ended:
            logs.append(self._log("end_green", {}))
        self._end_green = False
        changed = light.advance(t_ns, self.first_ev()) or ended
        if light.color == "G":
            self._starting = False
        if not self._hand_over(own, changed, logs):
            logs.append(self._log("let_go", {"reason": "no successor"}))
            self._step_down()
            return frames
        last = self._last_spat_ns
        if changed or last is None or t_ns - last >= s_to_ns(self.cfg.spat_interval_s):
            self._last_spat_ns = t_ns
            frames.append(radio.frame(
                SignalState, t_ns, (own.x_m, own.y_m), tls_id=self.plan.tls_id,
                state=light.shown, phase=light.phase, next_change_t_ns=light.ends_ns,
                leader_id=self.successor or self.agent_id,
            ))
        return frames

    def _forget(self, t_ns: int) -> None:
        self.neighbours.expire(t_ns)
        hold = s_to_ns(self.cfg.ev_hold_max_s)
        for ev_id in [e for e, ev in self.evs.items() if t_ns - ev.first_t_ns > hold]:
            self._ev_done(ev_id)

    def _maybe_start(self, t_ns: int, own: VehicleState, logs: list[AgentLog]) -> None:
        """No light is heard and this car is in the zone: elect, and lead if elected."""
        dead_ns = t_ns - self._last_light_ns
        cfg = self.cfg
        if not self._in_zone(own) or dead_ns < s_to_ns(cfg.light_timeout_s):
            return
        if (self._light_from in self.neighbours
                and dead_ns < s_to_ns(cfg.light_timeout_s + cfg.election_hold_s)):
            return  # its leader still beacons from the zone: the light is lost, not gone
        won = elect(self.plan, self.candidates(own))
        if won is None:
            return
        green, leader = won
        grace = s_to_ns(self.cfg.light_timeout_s + self.cfg.election_grace_s)
        if leader != self.agent_id and dead_ns < grace:
            return
        self.light = VirtualLight.fresh(self.plan, t_ns, self.first_ev() or green)
        self._starting = True
        self._last_spat_ns = None
        logs.append(self._log("elected", {"green": green, "elected": leader,
                                          "view": len(self.neighbours)}))

    def _hand_over(self, own: VehicleState, changed: bool, logs: list[AgentLog]) -> bool:
        """Choose or renew the successor; False when the leader leaves with nobody to follow."""
        light = self.light
        assert light is not None
        leaving = not self._in_zone(own)
        if self.successor is not None and self.successor not in self.neighbours:
            self.successor = None  # not heard any more: choose again
        my_green = (not leaving and light.color == "G"
                    and self.plan.serves(light.target, self._edge_of_lane[own.lane_id]))
        if self.successor is None and (leaving or (changed and my_green)):
            self.successor = successor(self.plan, self.candidates(own), light.target,
                                       self.agent_id, any_approach=leaving)
            if self.successor is not None:
                logs.append(self._log("hand_over", {"to": self.successor,
                                                    "leaving": leaving}))
        return not leaving or self.successor is not None

    def _log(self, event: str, data: dict[str, object]) -> AgentLog:
        return AgentLog(agent_id=self.agent_id, topic="vtl_pic", data={"event": event, **data})


class VtlPicVehicle(VehicleAgent):
    """A car at a vtl-pic junction: beacons, hears its neighbours, leads when elected.

    It obeys the light it knows itself (agents.vehicle, crossing "virtual-light"): the
    newest it has heard, or the one it runs while it leads, held yellow where another
    live light it heard disagrees (agents.heard_lights). A leader whose own approach
    has turned green and that has named a successor keeps its own approach red until it
    hears the successor's light: the others obey the light they hear, so a leader goes
    only on a light that reaches them too, or when nobody waits on a red approach.
    """

    # Always: the light and the EVs (an EV's beacon past the line ends its service);
    # the cars' beacons only while they can matter (VtlPicRole.wants_beacons).
    FAR: tuple[str, ...] = ("SignalState", "EvRequest", "EvClear", "Beacon:ev")
    NEAR: tuple[str, ...] = ("SignalState", "EvRequest", "EvClear", "Beacon")

    def __init__(self, spawn: Spawn, config: VehicleAgentConfig, step_ns: int, spawn_k: int,
                 junction: JunctionKnowledge, jmap: JunctionMap, pic: VtlPicConfig) -> None:
        super().__init__(spawn, config, step_ns, spawn_k, junction, "virtual-light")
        self.role = VtlPicRole(spawn.vehicle_id, jmap, pic, spawn_k * step_ns)
        self._holding_since_ns: int | None = None  # since when it holds its green back
        self.listens = self.NEAR  # until its first step says where it is

    def attach_beacon_table(self, table: BeaconTable) -> None:
        """Its host files the cars' beacons delivered to it into `table` (agents.ldm),
        its row, rather than handing them over one by one."""
        self.role.use_table(table)

    def receive(self, frame: Frame, state: VehicleState | None = None, t_ns: int = 0) -> None:
        if type(frame) is Beacon:  # most of the traffic; the plain vehicle ignores beacons
            self.role.beacon(frame)
            return
        super().receive(frame, state, t_ns)
        self.role.receive(frame)

    def own_light(self, t_ns: int) -> str | None:
        """The light it runs while it leads (with its own green held back while it hands
        over; a green past its announced end as yellow), else None: it shows the light it
        heard."""
        light = self.role.light
        if light is None:
            self._holding_since_ns = None
            return None
        shown = light.shown
        if self.role.successor is not None and any(c in "Gg" for c in shown):
            shown = "".join("r" if c in "Gg" else c for c in shown)
            if self._holding_since_ns is None:
                self._holding_since_ns = t_ns
        else:
            self._holding_since_ns = None
        return shown_at(shown, light.ends_ns, t_ns)

    def without_light(self, t_ns: int, shown: str) -> bool:
        """Also when, handing over, it has waited for its successor's light for longer
        than a light lives (light_timeout_s): nobody it could hand over to hears it."""
        held = self._holding_since_ns
        return super().without_light(t_ns, shown) or (
            held is not None and t_ns - held > self._light_timeout_ns)

    @property
    def reacts(self) -> tuple[str, ...]:
        """While it runs the light it answers an EV's request at once."""
        return ("EvRequest", "EvClear") if self.role.light is not None else ()

    def step(self, step: StepInput) -> StepOutput:
        out = super().step(step)
        if step.state is not None:
            out.frames += self.role.step(step.t_ns, step.state, self.radio, out.logs)
            if not step.event:
                near = self.role.wants_beacons(step.t_ns, step.state)
                self.listens = self.NEAR if near else self.FAR
        return out
