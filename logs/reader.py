"""Read a run's MCAP file back: records by topic, metadata, the stored summary.

Reads sequentially, so a file whose writer was killed (no summary section, a
cut-off last chunk) still yields every complete record before the cut. A channel says
how its messages are encoded: JSON (every topic of a log of format 1 or 2, the small
topics of format 3, all of them with `record.packed` off) or packed msgpack
(logs.packing: the bulky topics of format 3, unpacked in file order).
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

from logs.packing import NEEDS, PACKED, PACKED_ENCODING, PackError, Packing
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

    @property
    def as_it_is(self) -> dict[str, int]:
        """Per packed topic, how many of its records the recorder wrote as they are, not
        packed (its `packing` metadata, written as the log is finished; why the first was:
        under "<topic> why"); empty for a log that was not packed or not finished."""
        meta = self.metadata.get("packing", {})
        return {topic: int(meta[topic]) for topic in PACKED if topic in meta}



def iter_records(path: Path, log: RunLog | None = None,
                 only: set[str] | None = None) -> Iterator[tuple[str, msgspec.Struct, int]]:
    """(topic, record, log_time_ns) in file order (the order they were written); with
    `only`, of those topics alone (the others are not even decoded, but for the packed
    ones that those need unpacked before them)."""
    log = log if log is not None else RunLog(path)
    wanted = set(TOPICS) if only is None else {*only, "/run/progress"}
    if path.is_dir():
        inside = sorted(path.glob("run.mcap")) or sorted(path.glob("*/run.mcap"))
        hint = f", e.g. {inside[0]}" if inside else ""
        raise LogError(f"{path} is a directory: give a run's MCAP file{hint}")
    if not path.is_file():
        raise LogError(f"log file not found: {path}")
    with path.open("rb") as stream:
        yield from _Decoding(path, log, wanted).records(StreamReader(stream))


class _Decoding:
    """The decoders of one pass over a log, by channel."""

    def __init__(self, path: Path, log: RunLog, wanted: set[str]) -> None:
        self.path = path
        self.log = log
        self.wanted = wanted
        self.json = {topic: msgspec.json.Decoder(t) for topic, t in TOPICS.items()}
        self.packing = Packing()
        self.topics: dict[int, str] = {}
        self.packed: set[int] = set()  # channels of packed messages
        # Packed topics unpacked whether wanted or not: what a wanted one needs.
        self.unpacked = wanted | {n for t in wanted & set(PACKED) for n in NEEDS[t]}

    def channel(self, record: Channel) -> None:
        self.topics[record.id] = record.topic
        if record.message_encoding == PACKED_ENCODING:
            if record.topic not in PACKED:
                raise LogError(f"{self.path}: channel {record.topic} is packed, which this "
                               "vtl does not know for that topic: update vtl to read it")
            self.packed.add(record.id)
        elif record.message_encoding != "json":
            raise LogError(f"{self.path}: channel {record.topic} is encoded as "
                           f"{record.message_encoding!r}, which this vtl does not read")

    def decode(self, record: Message) -> tuple[str, msgspec.Struct] | None:
        topic = self.topics.get(record.channel_id, "")
        if record.channel_id in self.packed:
            if topic not in self.unpacked:
                return None
            try:
                decoded = self.packing.unpack(topic, record.data, record.log_time)
            except PackError as exc:
                raise LogError(f"{self.path}: {exc}") from None
            return (topic, decoded) if topic in self.wanted else None
        if topic not in self.wanted:
            return None
        return topic, self.json[topic].decode(record.data)

    def records(self, reader: StreamReader) -> Iterator[tuple[str, msgspec.Struct, int]]:
        log, path = self.log, self.path
        seen_end = False
        try:
            for record in reader.records:
                if isinstance(record, Channel):
                    self.channel(record)
                elif isinstance(record, Metadata):
                    log.metadata[record.name] = dict(record.metadata)
                    if record.name == "log" and log.format > LOG_FORMAT:
                        raise LogError(f"{path} is a log of format {log.format}, newer than "
                                       f"this vtl reads (up to {LOG_FORMAT}): update vtl to "
                                       "read it")
                elif isinstance(record, Attachment):
                    log.attachments[record.name] = bytes(record.data)
                elif isinstance(record, Message):
                    if self.topics.get(record.channel_id) == "/run/summary":
                        log.summary = json.loads(record.data)
                        log.ended = log.ended or seen_end  # written after the run's end
                        continue
                    decoded = self.decode(record)
                    if decoded is None:
                        continue
                    # The run's end, then its summary (older logs of aborted runs have the
                    # end marker, never a summary).
                    if isinstance(decoded[1], Progress) and decoded[1].segment == RUN_ENDED:
                        seen_end = True
                    yield decoded[0], decoded[1], record.log_time
        except (McapError, EOFError, ValueError, struct.error) as exc:
            if isinstance(exc, LogError):
                raise
            # struct.error: fewer bytes left than a header needs (the file is cut off in it).
            if not self.topics and ("magic" in str(exc).lower() or not _mcap_start(path)):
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
