"""The lock-step clock over a real, in-process Zenoh session (no network): ZenohTransport
and HostClock, with every host's key (comms.bus_auth) as in a run, so that what an
intruder on the session sends without the key is refused and counted."""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import pytest
import zenoh

from comms import bus_auth, wire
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
    """A ZenohTransport and some hosts on one session, each host with its key; closes
    everything it opened."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.servers: list[ZenohTransport] = []
        self.hosts: list[FakeHost] = []
        self.extra: list[zenoh.Publisher] = []
        self.subs: list[zenoh.Subscriber] = []
        self._keys: dict[tuple[str, str], bytes] = {}

    def keys(self) -> RunKeys:
        return RunKeys(f"test-clock-{next(_run_ids)}")

    def key(self, keys: RunKeys, host: str) -> bytes:
        """Host `host`'s key in that run."""
        return self._keys.setdefault((keys.run_id, host), bus_auth.new_key())

    def server(self, keys: RunKeys, hosts: tuple[str, ...], timeout_s: float = 1.5,
               health_check: Callable[[], str | None] = lambda: None,
               setup: bytes | None = None) -> ZenohTransport:
        srv = ZenohTransport(self.session, keys, hosts, timeout_s, health_check, setup=setup,
                             host_keys={h: self.key(keys, h) for h in hosts})
        self.servers.append(srv)
        return srv

    def host(self, keys: RunKeys, name: str, tag: str = "",
             key: bytes | None = None) -> FakeHost:
        key = self.key(keys, name) if key is None else key
        host = FakeHost(HostClock(self.session, keys, name, timeout_s=3.0, key=key), tag)
        self.hosts.append(host)
        host.start()
        return host

    def publisher(self, key: str) -> zenoh.Publisher:
        pub = self.session.declare_publisher(key)
        self.extra.append(pub)
        return pub

    def tap(self, key: str) -> list[tuple[bytes, bytes | None]]:
        """Everything put on `key` from now on, with its attachment (an eavesdropper)."""
        heard: list[tuple[bytes, bytes | None]] = []

        def hear(sample: zenoh.Sample) -> None:
            att = sample.attachment
            heard.append((sample.payload.to_bytes(), att.to_bytes() if att else None))

        self.subs.append(self.session.declare_subscriber(key, hear))
        return heard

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
        for sub in self.subs:
            sub.undeclare()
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
    assert answers["h1"].rejected == {"tick_malformed": 1}  # the host says so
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


def _put(pub: zenoh.Publisher, data: bytes, attachment: bytes | None) -> None:
    pub.put(data, attachment=attachment)


def _heard(heard: list[tuple[bytes, bytes | None]], n: int = 1) -> list[tuple[bytes, bytes | None]]:
    """What a tap heard, once it heard n messages (its callback may run a little later)."""
    deadline = time.monotonic() + 2.0
    while len(heard) < n:
        assert time.monotonic() < deadline, f"the tap heard {len(heard)} of {n}"
        time.sleep(0.005)
    return heard


def test_an_answer_for_another_step_is_stale(rig: Rig) -> None:
    """A Done with the host's proof of the exchange under way, for another step (a host
    that got its steps wrong)."""
    keys = rig.keys()
    srv = rig.server(keys, ("h1",), timeout_s=0.5)
    pub = rig.publisher(keys.done("h1"))
    key = rig.key(keys, "h1")
    wrong = wire.encode(wire.Done(host="h1", k=7))
    right = wire.encode(wire.Done(host="h1", k=1))

    def answer_twice() -> None:  # as a host that knows its key would, exchange 1
        _put(pub, wrong, bus_auth.proof(key, bus_auth.DONE, keys.run_id, "h1", 1, wrong))
        _put(pub, right, bus_auth.proof(key, bus_auth.DONE, keys.run_id, "h1", 1, right))

    answers = srv.exchange(1, {"h1": _tick(1, 100)}, meanwhile=answer_twice)
    assert answers["h1"].k == 1
    assert srv.rejected == {"stale_step": 1}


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


def test_a_host_with_its_own_time_fails_the_start_up_when_that_time_is_up(rig: Rig) -> None:
    """An external host's time (external_timeout_s) is its own: shorter than the others',
    the wait ends when it is up, and the error says that time; longer, the others'
    shorter time does not cut it."""
    keys = rig.keys()
    srv = rig.server(keys, ("h1", "outside"), timeout_s=0.3)
    rig.host(keys, "h1")
    started = time.monotonic()
    with pytest.raises(HostFailure, match=r"host\(s\) outside did not answer the start-up "
                                          r"handshake within 0.5 s"):
        srv.wait_ready(30.0, {"outside": 0.5})
    assert time.monotonic() - started < 10.0
    srv2 = rig.server(keys, ("late",), timeout_s=0.3)
    threading.Timer(0.8, lambda: rig.host(keys, "late")).start()
    srv2.wait_ready(0.2, {"late": 20.0})  # its own 20 s, not the 0.2 s of the others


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


