"""Where each radio station of a run is at a step, from its records.

A vehicle is where the step's ground truth puts it (SUMO's position: the centre of its
front bumper). A station that never departed is a road-side unit, and the run places its
one road-side unit, the ITC, at the junction's centre (sim.pipeline.run), so that is where
it is drawn and measured from.
"""

from __future__ import annotations

from logs.records import Departed, GroundTruth

XY = tuple[float, float]


def truth_positions(record: GroundTruth) -> dict[str, XY]:
    """Each vehicle's (x, y) in network coordinates, m."""
    return dict(zip(record.ids, zip(record.x_m, record.y_m, strict=True), strict=True))


class Stations:
    """Tells vehicles from road-side units; fed /sim/departed."""

    def __init__(self, rsu_xy: XY = (0.0, 0.0)) -> None:
        self.rsu_xy = rsu_xy
        self._vehicles: set[str] = set()

    def on_departed(self, record: Departed) -> None:
        self._vehicles.update(s.vehicle_id for s in record.vehicles)

    def is_vehicle(self, station_id: str) -> bool:
        return station_id in self._vehicles

    def position(self, station_id: str, positions: dict[str, XY]) -> XY | None:
        """Where the station is, given the vehicles' positions of the step; None for a
        vehicle that is not in the network."""
        xy = positions.get(station_id)
        if xy is not None:
            return xy
        return None if station_id in self._vehicles else self.rsu_xy
