"""Agent hosts of a run, in one process (threads) or as separate OS processes.

Either way a host is an `agents.host.AgentHost` answering the clock over Zenoh;
only where it runs differs. `HostSpec` is everything a host needs, so a host
process can be started from a spec file alone (`python -m sim.pipeline.hostproc SPEC`).
"""

from __future__ import annotations

import logging
import subprocess
import sys
import threading
from pathlib import Path

import msgspec
import zenoh

from agents.ev import EvAgent
from agents.host import AgentHost
from agents.vehicle import VehicleAgent
from agents.vtl_pic import VtlPicVehicle
from comms.agent import Agent
from comms.clock import HostClock
from comms.junction_map import JunctionMap
from comms.keyed_random import id_hash
from comms.keys import RunKeys
from comms.wire import Spawn
from itc.agent import ItcAgent
from itc.controller import make_controller, needs_reservation
from itc.vtl_pic import NAME as VTL_PIC
from itc.vtl_pic import VirtualLightDisplay
from sim.config import RunConfig

log = logging.getLogger(__name__)

ITC_HOST = "itc"
FIRST_TICK_TIMEOUT_S = 120.0  # SUMO start-up and demand generation happen before tick 1


class HostSpec(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    role: str  # "itc" or "vehicles"
    run_id: str
    connect: tuple[str, ...]
    config: RunConfig
    jmap: JunctionMap


def vehicle_host_names(config: RunConfig) -> tuple[str, ...]:
    n = config.vehicle_hosts
    return ("vehicles",) if n == 1 else tuple(f"vehicles-{i}" for i in range(n))


def vehicle_host_of(vehicle_id: str, names: tuple[str, ...]) -> str:
    return names[id_hash(vehicle_id) % len(names)]


def build_host(spec: HostSpec) -> AgentHost:
    cfg = spec.config
    if spec.role == "itc":
        if cfg.controller == VTL_PIC:  # the vehicles run the light; the junction shows it
            return AgentHost(spec.name, fixed_agents=[VirtualLightDisplay(spec.jmap)])
        controller = make_controller(cfg.controller, spec.jmap, cfg.itc, cfg.step_ns)
        return AgentHost(spec.name, fixed_agents=[ItcAgent(spec.jmap, controller, cfg.itc)])
    turns = {(m.from_edge, m.to_edge): m.turn for m in spec.jmap.movements}
    line_speeds = {(m.from_edge, m.to_edge): m.speed_mps for m in spec.jmap.movements}
    turn_lanes = frozenset((m.from_lane, m.to_edge) for m in spec.jmap.movements)
    # Static knowledge of the junction (its map says how it is controlled), not traffic.
    reservation = needs_reservation(cfg.controller)

    def make_vehicle(spawn: Spawn, k: int) -> Agent:
        if cfg.controller == VTL_PIC and spawn.station_type != "ev":
            return VtlPicVehicle(spawn, cfg.agents, cfg.step_ns, k, turns, spec.jmap,
                                 cfg.agents.vtl_pic)
        cls = EvAgent if spawn.station_type == "ev" else VehicleAgent
        return cls(spawn, cfg.agents, cfg.step_ns, k, turns, reservation, line_speeds,
                   turn_lanes)

    return AgentHost(spec.name, make_agent=make_vehicle)


def serve(spec: HostSpec, session: zenoh.Session) -> int:
    host = build_host(spec)
    clock = HostClock(session, RunKeys(spec.run_id), spec.name, spec.config.host_timeout_s * 2)
    try:
        return host.serve(clock, FIRST_TICK_TIMEOUT_S)
    finally:
        clock.close()


class ThreadHosts:
    """All hosts in this process, each in its own thread, sharing the driver's session."""

    def __init__(self, specs: list[HostSpec], session: zenoh.Session) -> None:
        self._errors: dict[str, BaseException] = {}
        self._threads = [
            threading.Thread(target=self._run, args=(spec, session), name=f"host-{spec.name}",
                             daemon=True)
            for spec in specs
        ]
        for thread in self._threads:
            thread.start()

    def _run(self, spec: HostSpec, session: zenoh.Session) -> None:
        try:
            serve(spec, session)
        except BaseException as exc:  # reported to the driver by health_check
            self._errors[spec.name] = exc

    def health_check(self) -> str | None:
        for name, exc in sorted(self._errors.items()):
            return f"host {name} failed: {type(exc).__name__}: {exc}"
        return None

    def join(self, timeout_s: float) -> None:
        for thread in self._threads:
            thread.join(timeout_s)


class ProcessHosts:
    """Each host a separate OS process, connected to the driver over the run's endpoint."""

    def __init__(self, specs: list[HostSpec], out_dir: Path) -> None:
        self._procs: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: dict[str, Path] = {}
        for spec in specs:
            spec_path = out_dir / f"host-{spec.name}.json"
            spec_path.write_bytes(msgspec.json.encode(spec))
            log_path = out_dir / f"host-{spec.name}.log"
            self._logs[spec.name] = log_path
            with log_path.open("wb") as log_file:
                self._procs[spec.name] = subprocess.Popen(
                    [sys.executable, "-m", "sim.pipeline.hostproc", str(spec_path)],
                    stdin=subprocess.DEVNULL, stdout=log_file, stderr=subprocess.STDOUT,
                )

    def pid(self, name: str) -> int:
        return self._procs[name].pid

    def health_check(self) -> str | None:
        for name, proc in sorted(self._procs.items()):
            code = proc.poll()
            if code is not None:
                return (f"host {name} (pid {proc.pid}) exited with code {code}"
                        f"{self._last_log_line(name)}")
        return None

    def _last_log_line(self, name: str) -> str:
        try:
            lines = self._logs[name].read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return f": {lines[-1]}" if lines else ""

    def join(self, timeout_s: float) -> None:
        for proc in self._procs.values():
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
