"""One run: SUMO, the air, the hosts and the recorder wired together in lock-step.

Per step k (docs/design.md §4): SUMO advances and its truth is read in one batch;
each host gets its tick (departures, arrivals, its vehicles' own states and
the frames due now); every host answers; the frames they sent enter the air,
their commands are applied before step k+1; everything is recorded.
"""

from __future__ import annotations

import importlib.metadata
import json
import logging
import os
import platform
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import libsumo
import msgspec
import numpy as np

from comms import wire
from comms.channel import ChannelModel
from comms.clock import ClockServer, HostFailure
from comms.frames import Frame
from comms.keys import RunKeys
from comms.medium import REASONS, Medium, StepRadioLog, copy_columns
from comms.session import open_session, run_socket_endpoint
from comms.units import NS_PER_S, s_to_ns
from itc.agent import ITC_ID
from logs import records as rec
from logs.metrics import Metrics
from logs.recorder import Recorder
from sim.config import RunConfig
from sim.pipeline.hosts import (
    ITC_HOST,
    HostSpec,
    ProcessHosts,
    ThreadHosts,
    vehicle_host_names,
    vehicle_host_of,
)
from sim.sumo.driver import StepTruth, SumoDriver
from sim.sumo.files import ScenarioFiles, prepare_scenario

log = logging.getLogger(__name__)

READY_TIMEOUT_S = 60.0  # host processes import numpy, zenoh, ... before they answer
SUMMARY_FILE = "summary.json"
MCAP_FILE = "run.mcap"


@dataclass(frozen=True)
class ProgressInfo:
    t_s: float
    end_s: float
    vehicles: int
    wall_s: float


@dataclass
class RunResult:
    out_dir: Path
    summary: dict
    mcap_path: Path


class RunAborted(RuntimeError):
    """The run could not finish; the message says why. The MCAP so far is readable."""


def versions() -> dict[str, str]:
    def version(dist: str) -> str:
        try:
            return importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            return "unknown"

    return {
        "vtl": version("vtl"),
        "sumo": libsumo.getVersion()[1],
        "eclipse-zenoh": version("eclipse-zenoh"),
        "mcap": version("mcap"),
        "msgspec": version("msgspec"),
        "python": platform.python_version(),
    }


@dataclass
class _Roster:
    """Which host runs which agent (the driver's bookkeeping, never sent to controllers)."""

    vehicle_hosts: tuple[str, ...]
    host_of: dict[str, str] = field(default_factory=lambda: {ITC_ID: ITC_HOST})

    def assign(self, vehicle_id: str) -> str:
        host = vehicle_host_of(vehicle_id, self.vehicle_hosts)
        self.host_of[vehicle_id] = host
        return host


