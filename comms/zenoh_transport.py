"""The host transport over Zenoh (docs/wire.md): the only module that imports zenoh.

Session set-up: an embedded peer, multicast and gossip scouting off, explicit
endpoints only. Driver side, `ZenohTransport`: publishes step k's Tick to each host
and waits, within a bounded wall-clock time, until every host has answered Done k; it
also answers queries for the run's public set-up on `vtl/<run>/setup`, so that a host
started by someone else can find the run. Host side, `HostClock`: announces itself
until the first tick, then yields ticks and publishes answers. Anything on the run's
keys that does not decode, or comes from a host that is not part of the run, is
counted, logged and dropped.
"""

from __future__ import annotations

import hashlib
import json
import logging
import queue
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

import msgspec
import zenoh

from comms import wire
from comms.keys import RunKeys
from comms.transport import AnswerCheck, HostFailure

log = logging.getLogger(__name__)

_POLL_S = 0.05  # how often a waiting side checks on its peers' health
_ANNOUNCE_S = 0.1  # how often a host repeats Ready until its first tick

Session = zenoh.Session


def open_session(listen: tuple[str, ...] = (), connect: tuple[str, ...] = ()) -> Session:
    """A peer-mode session that finds others only through the given endpoints.

    With no endpoints at all the session talks only to itself: one process, no network.
    """
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        where = ", ".join((*listen, *connect)) or "no endpoint"
        raise HostFailure(f"cannot open the Zenoh session on {where}: {exc}") from None


def run_socket_endpoint(run_id: str) -> tuple[str, Path]:
    """A unix-socket endpoint private to one run (parallel runs never share one)."""
    # Unix socket paths are limited to ~100 bytes: name the file by a digest of the run id.
    digest = hashlib.blake2b(run_id.encode(), digest_size=8).hexdigest()
    path = Path(tempfile.gettempdir()) / f"vtl-{digest}.sock"
    return f"unixsock-stream/{path}", path


class ZenohTransport:
    """The driver's end of the clock (comms.transport.HostTransport)."""

    def __init__(
        self,
        session: Session,
        keys: RunKeys,
        hosts: tuple[str, ...],
        timeout_s: float,
        health_check: Callable[[], str | None] = lambda: None,
        setup: bytes | None = None,
    ) -> None:
        """health_check returns a message naming a dead host, or None when all live;
        setup, if given, is what a query on `vtl/<run>/setup` is answered with."""
        self.keys = keys
        self.hosts = tuple(sorted(hosts))
        self.timeout_s = timeout_s
        self.health_check = health_check
        self.rejected: Counter[str] = Counter()  # reason -> count
        self._check = AnswerCheck(self.hosts, self.rejected)
        self._inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        self._publishers = {h: session.declare_publisher(keys.clock(h)) for h in self.hosts}
        self._subs = [
            session.declare_subscriber(keys.done_any, self._on_sample),
            session.declare_subscriber(keys.ready_any, self._on_sample),
        ]
        self._queryable = None
        if setup is not None:
            answer = setup
            self._queryable = session.declare_queryable(
                keys.setup, lambda query: query.reply(keys.setup, answer))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._inbox.put((str(sample.key_expr), sample.payload.to_bytes()))

    def _next(self, deadline: float, waiting: set[str], what: str) -> tuple[str, bytes]:
        while True:
            problem = self.health_check()
            if problem:
                raise HostFailure(problem)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                names = ", ".join(sorted(waiting))
                raise HostFailure(
                    f"host(s) {names} did not answer {what} within {self.timeout_s:g} s"
                )
            try:
                return self._inbox.get(timeout=min(_POLL_S, remaining))
            except queue.Empty:
                continue

    def wait_ready(self, timeout_s: float) -> None:
        waiting = set(self.hosts)
        deadline = time.monotonic() + timeout_s
        while waiting:
            key, data = self._next(deadline, waiting, "the start-up handshake")
            if "/ready/" not in key:
                continue  # a Done before the first tick cannot be ours
            try:
                ready = wire.decode_ready(data)
            except msgspec.DecodeError as exc:
                self._check.reject("malformed", key, str(exc))
                continue
            if ready.host not in self.hosts or self.keys.host_of(key) != ready.host:
                self._check.reject("foreign_host", key, ready.host)
            elif ready.protocol != wire.PROTOCOL_VERSION:
                raise HostFailure(
                    f"host {ready.host} speaks protocol {ready.protocol}, "
                    f"this driver {wire.PROTOCOL_VERSION}"
                )
            waiting.discard(ready.host)

    def exchange(self, k: int, ticks: Mapping[str, bytes],
                 meanwhile: Callable[[], None] | None = None) -> dict[str, wire.Done]:
        """Publish the encoded ticks of step k, run `meanwhile` while the hosts work, and
        collect every host's Done k."""
        for host in self.hosts:
            self._publishers[host].put(ticks[host])
        if meanwhile is not None:
            meanwhile()
        answers: dict[str, wire.Done] = {}
        waiting = set(self.hosts)
        deadline = time.monotonic() + self.timeout_s
        while waiting:
            key, data = self._next(deadline, waiting, f"step {k}")
            if "/done/" not in key:
                continue  # late Ready announcements
            done = self._check.accept(self.keys.host_of(key), data, k, waiting, key)
            if done is not None:
                answers[done.host] = done
                waiting.discard(done.host)
        return answers

    def stop(self, k: int, t_ns: int) -> None:
        """Tell every host that the run is over."""
        data = wire.encode(wire.Tick(k=k, t_ns=t_ns, stop=True))
        for host in self.hosts:
            self._publishers[host].put(data)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        for pub in self._publishers.values():
            pub.undeclare()
        if self._queryable is not None:
            self._queryable.undeclare()


