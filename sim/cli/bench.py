"""`python -m sim.cli.bench` (make bench): rtf of a co-simulated run beside SUMO alone.

Runs the same network and routes twice in one go on this machine: once with SUMO
stepping alone (no agents, no radio, no recording; the same SUMO options and the
same subscriptions as the driver), once as a full `vtl run`. Prints both rtf
figures (simulated seconds per wall second) and the ratio.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from sim.config import resolve_config
from sim.pipeline.run import run
from sim.sumo.driver import SumoDriver
from sim.sumo.files import prepare_scenario


def sumo_alone(net: Path, routes: Path, jmap, step_s: float, seed: int, end_s: float) -> float:
    driver = SumoDriver(net, routes, jmap, step_s, seed)
    driver.start()
    try:
        t0 = time.perf_counter()
        t_ns = 0
        while t_ns < end_s * 1e9:
            t_ns = driver.step().t_ns
        return (t_ns / 1e9) / (time.perf_counter() - t0)
    finally:
        driver.close()


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m sim.cli.bench", description=__doc__)
    parser.add_argument("--profile", default="short")
    parser.add_argument("--layout", default="inproc", choices=("inproc", "procs"))
    parser.add_argument("--set", action="append", default=[], dest="sets")
    args = parser.parse_args()
    cfg = resolve_config(None, [f"profile={json.dumps(args.profile)}", "drain_s=0",
                                f"layout={json.dumps(args.layout)}", *args.sets])
    with tempfile.TemporaryDirectory() as tmp:
        files = prepare_scenario(cfg, Path(tmp) / "sumo-alone")
        end_s = cfg.volume_profile().duration_s
        alone = sumo_alone(files.net_file, files.routes_file, files.jmap, cfg.step_s,
                           cfg.seed, end_s)
        result = run(cfg, Path(tmp))
    full = result.summary["rtf"]
    print(f"profile {cfg.volume_profile().name}, {end_s:.0f} s simulated, layout {cfg.layout}, "
          f"SUMO {SumoDriver.version()}")
    print(f"  SUMO alone (driver stepping, subscriptions): rtf {alone:8.1f}")
    print(f"  vtl run (agents, radio, recording):          rtf {full:8.1f}")
    print(f"  vtl run costs {alone / full:.1f}x SUMO alone; "
          f"{result.summary['frames_sent']} frames sent, "
          f"{result.summary['frames_delivered']} delivered")


if __name__ == "__main__":
    main()
