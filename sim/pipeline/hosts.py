"""Agent hosts of a run, in one process (threads) or as separate OS processes.

Either way a host is an `agents.host.AgentHost` answering the clock over Zenoh;
only where it runs differs. `HostSpec` is everything a host needs, and nothing more:
the ITC's host gets the ITC's configuration and the junction's map, a vehicle host the
vehicles' configuration and the map; neither gets the channel's settings or the run's
seed. A host process is started from its spec file and its key (`python -m
sim.pipeline.hostproc SPEC`, the key's hex on its standard input).

Every host has a key of its own (comms.bus_auth), made by the run and known to the
driver and that host only. It is not in the spec (which a run also answers external
hosts with, and leaves in its directory): a thread gets it in memory, a process through
a pipe on its standard input, read once at its start and closed: not on its command
line (which every user of the machine can read), nor in its environment (readable from
/proc by the same user, and inherited by what it starts), nor in a file (which outlives
the run, and its backups).
"""

from __future__ import annotations

import logging
import subprocess
import sys
import threading
from pathlib import Path
from typing import Literal

import msgspec

from agents.attacks import AnyAttack, attack_key, revocations, with_attackers
from agents.host import AgentHost
from agents.vehicle import VehicleAgentConfig
from comms import bus_auth
from comms.agent import Agent
from comms.junction_map import JunctionMap
from comms.keys import RunKeys
from comms.kinematics import VehicleLimits
from comms.security.authority import Authority, HostSecurity
from comms.security.layer import SecurityLayer
from comms.security.policy import SecurityConfig
from comms.zenoh_transport import HostClock, Session
from itc.agent import ITC_ID
from itc.config import ItcConfig
from sim.config import ITC_HOST
from sim.controllers import VehicleContext, controller_spec

__all__ = ["ITC_HOST", "HostPerf", "HostSpec", "ProcessHosts", "ThreadHosts", "build_host",
           "host_security", "perf_path", "secured", "serve"]

log = logging.getLogger(__name__)

FIRST_TICK_TIMEOUT_S = 120.0  # SUMO start-up and demand generation happen before tick 1


