"""`vtl replay metrics`: the summary recomputed from the MCAP file alone."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from logs import records as rec
from logs.reader import LogError
from logs.recorder import Recorder
from logs.replay import metrics_from_log
from sim.cli import main


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    # A little drain so that the log also holds records after the profile's end.
    assert main(["run", "--profile", "smoke", "--set", "drain_s=5", "--seed", "2",
                 "--out", str(out), "-q"]) == 0
    (path,) = out.iterdir()
    return path


def replay(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(["replay", "metrics", *args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.slow
def test_replay_json_equals_summary_json(capsys: pytest.CaptureFixture[str],
                                         run_dir: Path) -> None:
    code, out, err = replay(capsys, str(run_dir / "run.mcap"), "--json")
    assert code == 0, err
    assert err == ""  # a whole log: no warning
    summary = json.loads((run_dir / "summary.json").read_text())
    assert json.loads(out) == summary  # wall fields too: they are recorded
    assert summary["complete"] is True
    assert summary["wall_s"] is not None
    assert all(seg["wall_s"] is not None for seg in summary["segments"])


@pytest.mark.slow
def test_metrics_from_log_and_the_stored_summary_agree(run_dir: Path) -> None:
    summary, log = metrics_from_log(run_dir / "run.mcap")
    assert summary == log.summary
    assert not log.truncated
    assert log.config["seed"] == 2
    assert log.metadata["run"]["name"] == run_dir.name


@pytest.mark.slow
def test_an_unpacked_log_gives_the_same_summary(capsys: pytest.CaptureFixture[str],
                                                run_dir: Path, tmp_path: Path) -> None:
    """`vtl replay unpack`: the run's packed log as all JSON (format 2), several times
    the size, with the same summary recomputed from it."""
    out = tmp_path / "run.json.mcap"
    assert main(["replay", "unpack", str(run_dir / "run.mcap"), "-o", str(out)]) == 0
    assert "every topic JSON" in capsys.readouterr().out
    code, text, err = replay(capsys, str(out), "--json")
    assert code == 0, err
    assert json.loads(text) == json.loads((run_dir / "summary.json").read_text())
    assert out.stat().st_size > 3 * (run_dir / "run.mcap").stat().st_size


@pytest.mark.slow
def test_replay_table(capsys: pytest.CaptureFixture[str], run_dir: Path) -> None:
    code, out, err = replay(capsys, str(run_dir / "run.mcap"))
    assert code == 0, err
    assert "controller fixed, seed 2" in out
    assert "controller fixed, profile smoke, seed 2, layout inproc; non-default:" in out
    # head, its settings, titles, segments, run
    assert len(out.strip().splitlines()) == 1 + 1 + 1 + 5 + 1


@pytest.mark.slow
def test_replay_of_a_cut_off_log_warns_and_counts_what_is_there(
        capsys: pytest.CaptureFixture[str], run_dir: Path, tmp_path: Path) -> None:
    data = (run_dir / "run.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    code, out, err = replay(capsys, str(cut), "--json")
    assert code == 0, err
    assert "cut off" in err
    part = json.loads(out)
    full = json.loads((run_dir / "summary.json").read_text())
    assert 0 < part["departed"] <= full["departed"]
    assert part["sim_time_s"] < full["sim_time_s"]


def error_line(code: int, err: str) -> str:
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("vtl: error:")
    return lines[0]


def test_replay_of_a_file_that_is_not_mcap(capsys: pytest.CaptureFixture[str],
                                           tmp_path: Path) -> None:
    path = tmp_path / "notes.mcap"
    path.write_text("not a log\n" * 20)
    code, _, err = replay(capsys, str(path))
    assert "notes.mcap" in error_line(code, err)


def test_replay_of_a_missing_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, _, err = replay(capsys, str(tmp_path / "nope.mcap"))
    assert "nope.mcap" in error_line(code, err)


def test_an_mcap_without_run_setup_is_not_a_run_log(capsys: pytest.CaptureFixture[str],
                                                     tmp_path: Path) -> None:
    buf = io.BytesIO()
    recorder = Recorder(buf)
    recorder.write("/sim/arrived", rec.Arrived(ids=["v1"]), 100_000_000)
    recorder.finish()
    path = tmp_path / "other.mcap"
    path.write_bytes(buf.getvalue())
    with pytest.raises(LogError, match="run/setup"):
        metrics_from_log(path)
    code, _, err = replay(capsys, str(path), "--json")
    error_line(code, err)


@pytest.mark.slow
def test_output_into_a_closed_pipe_ends_quietly(run_dir: Path) -> None:
    """`vtl replay metrics F | head -1`: no traceback once the reader has gone."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # buffered, as usual
    proc = subprocess.Popen([sys.executable, "-m", "sim.cli", "replay", "metrics",
                             str(run_dir / "run.mcap")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # long before the child, still importing, writes anything
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141, err
    assert err == ""


def test_a_broken_pipe_that_is_not_the_output_is_not_hidden(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import sim.cli.commands

    def broken(_args: object) -> int:
        raise BrokenPipeError("a worker's pipe")

    monkeypatch.setattr(sim.cli.commands, "_cmd_replay", broken)
    with pytest.raises(BrokenPipeError, match="a worker's pipe"):
        main(["replay", "metrics", "x.mcap"])


def test_replay_of_an_interrupted_run_warns(capsys: pytest.CaptureFixture[str],
                                            tmp_path: Path) -> None:
    """A run stopped by Ctrl-C closes its file properly, but never records its end."""
    path = tmp_path / "run.mcap"
    recorder = Recorder(path)
    recorder.write("/run/setup", rec.RunSetup(
        run_name="t", controller="fixed", seed=1, step_ns=100_000_000, segments_s=(10.0,),
        segments_pcu_per_lane_h=(400.0,), zone_radius_m=200.0, inbound_lanes=8,
        pcu_by_type={"car": 1.0}), 0)
    recorder.write("/run/progress", rec.Progress(segment=0, wall_s=1.0), 10 * 10**9)
    recorder.finish()
    for command in ("metrics", "evs"):
        assert main(["replay", command, str(path)]) == 0
        err = capsys.readouterr().err
        assert "did not end (it was interrupted or aborted, or its process died)" in err, command


def test_replay_of_a_directory_names_a_log_in_it(capsys: pytest.CaptureFixture[str],
                                                 tmp_path: Path) -> None:
    (tmp_path / "some-run").mkdir()
    (tmp_path / "some-run" / "run.mcap").write_bytes(b"")
    code, _, err = replay(capsys, str(tmp_path))
    assert error_line(code, err) == (f"vtl: error: {tmp_path} is a directory: give a run's "
                                     f"MCAP file, e.g. {tmp_path / 'some-run' / 'run.mcap'}")
