"""Where the Foxglove scene goes: an MCAP file, or Foxglove's live WebSocket server.

All three take records as a recorder sink does, `sink(topic, record, t_ns)`
(logs.recorder.Sink), convert them with logs.foxglove_scene.SceneConverter and log the
messages on foxglove-sdk channels of their own foxglove.Context:

- `SceneRecording(path)`: into a scene MCAP file (during a run: a sink of the run's
  Recorder; `close()` at the end);
- `LiveScene(port=8765)`: to Foxglove's WebSocket server (ws://127.0.0.1:8765), with the
  sim time broadcast as the server's time;
- `write_scene(run.mcap, scene.mcap)`: a recorded run, after the fact (`vtl replay
  foxglove`).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import foxglove
import msgspec
from foxglove.channels import FrameTransformChannel, SceneUpdateChannel
from foxglove.messages import FrameTransform, SceneUpdate
from foxglove.websocket import Capability

from logs import records as r
from logs.foxglove_scene import (
    MissingMap,
    SceneConverter,
    SceneMessage,
    VehicleStatus,
    status_schema,
)
from logs.foxglove_topics import (
    DEFAULT_FRAMES_SHARE,
    TOPIC_FRAMES,
    TOPIC_JUNCTION,
    TOPIC_STATE,
    TOPIC_TF,
    TOPIC_VEHICLES,
)
from logs.reader import LogError, RunLog, iter_records


class SceneChannels:
    """The scene's channels on one context: a message logged on them goes to every sink
    opened on the context (MCAP writers, WebSocket servers)."""

    def __init__(self, context: foxglove.Context) -> None:
        self._scenes = {topic: SceneUpdateChannel(topic, context=context)
                        for topic in (TOPIC_JUNCTION, TOPIC_VEHICLES, TOPIC_FRAMES)}
        self._tf = FrameTransformChannel(TOPIC_TF, context=context)
        self._state = foxglove.Channel(TOPIC_STATE, schema=status_schema(), context=context)
        self._encoder = msgspec.json.Encoder()
        self.logged = 0

    def log(self, messages: Iterable[SceneMessage]) -> None:
        for m in messages:
            if isinstance(m.message, VehicleStatus):
                self._state.log(self._encoder.encode(m.message), log_time=m.log_time_ns)
            elif isinstance(m.message, FrameTransform):
                self._tf.log(m.message, log_time=m.log_time_ns)
            else:
                assert isinstance(m.message, SceneUpdate)
                self._scenes[m.topic].log(m.message, log_time=m.log_time_ns)
            self.logged += 1


class SceneSink:
    """A records sink that logs the scene on a context's channels."""

    def __init__(self, context: foxglove.Context,
                 converter: SceneConverter | None = None) -> None:
        self.converter = converter if converter is not None else SceneConverter()
        self.channels = SceneChannels(context)

    def __call__(self, topic: str, record: msgspec.Struct, t_ns: int) -> None:
        self.channels.log(self.converter.feed(topic, record, t_ns))

    def finish(self) -> None:
        """Log the last step's messages (the run has ended)."""
        self.channels.log(self.converter.finish())


class SceneRecording(SceneSink):
    """The scene into an MCAP file of its own, as the records come. A context manager;
    or call `close()` when the run ends."""

    def __init__(self, path: Path, frames_share: float = DEFAULT_FRAMES_SHARE,
                 metadata: dict[str, str] | None = None) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._context = foxglove.Context()
        super().__init__(self._context, SceneConverter(frames_share=frames_share))
        self._writer = foxglove.open_mcap(path, allow_overwrite=True, context=self._context)
        if metadata:
            self._writer.write_metadata("vtl", metadata)
        self._closed = False

    def close(self) -> None:
        """Log the last step and finish the file; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self.finish()
        self._writer.close()

    def __enter__(self) -> SceneRecording:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class LiveScene(SceneSink):
    """The scene served live by foxglove-sdk's WebSocket server: open Foxglove, "Open
    connection", Foxglove WebSocket, ws://HOST:PORT. The junction is sent again every
    few seconds for viewers that connect later; the server's time is the sim time."""

    STATIC_EVERY_S = 5.0

    def __init__(self, host: str = "127.0.0.1", port: int = 8765,
                 frames_share: float = DEFAULT_FRAMES_SHARE, name: str = "vtl") -> None:
        self._context = foxglove.Context()
        super().__init__(self._context, SceneConverter(
            frames_share=frames_share, static_every_s=self.STATIC_EVERY_S))
        self.server = foxglove.start_server(name=name, host=host, port=port,
                                            capabilities=[Capability.Time],
                                            context=self._context)
        self._last_t_ns = -1

    def __call__(self, topic: str, record: msgspec.Struct, t_ns: int) -> None:
        super().__call__(topic, record, t_ns)
        if isinstance(record, r.GroundTruth) and t_ns > self._last_t_ns:
            self._last_t_ns = t_ns
            self.server.broadcast_time(t_ns)

    def close(self) -> None:
        self.finish()
        self.server.stop()


@dataclass(frozen=True)
class SceneFile:
    """What `write_scene` wrote."""

    path: Path
    messages: int
    steps: int  # vehicle scenes (one per recorded step)
    size_bytes: int
    wall_s: float
    log: RunLog


def write_scene(log_path: Path, out_path: Path,
                frames_share: float = DEFAULT_FRAMES_SHARE) -> SceneFile:
    """A run's log as a Foxglove scene MCAP (the conversion of the module docstring)."""
    if out_path.exists() and out_path.resolve() == log_path.resolve():
        raise LogError(f"the scene would overwrite its own log {log_path}: give another -o")
    start = time.perf_counter()
    log = RunLog(log_path)
    records = iter_records(log_path, log)
    first = next(records, None)  # the log's own errors (missing, not MCAP) come first
    if first is None or not isinstance(first[1], r.RunSetup):
        raise LogError(f"{log_path} holds no /run/setup record first: not a vtl run log")
    name = log.metadata.get("run", {}).get("name", log_path.parent.name)
    try:
        with SceneRecording(out_path, frames_share, metadata={
                "source": str(log_path), "run": name,
                "frames_share": str(frames_share)}) as scene:
            scene(*first)
            for topic, record, t_ns in records:
                scene(topic, record, t_ns)
    except MissingMap as exc:
        out_path.unlink(missing_ok=True)
        raise LogError(f"{log_path}: {exc}") from None
    return SceneFile(out_path, scene.channels.logged, scene.converter.steps,
                     out_path.stat().st_size, time.perf_counter() - start, log)