class HostSpec(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    role: Literal["itc", "vehicles"]
    run_id: str
    connect: tuple[str, ...]
    controller: str
    step_ns: int
    timeout_s: float  # how long the host waits for the driver's next tick
    jmap: JunctionMap
    itc: ItcConfig | None = None  # the ITC's host only
    fleet: VehicleLimits | None = None  # the ITC's host only: what it may plan on
    agents: VehicleAgentConfig | None = None  # a vehicle host only
    # A secured run's credentials and trust anchors (docs/security.md; `secured`)
    security: HostSecurity | None = None
    # A vehicle host's attackers (docs/attacks.md), and the key of their draws (not the
    # run's seed: agents.attacks.attack_key)
    attacks: tuple[AnyAttack, ...] = ()
    attack_key: int = 0


def secured(specs: list[HostSpec], config: SecurityConfig, seed: int,
            attacks: tuple[AnyAttack, ...] = ()) -> list[HostSpec]:
    """The hosts' specs with what a secured run gives each host (none when it is off):
    `host_security` of each one's role."""
    if config.mode == "off" or not specs:
        return specs
    return [msgspec.structs.replace(s, security=host_security(config, seed, s.controller,
                                                              s.role, attacks))
            for s in specs]


def host_security(config: SecurityConfig, seed: int, controller: str,
                  role: Literal["itc", "vehicles"], attacks: tuple[AnyAttack, ...] = (),
                  ) -> HostSecurity | None:
    """What a secured run gives a host of this role (None when security is off), from
    the run's configuration and seed alone (so a re-drive makes it again: sim.pipeline.
    redrive): the ITC's host its road-side unit's credential, a vehicle host the
    pseudonym CA's, to provision its vehicles at their departure; both the trust anchors
    and the authority's revocation list (the stolen credentials reported: agents.attacks)."""
    if config.mode == "off":
        return None
    virtual = controller_spec(controller).crossing == "virtual-light"
    authority = Authority(config, seed, virtual_light=virtual)
    revoked = revocations(attacks, attack_key(seed), config.crl_delay_s)
    return authority.host(road_side_units=(ITC_ID,) if role == "itc" else (),
                          vehicles=role == "vehicles", revoked=revoked)


def build_host(spec: HostSpec) -> AgentHost:
    controller = controller_spec(spec.controller)
    security = SecurityLayer(spec.security) if spec.security is not None else None
    if spec.role == "itc":
        itc, fleet = spec.itc, spec.fleet
        assert itc is not None and fleet is not None, "the ITC's host needs its config"

        def make_itc(restarted: bool) -> Agent:
            return controller.itc_agent(spec.jmap, itc, spec.step_ns, fleet, restarted)

        first = make_itc(False)
        return AgentHost(spec.name, fixed_agents=[first], remake={first.agent_id: make_itc},
                         security=security)
    assert spec.agents is not None, "a vehicle host needs the vehicles' configuration"
    ctx = VehicleContext(jmap=spec.jmap, agents=spec.agents, step_ns=spec.step_ns)
    make = controller.vehicle_factory(ctx)
    if spec.attacks:
        make = with_attackers(make, spec.attacks, spec.attack_key, spec.jmap, spec.step_ns)
    return AgentHost(spec.name, make_agent=make, security=security)


class HostPerf(msgspec.Struct, frozen=True, kw_only=True):
    """Where a host's time went (vtl bench): CPU time decoding ticks, in its agents,
    encoding answers; its whole CPU time and peak memory when it is a process of its
    own."""

    host: str
    steps: int
    decode_s: float
    agents_s: float
    encode_s: float
    cpu_s: float | None = None
    peak_rss_mb: float | None = None


def serve(spec: HostSpec, session: Session, key: bytes) -> HostPerf:
    host = build_host(spec)
    clock = HostClock(session, RunKeys(spec.run_id), spec.name, spec.timeout_s, key)
    try:
        steps = host.serve(clock, FIRST_TICK_TIMEOUT_S)
    finally:
        clock.close()
    busy = host.busy_ns
    return HostPerf(host=spec.name, steps=steps, decode_s=busy["decode"] / 1e9,
                    agents_s=busy["agents"] / 1e9, encode_s=busy["encode"] / 1e9)


def perf_path(spec_path: Path) -> Path:
    """Where a host process leaves its HostPerf: beside its spec file."""
    return spec_path.with_suffix(".perf.json")


class ThreadHosts:
    """All hosts in this process, each in its own thread, sharing the driver's session."""

    def __init__(self, specs: list[HostSpec], session: Session,
                 keys: dict[str, bytes]) -> None:
        """keys: each host's key (comms.bus_auth)."""
        self._errors: dict[str, BaseException] = {}
        self._perf: dict[str, HostPerf] = {}
        self._threads = [
            threading.Thread(target=self._run, args=(spec, session, keys[spec.name]),
                             name=f"host-{spec.name}", daemon=True)
            for spec in specs
        ]
        for thread in self._threads:
            thread.start()

    def _run(self, spec: HostSpec, session: Session, key: bytes) -> None:
        try:
            self._perf[spec.name] = serve(spec, session, key)
        except BaseException as exc:  # reported to the driver by health_check
            self._errors[spec.name] = exc

    def perf(self) -> list[HostPerf]:
        """The hosts that ended, after join()."""
        return [self._perf[name] for name in sorted(self._perf)]

    def health_check(self) -> str | None:
        for name, exc in sorted(self._errors.items()):
            return f"host {name} failed: {type(exc).__name__}: {exc}"
        return None

    def join(self, timeout_s: float) -> None:
        for thread in self._threads:
            thread.join(timeout_s)


class ProcessHosts:
    """Each host a separate OS process, connected to the driver over the run's endpoint;
    its key goes down a pipe on its standard input."""

    def __init__(self, specs: list[HostSpec], out_dir: Path, keys: dict[str, bytes]) -> None:
        self._procs: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: dict[str, Path] = {}
        self._specs: dict[str, Path] = {}
        for spec in specs:
            spec_path = out_dir / f"host-{spec.name}.json"
            self._specs[spec.name] = spec_path
            perf_path(spec_path).unlink(missing_ok=True)  # an older run's
            spec_path.write_bytes(msgspec.json.encode(spec))
            log_path = out_dir / f"host-{spec.name}.log"
            self._logs[spec.name] = log_path
            with log_path.open("wb") as log_file:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "sim.pipeline.hostproc", str(spec_path)],
                    stdin=subprocess.PIPE, stdout=log_file, stderr=subprocess.STDOUT,
                )
            self._procs[spec.name] = proc
            assert proc.stdin is not None
            try:  # a pipe's buffer holds a line: this never waits for the child
                proc.stdin.write(bus_auth.key_hex(keys[spec.name]).encode() + b"\n")
                proc.stdin.close()
            except BrokenPipeError:  # it died at once: health_check says so
                pass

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

    def perf(self) -> list[HostPerf]:
        """What the host processes that ended left (after join())."""
        out = []
        for name in sorted(self._specs):
            path = perf_path(self._specs[name])
            if path.is_file():
                out.append(msgspec.json.decode(path.read_bytes(), type=HostPerf))
        return out
