"""End-to-end runs: outputs, summary, determinism across seeds and layouts, the MCAP file."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections import defaultdict
from collections.abc import Callable

import msgspec
import pytest
from mcap.reader import make_reader

from logs.packing import PACKED
from logs.reader import RunLog, iter_records
from logs.records import LOG_FORMAT, JunctionRecord
from tests.sim.conftest import CliRun, comparable

pytestmark = pytest.mark.slow

STEP_NS = 100_000_000  # the default 0.1 s step
METRIC_KEYS = (
    "sim_time_s", "departed", "arrived", "mean_wait_s_ev", "mean_wait_s_nonev",
    "mean_time_loss_s_ev", "mean_time_loss_s_nonev", "mean_depart_delay_s_ev",
    "mean_depart_delay_s_nonev", "mean_waiting_to_enter_veh", "mean_total_delay_s_ev",
    "mean_total_delay_s_nonev", "never_entered", "mean_queue_veh",
    "throughput_pcu_ln_h",
    "collisions", "frames_sent", "frames_delivered", "frames_dropped", "wall_s", "rtf",
)
SMOKE_VOLUMES = [400, 800, 1600, 800, 400]


# -- outputs and summary ----------------------------------------------------------------

def test_run_writes_its_outputs(reference: CliRun) -> None:
    assert reference.run_dir.parent == reference.out_root
    names = {p.name for p in reference.run_dir.iterdir()}
    assert "run.mcap" in names
    assert "summary.json" in names
    assert any(n.endswith(".net.xml") for n in names), names
    assert any(n.endswith(".rou.xml") for n in names), names
    assert reference.mcap.stat().st_size > 0


def test_summary_has_the_metrics_of_the_run_and_of_each_segment(reference: CliRun) -> None:
    s = reference.summary
    for key in ("controller", "seed", *METRIC_KEYS, "segments"):
        assert key in s, key
    assert s["controller"] == "fixed"
    assert s["seed"] == 1
    assert len(s["segments"]) == 5
    for seg in s["segments"]:
        for key in (*METRIC_KEYS, "pcu_per_lane_h"):
            assert key in seg, key
    assert [seg["pcu_per_lane_h"] for seg in s["segments"]] == SMOKE_VOLUMES


def test_summary_values_are_sane(reference: CliRun) -> None:
    s = reference.summary
    assert s["sim_time_s"] == pytest.approx(50.0)
    assert s["departed"] > 0
    assert 0 <= s["arrived"] <= s["departed"]
    assert s["collisions"] == 0
    assert s["frames_sent"] > 0
    assert s["frames_delivered"] > 0
    assert s["wall_s"] > 0
    assert s["rtf"] == pytest.approx(s["sim_time_s"] / s["wall_s"])
    assert s["mean_wait_s_nonev"] is not None and s["mean_wait_s_nonev"] >= 0
    assert s["mean_queue_veh"] is not None and s["mean_queue_veh"] >= 0
    segs = s["segments"]
    # SUMO's time loss counts a halted step almost in full (1 - 0.1 m/s / the limit):
    # never much less than the waiting time, and more once anyone slowed down.
    for part in (s, *segs):
        assert part["mean_time_loss_s_nonev"] >= 0.99 * part["mean_wait_s_nonev"]
    assert s["mean_time_loss_s_nonev"] > s["mean_wait_s_nonev"]
    assert sum(seg["departed"] for seg in segs) == s["departed"]
    assert sum(seg["frames_sent"] for seg in segs) <= s["frames_sent"]
    for seg in segs:
        assert seg["sim_time_s"] == pytest.approx(10.0)
        assert seg["collisions"] == 0
    # The ramp: more demand in the 1600 pcu/lane/h segment than in the first 400 one.
    assert segs[2]["departed"] > segs[0]["departed"]


def test_every_vehicle_due_either_entered_or_is_counted_outside(
        smoke_run: Callable[..., CliRun]) -> None:
    # Legs of 60 m hold some 7 cars a lane: the queue at the red reaches the network's edge.
    run = smoke_run("--seed", "1", "--set", "scenario.leg_length_m=60", "--set",
                    "itc.zone_radius_m=40")
    s = run.summary
    departs = [float(v.get("depart"))
               for v in ET.parse(run.run_dir / "demand.rou.xml").getroot().iter("vehicle")]
    due = sum(1 for t in departs if t <= s["sim_time_s"])
    assert s["waiting_to_enter_at_end"] > 0
    assert s["departed"] + s["waiting_to_enter_at_end"] == due
    assert s["never_entered"] == s["waiting_to_enter_at_end"]
    assert sum(seg["never_entered"] for seg in s["segments"]) == s["never_entered"]
    # The delay of all the demand: time loss plus depart delay of those that got in, and
    # what the others had waited when the run ended (recorded once, at its end).
    (left,) = [r for topic, r, _ in iter_records(run.mcap) if topic == "/sim/not_entered"]
    waited = [w for w, t in zip(left.waited_s, left.station_type, strict=True) if t == "car"]
    entered = s["departed"] - s["evs"]
    expected = ((s["mean_time_loss_s_nonev"] + s["mean_depart_delay_s_nonev"]) * entered
                + sum(waited)) / (entered + len(waited))
    assert s["mean_total_delay_s_nonev"] == pytest.approx(expected)
    assert min(waited) > 0
    assert s["mean_depart_delay_s_nonev"] > 0 and s["mean_waiting_to_enter_veh"] > 0
    for seg in s["segments"]:
        assert seg["mean_depart_delay_s_nonev"] >= 0 and seg["mean_waiting_to_enter_veh"] >= 0
    # Each vehicle's departure time, from its record (the step it was inserted in, less
    # its delay), is the one the routes file gave it: what the segments are counted by.
    due = {v.get("id"): float(v.get("depart"))
           for v in ET.parse(run.run_dir / "demand.rou.xml").getroot().iter("vehicle")}
    delayed = 0
    for topic, record, t_ns in iter_records(run.mcap):
        if topic == "/sim/departed":
            for spawn, delay in zip(record.vehicles, record.depart_delay_s, strict=True):
                assert (t_ns - STEP_NS) / 1e9 - delay == pytest.approx(due[spawn.vehicle_id])
                delayed += delay > 0
    assert delayed > 0
    (left,) = [r for topic, r, t in iter_records(run.mcap) if topic == "/sim/not_entered"]
    end_s = s["sim_time_s"]
    for vid, waited_s in zip(left.ids, left.waited_s, strict=True):
        assert end_s - waited_s == pytest.approx(due[vid])  # the segment it is counted in


def test_other_volumes_drive_the_demand_and_the_segments(
        smoke_run: Callable[..., CliRun]) -> None:
    other = smoke_run("--seed", "1", "--set", "volumes_pcu_per_lane_h=[400, 1600, 400]")
    segs = other.summary["segments"]
    assert [seg["pcu_per_lane_h"] for seg in segs] == [400, 1600, 400]
    assert [seg["sim_time_s"] for seg in segs] == [10.0, 10.0, 10.0]  # smoke's segments
    assert segs[1]["departed"] > segs[0]["departed"]
    assert "-smoke-v400-1600-400-s1-" in other.run_dir.name


# -- determinism ------------------------------------------------------------------------

def test_same_seed_gives_the_same_summary(reference: CliRun,
                                          smoke_run: Callable[..., CliRun]) -> None:
    again = smoke_run("--seed", "1")
    assert comparable(again.summary) == comparable(reference.summary)


def test_another_seed_gives_another_summary(reference: CliRun,
                                            smoke_run: Callable[..., CliRun]) -> None:
    other = smoke_run("--seed", "2")
    assert other.summary["seed"] == 2
    assert comparable(other.summary) != comparable(reference.summary)
    assert other.run_dir.name != reference.run_dir.name


def test_separate_processes_give_the_same_summary(reference: CliRun,
                                                  reference_procs: CliRun) -> None:
    assert reference_procs.run_dir.name != reference.run_dir.name  # the layout is in the name
    assert comparable(reference_procs.summary) == comparable(reference.summary)


# -- the MCAP file, read by the mcap library itself ---------------------------------------

REQUIRED_TOPICS = ("/run/setup", "/map/junction", "/sim/ground_truth", "/sim/departed", "/v2x/tx",
                   "/v2x/delivered", "/agents/log", "/run/summary")


def test_mcap_has_json_schema_channels(reference: CliRun) -> None:
    """Every channel has its JSON Schema; the bulky topics are packed (msgpack, log
    format 3), the rest JSON."""
    with reference.mcap.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    channels = {c.topic: c for c in summary.channels.values()}
    for topic in REQUIRED_TOPICS:
        assert topic in channels, topic
        channel = channels[topic]
        assert channel.message_encoding == ("msgpack" if topic in PACKED else "json")
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == "jsonschema"
        assert isinstance(json.loads(schema.data), dict)
    for topic in REQUIRED_TOPICS:
        assert summary.statistics is not None
        assert summary.statistics.channel_message_counts.get(channels[topic].id, 0) > 0, topic


def test_every_record_of_the_bulky_topics_is_packed(reference: CliRun) -> None:
    """None written as it is (logs.packing's fallback, counted in the log's `packing`
    metadata): a frame type or field the packing does not know would show here."""
    assert reference.as_it_is() == dict.fromkeys(PACKED, 0)


def test_mcap_metadata_names_config_and_versions(reference: CliRun) -> None:
    with reference.mcap.open("rb") as f:
        metadata = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    assert {"run", "config", "versions"} <= set(metadata)
    config = json.loads(metadata["config"]["json"])
    assert config["seed"] == 1
    assert config["profile"] == "smoke"
    for package in ("sumo", "eclipse-zenoh", "vtl"):
        assert metadata["versions"].get(package), package


def test_mcap_log_times_are_steps_and_ordered_per_channel(reference: CliRun) -> None:
    last: dict[str, int] = defaultdict(lambda: -1)
    messages = 0
    summary_data = None
    with reference.mcap.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            messages += 1
            assert message.log_time % STEP_NS == 0, (channel.topic, message.log_time)
            assert message.log_time >= last[channel.topic], channel.topic
            last[channel.topic] = message.log_time
            if channel.message_encoding == "msgpack":  # packed (log format 3)
                assert isinstance(msgspec.msgpack.decode(message.data), dict)
            else:
                json.loads(message.data)  # every other message is JSON
            if channel.topic == "/run/summary":
                summary_data = json.loads(message.data)
    assert messages > 500
    assert last["/sim/ground_truth"] == 500 * STEP_NS  # 50 s
    assert summary_data == reference.summary


def test_the_log_stands_alone(reference: CliRun) -> None:
    """Everything replay needs is in the MCAP: its format, the resolved configuration, the
    scenario's files and the junction's map; summary.json carries the configuration too."""
    log = RunLog(reference.mcap)
    records = {topic: r for topic, r, _ in iter_records(reference.mcap, log)
               if topic in ("/map/junction", "/run/setup")}
    assert log.format == LOG_FORMAT
    assert log.config == reference.summary["config"]
    assert log.config["profile"] == "smoke"
    for name in ("intersection.net.xml", "demand.rou.xml"):
        assert log.attachments[name] == (reference.run_dir / name).read_bytes(), name
    scene = records["/map/junction"]
    assert isinstance(scene, JunctionRecord)
    assert scene.junction.junction_id == "C" and len(scene.junction.movements) == 16
    assert all(len(m.shape) >= 2 for m in scene.junction.movements)
    assert {z.movement for z in scene.conflict_zones} == {
        m.index for m in scene.junction.movements if m.foes}
    lanes = {lane.lane_id for lane in scene.lanes}
    assert {lane for a in scene.junction.approaches for lane in a.lane_ids} <= lanes
    assert len(lanes) == 16 and all(lane.speed_mps == pytest.approx(13.89)
                                    for lane in scene.lanes)
