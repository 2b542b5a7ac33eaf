"""The MCAP recorder and reader: round trip, a cut-off file, a file that is not MCAP."""

from __future__ import annotations

import io
from pathlib import Path

import msgspec
import pytest
from mcap.reader import make_reader

from comms.wire import AgentLog
from logs import records as rec
from logs.reader import LogError, RunLog, iter_records, read_log
from logs.recorder import Recorder
from logs.records import LOG_FORMAT
from tests import factories
from tests.sim.conftest import CliRun

STEP_NS = 100_000_000


def sample_records() -> list[tuple[str, msgspec.Struct, int]]:
    """A few steps of records on most topics, as a run would write them."""
    setup = rec.RunSetup(
        run_name="test-run", controller="fixed", seed=7, step_ns=STEP_NS,
        segments_s=(10.0, 10.0), segments_pcu_per_lane_h=(400.0, 800.0), zone_radius_m=250.0,
        inbound_lanes=8, pcu_by_type={"car": 1.0, "ev": 1.0},
    )
    out: list[tuple[str, msgspec.Struct, int]] = [("/run/setup", setup, 0)]
    out.append(("/sim/departed", rec.Departed(vehicles=[factories.spawn("v1")]), STEP_NS))
    for k in range(1, 6):
        t = k * STEP_NS
        out.append(("/sim/ground_truth", rec.GroundTruth(
            k=k, ids=["v1"], x_m=[0.0], y_m=[100.0 - k], speed_mps=[10.0], accel_mps2=[0.0],
            heading_deg=[180.0], lane_id=["N_in_0"], lane_pos_m=[float(k)],
            dist_to_stop_m=[90.0 - k],
        ), t))
        beacon = factories.beacon("v1", seq=k - 1, t_ns=t)
        out.append(("/v2x/tx", rec.Transmitted(frames=[beacon]), t))
        out.append(("/v2x/delivered", rec.Delivered(
            frame_type=["Beacon"], sender=["v1"], seq=[k - 1], receiver=["itc"],
            latency_ns=[2_000_000]), t))
    out.append(("/v2x/dropped", rec.Dropped(frame_type=["Beacon"], sender=["v1"], seq=[9],
                                            receiver=["itc"], reason=["loss"]), 6 * STEP_NS))
    out.append(("/v2x/rejected", rec.Rejected(reason="malformed", count=2), 6 * STEP_NS))
    out.append(("/agents/log", rec.AgentLogs(logs=[
        AgentLog(agent_id="itc", topic="view", data={"vehicles": 1, "evs": 0})]), 6 * STEP_NS))
    out.append(("/sim/light", rec.LightState(tls_id="C", state="GGgrrrGGgrrr"), 6 * STEP_NS))
    out.append(("/sim/arrived", rec.Arrived(ids=["v1"]), 7 * STEP_NS))
    out.append(("/run/progress", rec.Progress(segment=-1, wall_s=0.5), 7 * STEP_NS))
    return out


def record_into(output: Path | io.BytesIO, records: list[tuple[str, msgspec.Struct, int]],
                sinks: tuple = ()) -> None:
    recorder = Recorder(output, sinks=sinks)
    recorder.metadata("run", {"name": "test-run", "seed": "7"})
    recorder.metadata("config", {"json": '{"seed": 7}'})
    for topic, record, t in records:
        recorder.write(topic, record, t)
    recorder.write_summary({"departed": 1, "seed": 7}, 7 * STEP_NS)
    recorder.finish()
    recorder.finish()  # twice is fine


def test_recorder_to_a_stream_reads_back_the_same(tmp_path: Path) -> None:
    records = sample_records()
    seen: list[tuple[str, msgspec.Struct, int]] = []
    buf = io.BytesIO()
    record_into(buf, records, sinks=(lambda topic, r, t: seen.append((topic, r, t)),))
    assert seen == records  # the sinks see every record as it is written
    path = tmp_path / "stream.mcap"
    path.write_bytes(buf.getvalue())
    log, back = read_log(path)
    assert back == records
    assert not log.truncated
    assert log.summary == {"departed": 1, "seed": 7}
    assert log.metadata["run"] == {"name": "test-run", "seed": "7"}
    assert log.config == {"seed": 7}


