"""Each EV's trip through the junction, from a run's records: where it lost its time.

The summary gives the EVs' mean wait and time loss; this says, EV by EV, when it came
(and how long it had waited to enter the network: SUMO's depart delay), on which
approach lane, when it crossed the stop line, how often and how long it halted, its
slowest speed on the approach (a crawl just above the halt speed is no halt and no wait,
yet it is as slow: at 0.19 m/s an EV waits 0 s), and where its time loss (SUMO's,
docs/metrics.md) was lost:

- beyond_zone: on the approach, farther from the stop line than the control zone;
- zone: on the approach, within the zone (where the ITC plans it);
- junction: on the junction's internal lanes;
- elsewhere: off the approach before it (a user's network) or after the junction.

Like the metrics, it is computed from the recorded records alone (`vtl replay evs`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import msgspec

from comms.units import NS_PER_S
from logs import records as r
from logs.metrics import HALT_SPEED_MPS

PLACES = ("beyond_zone", "zone", "junction", "elsewhere")


@dataclass
class EvTrip:
    vehicle_id: str
    departed_s: float | None  # when it entered the network (None: it never did)
    # How long after its departure time it entered (None: older log); for one that never
    # entered, how long it had waited when the run ended.
    depart_delay_s: float | None = None
    lane_id: str = ""  # the approach lane it was first seen on ("" if never on one)
    crossed_s: float | None = None  # when it crossed the stop line
    wait_s: float = 0.0  # time at < 0.1 m/s, as the summary counts it
    halts: int = 0  # separate halts (a wait that ends when it moves again)
    slowest_mps: float | None = None  # its lowest speed on its approach (None: never on one)
    time_loss_s: float | None = None  # None: the log has no time loss (older logs)
    loss_by_place_s: dict[str, float] = field(default_factory=lambda: dict.fromkeys(PLACES, 0.0))
    _halted: bool = False
    _on_approach: bool = False


class EvTrips:
    """A sink for recorded records, like logs.metrics.Metrics; `trips()` gives the EVs."""

    def __init__(self) -> None:
        self.zone_radius_m: float | None = None
        self._trips: dict[str, EvTrip] = {}
        self._step_s = 0.0

    def __call__(self, topic: str, record: msgspec.Struct, t_ns: int) -> None:
        if isinstance(record, r.RunSetup):
            self.zone_radius_m = record.zone_radius_m
            self._step_s = record.step_ns / NS_PER_S
        elif isinstance(record, r.Departed):
            delays = r.depart_delays(record, t_ns)
            for i, spawn in enumerate(record.vehicles):
                if spawn.station_type == "ev":
                    self._trips[spawn.vehicle_id] = EvTrip(  # inserted at its step's start
                        spawn.vehicle_id, t_ns / NS_PER_S - self._step_s,
                        depart_delay_s=delays[i] if delays else None)
        elif isinstance(record, r.NotEntered):
            for vid, station, waited_s in zip(record.ids, record.station_type, record.waited_s,
                                              strict=True):
                if station == "ev":  # the worst case of all: held out of the network
                    self._trips[vid] = EvTrip(vid, None, depart_delay_s=waited_s)
        elif isinstance(record, r.GroundTruth) and self._trips:
            self._on_truth(record, t_ns)

    def _on_truth(self, rec: r.GroundTruth, t_ns: int) -> None:
        zone = self.zone_radius_m if self.zone_radius_m is not None else float("inf")
        losses = rec.time_loss_s if len(rec.time_loss_s) == len(rec.ids) else None
        for i, vid in enumerate(rec.ids):
            trip = self._trips.get(vid)
            if trip is None:
                continue
            dist, lane = rec.dist_to_stop_m[i], rec.lane_id[i]
            if dist >= 0:
                trip._on_approach = True
                trip.lane_id = trip.lane_id or lane
                if trip.crossed_s is None:
                    speed = rec.speed_mps[i]
                    trip.slowest_mps = (speed if trip.slowest_mps is None
                                        else min(trip.slowest_mps, speed))
                place = "beyond_zone" if dist > zone else "zone"
            else:
                if trip._on_approach and trip.crossed_s is None:
                    trip.crossed_s = t_ns / NS_PER_S
                place = "junction" if lane.startswith(":") else "elsewhere"
            halted = rec.speed_mps[i] < HALT_SPEED_MPS
            if halted:
                trip.wait_s += self._step_s
                trip.halts += not trip._halted
            trip._halted = halted
            if losses is not None:
                before = trip.time_loss_s or 0.0
                trip.loss_by_place_s[place] += losses[i] - before
                trip.time_loss_s = losses[i]

    def trips(self) -> list[EvTrip]:
        """The EVs in order of departure."""
        return sorted(self._trips.values(), key=lambda t: (
            t.departed_s is None, t.departed_s or 0.0, t.vehicle_id))


def trip_dict(trip: EvTrip) -> dict[str, object]:
    """One trip as JSON can take it (the place split is None without time loss)."""
    known = trip.time_loss_s is not None
    split = {p: round(s, 3) for p, s in trip.loss_by_place_s.items()}
    return {"vehicle_id": trip.vehicle_id, "departed_s": trip.departed_s,
            "depart_delay_s": trip.depart_delay_s,
            "lane_id": trip.lane_id, "crossed_s": trip.crossed_s,
            "wait_s": round(trip.wait_s, 3), "halts": trip.halts,
            "slowest_mps": trip.slowest_mps,
            "time_loss_s": trip.time_loss_s, "time_loss_by_place_s": split if known else None}
