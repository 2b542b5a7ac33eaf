"""The SUMO files of a run: generated from the config, or the user's own, copied beside the log."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from comms.junction_map import JunctionMap
from sim.config import ConfigError, RunConfig
from sim.controllers import controller_spec
from sim.profiles import VolumeProfile
from sim.sumo.actuated import ACTUATED_FILE_NAME, PROGRAM_ID, write_actuated_program
from sim.sumo.demand import generate_demand
from sim.sumo.network import (
    ScenarioError,
    build_intersection,
    install_traffic_light,
    read_junction_map,
)
from sim.sumo.routes import RoutesError, routes_profile

ROUTES_FILE_NAME = "demand.rou.xml"


@dataclass(frozen=True)
class ScenarioFiles:
    net_file: Path
    routes_file: Path
    jmap: JunctionMap
    profile: VolumeProfile  # what the run plays: the config's, or the routes file's own
    additional_files: tuple[Path, ...] = ()  # given to SUMO as --additional-files
    tls_program: str = ""  # program to switch the junction's light to at start ("": keep)
    static_light: str = ""  # link states the light shows for the whole run ("": none)
    displays: bool = False  # the light shows the front vehicles' displays (virtual light)
    notes: tuple[str, ...] = ()  # what a user should be told before the run


def prepare_scenario(cfg: RunConfig, out_dir: Path) -> ScenarioFiles:
    """Write (or copy) the network and routes into out_dir and read the junction map.

    A user's files are checked before anything is written, so bad input leaves no run
    directory behind. A user's junction without the traffic light its controller needs
    gets one (netconvert's, in a copy of the network beside the run's log); an approach
    shorter than the control zone is named in a note.
    """
    net = cfg.network
    spec = controller_spec(cfg.controller)
    notes: list[str] = []
    for given, what, option in ((net.net_file, "network", "--net"),
                                (net.routes_file, "routes", "--routes")):
        if given and not Path(given).is_file():
            raise ConfigError(f"{what} file not found: {given} (check {option})")
    if net.net_file:
        source = Path(net.net_file)
        jmap = read_junction_map(source, net.junction_id)
        out_dir.mkdir(parents=True, exist_ok=True)
        net_file = out_dir / source.name
        if spec.needs_light and not jmap.tls_id:
            net_file = install_traffic_light(source, net.junction_id,
                                             out_dir / f"{_stem(source)}.tls.net.xml")
            jmap = read_junction_map(net_file, net.junction_id)
            if not jmap.tls_id:
                raise ScenarioError(
                    f"junction {net.junction_id} of {source} has no traffic light, controller "
                    f"{cfg.controller} needs one, and netconvert --tls.set could not put one "
                    "there: give a network with a light at the junction")
            notes.append(f"junction {net.junction_id} of {source.name} has no traffic light "
                         f"and controller {cfg.controller} needs one: installed netconvert's "
                         f"(--tls.set {net.junction_id}) in {net_file.name} beside the run's "
                         f"log; {source} is unchanged")
        elif source.resolve() != net_file.resolve():
            shutil.copyfile(source, net_file)
        notes += _zone_notes(cfg, jmap)
    else:
        out_dir.mkdir(parents=True, exist_ok=True)
        net_file = build_intersection(cfg.scenario, out_dir)
        jmap = read_junction_map(net_file, cfg.scenario.junction_id)
    pcu_by_type = {"car": cfg.demand.car.pcu, "ev": cfg.demand.ev.pcu}
    if net.routes_file:
        source = Path(net.routes_file)
        routes_file = out_dir / source.name
        if source.resolve() != routes_file.resolve():
            shutil.copyfile(source, routes_file)
        try:
            profile = routes_profile(routes_file, jmap.inbound_lane_count, cfg.step_s,
                                     cfg.end_s, pcu_by_type)
        except RoutesError as exc:
            raise ConfigError(str(exc)) from None
    else:
        routes_file = out_dir / ROUTES_FILE_NAME
        profile = cfg.volume_profile()
        generate_demand(cfg.demand, profile, jmap, cfg.seed, cfg.step_s, routes_file)
    if spec.signal_head == "sumo":  # SUMO's own actuated light, beside the unchanged network
        add = write_actuated_program(net_file, jmap.tls_id, cfg.sumo.actuated,
                                     out_dir / ACTUATED_FILE_NAME)
        return ScenarioFiles(net_file, routes_file, jmap, profile, (add,), PROGRAM_ID,
                             notes=tuple(notes))
    return ScenarioFiles(net_file, routes_file, jmap, profile,
                         static_light=spec.static_light(jmap),
                         displays=spec.signal_head == "virtual", notes=tuple(notes))


def _stem(path: Path) -> str:
    name = path.name
    return name[:-len(".net.xml")] if name.endswith(".net.xml") else path.stem


def _zone_notes(cfg: RunConfig, jmap: JunctionMap) -> list[str]:
    """The approaches of a user's junction shorter than the control zone: the ITC's zone
    (and the queue it counts) then covers the whole arm."""
    zone = cfg.itc.zone_radius_m
    short = [a for a in jmap.approaches if a.length_m < zone]
    return [f"itc.zone_radius_m ({zone:g} m) is longer than approach {a.edge_id} "
            f"({a.length_m:g} m) of junction {jmap.junction_id}: the control zone covers the "
            "whole arm there" for a in short]
