"""Fault profiles: what can go wrong, declared (docs/faults.md).

A profile is a list of faults, each a record tagged by its `kind`, with its parameters
(units in their names), its targets and a window [t0_s, t1_s) of simulated time
(default: the whole run). Channel faults act on copies of frames (a frame to one
receiver) and are targeted by frame type, sender, receiver, direction (to or from the
ITC) and region; node faults act on agents (their radio, their position fix, their
clock, a road-side unit as a whole), targeted by id or station type, and a share of
those. The vocabulary follows netem, toxiproxy, Chaos Mesh and Jepsen's nemeses, made
V2X-aware. The models that carry them out are in comms.faults.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Union

import msgspec

from comms.frames import FRAME_TYPES
from comms.quantities import NonNegative, Positive, PositiveInt, Probability

STATION_SELECTORS = ("car", "ev", "rsu", "vehicle")  # "vehicle": a car or an EV
Point = tuple[float, float]
Polygon = tuple[Point, ...]


class Region(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Where a fault acts: a circle, a polygon, or an approach of the junction (its lanes
    up to `approach_width_m` from their centre lines). Exactly one of them."""

    circle_m: tuple[float, float, float] | None = None  # (x, y, radius), network coordinates
    polygon_m: Polygon = ()
    approach: str = ""  # an inbound edge id of the junction, e.g. "N_in"
    approach_width_m: Positive = 8.0

    def __post_init__(self) -> None:
        given = [self.circle_m is not None, bool(self.polygon_m), bool(self.approach)]
        if sum(given) != 1:
            raise ValueError("a region is one of circle_m = [x, y, radius], polygon_m = "
                             "[[x, y], ...] or approach = EDGE")
        if self.circle_m is not None and not self.circle_m[2] > 0:
            raise ValueError(f"circle_m's radius must be > 0, got {self.circle_m[2]}")
        if self.polygon_m and len(self.polygon_m) < 3:
            raise ValueError(f"polygon_m needs at least 3 points, got {len(self.polygon_m)}")


class _Fault(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True,
             tag_field="kind"):
    """What every fault has: a name (for its drops and its records) and a window."""

    name: str = ""  # default: "<kind>#<index in the profile>"
    t0_s: NonNegative = 0.0
    t1_s: NonNegative | None = None  # None: to the end of the run

    def __post_init__(self) -> None:
        if self.t1_s is not None and not self.t1_s > self.t0_s:
            raise ValueError(f"t1_s ({self.t1_s}) must be after t0_s ({self.t0_s})")

    @property
    def end_s(self) -> float:
        return math.inf if self.t1_s is None else self.t1_s

    @property
    def kind(self) -> str:
        return str(type(self).__struct_config__.tag)


class ChannelFault(_Fault, frozen=True, kw_only=True):
    """A fault of the air, on the copies it targets (every one when nothing is said)."""

    frame_types: tuple[str, ...] = ()  # empty: every frame type
    senders: tuple[str, ...] = ()  # agent ids or station types (STATION_SELECTORS)
    receivers: tuple[str, ...] = ()
    direction: Literal["any", "to_itc", "from_itc"] = "any"
    region: Region | None = None
    region_of: Literal["either", "sender", "receiver"] = "either"

    def __post_init__(self) -> None:
        super().__post_init__()
        unknown = sorted(set(self.frame_types) - set(FRAME_TYPES))
        if unknown:
            raise ValueError(f"frame_types: {unknown[0]!r} is not a frame type; choose from "
                             f"{', '.join(FRAME_TYPES)}")


class NodeFault(_Fault, frozen=True, kw_only=True):
    """A fault of agents: those whose id or station type is in `agents`, and of them a
    `share` (chosen by a keyed hash of the id: the same agents in every process)."""

    agents: tuple[str, ...] = ("vehicle",)
    share: Probability = 1.0


# -- the channel ------------------------------------------------------------------------

class IidLoss(ChannelFault, frozen=True, kw_only=True, tag="iid_loss"):
    """Each targeted copy is lost with probability `loss`, independently."""

    loss: Probability


class GilbertElliott(ChannelFault, frozen=True, kw_only=True, tag="gilbert_elliott"):
    """Burst loss: a two-state (good, bad) Markov chain in simulated time, per link (a
    sender-receiver pair) or per receiver; a copy sent in the bad state is lost. Set by
    its long-run share of bad time and the mean length of a burst (bad sojourn)."""

    mean_loss: Annotated[float, msgspec.Meta(gt=0.0, lt=1.0)]
    mean_burst_s: Positive
    per: Literal["link", "receiver"] = "link"