class HostClock:
    """A host's end of the clock: iterate over ticks, answer each with a Done."""

    def __init__(self, session: Session, keys: RunKeys, host: str, timeout_s: float) -> None:
        self.keys = keys
        self.host = host
        self.timeout_s = timeout_s
        self.decode_ns = 0  # CPU time of this thread decoding ticks (vtl bench)
        self.rejected: Counter[str] = Counter()
        self._inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._sub = session.declare_subscriber(keys.clock(host), self._on_sample)
        self._done_pub = session.declare_publisher(keys.done(host))
        self._ready_pub = session.declare_publisher(keys.ready(host))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._inbox.put(sample.payload.to_bytes())

    def ticks(self, first_tick_timeout_s: float) -> Iterator[wire.Tick]:
        """Announce readiness until the first tick, then yield ticks until the stop tick."""
        ready = wire.encode(wire.Ready(host=self.host))
        deadline = time.monotonic() + first_tick_timeout_s
        started = False
        while True:
            if started:
                data = self._get(self.timeout_s)
                if data is None:
                    raise HostFailure(
                        f"host {self.host}: no tick from the driver for {self.timeout_s:g} s"
                    )
            else:
                if time.monotonic() > deadline:
                    raise HostFailure(
                        f"host {self.host}: no first tick within {first_tick_timeout_s:g} s"
                    )
                self._ready_pub.put(ready)
                data = self._get(_ANNOUNCE_S)
                if data is None:
                    continue
            try:
                start = time.thread_time_ns()
                tick = wire.decode_tick(data)
                self.decode_ns += time.thread_time_ns() - start
            except msgspec.DecodeError as exc:
                self.rejected["malformed"] += 1
                log.warning("host %s dropped a malformed tick: %s", self.host, exc)
                continue
            started = True
            if tick.stop:
                return
            yield tick

    def _get(self, wait_s: float) -> bytes | None:
        try:
            return self._inbox.get(timeout=wait_s)
        except queue.Empty:
            return None

    def answer(self, done: wire.Done) -> None:
        self._done_pub.put(wire.encode(done))

    def close(self) -> None:
        self._sub.undeclare()
        self._done_pub.undeclare()
        self._ready_pub.undeclare()
