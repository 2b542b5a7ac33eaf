"""The agent host: runs many agents and answers the clock (docs/design.md §4).

On tick k it removes the agents whose vehicles arrived, creates agents for the
vehicles that departed, hands each agent its inbox and its own ground truth,
runs the agents in id order, and answers with everything they transmitted and
commanded, and with the listen sets that changed (a new agent's first one included).
Who is on the air is not the host's to say: the driver knows it from the simulation
(vehicles) and the scenario (road-side units). The host is the same code in one
process or in many.
"""

from __future__ import annotations

import base64
import logging
import time
from collections import defaultdict
from collections.abc import Callable, Iterable
from itertools import chain

import msgspec
import numpy as np
from msgspec import UNSET

from agents.ldm import BeaconTable
from comms.agent import Agent, StepInput
from comms.frames import Beacon, Frame
from comms.security.layer import SecurityLayer
from comms.wire import (
    AgentLog,
    AnyCommand,
    Delivery,
    Done,
    Listening,
    Spawn,
    Tick,
    VehicleState,
    decode_frame,
    names_of,
    pack_frames,
)
from comms.zenoh_transport import HostClock

log = logging.getLogger(__name__)

AgentFactory = Callable[[Spawn, int], Agent]  # (spawn, step k of departure) -> agent
# A road-side unit's agent, made at the start (False) or anew after a restart (True).
FixedFactory = Callable[[bool], Agent]
CORRUPT_FRAME = "corrupt_frame"  # Done.rejected: a delivered copy whose bytes do not decode
_COMPACT_EVERY = 100  # steps between compactions of the beacon table (agents.ldm)
_COMPACT_MARGIN_NS = 10_000_000_000  # a clock fault that comes later, within reason


class AgentHost:
    def __init__(
        self,
        name: str,
        make_agent: AgentFactory | None = None,
        fixed_agents: Iterable[Agent] = (),
        remake: dict[str, FixedFactory] | None = None,
        security: SecurityLayer | None = None,
    ) -> None:
        """remake: how to build a road-side unit's agent anew when it restarts; security:
        a secured run's (docs/security.md): it signs what the agents send and screens what
        they are handed."""
        self.name = name
        self.security = security
        self._make_agent = make_agent
        self._agents: dict[str, Agent] = {a.agent_id: a for a in fixed_agents}
        self._remake = remake or {}
        # What the air was last told of each agent: (its listen set, what it reacts to).
        self._listens: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {}
        self._states: dict[str, VehicleState] = {}  # the vehicles' states of the last tick
        self._clock_offsets_ns: dict[str, int] = {}
        self.busy_ns = {"decode": 0, "agents": 0, "encode": 0}  # summed by serve()
        self._table: BeaconTable | None = None  # the cars' beacons its agents heard

    @property
    def agents(self) -> dict[str, Agent]:
        return self._agents

    def handle(self, tick: Tick) -> Done:
        if tick.event:
            return self._react(tick)
        for vid in tick.removed:
            if self._agents.pop(vid, None) is not None:
                self._listens.pop(vid, None)
                if self._table is not None:
                    self._table.drop(vid)
            if self.security is not None:
                self.security.forget(vid)
        for spawn in tick.spawned:
            if self._make_agent is None:
                raise RuntimeError(f"host {self.name} hosts no vehicles but got {spawn.vehicle_id}")
            agent = self._make_agent(spawn, tick.k)
            if self._agents.pop(agent.agent_id, None) is not None:  # it departed anew
                self._listens.pop(agent.agent_id, None)
                if self._table is not None:
                    self._table.drop(agent.agent_id)
            self._agents[agent.agent_id] = agent
            if self.security is not None:  # its credential, which the host signs with
                # (an attacker that stole another's holds that one: agents.attacks)
                held = getattr(agent, "credential_station", None) or spawn.station_type
                self.security.enrol(agent.agent_id, held, tick.t_ns)
            attach = getattr(agent, "attach_beacon_table", None)
            if attach is not None:  # it reads the cars' beacons from the host's table
                if self._table is None:
                    self._table = BeaconTable()
                attach(self._table)
        if self._table is not None and tick.k % _COMPACT_EVERY == 0:
            # What its agents could still know, on their clocks too (a clock behind
            # keeps older beacons): their timeout, the largest offset and a margin.
            skew_ns = max((abs(o) for o in tick.clock_offsets_ns.values()), default=0)
            self._table.compact(tick.t_ns, self._table.horizon_ns + skew_ns + _COMPACT_MARGIN_NS)
        for agent_id in tick.restart:
            if agent_id in self._remake:  # its state is lost: a new agent
                self._agents[agent_id] = self._remake[agent_id](True)
                self._listens.pop(agent_id, None)
        self._clock_offsets_ns = dict(tick.clock_offsets_ns)
        paused = set(tick.paused)
        inbox, rejected = _inboxes(tick.receivers,
                                   self._screened(tick, set(self._agents) - paused),
                                   self._table)
        self._states = {s.vehicle_id: s for s in tick.states}
        inputs = [(agent_id, StepInput(
            tick.k, tick.t_ns + self._clock_offsets_ns.get(agent_id, 0),
            self._states.get(agent_id), tuple(inbox.get(agent_id, ()))))
            for agent_id in sorted(self._agents) if agent_id not in paused]
        return self._run(tick.k, inputs, rejected)

    def _react(self, tick: Tick) -> Done:
        """An event tick: each agent with copies runs at the arrival of its last one."""
        inbox, rejected = _inboxes(tick.receivers, self._screened(tick, set(self._agents)),
                                   self._table)
        arrival: dict[str, int] = {}
        for delivery in tick.deliveries:
            for receiver in names_of(tick.receivers, delivery):
                arrival[receiver] = max(arrival.get(receiver, 0), delivery.arrival_t_ns)
        inputs = [(agent_id, StepInput(
            tick.k, arrival[agent_id] + self._clock_offsets_ns.get(agent_id, 0),
            self._states.get(agent_id), tuple(inbox[agent_id]), event=True))
            for agent_id in sorted(inbox) if agent_id in self._agents]
        return self._run(tick.k, inputs, rejected)

    def _run(self, k: int, inputs: list[tuple[str, StepInput]],
             rejected: dict[str, int]) -> Done:
        """Run the agents on their inputs (in id order); their answers as one Done."""
        frames: list[Frame] = []
        commands: list[AnyCommand] = []
        logs: list[AgentLog] = []
        relayed: dict[str, msgspec.Raw] = {}
        for agent_id, step in inputs:
            out = self._agents[agent_id].step(step)
            frames.extend(out.frames if self.security is None
                          else self.security.sign(agent_id, out.frames))
            commands.extend(out.commands)
            logs.extend(out.logs)
            if out.relayed:  # as they were: another's frames are not its to sign
                relayed[agent_id] = pack_frames(out.relayed)  # type: ignore[arg-type]
        return Done(
            host=self.name,
            k=k,
            frames=pack_frames(frames),  # type: ignore[arg-type]
            commands=tuple(commands),
            listening=self._listen_changes(),
            logs=tuple(logs),
            rejected=rejected,
            security=self.security.report() if self.security is not None else UNSET,
            relayed=relayed or UNSET,
        )

    def _screened(self, tick: Tick, takers: set[str]) -> Iterable[Delivery]:
        """The tick's deliveries, in a secured run only the copies accepted for the agents
        that run (comms.security.layer)."""
        if self.security is None:
            return tick.deliveries
        return self.security.screen(tick.receivers, tick.deliveries, self._clock_offsets_ns,
                                    takers)

    def _listen_changes(self) -> tuple[Listening, ...]:
        """Agents whose listen set (or what they react to) changed in this step; a new
        agent's first set is a change from listening to nothing."""
        changed = []
        for agent_id in sorted(self._agents):
            agent = self._agents[agent_id]
            now = (tuple(agent.listens), tuple(getattr(agent, "reacts", ())))
            if now != self._listens.get(agent_id, ((), ())):
                self._listens[agent_id] = now
                changed.append(Listening(agent_id=agent_id, listens=now[0], reacts=now[1]))
        return tuple(changed)

    def serve(self, clock: HostClock, first_tick_timeout_s: float) -> int:
        """Answer ticks until the driver says stop; returns the number of steps served.
        The CPU time of its agents' work and of encoding the answers (this thread's: in
        one process the hosts and the driver share the interpreter) is summed in
        `busy_ns` (vtl bench)."""
        steps = 0
        busy = self.busy_ns
        for tick in clock.ticks(first_tick_timeout_s):
            start = time.thread_time_ns()
            done = self.handle(tick)
            handled = time.thread_time_ns()
            clock.answer(done)
            busy["agents"] += handled - start
            busy["encode"] += time.thread_time_ns() - handled
            steps += 1
        busy["decode"] = clock.decode_ns
        return steps


