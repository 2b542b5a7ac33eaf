"""The MCAP recorder: one file per run, a channel per topic, sim time as log_time.

Records are written as they happen; chunks are small so that a run that is killed
leaves a file whose complete chunks still read back. Everything that is recorded is
also passed to other sinks (the live metrics), so the summary of a run and the summary
recomputed from its log come from the same records.

The bulky topics are packed (logs.packing: msgpack, exact; `packed=False` writes them as
JSON like the rest). With `background=True` the file is written by a process of its own
(`python -m logs.recorder`, fed through a pipe): the caller only encodes each record
(msgpack) and hands it over, the packing, the MCAP writer and zstd run beside it. That
process finishes the file whenever its pipe closes, also when the caller dies.
"""

from __future__ import annotations

import contextlib
import json
import signal
import struct
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import msgspec
from mcap.writer import CompressionType, Writer

from logs.copy_block import CopyBlock
from logs.packing import PACKED, PACKED_ENCODING, Packing, packed_schema
from logs.records import TOPICS

Sink = Callable[[str, msgspec.Struct, int], None]  # (topic, record, log_time_ns)

_CHUNK_BYTES = 256 * 1024  # small chunks: little is lost if the process is killed
_PROFILE = "vtl"
_SUMMARY = "/run/summary"
PACKING_METADATA = "packing"  # per packed topic, its records written as they are
_TOPICS = list(TOPICS)  # a topic's number on the pipe

# The pipe to a background writer: frames of (what, topic number, t_ns, length), then
# `length` bytes.
_FRAME = struct.Struct("<BHqI")
_JSON, _RECORD, _METADATA, _ATTACHMENT, _SUMMARY_JSON, _BLOCK = range(6)
_BLOCKS = msgspec.msgpack.Decoder(CopyBlock)  # a step's copies as a block (logs.copy_block)
_FLUSH_BYTES = 1 << 16  # hand over at least this much at once (one write per step or so)
_PIPE_BYTES = 1 << 20  # the pipe's buffer (Linux), so the caller seldom waits
_CLOSE_S = 120.0  # how long the writer may take to finish the file once its pipe closes


class _Log:
    """The file itself: the MCAP writer, its channels and the packing of its records."""

    def __init__(self, stream: IO[bytes], packed: bool) -> None:
        self._writer = Writer(stream, chunk_size=_CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._writer.start(profile=_PROFILE, library="vtl")
        self._channels: dict[str, int] = {}
        self._json = msgspec.json.Encoder()
        self.packing = Packing() if packed else None
        for topic, record_type in TOPICS.items():
            if self.packing is not None and topic in PACKED:
                name, encoding = f"vtl.packed.{record_type.__name__}", PACKED_ENCODING
                schema = packed_schema(topic)
            else:
                name, encoding = record_type.__name__, "json"
                schema = msgspec.json.schema(record_type)
            schema_id = self._writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=encoding, schema_id=schema_id)
        self._channels[_SUMMARY] = self._writer.register_channel(
            topic=_SUMMARY, message_encoding="json",
            schema_id=self._writer.register_schema(
                name="Summary", encoding="jsonschema", data=b'{"type": "object"}'))

    def is_packed(self, topic: str) -> bool:
        return self.packing is not None and topic in PACKED

    def message(self, topic: str, data: bytes, t_ns: int) -> None:
        self._writer.add_message(channel_id=self._channels[topic], log_time=t_ns,
                                 publish_time=t_ns, data=data)

    def record(self, topic: str, record: msgspec.Struct, t_ns: int) -> None:
        if self.packing is not None and topic in PACKED:
            data = self.packing.pack(topic, record, t_ns)
        else:
            data = self._json.encode(record)
        self.message(topic, data, t_ns)

    def block(self, topic: str, block: CopyBlock, t_ns: int) -> None:
        assert self.packing is not None and topic in PACKED
        self.message(topic, self.packing.pack_block(topic, block, t_ns), t_ns)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name=name, data=data)

    def attach(self, name: str, data: bytes, media_type: str, t_ns: int) -> None:
        self._writer.add_attachment(create_time=t_ns, log_time=t_ns, name=name,
                                    media_type=media_type, data=data)

    def finish(self) -> None:
        if self.packing is not None:  # what was not packed, and why (never unsaid)
            self.metadata(PACKING_METADATA, self.packing.as_it_is_metadata())
        self._writer.finish()


