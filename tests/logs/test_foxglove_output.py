"""`vtl replay foxglove`, the scene's MCAP file read back with the mcap package's reader,
and the scene recorded during a run or served live."""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from logs import records as rec
from logs.foxglove_output import LiveScene, SceneRecording, write_scene
from logs.foxglove_topics import (
    TOPIC_FRAMES,
    TOPIC_JUNCTION,
    TOPIC_STATE,
    TOPIC_TF,
    TOPIC_VEHICLES,
)
from logs.reader import iter_records
from logs.recorder import Recorder
from sim.cli import main
from tests.logs import hand_made_run as run
from tests.logs.foxglove_decode import decode_bytes, parse

Scene = dict[str, list[tuple[int, Any]]]


def read_scene(path: Path, as_dict: bool = True,
               ) -> tuple[Scene, dict[str, tuple[str, str, str]], dict[str, str]]:
    """Every message by topic, (log time, decoded by the file's own schema: as a dict, or
    the protobuf message); each topic's (message encoding, schema name, schema
    encoding); the file's vtl metadata."""
    scene: Scene = defaultdict(list)
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        kinds = {c.topic: (c.message_encoding, summary.schemas[c.schema_id].name,
                           summary.schemas[c.schema_id].encoding)
                 for c in summary.channels.values()}
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema is not None
            decoded: Any
            if schema.encoding == "protobuf":
                decoded = (decode_bytes if as_dict else parse)(schema.name, schema.data,
                                                               message.data)
            else:
                decoded = json.loads(message.data)
            assert message.publish_time == message.log_time
            scene[channel.topic].append((message.log_time, decoded))
    return scene, kinds, metadata.get("vtl", {})


def test_the_scene_file_holds_foxglove_channels_with_the_sim_times(tmp_path: Path) -> None:
    log = run.write(tmp_path / "run.mcap")
    written = write_scene(log, tmp_path / "scene.mcap", frames_share=1.0)
    scene, kinds, metadata = read_scene(written.path)
    assert kinds == {
        TOPIC_TF: ("protobuf", "foxglove.FrameTransform", "protobuf"),
        TOPIC_JUNCTION: ("protobuf", "foxglove.SceneUpdate", "protobuf"),
        TOPIC_VEHICLES: ("protobuf", "foxglove.SceneUpdate", "protobuf"),
        TOPIC_FRAMES: ("protobuf", "foxglove.SceneUpdate", "protobuf"),
        TOPIC_STATE: ("json", "vtl.VehicleStatus", "jsonschema"),
    }
    counts = Counter({topic: len(messages) for topic, messages in scene.items()})
    assert counts == {TOPIC_TF: 1, TOPIC_JUNCTION: 1, TOPIC_VEHICLES: 4, TOPIC_FRAMES: 3,
                      TOPIC_STATE: 7}
    assert written.messages == sum(counts.values()) and written.steps == 4
    assert [t for t, _ in scene[TOPIC_VEHICLES]] == [k * run.STEP_NS for k in (1, 2, 3, 4)]
    assert [t for t, _ in scene[TOPIC_TF]] == [0]
    v1 = [s for _, s in scene[TOPIC_STATE] if s["id"] == "v1"]
    assert [s["holds_reservation"] for s in v1] == [False, True, True]
    assert metadata["source"] == str(log) and metadata["frames_share"] == "1.0"
    assert written.size_bytes == written.path.stat().st_size > 0


def test_recorded_during_the_run_it_is_the_scene_made_after_it(tmp_path: Path) -> None:
    """SceneRecording as a sink of the run's Recorder: what `record.foxglove` would do."""
    with SceneRecording(tmp_path / "live-scene.mcap", frames_share=1.0) as scene:
        recorder = Recorder(tmp_path / "run.mcap", sinks=(scene,))
        for topic, record, t_ns in run.records():
            recorder.write(topic, record, t_ns)
        recorder.finish()
    during, _, _ = read_scene(tmp_path / "live-scene.mcap")
    after, _, _ = read_scene(write_scene(tmp_path / "run.mcap", tmp_path / "scene.mcap",
                                         frames_share=1.0).path)
    assert during == after


