"""A run's own bus against an intruder (docs/wire.md "Security").

Another user's process cannot even connect to a `procs` run: its socket is in a
directory only the run's user may enter (0700), made fresh for the run and removed after
it. A process of the same user can connect, hear what the driver sends it and send
anything on the run's keys: Dones in a host's name as soon as it hears that host's tick,
copies of a host's genuine answers, Readies, ticks and stops in the driver's name,
copies of genuine ticks. None of it is obeyed: what has no valid proof, or a proof for
another exchange, is refused and counted (summary radio.rejected: the driver's
`bad_proof`, `replayed`, `duplicate`; the hosts' `tick_bad_proof`, `tick_replayed`), and
the run's results are those of a clean run.

(Zenoh's peers do not forward for each other: in `procs` the driver is the centre of a
star, so what the intruder puts on a host's clock reaches the driver's session only, not
the host processes, and the hosts' answers go to the driver only. Hosts that share the
driver's session, `inproc` with a `listen` endpoint, hear the intruder's ticks, and it
hears their answers: that run shows the hosts refusing ticks, and old answers replayed.)
"""

from __future__ import annotations

import logging
import os
import queue
import socket
import stat
import threading
from pathlib import Path

import pytest
import zenoh

from comms import bus_auth, wire
from comms.keys import RunKeys
from comms.zenoh_transport import open_session, run_socket_endpoint
from sim.config import resolve_config
from tests.sim.conftest import CliRun, comparable
from tests.sim.test_faults import Background, procs_config, wait_for

pytestmark = pytest.mark.slow

HOSTS = ("itc", "vehicles")
NOBODY = 65534


class Intruder:
    """A session of the same user on the run's socket that forges and replays."""

    def __init__(self, endpoint: str, keys: RunKeys) -> None:
        self.keys = keys
        self.session = open_session(connect=(endpoint,))
        self.heard: queue.SimpleQueue[tuple[str, bytes, bytes | None]] = queue.SimpleQueue()
        self.subs = [self.session.declare_subscriber(f"{keys.prefix}/{what}/*", self._hear)
                     for what in ("clock", "done")]
        self.sent: dict[str, int] = {}
        self._forged: set[bytes] = set()  # what it put, heard back on its own session
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._go, daemon=True)
        self.thread.start()

    def _hear(self, sample: zenoh.Sample) -> None:
        att = sample.attachment
        self.heard.put((str(sample.key_expr), sample.payload.to_bytes(),
                        att.to_bytes() if att is not None else None))

    def _put(self, what: str, key: str, data: bytes, attachment: bytes | None) -> None:
        self._forged.add(data)
        self.session.put(key, data, attachment=attachment)
        self.sent[what] = self.sent.get(what, 0) + 1

    def _go(self) -> None:
        made_up = bus_auth.new_key()
        genuine_ticks: dict[str, list[tuple[bytes, bytes | None]]] = {h: [] for h in HOSTS}
        last_done: dict[str, tuple[bytes, bytes | None]] = {}
        stepping = False
        while not self.stop.is_set():
            if not stepping:  # announce the hosts before they do, until the run steps
                for host in HOSTS:
                    ready = wire.encode(wire.Ready(host=host))
                    self._put("ready", self.keys.ready(host), ready, None)
                    self._put("ready", self.keys.ready(host), ready, bus_auth.proof(
                        made_up, bus_auth.READY, self.keys.run_id, host, 0, ready))
            try:
                key, data, attachment = self.heard.get(timeout=0.05)
            except queue.Empty:
                continue
            stepping = True
            host = self.keys.host_of(key)
            if host not in HOSTS or data in self._forged:
                continue
            if "/clock/" in key and attachment is not None:  # a genuine tick: answer first
                tick = wire.decode_tick(data)
                if tick.stop:
                    continue
                forged = wire.encode(wire.Done(host=host, k=tick.k, commands=tuple(
                    wire.SetSpeed(vehicle_id=s.vehicle_id, speed_mps=0.0)
                    for s in tick.states)))
                nonce = attachment.split(b":")[0].decode()
                self._put("done", self.keys.done(host), forged, None)
                self._put("done", self.keys.done(host), forged, bus_auth.proof(
                    made_up, bus_auth.DONE, self.keys.run_id, host, nonce, forged))
                if host in last_done:  # the host's genuine answer to an older tick
                    self._put("done", self.keys.done(host), *last_done[host])
                genuine_ticks[host].append((data, attachment))
                if len(genuine_ticks[host]) % 10 == 0:  # the driver's stop, forged
                    stop = wire.encode(wire.Tick(k=tick.k + 1, t_ns=0, stop=True))
                    self._put("tick", self.keys.clock(host), stop, None)
                    self._put("tick", self.keys.clock(host), stop, bus_auth.proof(
                        made_up, bus_auth.TICK, self.keys.run_id, host, int(nonce) + 1,
                        stop))
                    # and a genuine old tick again
                    self._put("tick", self.keys.clock(host), *genuine_ticks[host][-5])
            elif "/done/" in key and attachment is not None:
                last_done[host] = (data, attachment)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


