"""Faults: a lossy channel, garbage on the run's keys, parallel runs, dead and hung hosts."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from comms import wire
from comms.keys import RunKeys
from comms.zenoh_transport import open_session, run_socket_endpoint
from logs import records as rec
from logs.reader import RunLog, iter_records
from logs.replay import metrics_from_log
from sim.config import RunConfig, resolve_config
from sim.pipeline.run import ProgressInfo, Run, RunAborted, RunResult
from tests.sim.conftest import SMOKE, CliRun, comparable

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]


def views(mcap: Path) -> list[dict]:
    """The data of every "view" log of the agents, in order."""
    return [log.data for topic, record, _ in iter_records(mcap) if topic == "/agents/log"
            for log in record.logs if log.topic == "view"]  # type: ignore[attr-defined]


# -- a channel that loses every beacon ----------------------------------------------------

@pytest.fixture(scope="module")
def no_beacons(smoke_run: Callable[..., CliRun]) -> CliRun:
    return smoke_run("--seed", "1", "--set", "channel.frames.Beacon.loss=1.0")


def test_without_beacons_the_itc_sees_no_vehicle(no_beacons: CliRun, reference: CliRun) -> None:
    clean = views(reference.mcap)
    assert clean and max(v["vehicles"] for v in clean) > 0  # it does see them normally
    lossy = views(no_beacons.mcap)
    assert lossy, "the ITC logged no view at all"
    assert all(v["vehicles"] == 0 for v in lossy), lossy


def test_beacon_loss_is_counted_and_leaves_other_frames_alone(no_beacons: CliRun,
                                                              reference: CliRun) -> None:
    radio = no_beacons.summary["radio"]
    beacon = radio["by_type"]["Beacon"]
    assert beacon["sent"] > 0
    assert beacon.get("delivered", 0) == 0
    assert beacon["dropped"] > 0
    assert radio["dropped_by_reason"].get("loss", 0) >= beacon["dropped"]
    signal_state = radio["by_type"]["SignalState"]
    assert signal_state["delivered"] > 0
    assert signal_state == reference.summary["radio"]["by_type"]["SignalState"]
    assert no_beacons.summary["departed"] == reference.summary["departed"]


# -- running a Run in a background thread -------------------------------------------------

class Background:
    """Run.execute() in a thread (this process holds one run at a time), outcome kept."""

    def __init__(self, cfg: RunConfig, out_root: Path) -> None:
        self.stepping = threading.Event()
        self.run = Run(cfg, out_root, self._progress)
        self.result: RunResult | None = None
        self.error: BaseException | None = None
        self.ended_at: float | None = None
        self._thread = threading.Thread(target=self._go, name="test-run", daemon=True)
        self._thread.start()

    def _progress(self, info: ProgressInfo) -> None:
        if info.t_s > 0:
            self.stepping.set()

    def _go(self) -> None:
        try:
            self.result = self.run.execute()
        except BaseException as exc:
            self.error = exc
        finally:
            self.ended_at = time.monotonic()

    def alive(self) -> bool:
        return self._thread.is_alive()

    def join(self, timeout_s: float) -> None:
        self._thread.join(timeout_s)
        assert not self._thread.is_alive(), f"the run did not end within {timeout_s} s"


def procs_config(*sets: str) -> RunConfig:
    return resolve_config(None, ['profile="smoke"', "drain_s=0", 'layout="procs"', *sets])


def wait_for(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


# -- garbage on the run's keys --------------------------------------------------------------

def test_malformed_and_foreign_messages_are_counted_and_change_nothing(
        tmp_path: Path, reference: CliRun) -> None:
    bg = Background(procs_config("seed=1"), tmp_path)
    endpoint, socket_path = run_socket_endpoint(bg.run.run_id)
    wait_for(lambda: socket_path.exists() or not bg.alive(), 30, "the run's socket")
    assert bg.alive(), f"the run ended early: {bg.error!r}"
    keys = RunKeys(bg.run.run_id)
    foreign = wire.encode(wire.Done(host="intruder", k=3))
    session = open_session(connect=(endpoint,))
    puts = 0
    try:
        while bg.alive() and puts < 3000:
            session.put(keys.done("vehicles"), b"\x00\xffnot json{")
            session.put(keys.done("itc"), b'{"host": "itc", "k": "three"}')
            session.put(keys.done("intruder"), foreign)
            session.put(keys.clock("vehicles"), b"garbage tick")
            puts += 4
            time.sleep(0.005)
    finally:
        session.close()
    bg.join(60)
    assert bg.error is None, repr(bg.error)
    assert bg.result is not None
    summary = bg.result.summary
    rejected = summary["radio"]["rejected"]
    assert rejected.get("malformed", 0) > 0, rejected
    assert rejected.get("foreign_host", 0) > 0, rejected
    # The results are those of a clean run with the same seed.
    ref = reference.summary
    for key in ("departed", "arrived", "frames_sent", "frames_delivered", "mean_wait_s_ev",
                "mean_wait_s_nonev", "mean_queue_veh", "collisions"):
        assert summary[key] == ref[key], key
    dirty = comparable(summary)
    clean = comparable(ref)
    del dirty["radio"]["rejected"], clean["radio"]["rejected"]
    assert dirty == clean


# -- two runs at the same time ------------------------------------------------------------

def test_parallel_runs_do_not_hear_each_other(tmp_path: Path, reference: CliRun) -> None:
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "sim.cli", "run", "--layout", "procs", *SMOKE,
             "--seed", "1", "--out", str(tmp_path / f"out{i}"), "--json", "-q"],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        for i in range(2)
    ]
    outputs = []
    try:
        for proc in procs:
            out, err = proc.communicate(timeout=120)
            assert proc.returncode == 0, err
            outputs.append(json.loads(out))
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    for summary in outputs:
        assert summary["radio"]["rejected"] == {}
        assert comparable(summary) == comparable(reference.summary)


# -- a host that dies or hangs --------------------------------------------------------------

def start_long_run(out_root: Path, *sets: str) -> Background:
    """A run of the 300 s profile, once it steps (the fault under test stops it early)."""
    cfg = resolve_config(None, ['profile="short"', "drain_s=0", 'layout="procs"', *sets])
    bg = Background(cfg, out_root)
    wait_for(lambda: bg.stepping.is_set() or not bg.alive(), 60, "the run to step")
    assert bg.alive(), f"the run ended before stepping: {bg.error!r}"
    assert bg.run.hosts is not None
    return bg


def release(bg: Background) -> None:
    """After a failed test: wake and kill the run's hosts so that the run ends."""
    if bg.alive() and bg.run.hosts is not None:
        for name in ("vehicles", "itc"):
            pid = bg.run.hosts.pid(name)  # type: ignore[union-attr]
            for sig in (signal.SIGCONT, signal.SIGKILL):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, sig)
        bg.join(30)


