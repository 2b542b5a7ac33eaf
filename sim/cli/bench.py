"""`vtl bench` (and `make bench`): what a run costs on this machine, and where it goes.

For one controller, profile and layout, from one go: the rtf (simulated seconds per
wall second) of bare libsumo stepping the run's network and routes (no subscriptions,
no agents), of SUMO stepped by the driver (its subscriptions and its read of the truth),
and of the full run; their ratios; the wall time per stage of the step
(sim.pipeline.timing), SUMO's step and the truth read apart, and each host's decoding,
agent work and encoding; frames and copies per second; peak memory; the MCAP's size per
simulated minute. The three are run one after the other in this process (libsumo is one
per process), on the same files.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sim.config import RunConfig, resolve_config
from sim.pipeline.timing import CROWD_EDGES, STAGES
from sim.sumo.driver import SumoDriver

if TYPE_CHECKING:
    from sim.pipeline.run import RunResult
    from sim.sumo.files import ScenarioFiles

DESCRIPTION = __doc__


@dataclass(frozen=True)
class BenchResult:
    controller: str
    profile: str
    layout: str
    vehicle_hosts: int
    seed: int
    sumo_version: str
    sim_s: float
    steps: int
    rtf_bare_sumo: float
    rtf_sumo_driver: float
    rtf_run: float
    run_vs_bare: float  # rtf_run / rtf_bare_sumo
    run_vs_driver: float  # rtf_run / rtf_sumo_driver
    wall_s: float  # of the full run's stepping
    stages_ms_per_step: dict[str, float]
    hosts: list[dict[str, Any]]  # per host: decode/agents/encode ms per step, cpu_s, rss
    vehicle_steps: int  # vehicles in the network, summed over the steps
    us_per_vehicle_step: float  # the full run's wall time per vehicle and step
    # the same by vehicles in the network: per bin with steps in it, its vehicles
    # [from, to), its steps, the mean vehicles in them and the wall time per vehicle-step
    by_crowd: list[dict[str, Any]]
    frames_per_s: float  # frames sent per wall second
    copies_per_s: float  # copies delivered per wall second
    peak_rss_mb: float  # this process's (driver, in-process hosts)
    peak_rss_children_mb: float | None  # the largest host process's (layout procs)
    mcap_mb: float
    mcap_mb_per_sim_min: float


def _bare_sumo(files: ScenarioFiles, cfg: RunConfig, end_s: float) -> float:
    """rtf of libsumo stepping the network and routes with nothing read."""
    driver = SumoDriver(files.net_file, files.routes_file, files.jmap, cfg.step_s, cfg.seed,
                        cfg.sumo.collision_mingap_factor, files.additional_files)
    steps = round(end_s / cfg.step_s)
    return steps * cfg.step_s / driver.time_bare_steps(steps)


def _sumo_driver(files: ScenarioFiles, cfg: RunConfig, end_s: float) -> float:
    """rtf of the driver stepping SUMO (its subscriptions, its truth read), no agents."""
    driver = SumoDriver(files.net_file, files.routes_file, files.jmap, cfg.step_s, cfg.seed,
                        cfg.sumo.collision_mingap_factor, files.additional_files,
                        files.tls_program, files.static_light, files.displays)
    driver.start()
    try:
        start = time.perf_counter()
        t_ns = 0
        while t_ns < end_s * 1e9:
            t_ns = driver.step().t_ns
        return (t_ns / 1e9) / (time.perf_counter() - start)
    finally:
        driver.close()


def bench(cfg: RunConfig, work_dir: Path, progress: bool = True) -> BenchResult:
    """Measure the three (bare SUMO, the driver, the full run) of `cfg`'s run."""
    from sim.pipeline.run import run
    from sim.sumo.files import prepare_scenario

    files = prepare_scenario(cfg, work_dir / "sumo-alone")
    end_s = files.profile.duration_s + cfg.drain_s
    say = (lambda text: print(text, file=sys.stderr, flush=True)) if progress else (
        lambda text: None)
    say(f"vtl bench: {end_s:g} s simulated; bare SUMO ...")
    bare = _bare_sumo(files, cfg, end_s)
    say(f"vtl bench: bare SUMO rtf {bare:.1f}; SUMO with the driver's reads ...")
    driver = _sumo_driver(files, cfg, end_s)
    say(f"vtl bench: the driver rtf {driver:.1f}; the full run ...")
    result = run(cfg, work_dir / "runs")
    return _result(cfg, result, bare, driver)


