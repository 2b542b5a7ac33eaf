"""The bus across machines, on localhost: Zenoh's TLS with mutual authentication, and its
access control as the run sets it up (comms.zenoh_transport.BusTls, run_acl), with
throwaway certificates. A host with a certificate of the run's CA joins and steps; a peer
with none, or one of another CA, never connects; a peer with a certificate of the CA
but for another name, or the host itself on another host's keys, is denied by the
access control before anything reaches the driver."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from comms import bus_auth, wire
from comms.keys import RunKeys
from comms.zenoh_transport import BusTls, HostClock, ZenohTransport, open_session, run_acl
from tests.comms.tls_certs import Certs, make_certs


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Certs:
    return make_certs(tmp_path_factory.mktemp("tls"), ["itc", "mallory"])


@pytest.fixture(scope="module")
def evil(tmp_path_factory: pytest.TempPathFactory) -> Certs:
    return make_certs(tmp_path_factory.mktemp("evil"), ["itc"], ca_name="another CA")


class Bus:
    """The driver's session on tls/ (mutual TLS, the run's access control) and its
    transport for the hosts "itc" (external) and "vehicles"."""

    def __init__(self, certs: Certs, acl: bool) -> None:
        self.acl = acl
        self.endpoint = f"tls/localhost:{_free_port()}"
        self.keys = RunKeys(f"test-tls-{time.time_ns()}")
        self.host_keys = {"itc": bus_auth.new_key(), "vehicles": bus_auth.new_key()}
        tls = BusTls(str(certs.ca), str(certs.cert("run")), str(certs.key("run")))
        self.session = open_session(listen=(self.endpoint,), tls=tls,
                                    acl=run_acl(self.keys.run_id, {"itc": "itc"}) if acl
                                    else None)
        self.transport = ZenohTransport(self.session, self.keys, ("itc",), timeout_s=3.0,
                                        host_keys={"itc": self.host_keys["itc"]})
        self.peers: list[zenoh.Session] = []

    def peer(self, certs: Certs | None, name: str, ca: Certs) -> zenoh.Session:
        """A session that connects over TLS with `name`'s certificate of `certs` (None:
        none), trusting `ca`'s CA."""
        tls = (BusTls(str(ca.ca), str(certs.cert(name)), str(certs.key(name)))
               if certs is not None else BusTls(str(ca.ca)))
        peer = open_session(connect=(self.endpoint,), tls=tls)
        self.peers.append(peer)
        return peer

    def connected(self, count: int, timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if len(list(self.session.info.peers_zid())) >= count:
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        self.transport.close()
        for peer in self.peers:
            peer.close()
        self.session.close()


@pytest.fixture(params=[True, False], ids=["acl", "no-acl"])
def bus(request: pytest.FixtureRequest, certs: Certs) -> Iterator[Bus]:
    b = Bus(certs, acl=request.param)
    yield b
    b.close()


def _serve(clock: HostClock, seen: list[int]) -> None:
    for tick in clock.ticks(first_tick_timeout_s=10.0):
        seen.append(tick.k)
        clock.answer(wire.Done(host="itc", k=tick.k))


def _step_with_the_host(bus: Bus, certs: Certs) -> HostClock:
    peer = bus.peer(certs, "itc", certs)
    clock = HostClock(peer, bus.keys, "itc", timeout_s=5.0, key=bus.host_keys["itc"])
    seen: list[int] = []
    thread = threading.Thread(target=_serve, args=(clock, seen), daemon=True)
    thread.start()
    bus.transport.wait_ready(10.0)
    for k in (1, 2):
        assert bus.transport.exchange(k, {"itc": wire.encode(wire.Tick(k=k, t_ns=k))})[
            "itc"].k == k
    bus.transport.stop(3, 3)
    thread.join(5.0)
    assert seen == [1, 2]
    return clock


def test_a_host_with_a_certificate_of_the_runs_ca_joins_and_steps(bus: Bus,
                                                                  certs: Certs) -> None:
    clock = _step_with_the_host(bus, certs)
    clock.close()
    assert sum(bus.transport.rejected.values()) == 0


@pytest.mark.parametrize("who", ["no certificate", "another CA's"])
def test_a_peer_without_a_certificate_of_the_runs_ca_never_connects(
        bus: Bus, certs: Certs, evil: Certs, who: str) -> None:
    peer = bus.peer(None, "", certs) if who == "no certificate" else bus.peer(evil, "itc",
                                                                              certs)
    assert not bus.connected(1, timeout_s=2.0)
    pub = peer.declare_publisher(bus.keys.done("itc"))
    for _ in range(10):
        pub.put(b"garbage")
    time.sleep(0.3)
    with pytest.raises(Exception, match="did not answer"):
        bus.transport.exchange(1, {"itc": wire.encode(wire.Tick(k=1, t_ns=1))})
    assert sum(bus.transport.rejected.values()) == 0


def test_access_control_lets_a_host_use_only_its_own_keys(bus: Bus, certs: Certs) -> None:
    """Garbage from the host on its own key reaches the driver (and is counted); on
    another host's key, or from a peer of the CA named otherwise, it is denied by the
    access control (without it, it reaches the driver too)."""
    acl = bus.acl
    itc = bus.peer(certs, "itc", certs)
    mallory = bus.peer(certs, "mallory", certs)
    assert bus.connected(2)
    garbage = {itc: [bus.keys.done("itc"), bus.keys.done("vehicles")],
               mallory: [bus.keys.done("itc")]}
    time.sleep(0.5)  # the driver's subscriptions reach the peers
    for peer, keys in garbage.items():
        for key in keys:
            peer.put(key, b"garbage")
    expected = 1 if acl else 3  # itc's own key only; with no ACL all three
    bus.transport.timeout_s = 0.2
    deadline = time.monotonic() + 5.0
    while True:  # the inbox is read while a step waits for its answer: one nobody gives
        with pytest.raises(Exception, match="did not answer"):
            bus.transport.exchange(1, {"itc": wire.encode(wire.Tick(k=1, t_ns=1))})
        if sum(bus.transport.rejected.values()) >= expected or time.monotonic() > deadline:
            break
    time.sleep(0.3)  # and nothing more comes
    with pytest.raises(Exception, match="did not answer"):
        bus.transport.exchange(1, {"itc": wire.encode(wire.Tick(k=1, t_ns=1))})
    assert bus.transport.rejected == {"malformed": expected}