@pytest.fixture(scope="module")
def killed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Background, float]]:
    """A run whose vehicles host was killed (SIGKILL) while it stepped; when that was."""
    bg = start_long_run(tmp_path_factory.mktemp("killed"))
    killed_at = time.monotonic()
    os.kill(bg.run.hosts.pid("vehicles"), signal.SIGKILL)  # type: ignore[union-attr]
    try:
        bg.join(30)
        yield bg, killed_at
    finally:
        release(bg)


def test_a_dead_host_aborts_the_run_naming_it(killed: tuple[Background, float]) -> None:
    bg, killed_at = killed
    assert bg.ended_at is not None and bg.ended_at - killed_at < 30
    assert isinstance(bg.error, RunAborted), repr(bg.error)
    message = str(bg.error)
    assert "vehicles" in message
    assert "exited" in message


def test_the_log_of_an_aborted_run_reads_back(killed: tuple[Background, float]) -> None:
    bg, _ = killed
    mcap = bg.run.out_dir / "run.mcap"
    log = RunLog(mcap)
    truth = [r for topic, r, _ in iter_records(mcap, log) if topic == "/sim/ground_truth"]
    assert truth
    assert isinstance(truth[0], rec.GroundTruth)
    assert [r.k for r in truth] == list(range(1, len(truth) + 1))  # type: ignore[attr-defined]
    assert not log.truncated
    assert not log.ended  # aborted, not ended: its figures cover only what it ran
    assert json.loads(log.metadata["config"]["json"])["layout"] == "procs"
    summary, _ = metrics_from_log(mcap)
    assert summary["complete"] is False
    seen = [seg["sim_time_s"] for seg in summary["segments"] if seg["sim_time_s"] is not None]
    assert sum(seen) == pytest.approx(summary["sim_time_s"])  # not the whole profile
    assert len(seen) < len(summary["segments"])  # the rest was never reached: null


