"""A user's routes file, read for what a run needs of it: how long it lasts, how much.

With `--routes` the run plays the user's demand, not a built-in profile: its length is
the file's last departure (or `end_s`), and it is one segment whose volume is the
file's own (the pcu departing in it, per inbound lane and hour). Vehicles, trips and
flows are counted; a flow's vehicles from its `number`, `vehsPerHour`, `period` or
`probability` over [begin, end), the same rules SUMO applies.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from sim.profiles import Segment, VolumeProfile

ROUTES_PROFILE = "routes"  # the profile name of a run on a user's routes file


class RoutesError(ValueError):
    """The routes file cannot be read; the message says which and why."""


@dataclass(frozen=True)
class Departures:
    """What a routes file says of its demand: (departure time, vehicle type) of each
    vehicle, flows expanded to their expected count."""

    times_s: list[float]
    types: list[str]


def _number(element: ET.Element, name: str) -> float | None:
    text = element.get(name)
    try:
        return float(text) if text is not None else None
    except ValueError:
        return None  # "triggered", "now", ...: not a time this run can place


def read_departures(path: Path, step_s: float) -> Departures:
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise RoutesError(f"routes file {path} cannot be read: {exc}") from None
    times: list[float] = []
    types: list[str] = []
    for element in root.iter():
        vtype = element.get("type", "DEFAULT_VEHTYPE")
        if element.tag in ("vehicle", "trip"):
            depart = _number(element, "depart")
            if depart is not None:
                times.append(depart)
                types.append(vtype)
        elif element.tag == "flow":
            begin, end = _number(element, "begin") or 0.0, _number(element, "end")
            if end is None:
                continue
            count = _flow_count(element, begin, end, step_s)
            for i in range(count):
                times.append(begin + (end - begin) * i / max(count, 1))
                types.append(vtype)
    return Departures(times, types)


def _flow_count(flow: ET.Element, begin_s: float, end_s: float, step_s: float) -> int:
    span_s = max(end_s - begin_s, 0.0)
    if (number := _number(flow, "number")) is not None:
        return int(number)
    if (per_hour := _number(flow, "vehsPerHour")) is not None:
        return math.floor(span_s * per_hour / 3600.0)
    if (period := _number(flow, "period")) is not None and period > 0:
        return math.floor(span_s / period)
    if (probability := _number(flow, "probability")) is not None:
        return round(span_s / step_s * probability)
    return 0


def routes_profile(path: Path, inbound_lanes: int, step_s: float, end_s: float,
                   pcu_by_type: dict[str, float]) -> VolumeProfile:
    """One segment from 0 to end_s (0: the file's last departure, to the next step), its
    volume the pcu departing in it per inbound lane and hour."""
    departures = read_departures(path, step_s)
    if end_s <= 0:
        if not departures.times_s:
            raise RoutesError(f"routes file {path} holds no vehicle with a departure time: "
                              "give the run's length with --end SECONDS")
        end_s = math.ceil(max(departures.times_s) / step_s + 1) * step_s
    pcu = sum(pcu_by_type.get(vtype, 1.0)
              for t, vtype in zip(departures.times_s, departures.types, strict=True)
              if t < end_s)
    volume = pcu / max(inbound_lanes, 1) / (end_s / 3600.0)
    return VolumeProfile(name=ROUTES_PROFILE,
                         segments=(Segment(duration_s=round(end_s, 9), pcu_per_lane_h=volume),))