def _connect_as(uid: int, path: Path) -> str:
    """Try to connect to the unix socket at `path` as user `uid` (a forked child that
    does nothing else): "connected", or the error's name."""
    outcomes = {0: "connected", 1: "PermissionError", 2: "another error"}
    pid = os.fork()
    if pid == 0:  # the child: no Python-level clean-up, straight out
        code = 2
        try:
            os.setgid(uid)
            os.setuid(uid)
            with socket.socket(socket.AF_UNIX) as s:
                s.connect(str(path))
            code = 0
        except PermissionError:
            code = 1
        except BaseException:
            code = 2
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    return outcomes.get(os.waitstatus_to_exitcode(status), f"status {status}")


def test_the_runs_socket_is_in_a_directory_only_its_user_may_enter(tmp_path: Path) -> None:
    bg = Background(procs_config("seed=1"), tmp_path)
    endpoint, socket_path = run_socket_endpoint(bg.run.run_id)
    wait_for(lambda: socket_path.exists() or not bg.alive(), 30, "the run's socket")
    assert bg.alive(), f"the run ended early: {bg.error!r}"
    directory = socket_path.parent
    st = os.lstat(directory)
    assert stat.S_ISDIR(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o700
    assert st.st_uid == os.getuid()
    if os.getuid() == 0:  # root may act as another user: one that is not the run's
        assert _connect_as(NOBODY, socket_path) == "PermissionError"
        assert _connect_as(0, socket_path) == "connected"  # the way itself is open
    bg.join(120)
    assert bg.error is None, repr(bg.error)
    assert not directory.exists()  # removed with the run


def _attacked(bg: Background, endpoint: str) -> tuple[dict, Intruder]:
    intruder = Intruder(endpoint, RunKeys(bg.run.run_id))
    try:
        bg.join(180)
    finally:
        intruder.close()
    assert bg.error is None, repr(bg.error)
    assert bg.result is not None
    assert {"ready", "done", "tick"} <= set(intruder.sent), intruder.sent
    return bg.result.summary, intruder


def _same_results(summary: dict, reference: CliRun) -> None:
    dirty, clean = comparable(summary), comparable(reference.summary)
    del dirty["radio"]["rejected"], clean["radio"]["rejected"]
    assert dirty == clean


def _readies_refused(caplog: pytest.LogCaptureFixture) -> None:
    """Readies in the hosts' names, before they were ready, were refused."""
    assert [r for r in caplog.records if "a Ready without a valid proof" in r.getMessage()]


def test_an_intruder_on_a_procs_runs_socket_is_refused_and_changes_nothing(
        tmp_path: Path, reference: CliRun, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING)
    bg = Background(procs_config("seed=1"), tmp_path)
    endpoint, socket_path = run_socket_endpoint(bg.run.run_id)
    wait_for(lambda: socket_path.exists() or not bg.alive(), 30, "the run's socket")
    summary, _ = _attacked(bg, endpoint)
    rejected = summary["radio"]["rejected"]
    assert rejected.get("bad_proof", 0) > 0, rejected  # Dones in the hosts' names
    _readies_refused(caplog)
    _same_results(summary, reference)
    assert not socket_path.parent.exists()


def test_hosts_that_hear_an_intruder_obey_only_the_driver(tmp_path: Path,
                                                         reference: CliRun) -> None:
    port = _free_port()
    cfg = resolve_config(None, ['profile="smoke"', "drain_s=0", "seed=1",
                                f'listen=["tcp/127.0.0.1:{port}"]'])
    bg = Background(cfg, tmp_path)
    endpoint = f"tcp/127.0.0.1:{port}"
    wait_for(lambda: _listening(port) or not bg.alive(), 30, "the run's endpoint")
    summary, _ = _attacked(bg, endpoint)
    rejected = summary["radio"]["rejected"]
    # Dones in the hosts' names (none with a valid proof) and their own old ones again.
    assert rejected.get("bad_proof", 0) > 0, rejected
    assert rejected.get("replayed", 0) + rejected.get("duplicate", 0) > 0, rejected
    # Ticks and stops in the driver's name, and genuine old ticks again: the hosts
    # refused them (a forged stop obeyed had ended a host, and the run with it).
    assert rejected.get("tick_bad_proof", 0) > 0, rejected
    assert rejected.get("tick_replayed", 0) > 0, rejected
    _same_results(summary, reference)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0

