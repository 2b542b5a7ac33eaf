"""The SUMO files of a run: generated from the config, or the user's own, copied beside the log."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from comms.junction_map import JunctionMap
from sim.config import ConfigError, RunConfig
from sim.controllers import controller_spec
from sim.sumo.actuated import ACTUATED_FILE_NAME, PROGRAM_ID, write_actuated_program
from sim.sumo.demand import generate_demand
from sim.sumo.network import build_intersection, read_junction_map

ROUTES_FILE_NAME = "demand.rou.xml"


@dataclass(frozen=True)
class ScenarioFiles:
    net_file: Path
    routes_file: Path
    jmap: JunctionMap
    additional_files: tuple[Path, ...] = ()  # given to SUMO as --additional-files
    tls_program: str = ""  # program to switch the junction's light to at start ("": keep)
    static_light: str = ""  # link states the light shows for the whole run ("": none)
    displays: bool = False  # the light shows the front vehicles' displays (virtual light)


def prepare_scenario(cfg: RunConfig, out_dir: Path) -> ScenarioFiles:
    """Write (or copy) the network and routes into out_dir and read the junction map.

    A user's files are checked before anything is written, so bad input leaves no run
    directory behind.
    """
    net = cfg.network
    for given, what, option in ((net.net_file, "network", "--net"),
                                (net.routes_file, "routes", "--routes")):
        if given and not Path(given).is_file():
            raise ConfigError(f"{what} file not found: {given} (check {option})")
    if net.net_file:
        source = Path(net.net_file)
        jmap = read_junction_map(source, net.junction_id)
        out_dir.mkdir(parents=True, exist_ok=True)
        net_file = out_dir / source.name
        if source.resolve() != net_file.resolve():
            shutil.copyfile(source, net_file)
    else:
        out_dir.mkdir(parents=True, exist_ok=True)
        net_file = build_intersection(cfg.scenario, out_dir)
        jmap = read_junction_map(net_file, cfg.scenario.junction_id)
    if net.routes_file:
        source = Path(net.routes_file)
        routes_file = out_dir / source.name
        if source.resolve() != routes_file.resolve():
            shutil.copyfile(source, routes_file)
    else:
        routes_file = out_dir / ROUTES_FILE_NAME
        generate_demand(cfg.demand, cfg.volume_profile(), jmap, cfg.seed, cfg.step_s,
                        routes_file)
    spec = controller_spec(cfg.controller)
    if spec.signal_head == "sumo":  # SUMO's own actuated light, beside the unchanged network
        add = write_actuated_program(net_file, jmap.tls_id, cfg.sumo.actuated,
                                     out_dir / ACTUATED_FILE_NAME)
        return ScenarioFiles(net_file, routes_file, jmap, (add,), PROGRAM_ID)
    return ScenarioFiles(net_file, routes_file, jmap, static_light=spec.static_light(jmap),
                         displays=spec.signal_head == "virtual")
