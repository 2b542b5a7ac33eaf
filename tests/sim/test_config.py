"""Resolving a run's configuration: the fleet's driver model and what overrides it."""

from __future__ import annotations

import hashlib
import json

import pytest

from comms.kinematics import VehicleLimits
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


def test_runs_named_before_a_field_was_added_keep_their_names() -> None:
    """Names of runs made by older code (e4e84f49 and 5c38df94 predate detection, the
    attackers, security, the bus options, window_late_s and vtl-pic's election hold):
    a sweep run again skips them. A field added with a default that keeps what runs did
    must leave the digest as it was; one that changes them (vtl-pic's hold) renames them.
    vtl-ev's default changed on purpose (itc.window_late_s 0.5 -> 0.3 s, which changes
    its results): its runs are named anew, ff84e891; those made before keep their name
    with the old value set."""
    assert resolve_config(sets=["controller=vtl-ev"]).run_name() == (
        "vtl-ev-short-s1-inproc-ff84e891")
    assert resolve_config(sets=["controller=vtl-ev", "itc.window_late_s=0.5"]).run_name() == (
        "vtl-ev-short-s1-inproc-e4e84f49")
    assert resolve_config().run_name() == "fixed-short-s1-inproc-5c38df94"
    pic = resolve_config(sets=["controller=vtl-pic"])
    held = resolve_config(sets=["controller=vtl-pic", "agents.vtl_pic.election_hold_s=3"])
    assert pic.digest() != held.digest()
    assert resolve_config(sets=["agents.vtl_pic.election_hold_s=3"]).digest() == (
        resolve_config().digest())  # fixed does not elect


def test_fleet_changes_the_run_name() -> None:
    assert resolve_config(sets=["fleet=human"]).run_name() != resolve_config().run_name()


@pytest.mark.parametrize(("sets", "message"), [
    (["fleet=robots"], "fleet"),
    (["fleet=human", "demand.car.action_step_s=-1"],
     r"^demand\.car\.action_step_s must be >= 0, got -1$"),
    (["demand.ev.speed_dev=2"], r"^demand\.ev\.speed_dev must be <= 1, got 2$"),
])
def test_bad_fleet_values_are_one_line_errors(sets: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        resolve_config(sets=sets)
    assert "\n" not in str(info.value)


def test_the_fleet_the_itc_plans_on_follows_the_vehicle_types() -> None:
    """One place for the kinematics: the demand's types. The ITC plans on the lowest
    acceleration, the hardest braking and the highest top speed among them."""
    cfg = resolve_config(sets=["demand.car.accel_mps2=1.8", "demand.ev.decel_mps2=6",
                               "demand.ev.emergency_decel_mps2=9"])
    assert cfg.fleet_limits() == VehicleLimits(accel_mps2=1.8, decel_mps2=6.0,
                                               max_speed_mps=22.22)
    default = resolve_config().fleet_limits()
    assert (default.accel_mps2, default.decel_mps2) == (2.6, 4.5)


@pytest.mark.parametrize("key", ["itc.plan_accel_mps2", "itc.plan_max_speed_mps",
                                 "itc.plan_vehicle_decel_mps2", "agents.go_accel_mps2",
                                 "agents.turn_decel_mps2", "agents.speed_cap_mps"])
def test_the_old_copies_of_the_fleets_kinematics_are_gone(key: str) -> None:
    with pytest.raises(ConfigError, match=f"unknown config key '{key}'"):
        resolve_config(sets=[f"{key}=2"])


def test_other_volumes_name_the_run_and_leave_the_default_name_alone() -> None:
    default = resolve_config()
    custom = resolve_config(sets=["volumes_pcu_per_lane_h=[400, 800, 1000, 800, 400]"])
    assert custom.run_name().startswith("fixed-short-v400-800-1000-800-400-s1-")
    assert custom.digest() != default.digest()
    # Unset, it is left out of the digest: a run named before it existed keeps its name
    # (and a sweep run again skips it).
    data = default.to_dict()
    for key in ("layout", "vehicle_hosts", "host_timeout_s", "volumes_pcu_per_lane_h",
                "listen", "external_hosts", "external_timeout_s", "end_s", "fault_profile",
                "faults", "attacks", "security", "record", "bus"):
        data.pop(key)
    data["itc"].pop("detection")  # off: left out too
    data["itc"].pop("window_late_s")  # at the tolerance, as by default
    data["agents"]["vtl_pic"].pop("election_hold_s")  # fixed does not elect
    canonical = json.dumps(data, sort_keys=True).encode()
    assert default.digest() == hashlib.blake2b(canonical, digest_size=4).hexdigest()
    # Misbehaviour detection on is another run (it may change what the ITC does)
    assert resolve_config(sets=["itc.detection.mode=record"]).digest() != default.digest()
    assert [s.pcu_per_lane_h for s in custom.volume_profile().segments][2] == 1000.0
    # What a run writes beside its log is not what it measures: the name stays.
    assert resolve_config(sets=["record.foxglove=true"]).digest() == default.digest()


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


_TLS = ['bus.tls_ca="ca.pem"', 'bus.tls_cert="run.pem"', 'bus.tls_key="run.key"']


@pytest.mark.parametrize(("sets", "message"), [
    (['listen=["tls/127.0.0.1:7447"]'], "tls/127.0.0.1:7447 needs bus.tls_ca, bus.tls_cert"),
    (['listen=["tcp/127.0.0.1:7447"]', *_TLS], "bus.tls_.* are for tls/ endpoints"),
    (['listen=["tls/127.0.0.1:7447", "tcp/127.0.0.1:7448"]', *_TLS, "bus.acl=true"],
     "bus.acl .* needs bus.mtls and tls/ endpoints only"),
    (['listen=["tls/127.0.0.1:7447"]', *_TLS, "bus.acl=true", "bus.mtls=false"],
     "bus.acl .* needs bus.mtls"),
])
def test_bad_bus_options_are_one_line_errors(sets: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        resolve_config(sets=sets)
    assert "\n" not in str(info.value)


def test_the_bus_options_do_not_name_the_run() -> None:
    secured = resolve_config(sets=['listen=["tls/127.0.0.1:7447"]', *_TLS, "bus.acl=true",
                                   'bus.key_file="itc.key"'])
    assert secured.digest() == resolve_config().digest()


def test_a_window_budget_at_the_tolerance_leaves_the_run_name_alone() -> None:
    """vtl-ev's runs with the windows budgeting the tolerance (0.5 s, the default before
    0.3 s) keep the names they had; any other budget names vtl-ev's runs anew, and no
    other controller's (it changes nothing there)."""
    default = resolve_config(sets=['controller="vtl-ev"'])
    same = resolve_config(sets=['controller="vtl-ev"', "itc.window_late_s=0.3"])
    at_tolerance = resolve_config(sets=['controller="vtl-ev"', "itc.window_late_s=0.5"])
    tight = resolve_config(sets=['controller="vtl-ev"', "itc.window_late_s=0.2"])
    assert default.itc.window_late_s == 0.3
    assert same.digest() == default.digest() != tight.digest()
    assert at_tolerance.digest() not in (default.digest(), tight.digest())
    for controller in ("fixed", "actuated", "etlsa", "vtl-pic"):
        plain = resolve_config(sets=[f'controller="{controller}"'])
        at_two_steps = resolve_config(sets=[f'controller="{controller}"',
                                            "itc.window_late_s=0.2"])
        assert plain.digest() == at_two_steps.digest()
