"""The host transport over Zenoh (docs/wire.md): the only module that imports zenoh.

Session set-up: an embedded peer, multicast and gossip scouting off, explicit
endpoints only (a run's own: a unix socket in a directory only its user may enter,
`RunSocket`; others over TLS with Zenoh's access control, `BusTls`, `run_acl`). Driver
side, `ZenohTransport`: publishes step k's Tick to each host and waits, within a bounded
wall-clock time, until every host has answered Done k; it also answers queries for the
run's public set-up on `vtl/<run>/setup`, so that a host started by someone else can
find the run. Host side, `HostClock`: announces itself until the first tick, then yields
ticks and publishes answers. Given the hosts' keys, every message carries a proof of
its origin in its attachment (comms.bus_auth) and each side obeys only valid ones.
Anything on the run's keys that does not decode, comes from a host that is not part of
the run, or has no valid proof, is counted, logged and dropped.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import queue
import stat
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import zenoh

from comms import bus_auth, wire
from comms.keys import RunKeys
from comms.transport import AnswerCheck, HostFailure

log = logging.getLogger(__name__)

_POLL_S = 0.05  # how often a waiting side checks on its peers' health
_ANNOUNCE_S = 0.1  # how often a host repeats Ready until its first tick

Session = zenoh.Session


@dataclass(frozen=True)
class BusTls:
    """Zenoh's TLS for `tls/` endpoints (docs/wire.md "Security"): the CA that signed the
    certificates; this side's certificate and key (a listener's, or with `mtls` a
    connecting host's own); `mtls`: the listener admits only peers with a certificate
    the CA signed, and a connecting side shows its own."""

    ca: str
    cert: str = ""
    key: str = ""
    mtls: bool = True

    def config(self, listening: bool) -> dict[str, Any]:
        """transport/link/tls of a session that listens on (or connects to) tls/."""
        out: dict[str, Any] = {"root_ca_certificate": self.ca, "enable_mtls": self.mtls}
        for path in (self.ca, self.cert, self.key):
            if path and not Path(path).is_file():
                raise HostFailure(f"TLS: no file {path}")
        if self.cert:
            side = "listen" if listening else "connect"
            out[f"{side}_certificate"] = self.cert
            out[f"{side}_private_key"] = self.key
        return out


def open_session(listen: tuple[str, ...] = (), connect: tuple[str, ...] = (),
                 tls: BusTls | None = None, acl: dict[str, Any] | None = None) -> Session:
    """A peer-mode session that finds others only through the given endpoints.

    With no endpoints at all the session talks only to itself: one process, no network.
    tls: for `tls/` endpoints (the certificate is a listener's if `listen` has one);
    acl: Zenoh's `access_control` section (`run_acl`).
    """
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if tls is not None:
        listening = any(e.startswith("tls/") for e in listen)
        config.insert_json5("transport/link/tls", json.dumps(tls.config(listening)))
    if acl is not None:
        config.insert_json5("access_control", json.dumps(acl))
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        where = ", ".join((*listen, *connect)) or "no endpoint"
        raise HostFailure(f"cannot open the Zenoh session on {where}: {exc}") from None


def run_socket_endpoint(run_id: str) -> tuple[str, Path]:
    """A unix-socket endpoint private to one run (parallel runs never share one): the
    socket `bus.sock` in the run's own directory (`RunSocket` makes it, mode 0700)."""
    # Unix socket paths are limited to ~100 bytes: name the directory by a digest of the
    # run id.
    digest = hashlib.blake2b(run_id.encode(), digest_size=8).hexdigest()
    path = Path(tempfile.gettempdir()) / f"vtl-{digest}" / "bus.sock"
    return f"unixsock-stream/{path}", path


class RunSocket:
    """The directory of a run's unix socket: made fresh (never one that exists: another
    user could have made it), entered only by this user (0700), so that no other user's
    process can connect; removed, socket and all, by `remove()`."""

    def __init__(self, run_id: str) -> None:
        self.endpoint, self.path = run_socket_endpoint(run_id)
        self.dir = self.path.parent
        try:
            os.mkdir(self.dir, 0o700)
        except FileExistsError:
            raise HostFailure(f"the run's socket directory {self.dir} exists already; "
                              "remove it if it is a stale one of yours") from None
        os.chmod(self.dir, 0o700)  # mkdir's mode is masked by the umask: never more, though
        st = os.lstat(self.dir)
        if st.st_uid != os.getuid() or stat.S_IMODE(st.st_mode) != 0o700:
            raise HostFailure(f"the run's socket directory {self.dir} is not private")

    def remove(self) -> None:
        for leftover in self.dir.glob(f"{self.path.name}*"):  # the socket (and a lock file)
            leftover.unlink(missing_ok=True)
        try:
            self.dir.rmdir()
        except FileNotFoundError:
            pass
        except OSError as exc:
            log.warning("could not remove the run's socket directory %s: %s", self.dir, exc)


def run_acl(run_id: str, external: Mapping[str, str],
            internal: tuple[str, ...] = ("unixsock-stream",)) -> dict[str, Any]:
    """Zenoh's access control for the driver's session: a peer over one of the
    `internal` link protocols (the run's own socket: its own host processes) may use the
    run's keys; a peer whose TLS certificate's common name is external[host] may only
    announce itself and answer as that host, hear that host's ticks and ask for the
    run's set-up; anything else from anyone is denied (docs/wire.md "Security")."""
    keys = RunKeys(run_id)
    rules: list[dict[str, Any]] = [
        {"id": "run", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["put", "delete", "declare_subscriber", "query", "declare_queryable",
                      "reply"],
         "key_exprs": [keys.everything]},
        {"id": "driver", "permission": "allow", "flows": ["egress"],
         "messages": ["declare_subscriber", "declare_queryable", "reply"],
         "key_exprs": [keys.done_any, keys.ready_any, keys.setup]},
        {"id": "setup", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": ["vtl/*/setup", keys.setup]},
    ]
    subjects: list[dict[str, Any]] = [{"id": "own", "link_protocols": list(internal)}]
    policies: list[dict[str, Any]] = [{"rules": ["run"], "subjects": ["own"]}]
    for host, name in sorted(external.items()):
        rules.append({"id": f"host-{host}-in", "permission": "allow", "flows": ["ingress"],
                      "messages": ["put", "declare_subscriber"],
                      "key_exprs": [keys.ready(host), keys.done(host), keys.clock(host)]})
        rules.append({"id": f"host-{host}-out", "permission": "allow", "flows": ["egress"],
                      "messages": ["put"], "key_exprs": [keys.clock(host)]})
        subjects.append({"id": f"host-{host}", "cert_common_names": [name]})
        policies.append({"rules": [f"host-{host}-in", f"host-{host}-out", "driver", "setup"],
                         "subjects": [f"host-{host}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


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
        host_keys: Mapping[str, bytes] | None = None,
    ) -> None:
        """health_check returns a message naming a dead host, or None when all live;
        setup, if given, is what a query on `vtl/<run>/setup` is answered with;
        host_keys: each host's key (comms.bus_auth): ticks go out with proofs and only
        answers with valid ones count. None: no proofs at all (a session with no
        endpoints, in tests; a run always gives them)."""
        self.keys = keys
        self.hosts = tuple(sorted(hosts))
        self.timeout_s = timeout_s
        self.health_check = health_check
        self.rejected: Counter[str] = Counter()  # reason -> count
        if host_keys is not None and set(host_keys) != set(self.hosts):
            raise ValueError("host_keys must hold a key for every host, and only for them")
        self._host_keys = dict(host_keys) if host_keys is not None else None
        self._check = AnswerCheck(self.hosts, self.rejected,
                                  self._verify_done if host_keys is not None else None)
        self._nonce = 0  # the exchange under way: every tick carries a larger one
        self._inbox: queue.SimpleQueue[tuple[str, bytes, bytes | None]] = queue.SimpleQueue()
        self._publishers = {h: session.declare_publisher(keys.clock(h)) for h in self.hosts}
        self._subs = [
            session.declare_subscriber(keys.done_any, self._on_sample),
            session.declare_subscriber(keys.ready_any, self._on_sample),
        ]
        self._queryable = None
        if setup is not None:
            self._setup = setup
            self._queryable = session.declare_queryable(keys.setup, self._on_setup_query)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        attachment = sample.attachment
        self._inbox.put((str(sample.key_expr), sample.payload.to_bytes(),
                         attachment.to_bytes() if attachment is not None else None))

    def _on_setup_query(self, query: zenoh.Query) -> None:
        """The run's set-up; to a query whose payload is `{"host": H, "nonce": N}` with a
        proof for H over N, so that H knows it is this run's (docs/wire.md)."""
        attachment = None
        try:
            ask = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
            host, nonce = ask.get("host"), str(ask.get("nonce", ""))
            if self._host_keys is not None and host in self._host_keys:
                attachment = bus_auth.proof(self._host_keys[host], bus_auth.SETUP,
                                            self.keys.run_id, host, nonce, self._setup)
                if bus_auth.verify(self._host_keys[host], bus_auth.SETUP, self.keys.run_id,
                                   host, self._setup, attachment) is None:
                    attachment = None  # not a nonce this protocol allows
        except (ValueError, AttributeError, TypeError) as exc:
            log.warning("a set-up query with a payload that is not {host, nonce}: %s", exc)
        try:
            query.reply(self.keys.setup, self._setup, attachment=attachment)
        except zenoh.ZError as exc:  # the querier is gone
            log.warning("could not answer a set-up query: %s", exc)

    def _verify_done(self, host: str, data: bytes, attachment: bytes | None) -> str | None:
        assert self._host_keys is not None
        return bus_auth.verify(self._host_keys[host], bus_auth.DONE, self.keys.run_id, host,
                               data, attachment)

    def _put_tick(self, host: str, data: bytes) -> None:
        if self._host_keys is None:
            self._publishers[host].put(data)
        else:
            self._publishers[host].put(data, attachment=bus_auth.proof(
                self._host_keys[host], bus_auth.TICK, self.keys.run_id, host, self._nonce,
                data))

    def _next(self, deadline: float, waiting: set[str], what: str,
              within_s: float | None = None) -> tuple[str, bytes, bytes | None]:
        """The next message in the inbox; past the deadline, a HostFailure naming the
        hosts of `waiting` and the time they had (within_s, else host_timeout_s)."""
        while True:
            problem = self.health_check()
            if problem:
                raise HostFailure(problem)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                names = ", ".join(sorted(waiting))
                had_s = self.timeout_s if within_s is None else within_s
                raise HostFailure(
                    f"host(s) {names} did not answer {what} within {had_s:g} s"
                    f"{self._check.refused_on(waiting)}"
                )
            try:
                return self._inbox.get(timeout=min(_POLL_S, remaining))
            except queue.Empty:
                continue

    def _ready(self, key: str, data: bytes, attachment: bytes | None) -> wire.Ready | None:
        """The Ready in `data` if it is a host's own, with a valid proof; else None
        (counted)."""
        check = self._check
        key_host = self.keys.host_of(key)
        try:
            ready = wire.decode_ready(data)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            check.reject("malformed", key, str(exc), key_host)
            return None
        if ready.host not in self.hosts or key_host != ready.host:
            check.reject("foreign_host", key, ready.host, key_host)
            return None
        if self._host_keys is not None and bus_auth.verify(
                self._host_keys[ready.host], bus_auth.READY, self.keys.run_id,
                ready.host, data, attachment) != "0":
            check.reject(bus_auth.BAD_PROOF, key, f"a Ready without a valid proof of "
                         f"{ready.host}", key_host)
            return None
        return ready

    def wait_ready(self, timeout_s: float,
                   host_timeouts_s: Mapping[str, float] | None = None) -> None:
        """Wait for every host's Ready: each host for timeout_s, or for its own time in
        host_timeouts_s (the external hosts': external_timeout_s), from now. The first
        host whose time is up ends the wait (a HostFailure naming it, and what was
        refused on its key)."""
        start = time.monotonic()
        limits_s = {host: timeout_s for host in self.hosts} | dict(host_timeouts_s or {})
        waiting = set(self.hosts)
        while waiting:
            within_s = min(limits_s[host] for host in waiting)
            late = {host for host in waiting if limits_s[host] == within_s}
            key, data, attachment = self._next(start + within_s, late,
                                               "the start-up handshake", within_s)
            if "/ready/" not in key:  # a Done before the first tick: no answer to anything
                self._check.accept(self.keys.host_of(key), data, 0, set(), key, attachment,
                                   str(self._nonce))
                continue
            ready = self._ready(key, data, attachment)
            if ready is None:
                continue
            if ready.protocol != wire.PROTOCOL_VERSION:
                raise HostFailure(
                    f"host {ready.host} speaks protocol {ready.protocol}, "
                    f"this driver {wire.PROTOCOL_VERSION}"
                )
            waiting.discard(ready.host)

    def exchange(self, k: int, ticks: Mapping[str, bytes],
                 meanwhile: Callable[[], None] | None = None) -> dict[str, wire.Done]:
        """Publish the encoded ticks of step k, run `meanwhile` while the hosts work, and
        collect every host's Done k."""
        self._nonce += 1
        nonce = str(self._nonce)
        for host in self.hosts:
            self._put_tick(host, ticks[host])
        if meanwhile is not None:
            meanwhile()
        answers: dict[str, wire.Done] = {}
        waiting = set(self.hosts)
        deadline = time.monotonic() + self.timeout_s
        while waiting:
            key, data, attachment = self._next(deadline, waiting, f"step {k}")
            if "/done/" not in key:
                self._ready(key, data, attachment)  # a late one is a host's; others counted
                continue
            done = self._check.accept(self.keys.host_of(key), data, k, waiting, key,
                                      attachment, nonce)
            if done is not None:
                answers[done.host] = done
                waiting.discard(done.host)
        return answers

    def stop(self, k: int, t_ns: int) -> None:
        """Tell every host that the run is over."""
        self._nonce += 1
        data = wire.encode(wire.Tick(k=k, t_ns=t_ns, stop=True))
        for host in self.hosts:
            self._put_tick(host, data)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        for pub in self._publishers.values():
            pub.undeclare()
        if self._queryable is not None:
            self._queryable.undeclare()


# What a host's clock refused, as its next Done reports it (Done.rejected): a tick that
# did not decode, had no valid proof of the driver, or was one the host obeyed before.
TICK_REJECTED = {"malformed": "tick_malformed", bus_auth.BAD_PROOF: "tick_bad_proof",
                 bus_auth.REPLAYED: "tick_replayed"}


class HostClock:
    """A host's end of the clock: iterate over ticks, answer each with a Done.

    With its key it obeys only ticks with a valid proof of the driver, each newer than
    the last it obeyed, and proves its own Ready and Done; what it refused is counted in
    `rejected` and reported with its next Done (`tick_*` in Done.rejected)."""

    def __init__(self, session: Session, keys: RunKeys, host: str, timeout_s: float,
                 key: bytes | None = None) -> None:
        self.keys = keys
        self.host = host
        self.timeout_s = timeout_s
        self.key = key
        self.decode_ns = 0  # CPU time of this thread decoding ticks (vtl bench)
        self.rejected: Counter[str] = Counter()
        self._unreported: Counter[str] = Counter()
        self._nonce = 0  # of the last tick obeyed
        self._inbox: queue.SimpleQueue[tuple[bytes, bytes | None]] = queue.SimpleQueue()
        self._sub = session.declare_subscriber(keys.clock(host), self._on_sample)
        self._done_pub = session.declare_publisher(keys.done(host))
        self._ready_pub = session.declare_publisher(keys.ready(host))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        attachment = sample.attachment
        self._inbox.put((sample.payload.to_bytes(),
                         attachment.to_bytes() if attachment is not None else None))

    def _reject(self, reason: str, detail: str) -> None:
        self.rejected[reason] += 1
        self._unreported[TICK_REJECTED[reason]] += 1
        log.warning("host %s dropped a tick (%s): %s", self.host, reason, detail)

    def _proven(self, data: bytes, attachment: bytes | None) -> bool:
        """Whether a tick is the driver's and newer than the last one obeyed."""
        if self.key is None:
            return True
        nonce = bus_auth.verify(self.key, bus_auth.TICK, self.keys.run_id, self.host, data,
                                attachment)
        if nonce is None or not nonce.isdigit():
            self._reject(bus_auth.BAD_PROOF, "no valid proof of the driver")
            return False
        if int(nonce) <= self._nonce:
            self._reject(bus_auth.REPLAYED, f"exchange {nonce}, after {self._nonce}")
            return False
        self._nonce = int(nonce)
        return True

    def ticks(self, first_tick_timeout_s: float) -> Iterator[wire.Tick]:
        """Announce readiness until the first tick, then yield ticks until the stop tick."""
        ready = wire.encode(wire.Ready(host=self.host))
        ready_proof = (bus_auth.proof(self.key, bus_auth.READY, self.keys.run_id, self.host,
                                      0, ready) if self.key is not None else None)
        deadline = time.monotonic() + first_tick_timeout_s
        started = False
        while True:
            if started:
                got = self._get(self.timeout_s)
                if got is None:
                    raise HostFailure(
                        f"host {self.host}: no tick from the driver for {self.timeout_s:g} s"
                    )
            else:
                if time.monotonic() > deadline:
                    raise HostFailure(
                        f"host {self.host}: no first tick within {first_tick_timeout_s:g} s"
                    )
                self._ready_pub.put(ready, attachment=ready_proof)
                got = self._get(_ANNOUNCE_S)
                if got is None:
                    continue
            data, attachment = got
            try:
                start = time.thread_time_ns()
                tick = wire.decode_tick(data)
                self.decode_ns += time.thread_time_ns() - start
            except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                self._reject("malformed", str(exc))
                continue
            if not self._proven(data, attachment):
                continue
            started = True
            if tick.stop:
                return
            yield tick

    def _get(self, wait_s: float) -> tuple[bytes, bytes | None] | None:
        try:
            return self._inbox.get(timeout=wait_s)
        except queue.Empty:
            return None

    def answer(self, done: wire.Done) -> None:
        """Publish the Done of the tick last yielded (with what was refused since the
        last answer)."""
        if self._unreported:
            merged = Counter(done.rejected)
            merged.update(self._unreported)
            self._unreported.clear()
            done = msgspec.structs.replace(done, rejected=dict(sorted(merged.items())))
        data = wire.encode(done)
        if self.key is None:
            self._done_pub.put(data)
        else:
            self._done_pub.put(data, attachment=bus_auth.proof(
                self.key, bus_auth.DONE, self.keys.run_id, self.host, self._nonce, data))

    def close(self) -> None:
        self._sub.undeclare()
        self._done_pub.undeclare()
        self._ready_pub.undeclare()
