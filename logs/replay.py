"""Recompute a run's metrics, and its EVs' trips, from its MCAP file alone; write it
again with every topic JSON."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import msgspec

from logs.arrivals import ArrivalGroup, arrival_groups
from logs.ev_trips import EvTrip, EvTrips
from logs.metrics import Metrics, with_config
from logs.reader import LogError, RunLog, iter_records
from logs.recorder import Recorder
from logs.records import JSON_LOG_FORMAT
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
    if "config" not in log.metadata:
        return summary, log
    return with_config(summary, log.config, log.metadata.get("versions")), log


def ev_trips_from_log(path: Path) -> tuple[list[EvTrip], RunLog]:
    """Each EV's trip (logs.ev_trips), from the log's records."""
    trips = EvTrips()
    log = _fed(path, trips)
    if trips.zone_radius_m is None:
        raise _not_a_run_log(path)
    return trips.trips(), log


def unpack_log(path: Path, out: Path) -> RunLog:
    """The log again with every topic JSON, as a run with `record.packed = false` writes
    it (each message readable on its own by any MCAP tool, Foxglove's raw messages too;
    of format 2, which a vtl of before packing reads): the same records in the same
    order, metadata, attachments and summary."""
    if out.resolve() == path.resolve():
        raise LogError(f"{out} is the log itself: give another file")
    log = RunLog(path)
    copied = False  # the metadata and attachments handed on (a log has them first)
    recorder = Recorder(out, packed=False)
    t_ns = 0
    try:
        for topic, record, t_ns in iter_records(path, log):
            if not copied:
                copied = True
                for name, data in log.metadata.items():
                    if name == "log":  # all JSON now: as a log of before packing
                        data = {**data, "format": str(min(log.format, JSON_LOG_FORMAT))}
                    recorder.metadata(name, data)
                for name, content in log.attachments.items():
                    recorder.attach(name, content, _media_type(name))
            recorder.write(topic, record, t_ns)
        if log.summary is not None:
            recorder.write_summary(log.summary, t_ns)
    finally:
        recorder.finish()
    return log


def _media_type(name: str) -> str:
    return "application/xml" if name.endswith(".xml") else "application/octet-stream"


def arrivals_from_log(path: Path, t0_s: float = 0.0,
                      t1_s: float = float("inf")) -> tuple[list[ArrivalGroup], RunLog]:
    """How closely the vehicles kept their reservations (logs.arrivals), crossings in
    [t0_s, t1_s)."""
    safety = Safety()
    log = _fed(path, safety)
    if safety.jmap is None:
        raise _not_a_run_log(path)
    return arrival_groups(safety, t0_s, t1_s), log
