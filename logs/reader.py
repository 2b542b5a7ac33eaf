"""Read a run's MCAP file back: records by topic, metadata, the stored summary.

Reads sequentially, so a file whose writer was killed (no summary section, a
cut-off last chunk) still yields every complete record before the cut.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC

from logs.records import LOG_FORMAT, RUN_ENDED, TOPICS, Progress


class LogError(Exception):
    """The file is missing or not a vtl run log."""


@dataclass
class RunLog:
    path: Path
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    summary: dict | None = None
    truncated: bool = False  # the file ended before its footer (the writer died)
    ended: bool = False  # the run's normal end was read (not interrupted, aborted or cut off)
    attachments: dict[str, bytes] = field(default_factory=dict)  # name -> the file

    @property
    def config(self) -> dict:
        return json.loads(self.metadata.get("config", {}).get("json", "{}"))

    @property
    def format(self) -> int:
        """Its log format (records.LOG_FORMAT); 1 for logs made before it was recorded."""
        return int(self.metadata.get("log", {}).get("format", "1"))



def iter_records(path: Path, log: RunLog | None = None,
                 only: set[str] | None = None) -> Iterator[tuple[str, msgspec.Struct, int]]:
    """(topic, record, log_time_ns) in file order (the order they were written); with
    `only`, of those topics alone (the others are not even decoded)."""
    log = log if log is not None else RunLog(path)
    decoders = {topic: msgspec.json.Decoder(t) for topic, t in TOPICS.items()
                if only is None or topic in only or topic == "/run/progress"}
    topics: dict[int, str] = {}
    if path.is_dir():
        inside = sorted(path.glob("run.mcap")) or sorted(path.glob("*/run.mcap"))
        hint = f", e.g. {inside[0]}" if inside else ""
        raise LogError(f"{path} is a directory: give a run's MCAP file{hint}")
    if not path.is_file():
        raise LogError(f"log file not found: {path}")
    with path.open("rb") as stream:
        yield from _records(StreamReader(stream), path, log, decoders, topics)


def _records(reader: StreamReader, path: Path, log: RunLog,
             decoders: dict[str, msgspec.json.Decoder], topics: dict[int, str],
             ) -> Iterator[tuple[str, msgspec.Struct, int]]:
    seen_end = False
    try:
        for record in reader.records:
            if isinstance(record, Channel):
                topics[record.id] = record.topic
            elif isinstance(record, Metadata):
                log.metadata[record.name] = dict(record.metadata)
                if record.name == "log" and log.format > LOG_FORMAT:
                    raise LogError(f"{path} is a log of format {log.format}, newer than this "
                                   f"vtl reads (up to {LOG_FORMAT}): update vtl to read it")
            elif isinstance(record, Attachment):
                log.attachments[record.name] = bytes(record.data)
            elif isinstance(record, Message):
                topic = topics.get(record.channel_id, "")
                if topic == "/run/summary":
                    log.summary = json.loads(record.data)
                    log.ended = log.ended or seen_end  # written after the run's end
                elif topic in decoders:
                    decoded = decoders[topic].decode(record.data)
                    # The run's end, then its summary (older logs of aborted runs have the
                    # end marker, never a summary).
                    if isinstance(decoded, Progress) and decoded.segment == RUN_ENDED:
                        seen_end = True
                    yield topic, decoded, record.log_time
    except (McapError, EOFError, ValueError, struct.error) as exc:
        # struct.error: fewer bytes left than a header needs (the file is cut off in it).
        if not topics and ("magic" in str(exc).lower() or not _mcap_start(path)):
            raise LogError(f"{path} is not an MCAP file") from None
        log.truncated = True


def _mcap_start(path: Path) -> bool:
    """The file begins as an MCAP file does, as far as it goes (empty: a writer killed
    before its first byte)."""
    with path.open("rb") as stream:
        head = stream.read(len(MCAP0_MAGIC))
    return MCAP0_MAGIC.startswith(head)


def read_log(path: Path) -> tuple[RunLog, list[tuple[str, msgspec.Struct, int]]]:
    log = RunLog(path)
    records = list(iter_records(path, log))
    return log, records
