"""The MCAP recorder: one file per run, JSON-schema channels, sim time as log_time.

Records are written as they happen; chunks are small so that a run that is
killed leaves a file whose complete chunks still read back. Everything that is
recorded can also be passed to other sinks (the live metrics), so the summary
of a run and the summary recomputed from its log come from the same records.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import IO

import msgspec
from mcap.writer import CompressionType, Writer

from logs.records import TOPICS

Sink = Callable[[str, msgspec.Struct, int], None]  # (topic, record, log_time_ns)

_CHUNK_BYTES = 256 * 1024  # small chunks: little is lost if the process is killed
_PROFILE = "vtl"


class Recorder:
    def __init__(self, output: Path | IO[bytes], sinks: tuple[Sink, ...] = ()) -> None:
        self._file: IO[bytes] | None = None
        if isinstance(output, Path):
            output.parent.mkdir(parents=True, exist_ok=True)
            self._file = output.open("wb")
            stream: IO[bytes] = self._file
        else:
            stream = output
        self._writer = Writer(
            stream, chunk_size=_CHUNK_BYTES, compression=CompressionType.ZSTD
        )
        self._writer.start(profile=_PROFILE, library="vtl")
        self._channels: dict[str, int] = {}
        self._encoder = msgspec.json.Encoder()
        self._sinks = sinks
        self._finished = False
        for topic, record_type in TOPICS.items():
            schema = json.dumps(msgspec.json.schema(record_type)).encode()
            schema_id = self._writer.register_schema(
                name=record_type.__name__, encoding="jsonschema", data=schema
            )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_id
            )
        self._channels["/run/summary"] = self._writer.register_channel(
            topic="/run/summary",
            message_encoding="json",
            schema_id=self._writer.register_schema(
                name="Summary", encoding="jsonschema", data=b'{"type": "object"}'
            ),
        )

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name=name, data=data)

    def attach(self, name: str, data: bytes, media_type: str, t_ns: int = 0) -> None:
        """A file kept inside the log (the SUMO network and routes a run ran on)."""
        self._writer.add_attachment(create_time=t_ns, log_time=t_ns, name=name,
                                    media_type=media_type, data=data)

    def write(
        self, topic: str, record: msgspec.Struct, t_ns: int, encoded: bytes | None = None
    ) -> None:
        """Record one message; `encoded` is the record's JSON when the caller already has it."""
        self._writer.add_message(
            channel_id=self._channels[topic],
            log_time=t_ns,
            publish_time=t_ns,
            data=self._encoder.encode(record) if encoded is None else encoded,
        )
        for sink in self._sinks:
            sink(topic, record, t_ns)

    def write_summary(self, summary: dict, t_ns: int) -> None:
        self._writer.add_message(
            channel_id=self._channels["/run/summary"],
            log_time=t_ns,
            publish_time=t_ns,
            data=json.dumps(summary).encode(),
        )

    def finish(self) -> None:
        """Write the summary section and close; safe to call twice."""
        if self._finished:
            return
        self._finished = True
        self._writer.finish()
        if self._file is not None:
            self._file.close()
