"""One step of the co-simulation as a public object: truth -> air -> hosts -> air ->
actuation -> record.

`CoSimulation.step()` runs one step of docs/design.md §4 through its four parts, each
swappable: a truth source (the SUMO driver, a scripted one, ...), the air (the medium
and its channel), a host transport (Zenoh, or a direct in-process one) and a step
sink (the recorder, or nothing). Per step k:

1. truth: the truth source advances; departed vehicles join the roster and the air,
   arrived ones leave the air (the one place membership changes);
2. air: the copies due at t_k are taken from the air;
3. hosts: each host gets its tick (its vehicles' own states, its deliveries) and
   answers; the answers are checked (sim.pipeline.answers);
4. air: the accepted listen sets apply, then the frames sent at t_k enter the air,
   decided on the senders' true positions;
5. actuation: the accepted commands go to the truth source, for step k+1;
6. record: what happened (`StepRecord`) goes to the sink, and is returned.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from comms.faults import FaultEngine, Transition
from comms.medium import Medium, StepRadioLog
from comms.transport import HostTransport
from sim.pipeline.answers import Answers, collect_answers
from sim.pipeline.roster import NodeFaults, Roster
from sim.pipeline.truth import StepTruth, TruthSource


@dataclass(frozen=True)
class StepRecord:
    """Everything one step did: the truth, the checked answers, the air's log, and the
    messages the transport dropped in it."""

    truth: StepTruth
    answers: Answers
    radio: StepRadioLog
    transport_rejected: Counter[str] = field(default_factory=Counter)
    faults: list[Transition] = field(default_factory=list)  # started or ended in this step

    @property
    def t_ns(self) -> int:
        return self.truth.t_ns


StepSink = Callable[[StepRecord], None]


class CoSimulation:
    def __init__(self, truth: TruthSource, air: Medium, transport: HostTransport,
                 roster: Roster, sink: StepSink | None = None,
                 light_hosts: frozenset[str] = frozenset(),
                 faults: FaultEngine | None = None) -> None:
        """light_hosts: the hosts that may set a traffic light (SetLight); faults: the
        fault profile's engine, whose node faults act on the ticks (the air has it too)."""
        self.truth = truth
        self.air = air
        self.transport = transport
        self.roster = roster
        self.sink = sink
        self.light_hosts = light_hosts
        self.faults = faults if faults is not None and not faults.empty else None
        self.last: StepTruth | None = None  # the truth of the step last taken
        self._transport_rejected: Counter[str] = Counter()
        for agent in roster.fixed:  # road-side units are on the air from the start
            air.join(agent.agent_id, agent.host, fixed_xy=agent.xy, station=agent.station)

    def step(self) -> StepRecord:
        previous_ns = self.last.t_ns if self.last is not None else 0
        truth = self.truth.step()
        self.last = truth
        stations = {s.vehicle_id: s.station_type for s in truth.departed}
        for vehicle_id, host in self.roster.admit(truth.departed):
            self.air.join(vehicle_id, host, station=stations[vehicle_id])
        for vehicle_id in truth.arrived:
            self.air.leave(vehicle_id)
        radio = StepRadioLog()
        due = self.air.due(truth.k, radio)
        nodes, transitions = self._node_faults(truth, previous_ns)
        dones = self.transport.exchange(truth.k, self.roster.ticks(truth, due, nodes))
        answers = collect_answers(dones, self.roster, self.light_hosts)
        for change in answers.listening:
            self.air.listen(change.agent_id, change.listens)
        self.air.transmit(truth.k, answers.frames, truth.positions(), radio)
        self.truth.apply(answers.all_commands)
        self.roster.forget(truth.arrived)
        record = StepRecord(truth, answers, radio, self._new_transport_rejections(),
                            transitions)
        if self.sink is not None:
            self.sink(record)
        return record

    def _node_faults(self, truth: StepTruth, previous_ns: int,
                     ) -> tuple[NodeFaults | None, list[Transition]]:
        """What the node faults do to this step's ticks, and the faults that began or
        ended (none without a profile)."""
        faults = self.faults
        if faults is None:
            return None, []
        t = truth.t_ns
        ids = sorted(self.roster.host_of)
        stations = [self.roster.station_of.get(a, "car") for a in ids]
        vehicles = [s.vehicle_id for s in truth.states]
        ex, ey = faults.position_errors(truth.k, t, vehicles,
                                        [self.roster.station_of.get(v, "car") for v in vehicles])
        errors = {v: (float(x), float(y)) for v, x, y in zip(vehicles, ex, ey, strict=True)
                  if x or y}
        nodes = NodeFaults(paused=frozenset(faults.paused(t, ids, stations)),
                           restart=frozenset(faults.restarts(previous_ns, t, ids, stations)),
                           position_errors_m=errors,
                           clock_offsets_ns=faults.clock_offsets_ns(t, ids, stations))
        return nodes, faults.transitions(t)

    def _new_transport_rejections(self) -> Counter[str]:
        now = Counter(self.transport.rejected)
        new = now - self._transport_rejected
        self._transport_rejected = now
        return new
