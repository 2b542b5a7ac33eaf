"""The host transport: how the driver hands each host its tick and gets its Done back.

The contract (docs/design.md §4): `exchange(k, ticks)` sends every host its encoded
Tick of step k and returns, per host, the one Done k it answered, within a bounded
wall-clock time; anything else that arrives (a message that does not decode, one from
a host that is not part of the run, a second answer, an answer to another step) is
counted in `rejected` and dropped. Two transports keep it: `ZenohTransport`
(comms.zenoh_transport), over the run's Zenoh keys, where every message also carries a
proof of its origin (comms.bus_auth) and one without a valid proof is refused, and
`DirectTransport` here, which calls the hosts in this process and thread (for unit tests
and tools: no Zenoh, no threads, nobody else to hear), through the same codec and the
same checks but the proof.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Mapping
from typing import Protocol

import msgspec

from comms import bus_auth, wire

log = logging.getLogger(__name__)


class HostFailure(RuntimeError):
    """A host died or stopped answering; the message names it."""


class HostTransport(Protocol):
    hosts: tuple[str, ...]  # every host of the run, sorted
    rejected: Counter[str]  # reason -> messages dropped so far

    def wait_ready(self, timeout_s: float) -> None:
        """Return once every host has said it is ready; HostFailure (naming them) if not."""
        ...

    def exchange(self, k: int, ticks: Mapping[str, bytes],
                 meanwhile: Callable[[], None] | None = None) -> dict[str, wire.Done]:
        """Send each host its tick of step k; every host's Done k. `meanwhile` runs once
        the ticks are out, while the hosts work (the driver's own work of the step
        before: recording it)."""
        ...

    def stop(self, k: int, t_ns: int) -> None:
        """Tell every host that the run is over."""
        ...

    def close(self) -> None: ...


# (host, body, attachment) -> the nonce of a valid proof of the body from that host, or None
Verifier = Callable[[str, bytes, bytes | None], str | None]


class AnswerCheck:
    """The checks on one step's answers, shared by the transports: what a Done must be
    to count as host H's answer to step k. A message that fails is counted by reason.

    With a `verify`, an answer must also carry a valid proof of its origin for the
    exchange under way (its nonce): else `bad_proof`, or `replayed` for a genuine answer
    to another exchange (comms.bus_auth)."""

    def __init__(self, hosts: tuple[str, ...], rejected: Counter[str],
                 verify: Verifier | None = None) -> None:
        self.hosts = hosts
        self.rejected = rejected
        self.verify = verify
        self.on_key: dict[str, Counter[str]] = {}  # host -> what was refused on its keys

    def reject(self, reason: str, where: str, detail: str, key_host: str = "") -> None:
        self.rejected[reason] += 1
        if key_host in self.hosts:
            self.on_key.setdefault(key_host, Counter())[reason] += 1
        log.warning("dropped a message on %s (%s): %s", where, reason, detail)

    def refused_on(self, hosts: set[str]) -> str:
        """What was refused on these hosts' keys, for an error message ("" if nothing)."""
        parts = [f"{host}: " + ", ".join(f"{n} {reason}" for reason, n in
                                          sorted(self.on_key[host].items()))
                 for host in sorted(hosts) if self.on_key.get(host)]
        return f" (refused on their keys: {'; '.join(parts)})" if parts else ""

    def accept(self, key_host: str, data: bytes, k: int, waiting: set[str],
               where: str, attachment: bytes | None = None,
               nonce: str = "") -> wire.Done | None:
        """The Done in `data`, sent on the key of `key_host` (with `attachment`), if it is
        a valid answer to step k (exchange `nonce`) from a host still `waiting`; else None
        (counted)."""
        try:
            done = wire.decode_done(data)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            self.reject("malformed", where, str(exc), key_host)
            return None
        proven = None
        if done.host not in self.hosts or key_host != done.host:
            self.reject("foreign_host", where, done.host, key_host)
        elif self.verify is not None and (proven := self.verify(done.host, data,
                                                                attachment)) is None:
            self.reject(bus_auth.BAD_PROOF, where, f"a Done {done.k} without a valid proof "
                        f"of {done.host}", key_host)
        elif self.verify is not None and proven != nonce:
            self.reject(bus_auth.REPLAYED, where, f"{done.host}'s answer to exchange "
                        f"{proven} in exchange {nonce}", key_host)
        elif done.host not in waiting:
            self.reject("duplicate", where, f"{done.host} answered step {k} twice", key_host)
        elif done.k != k:
            self.reject("stale_step", where, f"{done.host} answered {done.k} in step {k}",
                        key_host)
        else:
            return done
        return None


Handler = Callable[[bytes], bytes]  # an encoded Tick in, an encoded Done out


class DirectTransport:
    """Hosts called in this thread: each handler gets the encoded tick, returns the Done.

    The same codec and checks as over Zenoh, without Zenoh: a handler that raises fails
    the step with a HostFailure naming its host.
    """

    def __init__(self, handlers: Mapping[str, Handler]) -> None:
        self.hosts = tuple(sorted(handlers))
        self.rejected: Counter[str] = Counter()
        self._handlers = dict(handlers)
        self._check = AnswerCheck(self.hosts, self.rejected)

    def wait_ready(self, timeout_s: float) -> None:
        return None  # a function is always ready

    def exchange(self, k: int, ticks: Mapping[str, bytes],
                 meanwhile: Callable[[], None] | None = None) -> dict[str, wire.Done]:
        if meanwhile is not None:  # the hosts are called in turn here: nothing overlaps
            meanwhile()
        answers: dict[str, wire.Done] = {}
        waiting = set(self.hosts)
        for host in self.hosts:
            try:
                data = self._handlers[host](ticks[host])
            except Exception as exc:
                raise HostFailure(f"host {host} failed: {type(exc).__name__}: {exc}") from exc
            done = self._check.accept(host, data, k, waiting, f"host {host}")
            if done is None:
                raise HostFailure(f"host {host} gave no valid answer to step {k}")
            answers[host] = done
            waiting.discard(host)
        return answers

    def stop(self, k: int, t_ns: int) -> None:
        return None

    def close(self) -> None:
        return None
