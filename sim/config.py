"""The resolved configuration of one run: frozen records that validate themselves.

A run's configuration comes from the defaults, then a TOML file (`--config`),
then `--set dotted.key=value` overrides, in that order. Errors are one line
that names the key and says what is wrong.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

from agents.attacks import ATTACK_KINDS, AnyAttack, attack_names
from agents.vehicle import VehicleAgentConfig
from comms.channel import ChannelConfig
from comms.fault_profile import FAULT_KINDS, AnyFault, fault_names
from comms.kinematics import VehicleLimits, fleet_limits
from comms.quantities import NonNegative, NonNegativeInt, Positive, Probability
from comms.security.policy import SecurityConfig
from comms.units import s_to_ns
from itc.config import ItcConfig
from logs.foxglove_topics import DEFAULT_FRAMES_SHARE
from sim.controllers import controller_names
from sim.profiles import PROFILES, VolumeProfile, get_profile, with_volumes
from sim.sumo.actuated import ActuatedConfig
from sim.sumo.demand import DemandConfig
from sim.sumo.network import IntersectionConfig

ITC_HOST = "itc"  # the host of the road-side unit
StepS = Annotated[float, msgspec.Meta(ge=0.001, le=1.0)]  # SUMO's step, s
HostCount = Annotated[int, msgspec.Meta(ge=1, le=64)]
_ENDPOINT = re.compile(r"^[a-z][a-z0-9-]*/\S+$")  # a Zenoh locator: tcp/HOST:PORT, ...


class ConfigError(ValueError):
    """A configuration value is wrong; the message says which and why."""


class NetworkConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A user's own SUMO network and routes instead of the generated intersection."""

    net_file: str = ""  # empty: generate the four-leg intersection from `scenario`
    routes_file: str = ""  # empty: generate demand from `demand` and the profile
    junction_id: str = ""  # the controlled junction of a user's network

    def __post_init__(self) -> None:
        if self.routes_file and not self.net_file:
            raise ValueError("routes_file needs net_file as well (give --net with --routes)")
        if self.junction_id and not self.net_file:
            raise ValueError("junction_id is for the junction of a user's network: give --net "
                             "FILE with --junction (the built-in one needs neither)")
        if self.net_file and not self.junction_id:
            raise ValueError("junction_id is needed with a user's network (give --junction ID)")


class SumoConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Options passed to SUMO. Collision checks stay on; they are never a knob here."""

    # 0 counts only physical overlap as a collision (SUMO's default also counts minGap breaches).
    collision_mingap_factor: NonNegative = 0.0
    actuated: ActuatedConfig = ActuatedConfig()  # SUMO's program for controller `actuated`


class RecordConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How a run writes its run.mcap and what it writes beside it; never what it measures
    (not in the run's name). The log itself is always written whole and exact."""

    # run.mcap's bulky topics (ground truth, frames sent, copies delivered and dropped)
    # packed: msgpack, each record as it was, bit for bit, in a fraction of the bytes
    # (logs.packing; log format 3), read back by vtl from the log's start; false: every
    # topic as JSON, each message readable on its own by any MCAP tool, about ten times
    # larger (log format 2; `vtl replay unpack` makes that of a packed log)
    packed: bool = True
    # run.mcap written by a process of its own beside the run (logs.recorder): the run's
    # main thread only encodes each record and hands it over; false: in that thread
    background: bool = True

    # scene.mcap in the run's directory: the run as a Foxglove scene, written as it goes
    # (what `vtl replay foxglove` derives from run.mcap; docs/replay.md)
    foxglove: bool = False
    # the share of frames the scene draws as arrows from sender to receiver
    frames_share: Probability = DEFAULT_FRAMES_SHARE


class BusConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How the run's bus keeps others out (docs/wire.md "Security"); never what a run
    measures (not in the run's name). Every host proves its messages with a key of its
    own in any case; these are the external hosts' key and the network's protection."""

    # The external hosts' key: a file of 64 hex digits that only its owner may read.
    # Empty: a fresh key for each run, in <run directory>/external-hosts.key while the run
    # lasts. A file that does not exist: made with a fresh key, and kept for later runs.
    key_file: str = ""
    # Zenoh's TLS, for tls/ endpoints in `listen`: the CA certificate (PEM) that signed the
    # run's certificate and the hosts', the run's certificate and its private key (PEM).
    tls_ca: str = ""
    tls_cert: str = ""
    tls_key: str = ""
    # A host that connects over tls/ must show a certificate the CA signed (mutual TLS).
    mtls: bool = True
    # Zenoh's access control in the driver's session: a peer over tls/ may use only the
    # keys of the external host its certificate's common name names (CN = the host's
    # name: announce itself, answer, hear its own ticks, ask for the set-up); the run's
    # own host processes, over its private socket, the run's keys; nothing else.
    acl: bool = False

    @property
    def tls(self) -> bool:
        return bool(self.tls_ca or self.tls_cert or self.tls_key)


# The driver model of every vehicle type (demand.car and demand.ev) that the fleet
# implies, unless a field is set explicitly. "cav": automated driving, the defaults of
# sim.sumo.demand.VehicleTypeConfig (no imperfection, a decision every step, one speed).
# "human": SUMO's defaults for a human driver: Krauss dawdling sigma 0.5, speed factors
# spread by 0.1 around the limit, and a decision once per second (a 1 s reaction time,
# within the 0.7-1.5 s of perception-reaction studies).
FLEETS: dict[str, dict[str, float]] = {
    "cav": {},
    "human": {"sigma": 0.5, "speed_dev": 0.1, "action_step_s": 1.0},
}


class RunConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    controller: str = "fixed"
    profile: str = "short"
    # The profile's ramp with other volumes (pcu/lane/h), one per segment, each segment as
    # long as the profile's: another peak, say [400, 800, 1000, 800, 400]. Empty: the
    # profile's own volumes.
    volumes_pcu_per_lane_h: tuple[float, ...] = ()
    seed: NonNegativeInt = 1
    fleet: Literal["cav", "human"] = "cav"  # the driver model; see FLEETS
    layout: Literal["inproc", "procs"] = "inproc"
    step_s: StepS = 0.1  # simulation step; beacons at 10 Hz need <= 0.1 s
    # With a user's routes file (network.routes_file, --routes): the run's length, s; 0, up
    # to the file's last departure. (A built-in profile has its own length.)
    end_s: NonNegative = 0.0
    # After the profile ends the run goes on until the network is empty, at most this long.
    drain_s: NonNegative = 120.0
    vehicle_hosts: HostCount = 1  # with layout "procs": how many vehicle host processes
    host_timeout_s: Positive = 30.0  # a host that does not answer a step within this aborts the run
    # Zenoh endpoints the driver listens on, for hosts started by someone else or on other
    # machines (e.g. "tcp/0.0.0.0:7447"; docs/wire.md). Empty: none beyond the run's own.
    listen: tuple[str, ...] = ()
    # Hosts of the run that it does not start itself: it waits for them to join on
    # `listen` ("itc", or a vehicle host: "vehicles", or "vehicles-<i>" with several).
    external_hosts: tuple[str, ...] = ()
    external_timeout_s: Positive = 300.0  # how long the run waits for its external hosts
    scenario: IntersectionConfig = IntersectionConfig()
    demand: DemandConfig = DemandConfig()
    channel: ChannelConfig = ChannelConfig()
    agents: VehicleAgentConfig = VehicleAgentConfig()
    itc: ItcConfig = ItcConfig()
    network: NetworkConfig = NetworkConfig()
    sumo: SumoConfig = SumoConfig()
    # Frames signed as IEEE 1609.2 signs them, or not (docs/security.md)
    security: SecurityConfig = SecurityConfig()
    # A fault profile (docs/faults.md): `[[faults]]` tables here, and those of the TOML file
    # `fault_profile` names (read when the config is resolved; its faults come first).
    fault_profile: str = ""
    faults: tuple[AnyFault, ...] = ()
    # Attackers (docs/attacks.md): `[[attacks]]` tables, configured like faults
    attacks: tuple[AnyAttack, ...] = ()
    record: RecordConfig = RecordConfig()
    bus: BusConfig = BusConfig()

    def __post_init__(self) -> None:
        if self.controller not in controller_names():
            raise ValueError(
                f"unknown controller {self.controller!r}; choose one of: "
                + ", ".join(controller_names())
            )
        if self.profile not in PROFILES:
            raise ValueError(
                f"unknown profile {self.profile!r}; choose one of: {', '.join(sorted(PROFILES))}"
            )
        for volume in self.volumes_pcu_per_lane_h:
            if not 0 <= volume < math.inf:
                raise ValueError(f"volumes_pcu_per_lane_h must hold values >= 0, got {volume}")
        if self.volumes_pcu_per_lane_h and self.network.routes_file:
            raise ValueError("volumes_pcu_per_lane_h makes the demand: it cannot go with "
                             "network.routes_file (--routes); give one of them")
        profile = self.volume_profile()  # the ramp must take the volumes
        most_pcu_h = 3600.0 / self.step_s * self.demand.mean_pcu  # one vehicle per lane-step
        for segment in profile.segments:
            if segment.pcu_per_lane_h > most_pcu_h:
                raise ValueError(
                    f"{segment.pcu_per_lane_h:g} pcu/lane/h is more than a lane can release "
                    f"at one vehicle per step of {self.step_s} s ({most_pcu_h:g}); lower "
                    "volumes_pcu_per_lane_h (or step_s)")
        if self.end_s and not self.network.routes_file:
            raise ValueError("end_s is the length of a run on a user's routes file: give "
                             "--routes FILE with --end (a built-in profile has its own length)")
        for endpoint in self.listen:
            if not _ENDPOINT.match(endpoint):
                raise ValueError(f"listen: {endpoint!r} is not a Zenoh endpoint; give "
                                 "PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447")
        hosts = self.host_names()
        for name in self.external_hosts:
            if name not in hosts:
                raise ValueError(f"external_hosts: {name!r} is not a host of this run; "
                                 f"choose from {', '.join(hosts)}")
        if self.external_hosts and not self.listen:
            raise ValueError("external_hosts need an endpoint to join on: give listen "
                             "(--listen tcp/HOST:PORT)")
        self._check_bus()
        fault_names(self.faults)  # unique names
        attack_names(self.attacks)
        if not self.network.net_file and self.itc.zone_radius_m >= self.scenario.leg_length_m:
            raise ValueError(
                f"itc.zone_radius_m ({self.itc.zone_radius_m}) must be below "
                f"scenario.leg_length_m ({self.scenario.leg_length_m})"
            )

    def _check_bus(self) -> None:
        bus = self.bus
        tls_endpoints = [e for e in self.listen if e.startswith("tls/")]
        if tls_endpoints and not (bus.tls_ca and bus.tls_cert and bus.tls_key):
            raise ValueError(f"listen: {tls_endpoints[0]} needs bus.tls_ca, bus.tls_cert and "
                             "bus.tls_key (the CA, the run's certificate and its key)")
        if bus.tls and not tls_endpoints:
            raise ValueError("bus.tls_* are for tls/ endpoints: give listen a tls/HOST:PORT")
        if bus.acl and (not tls_endpoints or len(tls_endpoints) != len(self.listen)
                        or not bus.mtls):
            raise ValueError("bus.acl admits hosts by their TLS certificates: it needs "
                             "bus.mtls and tls/ endpoints only in listen")

    def host_names(self) -> tuple[str, ...]:
        """The run's hosts: the ITC's, then the vehicle hosts."""
        n = self.vehicle_hosts
        vehicles = ("vehicles",) if n == 1 else tuple(f"vehicles-{i}" for i in range(n))
        return (ITC_HOST, *vehicles)

    def fleet_limits(self) -> VehicleLimits:
        """What the ITC is told of the vehicles that may come: the types' lowest
        acceleration, hardest braking and highest top speed (kinematics.fleet_limits)."""
        return fleet_limits([t.limits() for t in (self.demand.car, self.demand.ev)])

    def volume_profile(self) -> VolumeProfile:
        """The profile the run plays: the named one, with `volumes_pcu_per_lane_h` if set."""
        return with_volumes(get_profile(self.profile), self.volumes_pcu_per_lane_h)

    @property
    def step_ns(self) -> int:
        return s_to_ns(self.step_s)

    def to_dict(self) -> dict[str, Any]:
        return msgspec.to_builtins(self)

    def digest(self) -> str:
        """A short digest of everything that can change the results (not the layout)."""
        data = self.to_dict()
        for where in ("layout", "vehicle_hosts", "host_timeout_s", "listen", "external_hosts",
                      "external_timeout_s", "fault_profile",  # the faults themselves count
                      "record", "bus"):
            data.pop(where)
        if not self.faults:
            data.pop("faults")  # runs named before fault profiles keep their names
        if not self.attacks:
            data.pop("attacks")  # nor those without attackers
        if self.volume_profile() is get_profile(self.profile):  # unset, or the profile's own
            data.pop("volumes_pcu_per_lane_h")  # runs named before it was added keep their names
        if not self.end_s:
            data.pop("end_s")  # nor those of before this
        if self.security.mode == "off":
            data.pop("security")  # nor those without security
        if not self.itc.detection.on:
            data["itc"].pop("detection")  # nor those without misbehaviour detection
        if self.itc.window_late_s == self.itc.late_tolerance_s or self.controller != "vtl-ev":
            # nor those whose windows budget the tolerance (0.5 s, the default before 0.3 s:
            # vtl-ev's runs of then keep their names with it set), nor the other
            # controllers' (it changes vtl-ev's runs only)
            data["itc"].pop("window_late_s")
        if self.controller != "vtl-pic":  # it changes vtl-pic's runs only: the others'
            data["agents"]["vtl_pic"].pop("election_hold_s")  # keep their names
        # A user's files by their content: the same path with other traffic is another run.
        for key in ("net_file", "routes_file"):
            path = data["network"][key]
            if path and Path(path).is_file():
                data["network"][key] = hashlib.blake2b(Path(path).read_bytes(),
                                                       digest_size=8).hexdigest()
        canonical = json.dumps(data, sort_keys=True).encode()
        return hashlib.blake2b(canonical, digest_size=4).hexdigest()

    def run_name(self) -> str:
        profile = "routes" if self.network.routes_file else self.volume_profile().name
        return f"{self.controller}-{profile}-s{self.seed}-{self.layout}-{self.digest()}"


_UNKNOWN = re.compile(r"^Object contains unknown field `(?P<field>[^`]*)`$")
_FIELD_FIRST = re.compile(r"^[A-Za-z_][\w.]* (must|needs|is) ")
_AT = re.compile(r"^(?P<msg>.*) - at `\$(?P<path>[^`]*)`$")
_BOUND = re.compile(r"^Expected `(?:float|int)` (?P<op>[<>]=?) (?P<bound>\S+)$")


def _named_keys(path: str, data: dict[str, Any], field: str) -> str:
    """msgspec says `[...]` for a table's key ('channel.frames.<key>'); the key the user
    gave there whose entry holds `field`, when there is just one ('channel.frames.EvRequest')."""
    parts: list[str] = []
    node: Any = data
    path_parts = path.replace("[...]", ".\0").split(".")
    for i, part in enumerate(path_parts):
        if not isinstance(node, dict):
            node = None
        if part == "\0":  # a table's key: the entry that holds the field named next
            held = path_parts[i + 1] if i + 1 < len(path_parts) else field
            keys = [k for k, v in (node or {}).items() if isinstance(v, dict) and held in v]
            part = keys[0] if len(keys) == 1 else "<key>"
        parts.append(part)
        node = node.get(part) if isinstance(node, dict) else None
    return ".".join(parts)


def _one_line(exc: msgspec.ValidationError, data: dict[str, Any] | None = None) -> str:
    """'loss must be ... - at `$.channel`' -> 'channel: loss must be ...'."""
    text = str(exc)
    match = _AT.match(text)
    if not match:
        unknown = _UNKNOWN.match(text)
        return f"unknown config key {unknown['field']!r}" if unknown else text
    unknown = _UNKNOWN.match(match["msg"])
    field = unknown["field"] if unknown else match["msg"].split(" ", 1)[0]
    path = _named_keys(match["path"].lstrip("."), data or {}, field)
    if unknown:
        key = f"{path}.{unknown['field']}" if path else unknown["field"]
        return f"unknown config key {key!r}"
    if (path.startswith("attacks") and path.endswith(".kind")
            and match["msg"].startswith("Invalid value")):
        return (f"{path}: {_value_at(data or {}, path)!r} is not an attack kind; choose "
                f"from {', '.join(ATTACK_KINDS)} (docs/attacks.md)")
    if path.endswith(".kind") and match["msg"].startswith("Invalid value"):
        return (f"{path}: {_value_at(data or {}, path)!r} is not a fault kind; choose from "
                f"{', '.join(FAULT_KINDS)} (vtl config --faults lists them)")
    bound = _BOUND.match(match["msg"])
    if bound and path:  # a field's constraint (comms.quantities): name the key and the value
        limit = float(bound["bound"])
        return (f"{path} must be {bound['op']} {limit:g}, got "
                f"{_value_at(data or {}, path)!r}")
    if path and _FIELD_FIRST.match(match["msg"]):  # "loss must be ..." -> "channel.loss must be"
        return f"{path}.{match['msg']}"
    return f"{path}: {match['msg']}" if path else match["msg"]


def _value_at(data: dict[str, Any], path: str) -> Any:
    """The value the user gave at a dotted key, list items as `key[i]` (None when not
    found)."""
    node: Any = data
    for part in path.split("."):
        name, *indices = part.replace("]", "").split("[")
        node = node.get(name) if isinstance(node, dict) else None
        for index in indices:
            ok = isinstance(node, list) and index.isdigit() and int(index) < len(node)
            node = node[int(index)] if ok else None
    return node


def flatten(data: dict[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """Nested tables -> (dotted key, leaf value); TOML's `a.b = 1` and `[a] b = 1` agree."""
    for key, value in data.items():
        if isinstance(value, dict):
            yield from flatten(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def parse_value(text: str) -> Any:
    """A --set value: a TOML literal (1, 0.5, true, "x", [1, 2]) or else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    """Set a dotted key (e.g. channel.frames.Beacon.loss) in a nested dict."""
    *parents, leaf = key.split(".")
    node = data
    for i, part in enumerate(parents):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{key}: {'.'.join(parents[: i + 1])} is not a section")
        node = child
    node[leaf] = value


def apply_set(data: dict[str, Any], assignment: str) -> None:
    """Apply one 'dotted.key=value' to a nested dict."""
    key, sep, value = assignment.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {assignment!r}: expected KEY=VALUE, e.g. channel.loss=0.2")
    try:
        set_dotted(data, key, parse_value(value.strip()))
    except ConfigError as exc:
        raise ConfigError(f"--set {exc}") from None


def load_file(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file {path} is not valid TOML: {exc}") from None


def apply_fleet(data: dict[str, Any]) -> dict[str, Any]:
    """A copy of `data` with the fleet's driver model filled into every vehicle type
    where the field is not set explicitly, on top of the type's own defaults (the EV's
    differ from the car's: a table that sets one EV field keeps the EV's others)."""
    fleet = data.get("fleet", "cav")
    preset = FLEETS.get(fleet) if isinstance(fleet, str) else None
    demand = data.get("demand", {})
    if not isinstance(demand, dict) or (not preset and not {"car", "ev"} & set(demand)):
        return data  # nothing to fill in, or a bad value that validation reports
    out = dict(data)
    demand = out["demand"] = dict(demand)
    defaults = msgspec.to_builtins(DemandConfig())  # each type's own defaults (the EV's differ)
    for type_key in ("car", "ev"):
        vtype = demand.get(type_key, {})
        if isinstance(vtype, dict) and (preset or type_key in demand):
            demand[type_key] = {**defaults[type_key], **(preset or {}), **vtype}
    return out


def load_fault_profile(data: dict[str, Any]) -> dict[str, Any]:
    """A copy of `data` with the faults of the file `fault_profile` names before its own."""
    path_text = data.get("fault_profile")
    if not path_text or not isinstance(path_text, str):
        return data
    path = Path(path_text)
    if not path.is_file():
        raise ConfigError(f"fault profile not found: {path} (check fault_profile)")
    try:
        profile = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"fault profile {path} is not valid TOML: {exc}") from None
    unknown = sorted(set(profile) - {"faults", "description"})
    if unknown or not isinstance(profile.get("faults", []), list):
        raise ConfigError(f"fault profile {path}: give its faults as [[faults]] tables "
                          f"(found {', '.join(unknown) or 'faults that are not a list'})")
    own = data.get("faults", [])
    return {**data, "faults": [*profile.get("faults", []), *(own if isinstance(own, list)
                                                             else [own])]}


def build_config(data: dict[str, Any]) -> RunConfig:
    data = load_fault_profile(data)
    try:
        return msgspec.convert(apply_fleet(data), RunConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(_one_line(exc, data)) from None


def resolve_config(
    config_file: Path | None = None, sets: list[str] | tuple[str, ...] = ()
) -> RunConfig:
    """Defaults, then the TOML file, then each --set in order."""
    data: dict[str, Any] = load_file(config_file) if config_file else {}
    for assignment in sets:
        apply_set(data, assignment)
    return build_config(data)