class Recorder:
    def __init__(self, output: Path | IO[bytes], sinks: tuple[Sink, ...] = (),
                 packed: bool = True, background: bool = False) -> None:
        """packed: the bulky topics packed (logs.packing), else every topic JSON.
        background: a file (`output` a path) written by a process of its own."""
        self._file: IO[bytes] | None = None
        self._sinks = sinks
        self._finished = False
        self._json = msgspec.json.Encoder()
        self._msgpack = msgspec.msgpack.Encoder()
        self._log: _Log | None = None
        self._pipe: _Pipe | None = None
        self._packed = packed
        if isinstance(output, Path):
            output.parent.mkdir(parents=True, exist_ok=True)
            if background:
                self._pipe = _Pipe(output, packed)
                return
            self._file = output.open("wb")
            stream: IO[bytes] = self._file
        else:
            stream = output
        self._log = _Log(stream, packed)

    def packs(self, topic: str) -> bool:
        """Whether the topic is written packed (else as JSON)."""
        return self._packed and topic in PACKED

    def metadata(self, name: str, data: dict[str, str]) -> None:
        if self._pipe is not None:
            self._pipe.send(_METADATA, 0, 0, self._msgpack.encode([name, data]))
        else:
            assert self._log is not None
            self._log.metadata(name, data)

    def attach(self, name: str, data: bytes, media_type: str, t_ns: int = 0) -> None:
        """A file kept inside the log (the SUMO network and routes a run ran on)."""
        if self._pipe is not None:
            self._pipe.send(_ATTACHMENT, 0, t_ns, self._msgpack.encode([name, media_type, data]))
        else:
            assert self._log is not None
            self._log.attach(name, data, media_type, t_ns)

    def write(
        self, topic: str, record: msgspec.Struct, t_ns: int, encoded: bytes | None = None
    ) -> None:
        """Record one message; `encoded`: the record's JSON when the caller already has it
        (used where the topic is written as JSON)."""
        if self._pipe is not None:
            if self._packed and topic in PACKED:
                self._pipe.send(_RECORD, _TOPICS.index(topic), t_ns,
                                self._msgpack.encode(record))
            else:
                self._pipe.send(_JSON, _TOPICS.index(topic), t_ns,
                                self._json.encode(record) if encoded is None else encoded)
        else:
            assert self._log is not None
            if encoded is not None and not self._log.is_packed(topic):
                self._log.message(topic, encoded, t_ns)
            else:
                self._log.record(topic, record, t_ns)
        for sink in self._sinks:
            sink(topic, record, t_ns)

    def write_copies(self, topic: str, block: CopyBlock, t_ns: int) -> None:
        """Record a step's copies (/v2x/delivered or /v2x/dropped) given as a block
        (logs.copy_block): packed from its arrays where the topic is packed; a sink with a
        `take_block` method gets the block, the others its record, and a log written
        unpacked too."""
        if not self.packs(topic):
            self.write(topic, block.record(), t_ns)
            return
        if self._pipe is not None:
            self._pipe.send(_BLOCK, _TOPICS.index(topic), t_ns, self._msgpack.encode(block))
        else:
            assert self._log is not None
            self._log.block(topic, block, t_ns)
        record = None
        for sink in self._sinks:
            take = getattr(sink, "take_block", None)
            if take is not None:  # a sink that reads the block's columns (logs.metrics)
                take(topic, block, t_ns)
                continue
            if record is None:
                record = block.record()
            sink(topic, record, t_ns)

    def write_summary(self, summary: dict, t_ns: int) -> None:
        data = json.dumps(summary).encode()
        if self._pipe is not None:
            self._pipe.send(_SUMMARY_JSON, 0, t_ns, data)
        else:
            assert self._log is not None
            self._log.message(_SUMMARY, data, t_ns)

    def finish(self) -> None:
        """Write the summary section and close (a background writer: wait for it to have
        finished the file); safe to call twice."""
        if self._finished:
            return
        self._finished = True
        if self._pipe is not None:
            self._pipe.close()
            return
        assert self._log is not None
        self._log.finish()
        if self._file is not None:
            self._file.close()


class WriterError(RuntimeError):
    """The background writer of a log stopped (one line says why)."""


