"""A run's Foxglove scene: recorded during the run (record.foxglove) it is the scene
`vtl replay foxglove` derives from the log; served live (--live), a Foxglove WebSocket
client gets the vehicles as the run goes."""

from __future__ import annotations

import base64
import json
import socket
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from websockets.sync.client import ClientConnection, connect

from logs.foxglove_output import write_scene
from logs.foxglove_topics import TOPIC_VEHICLES
from sim.cli import main
from sim.config import resolve_config
from tests.logs.foxglove_decode import decode_bytes
from tests.logs.test_foxglove_output import read_scene
from tests.sim.conftest import SMOKE, CliRun

pytestmark = pytest.mark.slow

SUBPROTOCOL = "foxglove.sdk.v1"  # the subprotocol of foxglove-sdk's WebSocket server
MESSAGE_DATA = 0x01  # a server's binary opcode for a channel's message


def test_the_scene_recorded_in_the_run_is_the_one_derived_from_its_log(
        smoke_run: Callable[..., CliRun], tmp_path: Path) -> None:
    run = smoke_run("--controller", "vtl-ev", "--set", "record.foxglove=true")
    recorded = run.run_dir / "scene.mcap"
    assert recorded.is_file()
    derived = write_scene(run.mcap, tmp_path / "derived.mcap").path
    live_scene, live_kinds, _ = read_scene(recorded)
    after, after_kinds, _ = read_scene(derived)
    assert live_kinds == after_kinds
    assert set(live_scene) == set(after)
    for topic in after:
        assert live_scene[topic] == after[topic], topic
    assert len(after[TOPIC_VEHICLES]) == run.summary["sim_time_s"] * 10  # one per step
    plain = resolve_config(None, ["profile=\"smoke\"", "drain_s=0", "controller=\"vtl-ev\""])
    assert run.summary["run_name"] == plain.run_name()  # a scene does not rename the run


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def connect_when_up(port: int, within_s: float) -> ClientConnection:
    deadline = time.monotonic() + within_s
    while True:
        try:
            return connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
                           open_timeout=5)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def vehicles_heard_live(ws: ClientConnection, at_most: int) -> list[dict[str, Any]]:
    """Subscribe to the vehicles' scene and decode its messages until one has a vehicle
    (the run begins empty), at most `at_most` of them."""
    channel = None
    while channel is None:
        message = json.loads(ws.recv(timeout=30))
        if message["op"] == "advertise":
            channel = next((c for c in message["channels"] if c["topic"] == TOPIC_VEHICLES),
                           None)
    ws.send(json.dumps({"op": "subscribe",
                        "subscriptions": [{"id": 7, "channelId": channel["id"]}]}))
    schema = base64.b64decode(channel["schema"])
    got = []
    while len(got) < at_most and not (got and got[-1].get("entities")):
        data = ws.recv(timeout=30)
        if isinstance(data, bytes) and data[0] == MESSAGE_DATA:
            subscription, _t_ns = struct.unpack_from("<IQ", data, 1)
            assert subscription == 7
            got.append(decode_bytes(channel["schemaName"], schema, data[13:]))
    return got


def test_a_live_run_serves_its_vehicles_to_a_foxglove_client(tmp_path: Path) -> None:
    port = free_port()
    codes: list[int] = []
    args = ["run", *SMOKE, "--live", f"127.0.0.1:{port}", "--pace", "10",
            "--out", str(tmp_path), "-q"]
    runner = threading.Thread(target=lambda: codes.append(main(args)))
    runner.start()
    try:
        with connect_when_up(port, within_s=60) as ws:
            updates = vehicles_heard_live(ws, at_most=300)
    finally:
        runner.join(120)
    assert codes == [0]
    entities = [e for u in updates for e in u.get("entities", [])]
    assert entities, "the vehicles' scene updates carry no vehicle"
    assert all(e["frame_id"] for e in entities)
    assert any(e["id"].startswith("v") for e in entities)


def test_a_bad_live_address_is_one_line(capsys: pytest.CaptureFixture[str],
                                        tmp_path: Path) -> None:
    assert main(["run", *SMOKE, "--live", "127.0.0.1:http", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("vtl: error: --live 127.0.0.1:http") and "\n" not in err
    assert main(["run", *SMOKE, "--pace", "0", "--out", str(tmp_path)]) == 2
    assert "--pace must be > 0" in capsys.readouterr().err
