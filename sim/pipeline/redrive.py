"""Re-drive one agent from a run's log, open loop, and diff what it does against the log.

After openpilot's process_replay: the agent (the ITC, or one vehicle's) is built as its
host built it, from the log's own configuration (with `--set` changes, if any) and the
junction's map; at every step it gets what the log says it was given: the copies
delivered to it (their content from the frames sent, in the medium's order), its own
ground truth (as its position fix gave it, under a fault profile's GNSS error), its
clock (an offset), its pauses and restarts, and the copies it took at their arrival
within a step (event rounds). In a secured run those copies go first through its
host's security layer, made again from the log's configuration and seed, as the live host
screened them (comms.security.layer): the agent gets exactly what its host handed it, no
refused copy, and a beacon whose role claim was refused as the car's beacon it was
handed over as. What it sends, commands and logs, and the verdicts on its copies, are
compared, step by step and field by field, with what the log recorded.
The result is "identical" or the first divergence (step, time, what, field, recorded,
new) and the count of all.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from comms.agent import Agent, StepInput, StepOutput
from comms.faults import FaultEngine
from comms.frames import Frame
from comms.junction_map import JunctionMap
from comms.medium import REASONS
from comms.security.layer import SecurityLayer
from comms.wire import AnyCommand, Delivery, Spawn, VehicleState
from itc.agent import ITC_ID
from logs import records as rec
from logs.reader import RunLog, iter_records
from sim.config import ConfigError, RunConfig, apply_set, build_config
from sim.controllers import VehicleContext, controller_spec
from sim.pipeline.hosts import host_security
from sim.pipeline.roster import misplaced

TOPICS = {"/run/setup", "/map/junction", "/sim/departed", "/sim/ground_truth", "/sim/arrived",
          "/v2x/tx", "/v2x/delivered", "/v2x/security", "/cmd", "/agents/log"}


class RedriveError(ValueError):
    """The log cannot re-drive this agent (one line says why)."""


@dataclass(frozen=True)
class Divergence:
    k: int
    t_s: float
    what: str  # "frame", "command", "log" or "verdict"
    index: int  # its place among the agent's outputs of that kind in the step
    field: str  # dotted path; "" for a missing or an extra output
    recorded: Any
    new: Any


@dataclass
class RedriveResult:
    agent: str
    steps: int = 0
    outputs: int = 0  # frames, commands and logs compared
    divergences: int = 0
    first: Divergence | None = None
    wall_s: float = 0.0
    changed: dict[str, Any] = field(default_factory=dict)  # --set values

    @property
    def identical(self) -> bool:
        return self.divergences == 0

    def to_dict(self) -> dict[str, Any]:
        first = None
        if self.first is not None:
            first = {"k": self.first.k, "t_s": self.first.t_s, "what": self.first.what,
                     "index": self.first.index, "field": self.first.field,
                     "recorded": self.first.recorded, "new": self.first.new}
        return {"agent": self.agent, "identical": self.identical, "steps": self.steps,
                "outputs_compared": self.outputs, "divergences": self.divergences,
                "first_divergence": first, "wall_s": round(self.wall_s, 3),
                "changed": self.changed}


@dataclass
class _Step:
    """What the log says of one step, for the agent."""

    k: int
    t_ns: int
    spawn: Spawn | None = None
    state: VehicleState | None = None
    arrived: bool = False
    inbox: list[tuple[int, int, Frame]] = field(default_factory=list)  # (arrival, sent, frame)
    frames: list[dict[str, Any]] = field(default_factory=list)  # recorded outputs
    commands: list[dict[str, Any]] = field(default_factory=list)
    logs: list[dict[str, Any]] = field(default_factory=list)
    verdicts: list[dict[str, Any]] = field(default_factory=list)  # its copies its host refused


def _builtins(value: Any) -> Any:
    return msgspec.to_builtins(value)


class _LogSteps:
    """The log, step by step, as the agent saw it: one pass, keeping only one step's
    worth (the frames sent stay until their copies are all delivered: a few steps)."""

    def __init__(self, path: Path, agent: str) -> None:
        self.path = path
        self.agent = agent
        self.log = RunLog(path)
        self.setup: rec.RunSetup | None = None
        self.scene: rec.JunctionRecord | None = None
        self._sent: dict[tuple[str, int], tuple[int, Frame]] = {}  # (sender, seq) -> frame

    def steps(self) -> Iterator[_Step]:
        current: _Step | None = None
        for _topic, record, t_ns in iter_records(self.path, self.log, only=TOPICS):
            if isinstance(record, rec.RunSetup):
                self.setup = record
                continue
            if isinstance(record, rec.JunctionRecord):
                self.scene = record
                continue
            if self.setup is None or t_ns == 0:
                continue
            if current is None or t_ns != current.t_ns:
                if current is not None:
                    yield current
                current = _Step(k=t_ns // self.setup.step_ns, t_ns=t_ns)
            self._take(current, record, t_ns)
        if current is not None:
            yield current

    def _take(self, step: _Step, record: Any, t_ns: int) -> None:
        agent = self.agent
        if isinstance(record, rec.Departed):
            step.spawn = next((s for s in record.vehicles if s.vehicle_id == agent), step.spawn)
        elif isinstance(record, rec.GroundTruth):
            if agent in record.ids:
                i = record.ids.index(agent)
                step.state = VehicleState(agent, record.x_m[i], record.y_m[i],
                                          record.speed_mps[i], record.accel_mps2[i],
                                          record.heading_deg[i], record.lane_id[i],
                                          record.lane_pos_m[i], record.dist_to_stop_m[i])
        elif isinstance(record, rec.Arrived):
            step.arrived = agent in record.ids
        elif isinstance(record, rec.Transmitted):
            for frame in record.frames:
                self._sent[(frame.sender_id, frame.seq)] = (t_ns, frame)
                if frame.sender_id == agent:  # its security envelope is its host's
                    step.frames.append(_builtins(msgspec.structs.replace(
                        frame, security=msgspec.UNSET)))
        elif isinstance(record, rec.Delivered):
            self._delivered(step, record)
        elif isinstance(record, rec.Commands):
            step.commands += [_builtins(c) for c in record.commands if _commands_for(c, agent)]
        elif isinstance(record, rec.AgentLogs):
            step.logs += [_builtins(e) for e in record.logs if e.agent_id == agent]
        elif isinstance(record, rec.SecurityVerdicts):
            step.verdicts += [_verdict(t, s, q, v) for t, s, q, r, v in zip(
                record.frame_type, record.sender, record.seq, record.receiver, record.verdict,
                strict=True) if r == agent]

    def _delivered(self, step: _Step, record: rec.Delivered) -> None:
        for i, receiver in enumerate(record.receiver):
            if receiver != self.agent:
                continue
            key = (record.sender[i], record.seq[i])
            sent = self._sent.get(key)
            if sent is None:
                raise RedriveError(f"{self.path}: a copy delivered at "
                                   f"{step.t_ns / 1e9:g} s of a frame never recorded sent")
            sent_ns = record.sent_ns[i] if record.sent_ns else sent[0]
            step.inbox.append((sent_ns + record.latency_ns[i], sent_ns, sent[1]))
        if len(self._sent) > 200_000:  # frames whose copies were all delivered long ago
            horizon = step.t_ns - 60 * 10**9
            self._sent = {k: v for k, v in self._sent.items() if v[0] >= horizon}


def _verdict(frame_type: str, sender: str, seq: int, verdict: str) -> dict[str, Any]:
    return {"frame_type": frame_type, "sender": sender, "seq": seq, "verdict": verdict}


def _commands_for(command: AnyCommand, agent: str) -> bool:
    vehicle = getattr(command, "vehicle_id", None)
    return vehicle == agent if vehicle is not None else agent == ITC_ID


def _diff(a: Any, b: Any, path: str, ignore: frozenset[str]) -> Iterator[tuple[str, Any, Any]]:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if key in ignore:
                continue
            yield from _diff(a.get(key), b.get(key), f"{path}.{key}" if path else key, ignore)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            yield from _diff(x, y, f"{path}[{i}]", ignore)
    elif a != b:
        yield path, a, b


def redrive(path: Path, agent: str = ITC_ID, sets: Sequence[str] = (),
            ignore_fields: Sequence[str] = ()) -> RedriveResult:
    """Re-drive `agent` from the log at `path` with its config changed by `sets`."""
    start = time.perf_counter()
    source = _LogSteps(path, agent)
    steps = source.steps()
    first = next(steps, None)  # the set-up and the map are read before the first step
    if source.setup is None:
        raise RedriveError(f"{path} holds no /run/setup record: not a vtl run log")
    if source.scene is None:
        raise RedriveError(f"{path} is a log of format {source.log.format}: it has no "
                           "/map/junction to build the agent from; make the run again")
    cfg = _config(source.log, sets)
    result = RedriveResult(agent, changed=dict(s.partition("=")[::2] for s in sets))
    ignore = frozenset(ignore_fields)
    runner = _Runner(agent, cfg, source.scene.junction)
    for step in ([first] if first is not None else []):
        runner.step(step, result, ignore)
    for step in steps:
        runner.step(step, result, ignore)
    if not runner.seen:
        raise RedriveError(f"{path}: no agent {agent!r} in this run (the ITC is 'itc'; a "
                           "vehicle by its id, e.g. v0042)")
    result.wall_s = time.perf_counter() - start
    return result


def _config(log: RunLog, sets: Sequence[str]) -> RunConfig:
    data = log.config
    if not data:
        raise RedriveError(f"{log.path} has no configuration in its metadata")
    try:
        for assignment in sets:
            apply_set(data, assignment)
        return build_config(data)
    except ConfigError as exc:
        raise RedriveError(str(exc)) from None


class _Runner:
    """The agent, built as its host built it, fed step by step."""

    def __init__(self, agent_id: str, cfg: RunConfig, jmap: JunctionMap) -> None:
        self.agent_id = agent_id
        self.cfg = cfg
        self.jmap = jmap
        self.spec = controller_spec(cfg.controller)
        self.step_ns = cfg.step_ns
        self.agent: Agent | None = None
        self.seen = False
        self.faults = FaultEngine(cfg.faults, cfg.seed, len(REASONS))
        self.station = "rsu" if agent_id == ITC_ID else "car"
        # Its host's security, as the run made it (None: security off)
        security = host_security(cfg.security, cfg.seed, cfg.controller,
                                 "itc" if agent_id == ITC_ID else "vehicles", cfg.attacks)
        self.security = SecurityLayer(security) if security is not None else None
        self._previous_ns = 0
        if agent_id == ITC_ID:
            self.agent = self._itc(False)
            self.seen = True

    def _itc(self, restarted: bool) -> Agent:
        return self.spec.itc_agent(self.jmap, self.cfg.itc, self.step_ns,
                                   self.cfg.fleet_limits(), restarted)

    def step(self, step: _Step, result: RedriveResult, ignore: frozenset[str]) -> None:
        previous, self._previous_ns = self._previous_ns, step.t_ns
        if step.spawn is not None:
            ctx = VehicleContext(jmap=self.jmap, agents=self.cfg.agents, step_ns=self.step_ns)
            self.agent = self.spec.vehicle_factory(ctx)(step.spawn, step.k)
            self.station = step.spawn.station_type
            self.seen = True
        if self.agent is None or step.arrived:
            if step.arrived and self.agent_id != ITC_ID:
                self.agent = None
                if self.security is not None:  # what it took goes, as in its host
                    self.security.forget(self.agent_id)
            return
        ids, stations = [self.agent_id], [self.station]
        if self.agent_id in self.faults.restarts(previous, step.t_ns, ids, stations):
            self.agent = self._itc(True)
        outputs = StepOutput()
        if self.agent_id not in self.faults.paused(step.t_ns, ids, stations):
            offset = self.faults.clock_offsets_ns(step.t_ns, ids, stations).get(self.agent_id, 0)
            state = step.state
            if state is not None:
                ex, ey = self.faults.position_errors(step.k, step.t_ns, ids, stations)
                if ex[0] or ey[0]:
                    state = misplaced(state, float(ex[0]), float(ey[0]))
            inbox = sorted(step.inbox, key=lambda a: (a[0], a[2].sender_id, a[2].seq))
            now = [c for c in inbox if c[0] <= step.t_ns]
            events = [c for c in inbox if c[0] > step.t_ns]
            outputs = self.agent.step(StepInput(step.k, step.t_ns + offset, state,
                                                self._handed(now, offset)))
            for rounds in _event_rounds(events, step.t_ns):
                handed = self._handed(rounds, offset)
                if not handed:  # its host handed it none of them: it did not run
                    continue
                out = self.agent.step(StepInput(step.k, rounds[-1][0] + offset, state,
                                                handed, event=True))
                outputs.frames += out.frames
                outputs.commands += out.commands
                outputs.logs += out.logs
        result.steps += 1
        self._compare(step, outputs, result, ignore)

    def _handed(self, copies: list[tuple[int, int, Frame]], offset_ns: int,
                ) -> tuple[Frame, ...]:
        """The copies (arrival, sent, frame) of one of its host's ticks that the host
        handed it: in a secured run, those its security layer hands over, as it does."""
        if self.security is None:
            return tuple(f for _, _, f in copies)
        deliveries = [Delivery(arrival_t_ns=at, to=(0,), frame=f)  # type: ignore[arg-type]
                      for at, _, f in copies]
        screened = self.security.screen((self.agent_id,), deliveries,
                                        {self.agent_id: offset_ns}, {self.agent_id})
        return tuple(d.frame for d in screened if d.frame is not None)

    def _compare(self, step: _Step, out: StepOutput, result: RedriveResult,
                 ignore: frozenset[str]) -> None:
        verdicts: list[dict[str, Any]] = []
        if self.security is not None:  # the copies it refused, as the log holds them
            verdicts = [_verdict(c.frame_type, c.sender, c.seq, c.verdict)
                        for c in self.security.report().rejected]
        for what, recorded, new in (("frame", step.frames, out.frames),
                                    ("command", step.commands, out.commands),
                                    ("log", step.logs, out.logs),
                                    ("verdict", _in_order(step.verdicts), _in_order(verdicts))):
            new_b = [_builtins(x) for x in new]
            result.outputs += max(len(recorded), len(new_b))
            for i in range(max(len(recorded), len(new_b))):
                a = recorded[i] if i < len(recorded) else None
                b = new_b[i] if i < len(new_b) else None
                found = ([("", a, b)] if a is None or b is None
                         else list(_diff(a, b, "", ignore)))
                for path, x, y in found:
                    result.divergences += 1
                    if result.first is None:
                        result.first = Divergence(step.k, step.t_ns / 1e9, what, i, path, x, y)


def _in_order(verdicts: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A step's verdicts in one order, whichever order its host's ticks took them in."""
    return sorted(verdicts, key=lambda v: (v["sender"], v["seq"], v["frame_type"], v["verdict"]))


def _event_rounds(events: list[tuple[int, int, Frame]], t_ns: int,
                  ) -> Iterator[list[tuple[int, int, Frame]]]:
    """The copies an agent took within a step, in the rounds its host handed them over:
    first those sent at the step's time (by the agents' steps), then those sent within
    the step (answers of agents to copies of the first round). A chain of three or more
    rounds to one agent is taken as two: the log does not say which round an answer to an
    answer came in (a divergence there is reported, not hidden)."""
    first = [e for e in events if e[1] == t_ns]
    later = [e for e in events if e[1] != t_ns]
    for batch in (first, later):
        if batch:
            yield batch


