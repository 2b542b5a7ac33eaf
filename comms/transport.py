"""The host transport: how the driver hands each host its tick and gets its Done back.

The contract (docs/design.md §4): `exchange(k, ticks)` sends every host its encoded
Tick of step k and returns, per host, the one Done k it answered, within a bounded
wall-clock time; anything else that arrives (a message that does not decode, one from
a host that is not part of the run, a second answer, an answer to another step) is
counted in `rejected` and dropped. Two transports keep it: `ZenohTransport`
(comms.zenoh_transport), over the run's Zenoh keys, and `DirectTransport` here, which
calls the hosts in this process and thread (for unit tests and tools: no Zenoh, no
threads), through the same codec and the same checks.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Mapping
from typing import Protocol

import msgspec

from comms import wire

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


class AnswerCheck:
    """The checks on one step's answers, shared by the transports: what a Done must be
    to count as host H's answer to step k. A message that fails is counted by reason."""

    def __init__(self, hosts: tuple[str, ...], rejected: Counter[str]) -> None:
        self.hosts = hosts
        self.rejected = rejected

    def reject(self, reason: str, where: str, detail: str) -> None:
        self.rejected[reason] += 1
        log.warning("dropped a message on %s (%s): %s", where, reason, detail)

    def accept(self, key_host: str, data: bytes, k: int, waiting: set[str],
               where: str) -> wire.Done | None:
        """The Done in `data`, sent on the key of `key_host`, if it is a valid answer to
        step k from a host still `waiting`; else None (counted)."""
        try:
            done = wire.decode_done(data)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            self.reject("malformed", where, str(exc))
            return None
        if done.host not in self.hosts or key_host != done.host:
            self.reject("foreign_host", where, done.host)
        elif done.host not in waiting:
            self.reject("duplicate", where, f"{done.host} answered step {k} twice")
        elif done.k != k:
            self.reject("stale_step", where, f"{done.host} answered {done.k} in step {k}")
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
