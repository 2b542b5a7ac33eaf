"""The lock-step clock over a real, in-process Zenoh session (no network): ZenohTransport."""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import pytest
import zenoh

from comms import wire
from comms.keys import RunKeys
from comms.transport import HostFailure
from comms.zenoh_transport import HostClock, ZenohTransport, open_session

_run_ids = itertools.count()


@pytest.fixture(scope="module")
def session() -> Iterator[zenoh.Session]:
    s = open_session()
    yield s
    s.close()


@dataclass
class FakeHost:
    """A host thread that answers each tick with a Done carrying what it saw."""

    clock: HostClock
    tag: str = ""
    ticks: list[wire.Tick] = field(default_factory=list)
    error: BaseException | None = None
    thread: threading.Thread | None = None

    def start(self) -> None:
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        try:
            for tick in self.clock.ticks(first_tick_timeout_s=3.0):
                self.ticks.append(tick)
                log = wire.AgentLog(agent_id=self.clock.host, topic="t",
                                    data={"tag": self.tag, "t_ns": tick.t_ns})
                self.clock.answer(wire.Done(host=self.clock.host, k=tick.k, logs=(log,)))
        except BaseException as exc:  # reported by the test, not lost in the thread
            self.error = exc


class Rig:
    """A ZenohTransport and some hosts on one session; closes everything it opened."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.servers: list[ZenohTransport] = []
        self.hosts: list[FakeHost] = []
        self.extra: list[zenoh.Publisher] = []

    def keys(self) -> RunKeys:
        return RunKeys(f"test-clock-{next(_run_ids)}")

    def server(self, keys: RunKeys, hosts: tuple[str, ...], timeout_s: float = 1.5,
               health_check: Callable[[], str | None] = lambda: None) -> ZenohTransport:
        srv = ZenohTransport(self.session, keys, hosts, timeout_s, health_check)
        self.servers.append(srv)
        return srv

    def host(self, keys: RunKeys, name: str, tag: str = "") -> FakeHost:
        host = FakeHost(HostClock(self.session, keys, name, timeout_s=3.0), tag)
        self.hosts.append(host)
        host.start()
        return host

    def publisher(self, key: str) -> zenoh.Publisher:
        pub = self.session.declare_publisher(key)
        self.extra.append(pub)
        return pub

    def close(self) -> None:
        for srv in self.servers:
            srv.stop(10**6, 0)
        for host in self.hosts:
            assert host.thread is not None
            host.thread.join(3.0)
        for srv in self.servers:
            srv.close()
        for host in self.hosts:
            host.clock.close()
        for pub in self.extra:
            pub.undeclare()
        stuck = [h.clock.host for h in self.hosts if h.thread and h.thread.is_alive()]
        assert not stuck, f"host threads did not stop: {stuck}"


@pytest.fixture
def rig(session: zenoh.Session) -> Iterator[Rig]:
    r = Rig(session)
    yield r
    r.close()


def _tick(k: int, t_ns: int) -> bytes:
    return wire.encode(wire.Tick(k=k, t_ns=t_ns))


def test_step_round_trip(rig: Rig) -> None:
    keys = rig.keys()
    srv = rig.server(keys, ("h1",))
    host = rig.host(keys, "h1")
    srv.wait_ready(2.0)
    for k in (1, 2, 3):
        answers = srv.exchange(k, {"h1": _tick(k, k * 100)})
        assert list(answers) == ["h1"]
        assert answers["h1"].k == k
        assert answers["h1"].logs[0].data == {"tag": "", "t_ns": k * 100}
    assert [t.k for t in host.ticks] == [1, 2, 3]
    assert sum(srv.rejected.values()) == 0
    assert host.error is None


def test_ticks_reach_only_their_host(rig: Rig) -> None:
    keys = rig.keys()
    srv = rig.server(keys, ("b", "a"))
    a, b = rig.host(keys, "a"), rig.host(keys, "b")
    srv.wait_ready(2.0)
    answers = srv.exchange(1, {"a": _tick(1, 111), "b": _tick(1, 222)})
    assert sorted(answers) == ["a", "b"]
    assert [t.t_ns for t in a.ticks] == [111]
    assert [t.t_ns for t in b.ticks] == [222]
    assert answers["a"].logs[0].data["t_ns"] == 111
    assert answers["b"].logs[0].data["t_ns"] == 222


def test_malformed_payloads_are_counted_and_the_step_completes(rig: Rig) -> None:
    keys = rig.keys()
    srv = rig.server(keys, ("h1",))
    host = rig.host(keys, "h1")
    srv.wait_ready(2.0)
    # Published before the tick that makes the host answer, so they are seen first.
    intruder_done = rig.publisher(keys.done("h1"))
    intruder_clock = rig.publisher(keys.clock("h1"))
    intruder_done.put(b"\x00 not json")
    intruder_done.put(b'{"host": "h1"}')  # JSON, but not a Done
    intruder_clock.put(b"garbage")
    answers = srv.exchange(1, {"h1": _tick(1, 100)})
    assert answers["h1"].k == 1
    assert srv.rejected == {"malformed": 2}
    assert host.clock.rejected == {"malformed": 1}
    assert [t.k for t in host.ticks] == [1]
    # And the run goes on.
    assert srv.exchange(2, {"h1": _tick(2, 200)})["h1"].k == 2


def test_done_from_a_host_outside_the_run_is_rejected_as_foreign(rig: Rig) -> None:
    keys = rig.keys()
    srv = rig.server(keys, ("h1",))
    rig.host(keys, "h1", tag="real")
    srv.wait_ready(2.0)
    spoof = wire.AgentLog(agent_id="ghost", topic="t", data={"tag": "spoof"})
    rig.publisher(keys.done("ghost")).put(wire.encode(wire.Done(host="ghost", k=1)))
    # A Done that claims to be h1 on another host's key must not count as h1's answer.
    rig.publisher(keys.done("ghost2")).put(
        wire.encode(wire.Done(host="h1", k=1, logs=(spoof,))))
    answers = srv.exchange(1, {"h1": _tick(1, 100)})
    assert answers["h1"].logs[0].data["tag"] == "real"
    assert srv.rejected == {"foreign_host": 2}


def test_an_answer_for_another_step_is_stale(rig: Rig) -> None:
    keys = rig.keys()
    srv = rig.server(keys, ("h1",))
    host = rig.host(keys, "h1")
    srv.wait_ready(2.0)
    srv.exchange(1, {"h1": _tick(1, 100)})
    rig.publisher(keys.done("h1")).put(wire.encode(wire.Done(host="h1", k=1)))  # a replay
    answers = srv.exchange(2, {"h1": _tick(2, 200)})
    assert answers["h1"].k == 2
    assert srv.rejected == {"stale_step": 1}
    assert [t.k for t in host.ticks] == [1, 2]


def test_two_runs_on_one_session_do_not_hear_each_other(rig: Rig) -> None:
    k1, k2 = rig.keys(), rig.keys()
    s1, s2 = rig.server(k1, ("h",)), rig.server(k2, ("h",))
    h1, h2 = rig.host(k1, "h", tag="run1"), rig.host(k2, "h", tag="run2")
    s1.wait_ready(2.0)
    s2.wait_ready(2.0)
    for k in (1, 2):
        a1 = s1.exchange(k, {"h": _tick(k, 1000 + k)})
        a2 = s2.exchange(k, {"h": _tick(k, 2000 + k)})
        assert a1["h"].logs[0].data == {"tag": "run1", "t_ns": 1000 + k}
        assert a2["h"].logs[0].data == {"tag": "run2", "t_ns": 2000 + k}
    assert [t.t_ns for t in h1.ticks] == [1001, 1002]
    assert [t.t_ns for t in h2.ticks] == [2001, 2002]
    # Nothing of the other run even reached the other server.
    assert sum(s1.rejected.values()) == sum(s2.rejected.values()) == 0


def test_a_silent_host_fails_the_step_by_name(rig: Rig) -> None:
    keys = rig.keys()
    srv = rig.server(keys, ("h1", "mute"), timeout_s=0.3)
    rig.host(keys, "h1")
    start = time.monotonic()
    with pytest.raises(HostFailure) as info:
        srv.exchange(1, {"h1": _tick(1, 100), "mute": _tick(1, 100)})
    elapsed = time.monotonic() - start
    assert 0.3 <= elapsed < 1.0
    message = str(info.value)
    assert "mute" in message and "h1" not in message
    assert "step 1" in message


def test_a_silent_host_fails_the_start_up_by_name(rig: Rig) -> None:
    keys = rig.keys()
    srv = rig.server(keys, ("h1", "mute"), timeout_s=0.3)
    rig.host(keys, "h1")
    with pytest.raises(HostFailure, match="mute"):
        srv.wait_ready(0.3)


def test_health_check_aborts_waiting_at_once(rig: Rig) -> None:
    keys = rig.keys()
    calls = []

    def health() -> str | None:
        calls.append(time.monotonic())
        return "host mute exited with code 1" if len(calls) >= 3 else None

    srv = rig.server(keys, ("mute",), timeout_s=5.0, health_check=health)
    start = time.monotonic()
    with pytest.raises(HostFailure, match="^host mute exited with code 1$"):
        srv.exchange(1, {"mute": _tick(1, 100)})
    assert time.monotonic() - start < 0.5  # well before the 5 s timeout
    assert len(calls) == 3  # it was checked while waiting and stopped at the first complaint
