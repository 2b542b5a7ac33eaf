"""The lock-step clock protocol over Zenoh (docs/design.md §4).

Driver side, `ClockServer`: publishes step k's Tick to each host and waits,
within a bounded wall-clock time, until every host has answered Done k.
Host side, `HostClock`: announces itself until the first tick, then yields
ticks and publishes answers. Anything on the run's keys that does not decode,
or comes from a host that is not part of the run, is counted, logged and dropped.
"""

from __future__ import annotations

import logging
import queue
import time
from collections import Counter
from collections.abc import Callable, Iterator

import msgspec
import zenoh

from comms import wire
from comms.keys import RunKeys

log = logging.getLogger(__name__)

_POLL_S = 0.05  # how often a waiting side checks on its peers' health
_ANNOUNCE_S = 0.1  # how often a host repeats Ready until its first tick


class HostFailure(RuntimeError):
    """A host died or stopped answering; the message names it."""


class ClockServer:
    def __init__(
        self,
        session: zenoh.Session,
        keys: RunKeys,
        hosts: tuple[str, ...],
        timeout_s: float,
        health_check: Callable[[], str | None] = lambda: None,
    ) -> None:
        """health_check returns a message naming a dead host, or None when all live."""
        self.keys = keys
        self.hosts = tuple(sorted(hosts))
        self.timeout_s = timeout_s
        self.health_check = health_check
        self.rejected: Counter[str] = Counter()  # reason -> count
        self._inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        self._publishers = {h: session.declare_publisher(keys.clock(h)) for h in self.hosts}
        self._subs = [
            session.declare_subscriber(keys.done_any, self._on_sample),
            session.declare_subscriber(keys.ready_any, self._on_sample),
        ]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._inbox.put((str(sample.key_expr), sample.payload.to_bytes()))

    def _reject(self, reason: str, key: str, detail: str) -> None:
        self.rejected[reason] += 1
        log.warning("dropped a message on %s (%s): %s", key, reason, detail)

    def _next(self, deadline: float, waiting_for: set[str], what: str) -> tuple[str, bytes]:
        while True:
            problem = self.health_check()
            if problem:
                raise HostFailure(problem)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                names = ", ".join(sorted(waiting_for))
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
                self._reject("malformed", key, str(exc))
                continue
            if ready.host not in self.hosts or self.keys.host_of(key) != ready.host:
                self._reject("foreign_host", key, ready.host)
            elif ready.protocol != wire.PROTOCOL_VERSION:
                raise HostFailure(
                    f"host {ready.host} speaks protocol {ready.protocol}, "
                    f"this driver {wire.PROTOCOL_VERSION}"
                )
            waiting.discard(ready.host)

    def step(self, ticks: dict[str, bytes], k: int) -> dict[str, wire.Done]:
        """Publish the encoded ticks of step k and collect every host's Done k."""
        for host in self.hosts:
            self._publishers[host].put(ticks[host])
        answers: dict[str, wire.Done] = {}
        waiting = set(self.hosts)
        deadline = time.monotonic() + self.timeout_s
        while waiting:
            key, data = self._next(deadline, waiting, f"step {k}")
            if "/done/" not in key:
                continue  # late Ready announcements
            try:
                done = wire.decode_done(data)
            except msgspec.DecodeError as exc:
                self._reject("malformed", key, str(exc))
                continue
            if done.host not in self.hosts or self.keys.host_of(key) != done.host:
                self._reject("foreign_host", key, done.host)
            elif done.host not in waiting:
                self._reject("duplicate", key, f"{done.host} answered step {k} twice")
            elif done.k != k:
                self._reject("stale_step", key, f"{done.host} answered {done.k} in step {k}")
            else:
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


class HostClock:
    """A host's end of the clock: iterate over ticks, answer each with a Done."""

    def __init__(self, session: zenoh.Session, keys: RunKeys, host: str, timeout_s: float) -> None:
        self.keys = keys
        self.host = host
        self.timeout_s = timeout_s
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
                tick = wire.decode_tick(data)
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