# -- proofs of origin (comms.bus_auth) ------------------------------------------------------

def test_a_done_without_a_valid_proof_is_refused_and_the_real_one_counts(rig: Rig) -> None:
    keys = rig.keys()
    srv = rig.server(keys, ("h1",))
    rig.host(keys, "h1", tag="real")
    srv.wait_ready(2.0)
    pub = rig.publisher(keys.done("h1"))
    spoof = wire.AgentLog(agent_id="h1", topic="t", data={"tag": "spoof"})
    forged = wire.encode(wire.Done(host="h1", k=1, logs=(spoof,)))
    other_key = bus_auth.new_key()

    def forge() -> None:
        _put(pub, forged, None)  # no proof
        _put(pub, forged, b"1:" + b"0" * 64)  # a made-up one
        _put(pub, forged, bus_auth.proof(other_key, bus_auth.DONE, keys.run_id, "h1", 1,
                                         forged))  # with a key that is not h1's
        _put(pub, forged, bus_auth.proof(rig.key(keys, "h1"), bus_auth.DONE, keys.run_id,
                                         "h1", 1, forged + b" "))  # of another body
        _put(pub, forged, bus_auth.proof(rig.key(keys, "h1"), bus_auth.DONE, "another-run",
                                         "h1", 1, forged))  # of another run

    forge()  # before the exchange: they are first in its inbox, before the real answer
    answers = srv.exchange(1, {"h1": _tick(1, 100)})
    assert answers["h1"].logs[0].data["tag"] == "real"
    assert srv.rejected == {"bad_proof": 5}


def test_a_done_of_one_host_is_no_done_of_another(rig: Rig) -> None:
    keys = rig.keys()
    srv = rig.server(keys, ("a", "b"))
    rig.host(keys, "a", tag="a")
    rig.host(keys, "b", tag="b")
    heard = rig.tap(keys.done("a"))
    srv.wait_ready(2.0)
    srv.exchange(1, {"a": _tick(1, 100), "b": _tick(1, 100)})
    (data, proof), = _heard(heard)  # a's genuine answer to exchange 1, its proof with it
    pub_b = rig.publisher(keys.done("b"))
    as_b = data.replace(b'"host":"a"', b'"host":"b"')
    assert as_b != data

    def replay_as_b() -> None:
        _put(pub_b, data, proof)  # on b's key, still saying a: foreign
        _put(pub_b, as_b, proof)  # saying b: a's proof is not b's

    replay_as_b()
    answers = srv.exchange(2, {"a": _tick(2, 200), "b": _tick(2, 200)})
    assert answers["b"].logs[0].data["tag"] == "b"
    assert srv.rejected == {"foreign_host": 1, "bad_proof": 1}


def test_an_old_answer_of_the_host_itself_is_refused_as_replayed(rig: Rig) -> None:
    """Its genuine Done of step 1 is no answer to step 2, nor to another round (an event
    tick) of step 1: the proof names the exchange."""
    keys = rig.keys()
    srv = rig.server(keys, ("h1",))
    host = rig.host(keys, "h1", tag="real")
    heard = rig.tap(keys.done("h1"))
    srv.wait_ready(2.0)
    srv.exchange(1, {"h1": _tick(1, 100)})
    (old, old_proof), = _heard(heard)
    pub = rig.publisher(keys.done("h1"))
    event = wire.encode(wire.Tick(k=1, t_ns=100, event=True))
    _put(pub, old, old_proof)
    srv.exchange(1, {"h1": event})
    assert srv.rejected == {"replayed": 1}
    _put(pub, old, old_proof)
    answers = srv.exchange(2, {"h1": _tick(2, 200)})
    assert answers["h1"].k == 2 and answers["h1"].logs[0].data["t_ns"] == 200
    assert srv.rejected == {"replayed": 2}
    assert [t.k for t in host.ticks] == [1, 1, 2]