def test_recorder_to_a_path_makes_the_directory(tmp_path: Path) -> None:
    records = sample_records()
    path = tmp_path / "a" / "b" / "run.mcap"
    record_into(path, records)
    assert list(iter_records(path)) == records
    with path.open("rb") as f:  # and the mcap library's own reader agrees
        reader = make_reader(f)
        topics = [channel.topic for _, channel, _ in reader.iter_messages()]
    assert topics.count("/sim/ground_truth") == 5
    assert topics[-1] == "/run/summary"


# -- a file whose writer died ---------------------------------------------------------------

@pytest.fixture(scope="module")
def finished_mcap(reference: CliRun) -> Path:
    """The session's reference run's log (the smoke ramp, no drain): only read here."""
    return reference.mcap


@pytest.mark.slow
def test_a_cut_off_file_yields_every_record_before_the_cut(finished_mcap: Path,
                                                           tmp_path: Path) -> None:
    full_log, full = read_log(finished_mcap)
    assert not full_log.truncated
    data = finished_mcap.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    log = RunLog(cut)
    part = list(iter_records(cut, log))
    assert log.truncated
    assert log.summary is None  # the summary was at the end
    assert 0 < len(part) < len(full)
    assert part == full[: len(part)]
    truth = [r for topic, r, _ in part if topic == "/sim/ground_truth"]
    assert len(truth) > 100  # most of the file before the cut is still there
    assert log.metadata["config"] == full_log.metadata["config"]


@pytest.mark.slow
def test_a_file_cut_just_after_its_header_is_truncated_not_an_error(finished_mcap: Path,
                                                                    tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(finished_mcap.read_bytes()[:2000])
    log = RunLog(cut)
    list(iter_records(cut, log))
    assert log.truncated


# -- not a run log ------------------------------------------------------------------------

@pytest.mark.parametrize("content", [b"this is not an MCAP file\n" * 10, b"\x89PNG\r\n\x1a\n",
                                     b"junk\n"])  # shorter than a header: was a traceback
def test_a_file_that_is_not_mcap_is_a_log_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "not.mcap"
    path.write_bytes(content)
    with pytest.raises(LogError, match="not an MCAP file"):
        list(iter_records(path))


def test_an_empty_file_is_no_records_and_not_complete(tmp_path: Path) -> None:
    """A writer killed before its first byte: nothing to read, and it says so."""
    path = tmp_path / "empty.mcap"
    path.write_bytes(b"")
    log = RunLog(path)
    try:
        records = list(iter_records(path, log))
    except LogError:
        return
    assert records == []
    assert log.truncated


def test_a_file_cut_inside_its_magic_is_truncated_not_an_error(tmp_path: Path) -> None:
    path = tmp_path / "cut.mcap"
    path.write_bytes(b"\x89MCA")  # the first bytes of MCAP's magic
    log = RunLog(path)
    assert list(iter_records(path, log)) == [] and log.truncated


def test_a_missing_file_is_a_log_error(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="not found"):
        list(iter_records(tmp_path / "nope.mcap"))


def test_a_log_of_a_newer_format_says_so_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "future.mcap"
    recorder = Recorder(path)
    recorder.metadata("log", {"format": str(LOG_FORMAT + 1)})
    recorder.finish()
    with pytest.raises(LogError, match=f"format {LOG_FORMAT + 1}, newer than this vtl reads"
                                       f" \\(up to {LOG_FORMAT}\\): update vtl") as info:
        list(iter_records(path))
    assert "\n" not in str(info.value)


def test_attachments_are_read_back(tmp_path: Path) -> None:
    path = tmp_path / "att.mcap"
    recorder = Recorder(path)
    recorder.attach("x.net.xml", b"<net/>", "application/xml")
    recorder.finish()
    log = RunLog(path)
    list(iter_records(path, log))
    assert log.attachments == {"x.net.xml": b"<net/>"} and log.format == 1