def _result(cfg: RunConfig, result: RunResult, bare: float, driver: float) -> BenchResult:
    summary, timings = result.summary, result.timings
    assert timings is not None, "the run stepped"
    steps = max(timings.steps, 1)
    wall_s = sum(timings.stages_s.values())
    stages = {name: timings.stages_s[name] * 1e3 / steps for name in STAGES}
    stages["truth: SUMO step"] = timings.sumo_s * 1e3 / steps
    stages["truth: truth read"] = timings.truth_read_s * 1e3 / steps
    stages["air, transmit: the fault engine"] = timings.faults_s * 1e3 / steps
    hosts = [{"host": h.host, "decode_ms_per_step": h.decode_s * 1e3 / steps,
              "agents_ms_per_step": h.agents_s * 1e3 / steps,
              "encode_ms_per_step": h.encode_s * 1e3 / steps,
              "cpu_s": h.cpu_s, "peak_rss_mb": h.peak_rss_mb} for h in timings.hosts]
    children = [h.peak_rss_mb for h in timings.hosts if h.peak_rss_mb is not None]
    vehicle_steps = timings.vehicle_steps
    by_crowd = []
    for i, (n_steps, n_vehicle_steps, ns) in enumerate(timings.by_crowd):
        if n_steps and n_vehicle_steps:
            upper = CROWD_EDGES[i + 1] if i + 1 < len(CROWD_EDGES) else None
            by_crowd.append({"vehicles_from": CROWD_EDGES[i], "vehicles_to": upper,
                             "steps": n_steps, "mean_vehicles": n_vehicle_steps / n_steps,
                             "us_per_vehicle_step": ns / 1e3 / n_vehicle_steps})
    mcap_mb = result.mcap_path.stat().st_size / 1e6
    sim_s = summary["sim_time_s"]
    rtf = summary["rtf"]  # as vtl run says it: the whole loop's wall time
    stages["other (the loop)"] = max(0.0, summary["wall_s"] - wall_s) * 1e3 / steps
    wall_s = summary["wall_s"]
    return BenchResult(
        controller=cfg.controller, profile=cfg.profile, layout=cfg.layout,
        vehicle_hosts=cfg.vehicle_hosts, seed=cfg.seed, sumo_version=SumoDriver.version(),
        sim_s=sim_s, steps=timings.steps, rtf_bare_sumo=bare, rtf_sumo_driver=driver,
        rtf_run=rtf, run_vs_bare=rtf / bare, run_vs_driver=rtf / driver, wall_s=wall_s,
        stages_ms_per_step=stages, hosts=hosts, vehicle_steps=vehicle_steps,
        us_per_vehicle_step=wall_s * 1e6 / max(vehicle_steps, 1), by_crowd=by_crowd,
        frames_per_s=summary["frames_sent"] / wall_s,
        copies_per_s=summary["frames_delivered"] / wall_s,
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        peak_rss_children_mb=max(children) if children else None,
        mcap_mb=mcap_mb, mcap_mb_per_sim_min=mcap_mb / (sim_s / 60) if sim_s else 0.0)


def table(b: BenchResult) -> str:
    lines = [
        f"vtl bench: controller {b.controller}, profile {b.profile}, layout {b.layout}"
        + (f" ({b.vehicle_hosts} vehicle hosts)" if b.layout == "procs" else "")
        + f", seed {b.seed}, {b.sumo_version}; {b.sim_s:g} s simulated, {b.steps} steps",
        f"  rtf  bare libsumo (no subscriptions)    {b.rtf_bare_sumo:8.1f}",
        f"  rtf  SUMO with the driver's reads       {b.rtf_sumo_driver:8.1f}",
        f"  rtf  the full run                       {b.rtf_run:8.1f}   "
        f"= {b.run_vs_bare:.3f}x bare, {b.run_vs_driver:.3f}x the driver",
        "  wall time per step, by stage (ms):",
    ]
    total = sum(v for k, v in b.stages_ms_per_step.items() if ":" not in k)
    for name, ms in b.stages_ms_per_step.items():
        share = f"{ms / total:6.1%}" if total else ""
        lines.append(f"    {name:22s} {ms:8.3f}  {share}")
    lines.append(f"    {'total':22s} {total:8.3f}")
    for h in b.hosts:
        extra = ""
        if h["cpu_s"] is not None:
            extra = f", cpu {h['cpu_s']:.1f} s, peak {h['peak_rss_mb']:.0f} MB"
        lines.append(f"  host {h['host']} (cpu): decode {h['decode_ms_per_step']:.3f}, agents "
                     f"{h['agents_ms_per_step']:.3f}, encode {h['encode_ms_per_step']:.3f} "
                     f"ms/step{extra}")
    lines += [
        f"  {b.vehicle_steps} vehicle-steps: {b.us_per_vehicle_step:.1f} us of wall time each",
        "  by vehicles in the network:   steps   mean vehicles   us per vehicle-step",
        *(f"    {c['vehicles_from']:>5} - {c['vehicles_to'] or '':<5}         {c['steps']:7d}"
          f"   {c['mean_vehicles']:13.0f}   {c['us_per_vehicle_step']:19.1f}"
          for c in b.by_crowd),
        f"  {b.frames_per_s:,.0f} frames sent and {b.copies_per_s:,.0f} copies delivered per s",
        f"  peak memory {b.peak_rss_mb:.0f} MB"
        + (f" (largest host process {b.peak_rss_children_mb:.0f} MB)"
           if b.peak_rss_children_mb is not None else ""),
        f"  run.mcap {b.mcap_mb:.1f} MB, {b.mcap_mb_per_sim_min:.2f} MB per simulated minute",
    ]
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="what a run costs here and where the time goes",
                       description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", type=Path, metavar="FILE",
                   help="a run's TOML config, e.g. experiments/crowd.toml (2000 vehicles); "
                        "the options below override it")
    p.add_argument("--controller", help="default: the config's, else fixed")
    p.add_argument("--profile", help="default: the config's, else short")
    p.add_argument("--layout", default="inproc", choices=("inproc", "procs"))
    p.add_argument("--vehicle-hosts", type=int, default=1, metavar="N",
                   help="with --layout procs: vehicle host processes (default 1)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--drain-s", type=float, default=0.0, metavar="S",
                   help="simulated drain after the profile (default 0: the profile only)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                   help="any config field, as for vtl run (repeatable)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def command(args: argparse.Namespace) -> int:
    chosen = [f"{key}={json.dumps(value)}" for key, value in
              (("controller", args.controller), ("profile", args.profile)) if value]
    cfg = resolve_config(args.config, [
        *chosen, f"layout={json.dumps(args.layout)}", f"vehicle_hosts={args.vehicle_hosts}",
        f"seed={args.seed}", f"drain_s={args.drain_s}", *args.sets])
    with tempfile.TemporaryDirectory(prefix="vtl-bench-") as tmp:
        result = bench(cfg, Path(tmp))
    print(json.dumps(asdict(result), indent=2) if args.json else table(result))
    return 0