def test_the_live_scene_serves_on_foxglove_s_websocket_server() -> None:
    live = LiveScene(port=0, frames_share=1.0)
    try:
        assert live.server.port > 0
        for topic, record, t_ns in run.records():
            live(topic, record, t_ns)
        assert live.channels.logged > 0
    finally:
        live.close()


def error_line(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    assert main(["replay", "foxglove", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert err.startswith("vtl: error: ")
    return err


def test_a_log_of_format_1_is_one_line_that_says_what_to_do(
        capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    log = run.write(tmp_path / "old.mcap", with_map=False)
    err = error_line(capsys, str(log), "-o", str(tmp_path / "scene.mcap"))
    assert "no /map/junction" in err and "format 1" in err and "make the run again" in err
    assert not (tmp_path / "scene.mcap").exists()  # no half-made scene left behind


def test_errors_of_the_command_are_one_line(capsys: pytest.CaptureFixture[str],
                                            tmp_path: Path) -> None:
    assert "log file not found" in error_line(capsys, str(tmp_path / "nope.mcap"))
    log = run.write(tmp_path / "run.mcap")
    assert "overwrite its own log" in error_line(capsys, str(log), "-o", str(log))
    assert "is a directory" in error_line(capsys, str(log), "-o", str(tmp_path))
    other = tmp_path / "other.mcap"
    recorder = Recorder(other)
    recorder.write("/sim/arrived", rec.Arrived(ids=["v1"]), 0)
    recorder.finish()
    assert "not a vtl run log" in error_line(capsys, str(other))


def test_the_scene_goes_beside_the_log_by_default(capsys: pytest.CaptureFixture[str],
                                                  tmp_path: Path) -> None:
    log = run.write(tmp_path / "run.mcap")
    assert main(["replay", "foxglove", str(log), "--frames-share", "0"]) == 0
    out = capsys.readouterr().out
    assert f"wrote {tmp_path / 'scene.mcap'}" in out and "4 steps" in out
    scene, _, _ = read_scene(tmp_path / "scene.mcap")
    assert TOPIC_FRAMES not in scene  # share 0: no arrows, no channel messages


@pytest.mark.slow
def test_a_real_run_s_scene_has_every_vehicle_of_every_step(
        capsys: pytest.CaptureFixture[str], lossy_vtl_ev_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "scene.mcap"
    assert main(["replay", "foxglove", str(lossy_vtl_ev_log), "-o", str(out)]) == 0
    assert capsys.readouterr().err == ""
    scene, _, _ = read_scene(out, as_dict=False)  # every message parses under its schema
    truths = [(t, r) for topic, r, t in iter_records(lossy_vtl_ev_log)
              if isinstance(r, rec.GroundTruth)]
    assert [t for t, _ in scene[TOPIC_VEHICLES]] == [t for t, _ in truths]
    shown: set[str] = set()
    for (_, update), (_, truth) in zip(scene[TOPIC_VEHICLES], truths, strict=True):
        assert sorted(e.id for e in update.entities) == sorted(truth.ids)
        gone = {d.id for d in update.deletions}
        assert gone == shown - set(truth.ids)  # deleted the step after they were last seen
        shown = set(truth.ids)
    assert len(scene[TOPIC_STATE]) == sum(len(r.ids) for _, r in truths)
    states = [s for _, s in scene[TOPIC_STATE]]
    assert any(s["holds_reservation"] for s in states)
    assert any(s["station_type"] == "ev" for s in states)
    fates = {e.id.split("/")[0] for _, u in scene[TOPIC_FRAMES] for e in u.entities}
    assert fates == {"delivered", "dropped"}  # most reservations are lost
