"""Who runs where: which host runs each agent, and each host's tick of a step.

The roster is the run's one source of who exists. Road-side units come from the
scenario (with their places); vehicles come and go with the truth source's departures
and arrivals. The air's membership follows the roster (sim.pipeline.step), and a host
may send frames, commands and listen sets only for the agents the roster gives it.
It is the driver's bookkeeping: nothing of it is sent to a controller.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import msgspec

from comms import wire
from comms.keyed_random import id_hash
from sim.pipeline.truth import StepTruth


@dataclass(frozen=True)
class FixedAgent:
    """A road-side unit: its agent id, its host and its place (from the scenario)."""

    agent_id: str
    host: str
    xy: tuple[float, float]
    station: str = "rsu"


@dataclass(frozen=True)
class NodeFaults:
    """What faults of the nodes do to a step's ticks (comms.faults.FaultEngine): agents
    paused or restarted, position fixes off (m, east and north, per vehicle), clocks off."""

    paused: frozenset[str] = frozenset()
    restart: frozenset[str] = frozenset()
    position_errors_m: dict[str, tuple[float, float]] | None = None
    clock_offsets_ns: dict[str, int] | None = None


def vehicle_host_of(vehicle_id: str, vehicle_hosts: Sequence[str]) -> str:
    """The vehicle host of a vehicle: by a stable hash of its id, so any layout with the
    same host names spreads the vehicles alike."""
    return vehicle_hosts[id_hash(vehicle_id) % len(vehicle_hosts)]


class Roster:
    def __init__(self, fixed: Iterable[FixedAgent], vehicle_hosts: Sequence[str],
                 ghosts_of: Callable[[wire.Spawn], tuple[str, ...]] | None = None) -> None:
        """ghosts_of: the ids a departing vehicle's Sybil attacks send as (agents.attacks):
        its host may speak for them, and the air puts them where the vehicle really is."""
        self.fixed = tuple(fixed)
        self._ghosts_of = ghosts_of
        self.ghost_of: dict[str, str] = {}  # a ghost's id -> the attacker's
        self._ghosts: dict[str, tuple[str, ...]] = {}  # an attacker's id -> its ghosts
        self.vehicle_hosts = tuple(vehicle_hosts)
        self.hosts: tuple[str, ...] = tuple(sorted(
            {a.host for a in self.fixed} | set(self.vehicle_hosts)))
        self.host_of: dict[str, str] = {a.agent_id: a.host for a in self.fixed}
        self.station_of: dict[str, str] = {a.agent_id: a.station for a in self.fixed}

    def admit(self, departed: Iterable[wire.Spawn]) -> list[tuple[str, str]]:
        """(vehicle, host) of each departed vehicle, now on the roster."""
        if not self.vehicle_hosts:
            names = ", ".join(s.vehicle_id for s in departed)
            if names:
                raise ValueError(f"vehicles departed ({names}) but the run has no vehicle host")
            return []
        admitted = []
        for spawn in departed:
            host = vehicle_host_of(spawn.vehicle_id, self.vehicle_hosts)
            self.host_of[spawn.vehicle_id] = host
            self.station_of[spawn.vehicle_id] = spawn.station_type
            admitted.append((spawn.vehicle_id, host))
            if self._ghosts_of is not None and (ghosts := self._ghosts_of(spawn)):
                self._ghosts[spawn.vehicle_id] = ghosts
                self.ghost_of.update(dict.fromkeys(ghosts, spawn.vehicle_id))
        return admitted

    def forget(self, arrived: Iterable[str]) -> None:
        for vehicle_id in arrived:
            self.host_of.pop(vehicle_id, None)
            self.station_of.pop(vehicle_id, None)
            for ghost in self._ghosts.pop(vehicle_id, ()):
                self.ghost_of.pop(ghost, None)

    def hosts_agent(self, host: str, agent_id: str) -> bool:
        """Whether the host may speak for the agent: its own, or a ghost of its own."""
        return self.host_of.get(self.ghost_of.get(agent_id, agent_id)) == host

    def with_ghosts(self, positions: dict[str, tuple[float, float]],
                    ) -> dict[str, tuple[float, float]]:
        """The senders' true positions, a ghost's its attacker's (its radio's)."""
        if not self.ghost_of:
            return positions
        return {**positions, **{g: positions[v] for g, v in self.ghost_of.items()
                                if v in positions}}

    def ticks(self, truth: StepTruth, due: Mapping[str, wire.Deliveries],
              nodes: NodeFaults | None = None) -> dict[str, bytes]:
        """Each host's encoded Tick of the step: its departures, arrivals, its own vehicles'
        states (each vehicle's own truth, as its position fix gives it, goes to its own
        host only), its deliveries, and the faults of its agents."""
        nodes = nodes or NodeFaults()
        spawned: dict[str, list[wire.Spawn]] = {n: [] for n in self.hosts}
        removed: dict[str, list[str]] = {n: [] for n in self.hosts}
        states: dict[str, list[wire.VehicleState]] = {n: [] for n in self.hosts}
        per_host: dict[str, dict[str, list[str]]] = {n: {"paused": [], "restart": []}
                                                     for n in self.hosts}
        offsets: dict[str, dict[str, int]] = {n: {} for n in self.hosts}
        for which, agents in (("paused", nodes.paused), ("restart", nodes.restart)):
            for agent_id in sorted(agents):
                if agent_id in self.host_of:
                    per_host[self.host_of[agent_id]][which].append(agent_id)
        for agent_id, offset in sorted((nodes.clock_offsets_ns or {}).items()):
            if agent_id in self.host_of:
                offsets[self.host_of[agent_id]][agent_id] = offset
        errors = nodes.position_errors_m or {}
        none = wire.Deliveries()
        for spawn in truth.departed:
            spawned[self.host_of[spawn.vehicle_id]].append(spawn)
        for vid in truth.arrived:
            host = self.host_of.get(vid)
            if host is not None:
                removed[host].append(vid)
        for state in truth.states:
            error = errors.get(state.vehicle_id)
            states[self.host_of[state.vehicle_id]].append(
                state if error is None else misplaced(state, *error))
        out = {}
        for host in self.hosts:
            box = due.get(host, none)
            out[host] = wire.encode(wire.Tick(
                k=truth.k, t_ns=truth.t_ns, spawned=tuple(spawned[host]),
                removed=tuple(removed[host]), states=tuple(states[host]),
                receivers=box.receivers, deliveries=box.items,
                paused=tuple(per_host[host]["paused"]), restart=tuple(per_host[host]["restart"]),
                clock_offsets_ns=offsets[host],
            ))
        return out

    def event_ticks(self, truth: StepTruth, events: Mapping[str, wire.Deliveries],
                    nodes: NodeFaults | None = None) -> dict[str, bytes]:
        """Each host's event tick: the copies that arrived within the step for its agents
        that react to them (a host without any gets an empty one, and answers at once)."""
        paused = (nodes or NodeFaults()).paused
        out = {}
        for host in self.hosts:
            box = events.get(host, wire.Deliveries())
            deliveries = tuple(d for d in box.items if not paused.intersection(box.to(d)))
            out[host] = wire.encode(wire.Tick(k=truth.k, t_ns=truth.t_ns, event=True,
                                              receivers=box.receivers,
                                              deliveries=deliveries))
        return out


def misplaced(state: wire.VehicleState, east_m: float, north_m: float) -> wire.VehicleState:
    """A vehicle's state as a position fix that is off by (east, north) gives it: its
    position, and along its heading its distance to the stop line and on its lane (the
    lane itself is map-matched, as it was)."""
    heading = math.radians(state.heading_deg)  # SUMO: 0 = north, clockwise
    along_m = east_m * math.sin(heading) + north_m * math.cos(heading)
    dist = state.dist_to_stop_m
    return msgspec.structs.replace(
        state, x_m=state.x_m + east_m, y_m=state.y_m + north_m,
        lane_pos_m=state.lane_pos_m + along_m,
        dist_to_stop_m=max(dist - along_m, 0.0) if dist >= 0 else dist)