def test_a_forged_ready_is_refused_and_named_when_the_host_never_comes(rig: Rig) -> None:
    keys = rig.keys()
    srv = rig.server(keys, ("h1", "ghost"), timeout_s=0.3)
    rig.host(keys, "h1")
    pub = rig.publisher(keys.ready("ghost"))
    ready = wire.encode(wire.Ready(host="ghost"))
    for attachment in (None, bus_auth.proof(bus_auth.new_key(), bus_auth.READY, keys.run_id,
                                            "ghost", 0, ready)):
        _put(pub, ready, attachment)
    # A Ready of another protocol without a proof does not abort the run either.
    _put(pub, wire.encode(wire.Ready(host="ghost", protocol=1)), None)
    with pytest.raises(HostFailure, match=r"ghost did not answer the start-up handshake .*"
                                          r"refused on their keys: ghost: 3 bad_proof"):
        srv.wait_ready(0.5)
    assert srv.rejected == {"bad_proof": 3}


def test_forged_readies_and_dones_out_of_their_phase_are_counted_too(rig: Rig) -> None:
    """A Done before the first tick answers nothing, a Ready once the run steps announces
    nothing: forged ones are counted all the same (the host's own late Readies are not)."""
    keys = rig.keys()
    srv = rig.server(keys, ("h1",))
    done = wire.encode(wire.Done(host="h1", k=1))
    _put(rig.publisher(keys.done("h1")), done, b"1:" + b"0" * 64)
    time.sleep(0.2)  # the forged Done first, then the host
    rig.host(keys, "h1")
    srv.wait_ready(2.0)
    assert srv.rejected == {"bad_proof": 1}
    ready = wire.encode(wire.Ready(host="h1"))
    pub = rig.publisher(keys.ready("h1"))
    _put(pub, ready, None)
    _put(pub, ready, bus_auth.proof(bus_auth.new_key(), bus_auth.READY, keys.run_id, "h1", 0,
                                    ready))
    _put(rig.publisher(keys.ready("ghost")), wire.encode(wire.Ready(host="ghost")), None)
    assert srv.exchange(1, {"h1": _tick(1, 100)})["h1"].k == 1
    assert srv.exchange(2, {"h1": _tick(2, 200)})["h1"].k == 2
    assert srv.rejected == {"bad_proof": 3, "foreign_host": 1}


def test_a_host_obeys_only_the_drivers_ticks(rig: Rig) -> None:
    """A forged tick (no proof, another key's) is not run, a forged stop does not stop the
    host, an old tick of the driver's is not run again; each is counted and reported."""
    keys = rig.keys()
    srv = rig.server(keys, ("h1",))
    host = rig.host(keys, "h1")
    heard = rig.tap(keys.clock("h1"))
    srv.wait_ready(2.0)
    srv.exchange(1, {"h1": _tick(1, 100)})
    (old_tick, old_proof), = _heard(heard)
    clock = rig.publisher(keys.clock("h1"))
    forged = _tick(2, 666)
    stop = wire.encode(wire.Tick(k=2, t_ns=0, stop=True))
    intruder = bus_auth.new_key()

    def forge() -> None:
        _put(clock, forged, None)
        _put(clock, stop, bus_auth.proof(intruder, bus_auth.TICK, keys.run_id, "h1", 99, stop))
        _put(clock, old_tick, old_proof)  # genuine, but obeyed before

    forge()  # before the real tick of step 2: the host refuses them, then answers it
    answers = srv.exchange(2, {"h1": _tick(2, 200)})
    assert answers["h1"].logs[0].data["t_ns"] == 200
    assert answers["h1"].rejected == {"tick_bad_proof": 2, "tick_replayed": 1}  # reported
    assert host.clock.rejected == {"bad_proof": 2, "replayed": 1}
    answers = srv.exchange(3, {"h1": _tick(3, 300)})
    assert answers["h1"].k == 3 and answers["h1"].rejected == {}  # it did not stop
    assert [t.t_ns for t in host.ticks] == [100, 200, 300]
    assert sum(srv.rejected.values()) == 0


def test_the_setup_answer_proves_itself_to_the_host_that_asks(rig: Rig) -> None:
    keys = rig.keys()
    setup = b'{"run_id": "x"}'
    rig.server(keys, ("ext",), setup=setup)
    key = rig.key(keys, "ext")
    ask = b'{"host": "ext", "nonce": "c0ffee"}'
    replies = [r.ok for r in rig.session.get(keys.setup, payload=ask, timeout=2.0)]
    (reply,) = replies
    assert reply is not None and reply.payload.to_bytes() == setup
    attachment = reply.attachment.to_bytes() if reply.attachment is not None else None
    assert bus_auth.verify(key, bus_auth.SETUP, keys.run_id, "ext", setup,
                           attachment) == "c0ffee"
    # Asked without a host and a nonce, it answers without a proof.
    (plain,) = [r.ok for r in rig.session.get(keys.setup, timeout=2.0)]
    assert plain is not None and plain.attachment is None
