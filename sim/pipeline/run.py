"""One run: the scenario's files, the co-simulation's parts, the loop, and the outputs.

`Run.execute()` prepares the SUMO files, opens the MCAP log (which stands alone: the
configuration, the scenario's files and the junction's map are in it), composes the
pipeline (sim.pipeline.step: the SUMO driver as truth source, the air, the hosts over
Zenoh, the step recorder), steps it until the profile has been played and the network
has emptied (or the drain ran out), and writes summary.json, with the resolved
configuration in it. A run directory that holds an older run is cleared of that run's
summary first, and the new one is written whole or not at all, so an interrupted
re-run never reads as done. Hosts named in `external_hosts` are not started: the run
waits for them to join on `listen`, and answers their query for the run's set-up.
"""

from __future__ import annotations

import importlib.metadata
import json
import logging
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import msgspec

from agents.attacks import attack_key, ghosts_of
from comms import wire
from comms.channel import ChannelModel
from comms.faults import FaultEngine, approach_lines
from comms.keys import RunKeys
from comms.medium import REASONS, Medium
from comms.transport import HostFailure
from comms.units import NS_PER_S, s_to_ns
from comms.zenoh_transport import ZenohTransport
from itc.agent import ITC_ID
from itc.conflicts import CONFLICT_WIDTH_M, conflict_zones
from logs import records as rec
from logs.metrics import Metrics, with_config
from logs.recorder import Recorder
from sim.config import ConfigError, RunConfig
from sim.pipeline.bus import RunBus
from sim.pipeline.hosts import (
    ITC_HOST,
    HostPerf,
    HostSpec,
    ProcessHosts,
    ThreadHosts,
    secured,
)
from sim.pipeline.record import StepRecorder
from sim.pipeline.roster import FixedAgent, Roster
from sim.pipeline.step import CoSimulation
from sim.provenance import source_commit
from sim.sumo.driver import SumoDriver
from sim.sumo.files import ScenarioFiles, prepare_scenario
from sim.sumo.network import lane_shapes

if TYPE_CHECKING:
    from logs.foxglove_output import LiveScene, SceneRecording

log = logging.getLogger(__name__)

READY_TIMEOUT_S = 60.0  # host processes import numpy, zenoh, ... before they answer
SUMMARY_FILE = "summary.json"
MCAP_FILE = "run.mcap"
SCENE_FILE = "scene.mcap"  # record.foxglove: the run as a Foxglove scene


@dataclass(frozen=True)
class ProgressInfo:
    t_s: float
    end_s: float
    vehicles: int
    wall_s: float


@dataclass
class RunTimings:
    """Where the run's wall time went (vtl bench); not part of its results."""

    stages_s: dict[str, float]  # sim.pipeline.timing.STAGES
    steps: int
    vehicle_steps: int  # vehicles in the network, summed over the steps
    # per bin of sim.pipeline.timing.CROWD_EDGES: [steps, vehicle-steps, wall ns]
    by_crowd: list[list[int]]
    sumo_s: float  # of the truth stage: SUMO's step
    truth_read_s: float  # ... and the read of its truth
    hosts: list[HostPerf]
    faults_s: float = 0.0  # of the air and transmit stages: the fault engine's work


@dataclass
class RunResult:
    out_dir: Path
    summary: dict
    mcap_path: Path
    timings: RunTimings | None = None


class RunAborted(RuntimeError):
    """The run could not finish; the message says why. The MCAP so far is readable."""


def versions(sumo_version: str) -> dict[str, str]:
    def version(dist: str) -> str:
        try:
            return importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            return "unknown"

    return {
        "vtl": version("vtl"),
        "vtl_commit": source_commit(),
        "sumo": sumo_version,
        "eclipse-zenoh": version("eclipse-zenoh"),
        "mcap": version("mcap"),
        "msgspec": version("msgspec"),
        "python": platform.python_version(),
    }


