"""Recompute a run's metrics, and its EVs' trips, from its MCAP file alone."""

from __future__ import annotations

from pathlib import Path

from logs.ev_trips import EvTrip, EvTrips
from logs.metrics import Metrics
from logs.reader import LogError, RunLog, iter_records


def metrics_from_log(path: Path) -> tuple[dict, RunLog]:
    """The summary recomputed from the log's records, and what else the log said."""
    log = RunLog(path)
    metrics = Metrics()
    for topic, record, t_ns in iter_records(path, log):
        metrics(topic, record, t_ns)
    if metrics.setup is None:
        raise LogError(f"{path} holds no /run/setup record: not a vtl run log")
    return metrics.summary(), log


def ev_trips_from_log(path: Path) -> tuple[list[EvTrip], RunLog]:
    """Each EV's trip (logs.ev_trips), from the log's records."""
    log = RunLog(path)
    trips = EvTrips()
    for topic, record, t_ns in iter_records(path, log):
        trips(topic, record, t_ns)
    if trips.zone_radius_m is None:
        raise LogError(f"{path} holds no /run/setup record: not a vtl run log")
    return trips.trips(), log