class Run:
    def __init__(
        self,
        cfg: RunConfig,
        out_root: Path,
        progress: Callable[[ProgressInfo], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.name = cfg.run_name()
        self.out_dir = out_root / self.name
        # The Zenoh prefix is unique per process and start, so even two runs of the same
        # configuration at the same time never hear each other.
        self.run_id = f"{cfg.digest()}-{os.getpid()}-{time.time_ns() % 10**9}"
        self.keys = RunKeys(self.run_id)
        self.progress = progress
        self.profile = cfg.volume_profile()
        self.metrics = Metrics()
        self.rejected_recorded: Counter[str] = Counter()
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
        roles = [(ITC_HOST, "itc")] + [(n, "vehicles") for n in vehicle_host_names(self.cfg)]
        return [
            HostSpec(name=name, role=role, run_id=self.run_id, connect=connect,
                     config=self.cfg, jmap=files.jmap)
            for name, role in roles
        ]

    def execute(self) -> RunResult:
        files = prepare_scenario(self.cfg, self.out_dir)
        mcap_path = self.out_dir / MCAP_FILE
        recorder = Recorder(mcap_path, sinks=(self.metrics,))
        recorder.metadata("run", {"name": self.name, "run_id": self.run_id,
                                  "seed": str(self.cfg.seed), "layout": self.cfg.layout})
        recorder.metadata("config", {"json": json.dumps(self.cfg.to_dict(), sort_keys=True)})
        recorder.metadata("versions", versions())
        recorder.write("/run/setup", self._setup_record(files), 0)
        procs = self.cfg.layout == "procs"
        listen: tuple[str, ...] = ()
        socket_path = None
        if procs:
            endpoint, socket_path = run_socket_endpoint(self.run_id)
            socket_path.unlink(missing_ok=True)
            listen = (endpoint,)
        session = open_session(listen=listen)
        driver = SumoDriver(files.net_file, files.routes_file, files.jmap, self.cfg.step_s,
                            self.cfg.seed, self.cfg.sumo.collision_mingap_factor,
                            files.additional_files, files.tls_program)
        specs = self._specs(files, listen)
        hosts: ThreadHosts | ProcessHosts | None = None
        clock: ClockServer | None = None
        wall_start = time.perf_counter()
        try:
            hosts = ProcessHosts(specs, self.out_dir) if procs else ThreadHosts(specs, session)
            self.hosts = hosts
            clock = ClockServer(session, self.keys, tuple(s.name for s in specs),
                                self.cfg.host_timeout_s, hosts.health_check)
            driver.start()
            clock.wait_ready(READY_TIMEOUT_S)
            wall_start = time.perf_counter()
            self._loop(driver, clock, recorder, files, wall_start)
        except HostFailure as exc:
            recorder.write("/run/progress", rec.Progress(segment=rec.RUN_ABORTED,
                                                         wall_s=self._wall(wall_start)), self.t_ns)
            raise RunAborted(f"run aborted at t={self.t_ns / NS_PER_S:g} s: {exc}") from None
        finally:
            if clock is not None:
                clock.stop(-1, self.t_ns)
            if hosts is not None:
                hosts.join(5.0)
            if clock is not None:
                clock.close()
            driver.close()
            session.close()
            if socket_path is not None:
                socket_path.unlink(missing_ok=True)
            recorder.finish()  # a complete, readable file even when the run failed
        return RunResult(self.out_dir, self._summary_from_file(), mcap_path)

    @staticmethod
    def _wall(start: float) -> float:
        return time.perf_counter() - start

    def _summary_from_file(self) -> dict:
        return json.loads((self.out_dir / SUMMARY_FILE).read_text())

    # -- the loop -----------------------------------------------------------------
    def _loop(self, driver: SumoDriver, clock: ClockServer, recorder: Recorder,
              files: ScenarioFiles, wall_start: float) -> None:
        cfg = self.cfg
        medium = Medium(ChannelModel(cfg.channel, cfg.seed), cfg.step_ns)
        roster = _Roster(vehicle_host_names(cfg))
        profile_end_ns = s_to_ns(self.profile.duration_s)
        end_ns = profile_end_ns + s_to_ns(cfg.drain_s)
        segment_ends = [s_to_ns(e) for e in self._segment_ends()]
        next_segment = 0
        last_report = 0.0
        while True:
            truth = driver.step()
            t_ns = self.t_ns = truth.t_ns
            radio = StepRadioLog()
            for spawn in truth.departed:
                roster.assign(spawn.vehicle_id)
            for vid in truth.arrived:
                medium.leave(vid)
            ticks = self._ticks(truth, medium.due(truth.k, radio), roster)
            self._record_truth(recorder, truth)
            dones = clock.step(ticks, truth.k)
            frames, commands = self._collect(dones, roster, medium, recorder, t_ns)
            positions = {s.vehicle_id: (s.x_m, s.y_m) for s in truth.states}
            medium.transmit(truth.k, frames, positions, radio)
            driver.apply(commands, set(positions))
            for vid in truth.arrived:
                roster.host_of.pop(vid, None)
            self._record_radio(recorder, radio, t_ns)
            self._record_rejected(recorder, clock, t_ns)
            while next_segment < len(segment_ends) and t_ns >= segment_ends[next_segment]:
                recorder.write("/run/progress",
                               rec.Progress(segment=next_segment, wall_s=self._wall(wall_start)),
                               t_ns)
                next_segment += 1
            wall = self._wall(wall_start)
            if self.progress and wall - last_report >= 1.0:
                last_report = wall
                self.progress(ProgressInfo(t_ns / NS_PER_S, end_ns / NS_PER_S,
                                           len(truth.states), wall))
            finished = t_ns >= profile_end_ns and driver.pending_departures == 0
            if finished or t_ns >= end_ns:
                break
        ids, types, waited = driver.not_entered()
        recorder.write("/sim/not_entered",
                       rec.NotEntered(ids=ids, station_type=types, waited_s=waited), t_ns)
        wall = self._wall(wall_start)
        recorder.write("/run/progress", rec.Progress(segment=rec.RUN_ENDED, wall_s=wall), t_ns)
        summary = self.metrics.summary()
        recorder.write_summary(summary, t_ns)
        (self.out_dir / SUMMARY_FILE).write_text(json.dumps(summary, indent=2) + "\n")

    def _segment_ends(self) -> list[float]:
        ends, t = [], 0.0
        for seg in self.profile.segments:
            t += seg.duration_s
            ends.append(t)
        return ends

    def _ticks(self, truth: StepTruth, due: dict[str, list[wire.Delivery]],
               roster: _Roster) -> dict[str, bytes]:
        names = (ITC_HOST, *roster.vehicle_hosts)
        spawned: dict[str, list[wire.Spawn]] = {n: [] for n in names}
        removed: dict[str, list[str]] = {n: [] for n in names}
        states: dict[str, list[wire.VehicleState]] = {n: [] for n in names}
        for spawn in truth.departed:
            spawned[roster.host_of[spawn.vehicle_id]].append(spawn)
        for vid in truth.arrived:
            host = roster.host_of.get(vid)
            if host is not None:
                removed[host].append(vid)
        for state in truth.states:
            states[roster.host_of[state.vehicle_id]].append(state)
        return {
            host: wire.encode(wire.Tick(
                k=truth.k, t_ns=truth.t_ns, spawned=tuple(spawned[host]),
                removed=tuple(removed[host]), states=tuple(states[host]),
                deliveries=tuple(due.get(host, ())),
            ))
            for host in names
        }

    def _collect(self, dones: dict[str, wire.Done], roster: _Roster, medium: Medium,
                 recorder: Recorder, t_ns: int) -> tuple[list[Frame], list[wire.AnyCommand]]:
        """Frames and commands of all hosts, checked against who may send or command what."""
        frames: list[Frame] = []
        commands: list[wire.AnyCommand] = []
        logs: list[wire.AgentLog] = []
        tx_json: list[bytes] = []  # each host's frames as JSON array content, to record as is
        for host in sorted(dones):
            done = dones[host]
            for joined in done.joined:
                fixed = None
                if joined.fixed_x_m is not None and joined.fixed_y_m is not None:
                    fixed = (joined.fixed_x_m, joined.fixed_y_m)
                medium.join(joined.agent_id, host, joined.listens, fixed)
            for change in done.listening:
                if roster.host_of.get(change.agent_id) == host:
                    medium.listen(change.agent_id, change.listens)
                else:
                    self._reject(recorder, "foreign_listener", t_ns)
            frames.extend(self._host_frames(host, done, roster, recorder, t_ns, tx_json))
            accepted = [c for c in done.commands if self._may_command(host, c, roster)]
            for _ in range(len(done.commands) - len(accepted)):
                self._reject(recorder, "foreign_command", t_ns)
            if accepted:
                recorder.write("/cmd", rec.Commands(host=host, commands=accepted), t_ns)
                for cmd in accepted:
                    if isinstance(cmd, wire.SetLight):
                        recorder.write("/sim/light", rec.LightState(tls_id=cmd.tls_id,
                                                                    state=cmd.state), t_ns)
            commands.extend(accepted)
            logs.extend(done.logs)
        if logs:
            recorder.write("/agents/log", rec.AgentLogs(logs=logs), t_ns)
        if frames:
            encoded = b'{"frames":[' + b",".join(tx_json) + b"]}"
            recorder.write("/v2x/tx", rec.Transmitted(frames=frames), t_ns, encoded)  # type: ignore[arg-type]
        return frames, commands

    def _host_frames(self, host: str, done: wire.Done, roster: _Roster, recorder: Recorder,
                     t_ns: int, tx_json: list[bytes]) -> list[Frame]:
        """The frames of one host's Done; a malformed list or a foreign sender is rejected."""
        try:
            frames = wire.unpack_frames(done.frames)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            log.warning("host %s sent malformed frames in step %d: %s", host, done.k, exc)
            self._reject(recorder, "malformed_frames", t_ns)
            return []
        own = [f for f in frames if roster.host_of.get(f.sender_id) == host]
        for _ in range(len(frames) - len(own)):
            self._reject(recorder, "foreign_sender", t_ns)
        if own:
            raw = bytes(done.frames).strip()[1:-1] if len(own) == len(frames) else (
                wire.encode_frames(own)[1:-1])
            tx_json.append(raw)
        return list[Frame](own)

    @staticmethod
    def _may_command(host: str, cmd: wire.AnyCommand, roster: _Roster) -> bool:
        if isinstance(cmd, wire.SetLight):
            return host == ITC_HOST
        return roster.host_of.get(cmd.vehicle_id) == host

    def _reject(self, recorder: Recorder, reason: str, t_ns: int) -> None:
        recorder.write("/v2x/rejected", rec.Rejected(reason=reason, count=1), t_ns)

    def _record_truth(self, recorder: Recorder, truth: StepTruth) -> None:
        t = truth.t_ns
        if truth.departed:
            recorder.write("/sim/departed", rec.Departed(vehicles=truth.departed,
                                                        depart_delay_s=truth.depart_delay_s), t)
        recorder.write("/sim/ground_truth", truth.ground_truth(), t)
        if truth.arrived:
            recorder.write("/sim/arrived", rec.Arrived(ids=truth.arrived), t)
        if truth.collisions:
            recorder.write("/sim/collisions", rec.Collisions(collisions=truth.collisions), t)

    def _record_radio(self, recorder: Recorder, radio: StepRadioLog, t_ns: int) -> None:
        if radio.delivered_chunks:
            d = copy_columns(radio.delivered_chunks)
            if d.sender:
                recorder.write("/v2x/delivered", rec.Delivered(
                    frame_type=d.frame_type, sender=d.sender, seq=d.seq, receiver=d.receiver,
                    latency_ns=(d.value - d.send_t_ns).tolist(),
                ), t_ns)
        if radio.dropped_chunks:
            x = copy_columns(radio.dropped_chunks)
            if x.sender:
                recorder.write("/v2x/dropped", rec.Dropped(
                    frame_type=x.frame_type, sender=x.sender, seq=x.seq, receiver=x.receiver,
                    reason=np.array(REASONS, dtype=object)[x.value].tolist(),
                ), t_ns)

    def _record_rejected(self, recorder: Recorder, clock: ClockServer, t_ns: int) -> None:
        for reason, count in sorted(clock.rejected.items()):
            new = count - self.rejected_recorded[reason]
            if new > 0:
                self.rejected_recorded[reason] = count
                recorder.write("/v2x/rejected", rec.Rejected(reason=reason, count=new), t_ns)


def run(cfg: RunConfig, out_root: Path = Path("runs"),
        progress: Callable[[ProgressInfo], None] | None = None) -> RunResult:
    return Run(cfg, out_root, progress).execute()