def write_atomic(path: Path, text: str) -> None:
    """Write a file so that it is either absent or whole (a temp file, then a rename)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


class Run:
    def __init__(
        self,
        cfg: RunConfig,
        out_root: Path,
        progress: Callable[[ProgressInfo], None] | None = None,
        notify: Callable[[str], None] | None = None,
        live: tuple[str, int] | None = None,
        pace: float | None = None,
    ) -> None:
        """notify: told what a user should know before the run (a light installed on their
        network, a zone longer than an arm, hosts waited for); default: logged.
        live: (host, port) to serve the run to Foxglove on as it goes (logs.foxglove_output).
        pace: at most this many simulated seconds per wall-clock second (None: flat out)."""
        if pace is not None and not pace > 0:
            raise ConfigError(f"pace must be > 0 (simulated s per wall-clock s), got {pace}")
        self.cfg = cfg
        self.live = live
        self.pace = pace
        self.notify = notify
        self.name = cfg.run_name()
        self.out_dir = out_root / self.name
        # The Zenoh prefix is unique per process and start, so even two runs of the same
        # configuration at the same time never hear each other.
        self.run_id = f"{cfg.digest()}-{os.getpid()}-{time.time_ns() % 10**9}"
        self.keys = RunKeys(self.run_id)
        self.progress = progress
        self.profile = cfg.volume_profile()  # the routes file's own, once it is read
        self.metrics = Metrics()
        self._versions: dict[str, str] = {}  # of the code, the log's and summary's
        self._scenes: list[SceneRecording | LiveScene] = []  # Foxglove outputs, if asked
        self.hosts: ThreadHosts | ProcessHosts | None = None  # set once the hosts are started
        self.t_ns = 0  # sim time of the last step taken

    # -- set-up -------------------------------------------------------------------
    def _setup_record(self, files: ScenarioFiles) -> rec.RunSetup:
        cfg = self.cfg
        return rec.RunSetup(
            run_name=self.name,
            controller=cfg.controller,
            seed=cfg.seed,
            step_ns=cfg.step_ns,
            segments_s=tuple(s.duration_s for s in self.profile.segments),
            segments_pcu_per_lane_h=tuple(s.pcu_per_lane_h for s in self.profile.segments),
            zone_radius_m=cfg.itc.zone_radius_m,
            inbound_lanes=files.jmap.inbound_lane_count,
            pcu_by_type={"car": cfg.demand.car.pcu, "ev": cfg.demand.ev.pcu},
        )

    def _specs(self, files: ScenarioFiles, connect: tuple[str, ...]) -> list[HostSpec]:
        """The ITC's host gets the ITC's config and the fleet's limits; a vehicle host the
        vehicles' config; neither the channel's settings nor the seed."""
        cfg = self.cfg
        itc = HostSpec(name=ITC_HOST, role="itc", run_id=self.run_id, connect=connect,
                       controller=cfg.controller, step_ns=cfg.step_ns,
                       timeout_s=cfg.host_timeout_s * 2, jmap=files.jmap, itc=cfg.itc,
                       fleet=cfg.fleet_limits())
        vehicles = [msgspec.structs.replace(
            itc, name=name, role="vehicles", itc=None, fleet=None, agents=cfg.agents,
            attacks=cfg.attacks, attack_key=attack_key(cfg.seed) if cfg.attacks else 0)
            for name in cfg.host_names()[1:]]
        return secured([itc, *vehicles], cfg.security, cfg.seed,  # credentials, if secured
                       cfg.attacks)

    def _roster(self, files: ScenarioFiles) -> Roster:
        """The road-side unit at the junction's centre (the scenario's place for it)."""
        rsu = FixedAgent(ITC_ID, ITC_HOST, (files.jmap.center_x_m, files.jmap.center_y_m))
        attacks, key = self.cfg.attacks, attack_key(self.cfg.seed)
        return Roster([rsu], self.cfg.host_names()[1:],
                      ghosts_of=(lambda spawn: ghosts_of(attacks, key, spawn)) if attacks
                      else None)

    def _open_log(self, files: ScenarioFiles, driver: SumoDriver) -> Recorder:
        """The run's MCAP, with everything a reader needs to stand alone: what made it, its
        configuration, the scenario's files and the junction's map."""
        cfg = self.cfg
        self._scenes = self._scene_sinks()
        recorder = Recorder(self.out_dir / MCAP_FILE, sinks=(self.metrics, *self._scenes),
                            packed=cfg.record.packed, background=cfg.record.background)
        log_format = rec.LOG_FORMAT if cfg.record.packed else rec.JSON_LOG_FORMAT
        recorder.metadata("log", {"format": str(log_format)})
        recorder.metadata("run", {"name": self.name, "run_id": self.run_id,
                                  "seed": str(cfg.seed), "layout": cfg.layout})
        recorder.metadata("config", {"json": json.dumps(cfg.to_dict(), sort_keys=True)})
        self._versions = versions(driver.version())
        recorder.metadata("versions", self._versions)
        for path in (files.net_file, files.routes_file, *files.additional_files):
            recorder.attach(path.name, path.read_bytes(), "application/xml")
        recorder.write("/run/setup", self._setup_record(files), 0)
        zones = conflict_zones(files.jmap, CONFLICT_WIDTH_M)
        recorder.write("/map/junction", rec.JunctionRecord(
            junction=files.jmap,
            conflict_zones=[rec.ConflictZone(movement=i, foe=j, from_m=a, to_m=b)
                            for (i, j), (a, b) in sorted(zones.items())],
            lanes=lane_shapes(files.net_file)), 0)
        return recorder

    def _scene_sinks(self) -> list[SceneRecording | LiveScene]:
        """record.foxglove's scene.mcap and --live's server (foxglove-sdk, loaded only
        then)."""
        if not (self.cfg.record.foxglove or self.live):
            return []
        from logs.foxglove_output import LiveScene, SceneRecording

        share = self.cfg.record.frames_share
        sinks: list[SceneRecording | LiveScene] = []
        if self.cfg.record.foxglove:
            sinks.append(SceneRecording(self.out_dir / SCENE_FILE, frames_share=share,
                                        metadata={"run": self.name}))
        if self.live:
            host, port = self.live
            try:
                sinks.append(LiveScene(host, port, frames_share=share, name=self.name))
            except Exception as exc:  # the SDK's own error: the port is taken, say
                for sink in sinks:
                    sink.close()
                raise ConfigError(f"--live {host}:{port}: cannot serve Foxglove there "
                                  f"({exc}); give another port") from None
            self._notify(f"serving the run to Foxglove on ws://{host}:{port} (Open "
                         "connection, Foxglove WebSocket; docs/replay.md)")
        return sinks

    def _faults(self, files: ScenarioFiles) -> FaultEngine:
        """The fault profile's engine, its approach regions on the junction's lanes."""
        lanes = [(lane.edge_id, lane.shape) for lane in lane_shapes(files.net_file)
                 if files.jmap.approach_of_lane(lane.lane_id) is not None]
        try:
            return FaultEngine(self.cfg.faults, self.cfg.seed, len(REASONS),
                               approach_lines(lanes))
        except ValueError as exc:
            raise ConfigError(f"faults: {exc}") from None

    def _run_info(self, specs: list[HostSpec]) -> bytes:
        """The answer to `vtl/<run>/setup`: the external hosts' specs."""
        return wire.encode(wire.RunInfo(
            run_id=self.run_id, step_ns=self.cfg.step_ns,
            hosts={s.name: msgspec.Raw(msgspec.json.encode(s)) for s in specs
                   if s.name in self.cfg.external_hosts}))

    def execute(self) -> RunResult:
        cfg = self.cfg
        files = prepare_scenario(cfg, self.out_dir)
        self.profile = files.profile
        for note in files.notes:
            self._notify(note)
        (self.out_dir / SUMMARY_FILE).unlink(missing_ok=True)  # an older run's: not ours
        driver = SumoDriver(files.net_file, files.routes_file, files.jmap, cfg.step_s,
                            cfg.seed, cfg.sumo.collision_mingap_factor,
                            files.additional_files, files.tls_program, files.static_light,
                            files.displays)
        recorder = self._open_log(files, driver)
        procs = cfg.layout == "procs"
        bus: RunBus | None = None
        session = None
        hosts: ThreadHosts | ProcessHosts | None = None
        transport: ZenohTransport | None = None
        sim: CoSimulation | None = None
        wall_start = time.perf_counter()
        try:
            bus = RunBus(cfg, self.run_id, self.out_dir, self._notify)  # endpoints, keys, TLS
            session = bus.open()
            specs = self._specs(files, bus.own)
            built_in = [s for s in specs if s.name not in cfg.external_hosts]
            hosts = (ProcessHosts(built_in, self.out_dir, bus.keys) if procs
                     else ThreadHosts(built_in, session, bus.keys))
            self.hosts = hosts
            transport = ZenohTransport(session, self.keys, tuple(s.name for s in specs),
                                       cfg.host_timeout_s, hosts.health_check,
                                       setup=self._run_info(specs), host_keys=bus.keys)
            faults = self._faults(files)
            sim = CoSimulation(driver, Medium(ChannelModel(cfg.channel, cfg.seed), cfg.step_ns,
                                              faults),
                               transport, self._roster(files),
                               StepRecorder(recorder, files.jmap.tls_id),
                               light_hosts=frozenset({ITC_HOST}), faults=faults,
                               overlap_record=True)
            driver.start()
            if cfg.external_hosts:
                self._notify(f"waiting up to {cfg.external_timeout_s:g} s for external "
                             f"host(s) {', '.join(cfg.external_hosts)} on "
                             f"{', '.join(cfg.listen)} (run {self.run_id}; docs/wire.md "
                             "says how to join)")
            # the built-in hosts get READY_TIMEOUT_S, the external ones their own time
            transport.wait_ready(READY_TIMEOUT_S, dict.fromkeys(cfg.external_hosts,
                                                                cfg.external_timeout_s))
            wall_start = time.perf_counter()
            self._loop(sim, driver, recorder, wall_start)
        except HostFailure as exc:
            if sim is not None:
                sim.flush()  # every step taken is in the log
            recorder.write("/run/progress", rec.Progress(segment=rec.RUN_ABORTED,
                                                         wall_s=self._wall(wall_start)), self.t_ns)
            raise RunAborted(f"run aborted at t={self.t_ns / NS_PER_S:g} s: {exc}") from None
        finally:
            if sim is not None:
                try:
                    sim.flush()  # interrupted: the step taken last is still recorded
                except Exception as exc:  # the error being raised says more
                    log.warning("the last step could not be recorded: %s", exc)
            if transport is not None:
                transport.stop(-1, self.t_ns)
            if hosts is not None:
                hosts.join(5.0)
            if transport is not None:
                transport.close()
            driver.close()
            if session is not None:
                session.close()
            if bus is not None:
                bus.close()  # the socket's directory, the external hosts' key if the run's
            recorder.finish()  # a complete, readable file even when the run failed
            for scene in self._scenes:
                scene.close()
        timings = None
        if sim is not None and hosts is not None:
            timings = RunTimings(sim.times.seconds(), sim.times.steps, sim.times.vehicle_steps,
                                 sim.times.by_crowd, driver.sumo_ns / 1e9,
                                 driver.read_ns / 1e9, hosts.perf(),
                                 sim.faults.busy_ns / 1e9 if sim.faults is not None else 0.0)
        return RunResult(self.out_dir, self._summary_from_file(), self.out_dir / MCAP_FILE,
                         timings)

    def _notify(self, message: str) -> None:
        if self.notify is not None:
            self.notify(message)
        else:
            log.warning("%s", message)

    @staticmethod
    def _wall(start: float) -> float:
        return time.perf_counter() - start

    def _summary_from_file(self) -> dict:
        return json.loads((self.out_dir / SUMMARY_FILE).read_text())

    # -- the loop -----------------------------------------------------------------
    def _loop(self, sim: CoSimulation, driver: SumoDriver, recorder: Recorder,
              wall_start: float) -> None:
        profile_end_ns = s_to_ns(self.profile.duration_s)
        end_ns = profile_end_ns + s_to_ns(self.cfg.drain_s)
        segment_ends = [s_to_ns(e) for e in self.profile.segment_ends_s]
        next_segment = 0
        last_report = 0.0
        while True:
            step = sim.step()
            t_ns = self.t_ns = step.t_ns
            while next_segment < len(segment_ends) and t_ns >= segment_ends[next_segment]:
                recorder.write("/run/progress",
                               rec.Progress(segment=next_segment, wall_s=self._wall(wall_start)),
                               t_ns)
                next_segment += 1
            wall = self._wall(wall_start)
            if self.pace is not None and (ahead_s := t_ns / NS_PER_S / self.pace - wall) > 0:
                time.sleep(ahead_s)
            if self.progress and wall - last_report >= 1.0:
                last_report = wall
                self.progress(ProgressInfo(t_ns / NS_PER_S, end_ns / NS_PER_S,
                                           len(step.truth.states), wall))
            finished = t_ns >= profile_end_ns and driver.vehicles_expected == 0
            if finished or t_ns >= end_ns:
                break
        sim.flush()  # the last step's record
        backlog = driver.backlog()
        recorder.write("/sim/not_entered", rec.NotEntered(
            ids=backlog.ids, station_type=backlog.station_types, waited_s=backlog.waited_s),
            t_ns)
        wall = self._wall(wall_start)
        recorder.write("/run/progress", rec.Progress(segment=rec.RUN_ENDED, wall_s=wall), t_ns)
        summary = with_config(self.metrics.summary(), self.cfg.to_dict(), self._versions)
        recorder.write_summary(summary, t_ns)
        write_atomic(self.out_dir / SUMMARY_FILE, json.dumps(summary, indent=2) + "\n")


def run(cfg: RunConfig, out_root: Path = Path("runs"),
        progress: Callable[[ProgressInfo], None] | None = None,
        notify: Callable[[str], None] | None = None, live: tuple[str, int] | None = None,
        pace: float | None = None) -> RunResult:
    return Run(cfg, out_root, progress, notify, live, pace).execute()