class _Pipe:
    """The caller's end of a background writer: frames buffered, handed over in writes
    of _FLUSH_BYTES or more. Once the writer is gone, the first write or the close says
    so (WriterError, one line); the rest are dropped, so the run ends on that one error."""

    def __init__(self, path: Path, packed: bool) -> None:
        self.packed = packed
        root = str(Path(__file__).resolve().parent.parent)  # this very copy of vtl
        code = (f"import sys; sys.path.insert(0, {root!r}); import logs.recorder as r; "
                "r.serve()")
        args = [sys.executable, "-c", code, str(path), "packed" if packed else "json"]
        # Its errors go to a file (a pipe nobody reads while the run goes could fill up
        # and stop it). A session of its own: a Ctrl-C at the terminal stops the run,
        # which closes the pipe, and then the writer finishes the file.
        self._errors = tempfile.TemporaryFile()  # noqa: SIM115 - closed in close()
        # Unbuffered: what _flush hands over is in the pipe, or the write failed.
        self._proc = subprocess.Popen(args, stdin=subprocess.PIPE, stderr=self._errors,
                                      start_new_session=True, bufsize=0)
        assert self._proc.stdin is not None
        self._stdin = self._proc.stdin
        _widen(self._stdin)
        self._buffer = bytearray()
        self._failed = False
        self.path = path

    def send(self, what: int, topic: int, t_ns: int, data: bytes) -> None:
        if self._failed:
            return
        self._buffer += _FRAME.pack(what, topic, t_ns, len(data))
        self._buffer += data
        if len(self._buffer) >= _FLUSH_BYTES:
            self._flush()

    def _flush(self) -> None:
        if not self._buffer or self._failed:
            return
        view = memoryview(bytes(self._buffer))
        self._buffer.clear()
        try:
            while view:  # a raw pipe may take part of it (a signal in the middle)
                view = view[self._stdin.write(view) or 0:]
        except (OSError, ValueError):  # the writer is gone (EPIPE), or the pipe closed
            self._fail()

    def close(self) -> None:
        """Hand over the rest, close the pipe and wait for the writer to finish the file
        (_CLOSE_S at most)."""
        self._flush()
        with contextlib.suppress(OSError):
            self._stdin.close()
        try:
            self._proc.wait(timeout=_CLOSE_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        if self._proc.returncode != 0 and not self._failed:
            self._fail()
        self._errors.close()

    def _fail(self) -> None:
        self._failed = True
        self._buffer.clear()
        with contextlib.suppress(OSError):
            self._stdin.close()
        try:
            code = self._proc.wait(timeout=_CLOSE_S)
        except subprocess.TimeoutExpired:  # alive but not reading: stopped, or stuck
            self._proc.kill()
            code = self._proc.wait()
        self._errors.seek(0)
        raise WriterError(_why(self.path, code, self._errors.read()))


def _why(path: Path, code: int | None, err: bytes) -> str:
    lines = err.decode(errors="replace").strip().splitlines()
    how = (f"killed by signal {-code}" if code is not None and code < 0
           else f"exit status {code}")
    return (f"the writer of {path} stopped ({how}); the log holds what it wrote"
            + (f": {lines[-1]}" if lines else ""))


def _widen(pipe: IO[bytes]) -> None:
    """A larger pipe buffer where the system allows it (Linux: F_SETPIPE_SZ)."""
    try:
        import fcntl

        fcntl.fcntl(pipe.fileno(), getattr(fcntl, "F_SETPIPE_SZ", 1031), _PIPE_BYTES)
    except (ImportError, OSError, ValueError):
        pass


def _read(stream: IO[bytes], n: int) -> bytes | None:
    data = stream.read(n)
    if len(data) < n:
        return None  # the caller closed the pipe (or died) in the middle of a frame
    return data


def serve(argv: list[str] | None = None) -> None:
    """The background writer: frames from stdin into the file, until stdin closes."""
    argv = sys.argv[1:] if argv is None else argv
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    path, packed = Path(argv[0]), argv[1] == "packed"
    decoders = {t: msgspec.msgpack.Decoder(TOPICS[t]) for t in PACKED}
    stdin = sys.stdin.buffer
    with path.open("wb") as out:
        log = _Log(out, packed)
        try:
            _copy(stdin, log, decoders)
        finally:  # on an error too: the file whole up to it (the error itself on stderr)
            with contextlib.suppress(Exception):
                log.finish()


def _copy(stdin: IO[bytes], log: _Log,
          decoders: dict[str, msgspec.msgpack.Decoder[Any]]) -> None:
    """The pipe's frames into the log, until the pipe closes."""
    while (head := _read(stdin, _FRAME.size)) is not None:
        what, topic_i, t_ns, size = _FRAME.unpack(head)
        data = _read(stdin, size)
        if data is None:
            break
        if what == _JSON:
            log.message(_TOPICS[topic_i], data, t_ns)
        elif what == _RECORD:
            topic = _TOPICS[topic_i]
            log.message(topic, _packed(log, decoders[topic], topic, data, t_ns), t_ns)
        elif what == _BLOCK:
            log.block(_TOPICS[topic_i], _BLOCKS.decode(data), t_ns)
        elif what == _METADATA:
            name, meta = msgspec.msgpack.decode(data)
            log.metadata(name, meta)
        elif what == _ATTACHMENT:
            name, media_type, content = msgspec.msgpack.decode(data)
            log.attach(name, content, media_type, t_ns)
        elif what == _SUMMARY_JSON:
            log.message(_SUMMARY, data, t_ns)


def _packed(log: _Log, decoder: msgspec.msgpack.Decoder[Any], topic: str, data: bytes,
            t_ns: int) -> bytes:
    assert log.packing is not None
    try:
        record = decoder.decode(data)
    except msgspec.DecodeError as exc:
        # Not a record of its type (a hand-made one, say): kept as it came, for a reader
        # to refuse as it would have refused its JSON.
        log.packing.count_as_it_is(topic, f"not a record of its type ({exc})")
        return msgspec.msgpack.encode(PACKED[topic](plain=data))  # type: ignore[call-arg]
    return log.packing.pack(topic, record, t_ns)


if __name__ == "__main__":
    serve()
