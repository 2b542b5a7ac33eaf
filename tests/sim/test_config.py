"""Resolving a run's configuration: the fleet's driver model and what overrides it."""

from __future__ import annotations

import hashlib
import json

import pytest

from sim.config import ConfigError, resolve_config
from sim.sumo.demand import VehicleTypeConfig


def test_cav_fleet_is_the_automated_default() -> None:
    cfg = resolve_config()
    assert cfg.fleet == "cav"
    assert cfg.demand.car == VehicleTypeConfig()
    assert (cfg.demand.ev.sigma, cfg.demand.ev.action_step_s) == (0.0, 0.0)


def test_human_fleet_sets_every_vehicle_type() -> None:
    cfg = resolve_config(sets=['fleet="human"'])
    for vtype in (cfg.demand.car, cfg.demand.ev):
        assert (vtype.sigma, vtype.speed_dev, vtype.action_step_s) == (0.5, 0.1, 1.0)
    assert cfg.demand.ev.max_speed_mps > cfg.demand.car.max_speed_mps  # the rest stays


def test_explicit_vehicle_fields_win_over_the_fleet() -> None:
    cfg = resolve_config(sets=["demand.car.sigma=0.2", "fleet=human"])
    assert cfg.demand.car.sigma == 0.2 and cfg.demand.car.action_step_s == 1.0
    assert cfg.demand.ev.sigma == 0.5


def test_fleet_changes_the_run_name() -> None:
    assert resolve_config(sets=["fleet=human"]).run_name() != resolve_config().run_name()


@pytest.mark.parametrize(("sets", "message"), [
    (["fleet=robots"], "fleet"),
    (["fleet=human", "demand.car.action_step_s=-1"], "action_step_s must be in"),
    (["demand.ev.speed_dev=2"], "speed_dev must be in"),
])
def test_bad_fleet_values_are_one_line_errors(sets: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        resolve_config(sets=sets)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(("sets", "message"), [
    (["agents.speed_cap_mps=16"], "agents.speed_cap_mps .* must not exceed itc.plan_max_speed"),
    (["scenario.speed_limit_mps=16.67"], "set agents.speed_cap_mps and itc.plan_max_speed_mps"),
    (["demand.car.accel_mps2=1.8"], "demand.car.accel_mps2 .* is below itc.plan_accel_mps2"),
    (["demand.ev.decel_mps2=6", "agents.turn_decel_mps2=6"],
     "demand.ev.decel_mps2 .* is above itc.plan_vehicle_decel"),
    (["demand.car.accel_mps2=1.8", "demand.ev.accel_mps2=1.8", "itc.plan_accel_mps2=1.8"],
     "agents.go_accel_mps2 .* is not demand.car.accel_mps2 .*; set it to 1.8"),
    (["demand.ev.decel_mps2=3"], "agents.turn_decel_mps2 .* is not demand.ev.decel_mps2"),
])
def test_vtl_ev_refuses_a_fleet_its_plan_does_not_assume(sets: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        resolve_config(sets=['controller="vtl-ev"', *sets])
    assert "\n" not in str(info.value)
    resolve_config(sets=sets)  # the other controllers plan nothing on them


@pytest.mark.parametrize("sets", [
    ["scenario.speed_limit_mps=16.67", "agents.speed_cap_mps=16.67",
     "itc.plan_max_speed_mps=16.67"],
    ["demand.car.accel_mps2=1.8", "demand.ev.accel_mps2=1.8", "itc.plan_accel_mps2=1.8",
     "agents.go_accel_mps2=1.8"],
])
def test_vtl_ev_takes_a_fleet_once_the_plan_and_the_vehicles_fit_it(sets: list[str]) -> None:
    resolve_config(sets=['controller="vtl-ev"', *sets])  # what the errors say to set passes


def test_other_volumes_name_the_run_and_leave_the_default_name_alone() -> None:
    default = resolve_config()
    custom = resolve_config(sets=["volumes_pcu_per_lane_h=[400, 800, 1000, 800, 400]"])
    assert custom.run_name().startswith("fixed-short-v400-800-1000-800-400-s1-")
    assert custom.digest() != default.digest()
    # Unset, it is left out of the digest: a run named before it existed keeps its name
    # (and a sweep run again skips it).
    data = default.to_dict()
    for key in ("layout", "vehicle_hosts", "host_timeout_s", "volumes_pcu_per_lane_h"):
        data.pop(key)
    canonical = json.dumps(data, sort_keys=True).encode()
    assert default.digest() == hashlib.blake2b(canonical, digest_size=4).hexdigest()
    assert [s.pcu_per_lane_h for s in custom.volume_profile().segments][2] == 1000.0


@pytest.mark.parametrize(("sets", "message"), [
    (["volumes_pcu_per_lane_h=[400, -1]"], "volumes_pcu_per_lane_h must hold values >= 0"),
    (["volumes_pcu_per_lane_h=[400, inf]"], "volumes_pcu_per_lane_h must hold values >= 0"),
    (["volumes_pcu_per_lane_h=[40000]"], "more than a lane can release .* lower volumes"),
    (['network.net_file="my.net.xml"', 'network.routes_file="my.rou.xml"',
      'network.junction_id="J"', "volumes_pcu_per_lane_h=[400]"],
     "cannot go with network.routes_file"),
])
def test_bad_volumes_are_one_line_errors(sets: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        resolve_config(sets=sets)
    assert "\n" not in str(info.value)


def test_the_profiles_own_volumes_are_the_profile_itself() -> None:
    own = resolve_config(sets=["volumes_pcu_per_lane_h=[400, 800, 1600, 800, 400]"])
    assert own.run_name() == resolve_config().run_name()  # a sweep sees one run, not two
