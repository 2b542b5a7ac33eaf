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
   decided on the senders' true positions; copies that arrive within the step for
   agents that react to them at once go out in event ticks, and what those agents send
   in reply enters the air at their arrival (sub-step events, docs/wire.md);
5. actuation: the accepted commands go to the truth source, for step k+1;
6. record: what happened (`StepRecord`) goes to the sink, and is returned. With
   `overlap_record` (a run's), it goes to the sink in step k+1, once that step's ticks
   are out and while the hosts work on them; `flush()` sinks the last one.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from comms.faults import FaultEngine, Transition
from comms.medium import Medium, StepRadioLog
from comms.transport import HostTransport
from sim.pipeline.answers import Answers, collect_answers
from sim.pipeline.roster import NodeFaults, Roster
from sim.pipeline.timing import StageTimes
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
MAX_EVENT_ROUNDS = 8  # reactions to reactions within one step (a request, its ack, ...)


class CoSimulation:
    def __init__(self, truth: TruthSource, air: Medium, transport: HostTransport,
                 roster: Roster, sink: StepSink | None = None,
                 light_hosts: frozenset[str] = frozenset(),
                 faults: FaultEngine | None = None, overlap_record: bool = False) -> None:
        """light_hosts: the hosts that may set a traffic light (SetLight); faults: the
        fault profile's engine, whose node faults act on the ticks (the air has it too).
        overlap_record: a step's record goes to the sink while the hosts work on the next
        step (hosts in processes of their own work meanwhile); `flush()` records the last
        one. The sink gets the same records in the same order either way."""
        self.truth = truth
        self.air = air
        self.transport = transport
        self.roster = roster
        self.sink = sink
        self.light_hosts = light_hosts
        self.faults = faults if faults is not None and not faults.empty else None
        self.last: StepTruth | None = None  # the truth of the step last taken
        self.times = StageTimes()  # where the wall time goes (vtl bench)
        self.overlap_record = overlap_record
        self._unrecorded: StepRecord | None = None  # overlap_record: the step not yet sunk
        self._record_ns = 0  # of the time in the hosts' stage, the recording's
        self._transport_rejected: Counter[str] = Counter()
        for agent in roster.fixed:  # road-side units are on the air from the start
            air.join(agent.agent_id, agent.host, fixed_xy=agent.xy, station=agent.station)

    def step(self) -> StepRecord:
        times = self.times
        times.start()
        previous_ns = self.last.t_ns if self.last is not None else 0
        truth = self.truth.step()
        self.last = truth
        stations = {s.vehicle_id: s.station_type for s in truth.departed}
        for vehicle_id, host in self.roster.admit(truth.departed):
            self.air.join(vehicle_id, host, station=stations[vehicle_id])
        for vehicle_id in truth.arrived:
            self.air.leave(vehicle_id)
        times.lap("truth")
        radio = StepRadioLog()
        due = self.air.due(truth.k, radio)
        nodes, transitions = self._node_faults(truth, previous_ns)
        times.lap("air")
        ticks = self.roster.ticks(truth, due, nodes)
        times.lap("ticks")
        self._record_ns = 0
        dones = self.transport.exchange(truth.k, ticks, self._record_unrecorded)
        times.lap("hosts")
        times.ns["hosts"] -= self._record_ns
        times.ns["record"] += self._record_ns
        answers = collect_answers(dones, self.roster, self.light_hosts)
        times.lap("answers")
        positions = self.roster.with_ghosts(truth.positions())
        self._to_air(truth.k, answers, positions, radio, None)
        times.lap("transmit")
        self._react(truth, answers, positions, radio, nodes)
        times.lap("events")
        self.truth.apply(answers.all_commands)
        self.roster.forget(truth.arrived)
        times.lap("actuation")
        record = StepRecord(truth, answers, radio, self._new_transport_rejections(),
                            transitions)
        if self.overlap_record:
            self._unrecorded = record
        elif self.sink is not None:
            self.sink(record)
        times.lap("record")
        times.end_step(len(truth.states))
        return record

    def flush(self) -> None:
        """Record the step not yet recorded (overlap_record): at the run's end, or when
        it stops on a failure, so that the log has every step taken."""
        self._record_unrecorded()

    def _record_unrecorded(self) -> None:
        record, self._unrecorded = self._unrecorded, None
        if record is not None and self.sink is not None:
            start = time.perf_counter_ns()
            self.sink(record)
            self._record_ns += time.perf_counter_ns() - start

    def _to_air(self, k: int, answers: Answers, positions: dict[str, tuple[float, float]],
                radio: StepRadioLog, send_t_ns: dict[str, int] | None) -> None:
        for change in answers.listening:
            self.air.listen(change.agent_id, change.listens, change.reacts)
        self.air.transmit(k, answers.frames, positions, radio, send_t_ns)
        for sender, frames in answers.relayed:  # another's frames, from the sender's radio
            xy = positions.get(sender)
            if xy is None:
                continue
            at = {f.sender_id: xy for f in frames}
            sent = None if send_t_ns is None or sender not in send_t_ns else dict.fromkeys(
                at, send_t_ns[sender])
            self.air.transmit(k, frames, {**positions, **at}, radio, sent)

    def _react(self, truth: StepTruth, answers: Answers,
               positions: dict[str, tuple[float, float]], radio: StepRadioLog,
               nodes: NodeFaults | None) -> None:
        """Sub-step events: copies that arrive within the step, for agents that react to
        them at once, go to their hosts in event ticks; each agent runs at the arrival of
        its last copy and what it sends leaves then (its true send time). Rounds follow
        while answers arrive within the step, at most MAX_EVENT_ROUNDS."""
        for _ in range(MAX_EVENT_ROUNDS):
            if not self.air.has_events:
                return
            events = self.air.events(radio)
            arrival: dict[str, int] = {}
            for box in events.values():
                for d in box.items:
                    for receiver in box.to(d):
                        arrival[receiver] = max(arrival.get(receiver, 0), d.arrival_t_ns)
            ticks = self.roster.event_ticks(truth, events, nodes)
            more = collect_answers(self.transport.exchange(truth.k, ticks), self.roster,
                                   self.light_hosts)
            answers.merge(more)
            self._to_air(truth.k, more, positions, radio, arrival)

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