def _inboxes(receivers: tuple[str, ...], deliveries: Iterable[Delivery],
             table: BeaconTable | None = None,
             ) -> tuple[dict[str, list[Frame]], dict[str, int]]:
    """Each agent's frames, in delivery order; a damaged copy is decoded as a receiver's
    radio would, and what does not decode is counted, never handed over. A car's beacon
    to agents that keep a row of the host's beacon table is filed there instead, all of
    the step's at once, by the receivers' indices (never a Python object per copy)."""
    inbox: dict[str, list[Frame]] = defaultdict(list)
    rejected: dict[str, int] = {}
    row_of = table.members if table is not None else {}
    rx_rows = [row_of.get(r, -1) for r in receivers] if row_of else []
    rowless = {i for i, row in enumerate(rx_rows) if row < 0}
    filed: list[Beacon] = []
    filed_to: list[tuple[int, ...]] = []
    for delivery in deliveries:
        frame = delivery.frame
        if delivery.damaged:
            try:
                frame = decode_frame(base64.b64decode(delivery.damaged))
            except (msgspec.DecodeError, ValueError):
                rejected[CORRUPT_FRAME] = rejected.get(CORRUPT_FRAME, 0) + len(delivery.to)
                continue
        if frame is None:
            continue
        to: Iterable[int] = delivery.to
        if row_of and type(frame) is Beacon and frame.station_type == "car":
            filed.append(frame)
            filed_to.append(delivery.to)
            if not rowless:
                continue
            to = sorted(rowless.intersection(delivery.to))  # the receivers without a row
        for i in to:
            inbox[receivers[i]].append(frame)
    if table is not None and filed:
        index = np.fromiter(chain.from_iterable(filed_to), np.int64)
        table.file(filed, np.asarray(rx_rows, dtype=np.int64)[index],
                   [len(to) for to in filed_to])
    return inbox, rejected