class Obstacle(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A building: the line of sight through it is attenuated per wall crossed and per
    metre inside (Veins' SimpleObstacleShadowing: 9 dB and 0.4 dB/m)."""

    polygon_m: Polygon
    db_per_wall: NonNegative = 9.0
    db_per_m: NonNegative = 0.4


class DistancePdr(ChannelFault, frozen=True, kw_only=True, tag="distance_pdr"):
    """Packet delivery ratio falling with distance: 1 / (1 + exp((d - midpoint_m) /
    width_m)), 0.5 at the midpoint. Obstacles add attenuation A dB, taken as a longer
    free-space distance d * 10^(A / 20). A model, not a measurement (docs/faults.md)."""

    midpoint_m: Positive = 500.0
    width_m: Positive = 50.0
    obstacles: tuple[Obstacle, ...] = ()


class ChannelLoad(ChannelFault, frozen=True, kw_only=True, tag="channel_load"):
    """Loss and delay rising with the channel busy ratio at the receiver: the airtime of
    the frames its neighbours within `sense_range_m` sent in the last `window_ms`, over
    the window. Each copy is lost with probability min(1, loss_per_busy * busy) and
    delayed by delay_ms_per_busy * busy / (1 - busy) (MAC contention)."""

    frame_bytes: PositiveInt = 350
    bitrate_mbps: Positive = 6.0
    window_ms: Positive = 100.0
    sense_range_m: Positive = 300.0
    loss_per_busy: NonNegative = 1.0
    delay_ms_per_busy: NonNegative = 5.0


class Latency(ChannelFault, frozen=True, kw_only=True, tag="latency"):
    """The targeted copies' latency drawn from a distribution (it replaces the channel's
    latency and jitter): constant (latency_ms), uniform (low_ms, high_ms), normal
    (mean_ms, sd_ms; cut at 0), gamma (shape, scale_ms) or pareto (shape, scale_ms:
    Lomax, scale_ms * ((1 - u)^(-1 / shape) - 1))."""

    distribution: Literal["constant", "uniform", "normal", "gamma", "pareto"] = "constant"
    latency_ms: NonNegative = 0.0
    low_ms: NonNegative = 0.0
    high_ms: NonNegative = 0.0
    mean_ms: NonNegative = 0.0
    sd_ms: NonNegative = 0.0
    shape: Positive = 1.0
    scale_ms: NonNegative = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.distribution == "uniform" and self.high_ms < self.low_ms:
            raise ValueError(f"high_ms ({self.high_ms}) must be >= low_ms ({self.low_ms})")


class Duplicate(ChannelFault, frozen=True, kw_only=True, tag="duplicate"):
    """A targeted copy is delivered a second time, delay_ms after the first, with
    probability `probability`."""

    probability: Probability
    delay_ms: NonNegative = 1.0


class Reorder(ChannelFault, frozen=True, kw_only=True, tag="reorder"):
    """A targeted copy is held back delay_ms with probability `probability`, so that
    later frames overtake it."""

    probability: Probability
    delay_ms: Positive = 50.0


class Corrupt(ChannelFault, frozen=True, kw_only=True, tag="corrupt"):
    """A targeted copy reaches its receiver damaged with probability `probability`: its
    bytes no longer decode, and the receiver's host rejects and counts it."""

    probability: Probability


# -- the nodes --------------------------------------------------------------------------

class RadioOff(NodeFault, frozen=True, kw_only=True, tag="radio_off"):
    """The targeted agents' radios are off: they send and receive nothing (an on-board
    unit failing)."""


class RsuOutage(NodeFault, frozen=True, kw_only=True, tag="rsu_outage"):
    """The road-side unit is out: silent (nothing sent or received) and not running. With
    `restart` it comes back with its state lost (a new agent); otherwise it resumes."""

    agents: tuple[str, ...] = ("rsu",)
    restart: bool = False


class Gnss(NodeFault, frozen=True, kw_only=True, tag="gnss"):
    """The targeted agents' own position fix is off: a bias (a fixed offset of bias_m in a
    direction drawn per agent) plus noise (normal, sd noise_m per axis and step). Their
    beacons lie without malice; the air still knows where they are."""

    noise_m: NonNegative = 0.0
    bias_m: NonNegative = 0.0


class ClockOffset(NodeFault, frozen=True, kw_only=True, tag="clock_offset"):
    """The targeted agents' clocks are offset_ms ahead (negative: behind): every time
    they see and stamp is off by that much; the air goes by the true time."""

    offset_ms: float


AnyFault = Union[  # noqa: UP007
    IidLoss, GilbertElliott, DistancePdr, ChannelLoad, Latency, Duplicate, Reorder, Corrupt,
    RadioOff, RsuOutage, Gnss, ClockOffset]
FAULT_KINDS: dict[str, type[_Fault]] = {
    str(cls.__struct_config__.tag): cls for cls in (
        IidLoss, GilbertElliott, DistancePdr, ChannelLoad, Latency, Duplicate, Reorder,
        Corrupt, RadioOff, RsuOutage, Gnss, ClockOffset)}


def fault_names(faults: tuple[AnyFault, ...]) -> tuple[str, ...]:
    """Each fault's name: its own, or "<kind>#<index>"; unique."""
    names = tuple(f.name or f"{f.kind}#{i}" for i, f in enumerate(faults))
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise ValueError(f"faults: two faults are named {name!r}; names must differ")
        seen.add(name)
    return names


def describe_kinds() -> dict[str, dict[str, object]]:
    """Every kind with its parameters and their defaults (for `vtl config --faults`)."""
    out: dict[str, dict[str, object]] = {}
    for kind, cls in FAULT_KINDS.items():
        fields = {}
        for field in msgspec.structs.fields(cls):
            default = field.default
            if default is msgspec.NODEFAULT:
                fields[field.name] = "(required)"
            else:
                fields[field.name] = msgspec.to_builtins(default)
        out[kind] = {"about": " ".join((cls.__doc__ or "").split()), "parameters": fields}
    return out
