"""Recompute a run's metrics, and its EVs' trips, from its MCAP file alone."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import msgspec

from logs.arrivals import ArrivalGroup, arrival_groups
from logs.ev_trips import EvTrip, EvTrips
from logs.metrics import Metrics, with_config
from logs.reader import LogError, RunLog, iter_records
from logs.safety import Safety


def _fed(path: Path, sink: Callable[[str, msgspec.Struct, int], None]) -> RunLog:
    """Every record of the log, in order, into `sink`; what else the log said."""
    log = RunLog(path)
    for topic, record, t_ns in iter_records(path, log):
        sink(topic, record, t_ns)
    return log


def _not_a_run_log(path: Path) -> LogError:
    return LogError(f"{path} holds no /run/setup record: not a vtl run log")


def metrics_from_log(path: Path) -> tuple[dict, RunLog]:
    """The summary recomputed from the log's records, and what else the log said."""
    metrics = Metrics()
    log = _fed(path, metrics)
    if metrics.setup is None:
        raise _not_a_run_log(path)
    summary = metrics.summary()
    return (with_config(summary, log.config) if "config" in log.metadata else summary), log


def ev_trips_from_log(path: Path) -> tuple[list[EvTrip], RunLog]:
    """Each EV's trip (logs.ev_trips), from the log's records."""
    trips = EvTrips()
    log = _fed(path, trips)
    if trips.zone_radius_m is None:
        raise _not_a_run_log(path)
    return trips.trips(), log


def arrivals_from_log(path: Path, t0_s: float = 0.0,
                      t1_s: float = float("inf")) -> tuple[list[ArrivalGroup], RunLog]:
    """How closely the vehicles kept their reservations (logs.arrivals), crossings in
    [t0_s, t1_s)."""
    safety = Safety()
    log = _fed(path, safety)
    if safety.jmap is None:
        raise _not_a_run_log(path)
    return arrival_groups(safety, t0_s, t1_s), log