def test_an_aborted_run_says_when_it_stopped(killed: tuple[Background, float]) -> None:
    """The message's sim time and the log's last records are those of the last step."""
    bg, _ = killed
    mcap = bg.run.out_dir / "run.mcap"
    last_truth_ns = 0
    last: dict[str, int] = {}
    for topic, _, t_ns in iter_records(mcap):
        assert t_ns >= last.get(topic, 0), f"{topic}: log_time {t_ns} after {last[topic]}"
        last[topic] = t_ns
        if topic == "/sim/ground_truth":
            last_truth_ns = t_ns
    assert last_truth_ns > 0
    match = re.search(r"\bt=([0-9.]+) s", str(bg.error))
    assert match, str(bg.error)
    assert float(match[1]) == pytest.approx(last_truth_ns / 1e9, abs=0.11), str(bg.error)


def test_a_host_that_stops_answering_aborts_the_run(tmp_path: Path) -> None:
    bg = start_long_run(tmp_path, "host_timeout_s=2")
    pid = bg.run.hosts.pid("vehicles")  # type: ignore[union-attr]
    os.kill(pid, signal.SIGSTOP)
    stopped_at = time.monotonic()
    try:
        # The driver gives up after 2 s; resume the host later so that it can exit cleanly.
        wait_for(lambda: not bg.alive() or time.monotonic() - stopped_at > 4.0, 10, "4 s")
        os.kill(pid, signal.SIGCONT)
        bg.join(30)
    finally:
        release(bg)
    assert bg.ended_at is not None and bg.ended_at - stopped_at < 30
    assert isinstance(bg.error, RunAborted), repr(bg.error)
    message = str(bg.error)
    assert "vehicles" in message
    assert "did not answer" in message


# -- a road-side unit that restarts with its state lost -----------------------------------

RESTART = """
[[faults]]
kind = "rsu_outage"
t0_s = 20
t1_s = 30
restart = true
"""


def test_an_rsu_that_restarts_with_its_state_lost_is_failed_safe_and_recovered_from(
        smoke_run: Callable[..., CliRun], tmp_path: Path) -> None:
    """vtl-ev's ITC silent from 20 s to 30 s of the smoke ramp's peak, then started anew
    with nothing of its plan: no collision; cars that reach their line without a valid
    reservation stop there (counted); the new ITC plans again, and the cars cross."""
    profile = tmp_path / "restart.toml"
    profile.write_text(RESTART)
    run = smoke_run("--controller", "vtl-ev", "--set", f'fault_profile="{profile}"')
    s = run.summary
    assert s["collisions"] == 0 and s["conflict_overlaps"] == 0
    assert s["failsafe_stops"] > 0
    reservations = [(t_ns, f) for topic, r, t_ns in iter_records(run.mcap) if topic == "/v2x/tx"
                    for f in r.frames if type(f).__name__ == "Reservation"]  # type: ignore[attr-defined]
    silent = [t for t, _ in reservations if 20e9 < t < 30e9]
    after = [t for t, _ in reservations if t >= 30e9]
    assert not silent and after
    crossed_after = set()
    for topic, r, t_ns in iter_records(run.mcap):
        if topic == "/sim/ground_truth" and t_ns > 31e9:
            crossed_after |= {vid for vid, d in zip(r.ids, r.dist_to_stop_m,  # type: ignore[attr-defined]
                                                    strict=True) if -5 < d < 0}
    assert crossed_after  # vehicles cross the junction again once the new ITC has planned
