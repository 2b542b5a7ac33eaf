"""An intersection controller that joins a vtl run from outside: a fixed-time light.

Written against the wire protocol of docs/wire.md alone (zenoh, json and the standard
library's hmac, nothing of vtl), it plays the run's "itc" host: it finds the run, takes
the junction's map and its timing from the run's set-up, answers every tick of the
lock-step clock, shows its light and broadcasts it as SignalState frames. It does what
vtl's own `fixed` controller does, so a run with it gives the same results as one with
the built-in host. It proves every message it sends with the key the run gave it, and
obeys only what the run proves with that key (docs/wire.md "Security").

    vtl run --controller fixed --listen tcp/127.0.0.1:7447 --external-host itc \
        --set bus.key_file='"itc.key"'
    python examples/external_itc.py --connect tcp/127.0.0.1:7447 --key-file itc.key
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import json
import queue
import secrets
import sys
import time
from pathlib import Path

import zenoh

PROTOCOL = 7
NS_PER_S = 1_000_000_000
LISTENS = ["Beacon", "EvRequest", "EvClear"]  # what vtl's ITC listens to (radio load alike)


class Prover:
    """The proofs of docs/wire.md: NONCE ":" hex(HMAC-SHA256(key, "vtl/7" LF KIND LF RUN LF
    HOST LF NONCE LF BODY)) in a message's attachment."""

    def __init__(self, key: bytes, host: str) -> None:
        self.key, self.host = key, host

    def proof(self, kind: str, run_id: str, nonce: str, body: bytes) -> bytes:
        head = "\n".join(("vtl/7", kind, run_id, self.host, nonce, "")).encode()
        return f"{nonce}:{hmac.new(self.key, head + body, hashlib.sha256).hexdigest()}".encode()

    def nonce(self, kind: str, run_id: str, body: bytes, attachment: zenoh.ZBytes | None,
              ) -> str | None:
        """The nonce of a valid proof of `body`, or None."""
        if attachment is None:
            return None
        got = attachment.to_bytes()
        nonce = got.split(b":", 1)[0].decode("ascii", "replace")
        ok = hmac.compare_digest(self.proof(kind, run_id, nonce, body), got)
        return nonce if ok else None


def read_key(path: str) -> bytes:
    key = bytes.fromhex(Path(path).read_text().strip())
    if len(key) != 32:
        raise SystemExit(f"{path}: a key is 64 hex digits")
    return key


def open_session(connect: str, tls: dict | None) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([connect]))
    if tls:
        config.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(config)


def find_run(session: zenoh.Session, run_id: str, prover: Prover, timeout_s: float) -> dict:
    """The run's set-up (RunInfo), asked of `vtl/<run>/setup` until a run answers with a
    proof, made with this host's key, of the answer and of a nonce chosen here (so that
    nobody else can make this host join a run of theirs, nor an old run's answer)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        nonce = secrets.token_hex(16)
        ask = json.dumps({"host": prover.host, "nonce": nonce})
        for reply in session.get(f"vtl/{run_id or '*'}/setup", payload=ask, timeout=1.0):
            if reply.ok is None:
                continue
            body = reply.ok.payload.to_bytes()
            try:
                run = json.loads(body)
                proven = prover.nonce("setup", run["run_id"], body, reply.ok.attachment)
            except (ValueError, KeyError, TypeError):
                continue
            if proven == nonce:
                return run
            print(f"ignored a set-up answer without a valid proof (run "
                  f"{run.get('run_id')!r}): another key?", file=sys.stderr)
        time.sleep(0.2)
    raise SystemExit(f"no vtl run answered on vtl/{run_id or '*'}/setup with a valid proof "
                     f"for host {prover.host} in {timeout_s:g} s")


def light_state(jmap: dict, green_axis: str | None, color: str) -> str:
    """The link states with one axis's movements in `color` ('G': left turns yield)."""
    links = 1 + max((m["tls_link_index"] for m in jmap["movements"]), default=-1)
    axis_of = {a["edge_id"]: a["axis"] for a in jmap["approaches"]}
    chars = ["r"] * links
    for m in jmap["movements"]:
        if m["tls_link_index"] >= 0 and axis_of.get(m["from_edge"]) == green_axis:
            left = m["turn"] in ("l", "L", "t")
            chars[m["tls_link_index"]] = ("g" if left else "G") if color == "G" else color
    return "".join(chars)


class FixedTimeItc:
    """N-S green, yellow, all-red, E-W green, yellow, all-red, round and round."""

    def __init__(self, spec: dict) -> None:
        self.jmap = spec["jmap"]
        plan, itc = spec["itc"]["fixed"], spec["itc"]
        self.intervals: list[tuple[str, int]] = []
        for axis in ("NS", "EW"):
            self.intervals.append((light_state(self.jmap, axis, "G"), _ns(plan["green_s"])))
            self.intervals.append((light_state(self.jmap, axis, "y"), _ns(plan["yellow_s"])))
            if plan["all_red_s"] > 0:
                self.intervals.append((light_state(self.jmap, None, "r"),
                                       _ns(plan["all_red_s"])))
        self.cycle_ns = sum(d for _, d in self.intervals)
        self.spat_every_ns = _ns(itc["spat_interval_s"])
        self.shown: int | None = None
        self.last_spat_ns: int | None = None
        self.seq = 0

    def interval_at(self, t_ns: int) -> tuple[int, int]:
        """(the interval shown at t_ns, the time it ends)."""
        offset, elapsed = t_ns % self.cycle_ns, 0
        for index, (_state, duration) in enumerate(self.intervals):
            elapsed += duration
            if offset < elapsed:
                return index, t_ns - offset + elapsed
        raise AssertionError("the offset is below the cycle's length")

    def step(self, t_ns: int) -> tuple[list[dict], list[dict]]:
        """This step's frames and commands."""
        index, ends_ns = self.interval_at(t_ns)
        state = self.intervals[index][0]
        frames, commands = [], []
        changed = index != self.shown
        if changed:
            self.shown = index
            commands.append({"type": "SetLight", "tls_id": self.jmap["tls_id"], "state": state})
        if changed or self.last_spat_ns is None or t_ns - self.last_spat_ns >= self.spat_every_ns:
            self.last_spat_ns = t_ns
            frames.append({
                "type": "SignalState", "sender_id": "itc", "station_type": "rsu",
                "seq": self.seq, "send_t_ns": t_ns, "pos_x_m": self.jmap["center_x_m"],
                "pos_y_m": self.jmap["center_y_m"], "dest": [], "tls_id": self.jmap["tls_id"],
                "state": state, "phase": index, "next_change_t_ns": ends_ns})
            self.seq += 1
        return frames, commands


def _ns(seconds: float) -> int:
    return round(seconds * NS_PER_S)


def serve(session: zenoh.Session, run: dict, prover: Prover) -> int:
    """Answer the run's ticks until it says stop; the number of steps served."""
    name, run_id = prover.host, run["run_id"]
    spec = run["hosts"][name]
    itc = FixedTimeItc(spec)
    prefix = f"vtl/{run_id}"
    ticks: queue.SimpleQueue[tuple[bytes, zenoh.ZBytes | None]] = queue.SimpleQueue()
    sub = session.declare_subscriber(
        f"{prefix}/clock/{name}",
        lambda sample: ticks.put((sample.payload.to_bytes(), sample.attachment)))
    done_pub = session.declare_publisher(f"{prefix}/done/{name}")
    ready_pub = session.declare_publisher(f"{prefix}/ready/{name}")
    ready = json.dumps({"host": name, "protocol": PROTOCOL}).encode()
    ready_proof = prover.proof("ready", run_id, "0", ready)
    steps, said_listens, last_nonce = 0, False, 0

    def answer(done: dict, nonce: str) -> None:
        body = json.dumps(done).encode()
        done_pub.put(body, attachment=prover.proof("done", run_id, nonce, body))

    try:
        while True:
            try:
                data, attachment = ticks.get(timeout=0.1 if steps == 0 else 60.0)
            except queue.Empty:
                if steps:
                    raise SystemExit("the run sent no tick for 60 s") from None
                ready_pub.put(ready, attachment=ready_proof)  # announce until the first tick
                continue
            nonce = prover.nonce("tick", run_id, data, attachment)
            if nonce is None or not nonce.isdigit() or int(nonce) <= last_nonce:
                print("ignored a tick without a valid proof of the run (or an old one)",
                      file=sys.stderr)
                continue
            last_nonce = int(nonce)
            tick = json.loads(data)
            if tick.get("stop"):
                return steps
            if tick.get("event"):  # copies for agents that react at arrival: it has none
                answer({"host": name, "k": tick["k"]}, nonce)
                continue
            frames, commands = itc.step(tick["t_ns"])
            done = {"host": name, "k": tick["k"], "frames": frames, "commands": commands,
                    "listening": [] if said_listens else [
                        {"agent_id": "itc", "listens": LISTENS}], "logs": []}
            said_listens = True
            answer(done, nonce)
            steps += 1
    finally:
        sub.undeclare()
        done_pub.undeclare()
        ready_pub.undeclare()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--connect", required=True, metavar="ENDPOINT",
                        help="the endpoint the run listens on (vtl run --listen)")
    parser.add_argument("--key-file", required=True, metavar="FILE",
                        help="this host's key, as the run gave it (bus.key_file, or the "
                             "run's external-hosts.key)")
    parser.add_argument("--tls-ca", metavar="PEM", help="over tls/: the CA that signed the "
                        "run's certificate (and this host's)")
    parser.add_argument("--tls-cert", metavar="PEM", help="over tls/ with mutual TLS: this "
                        "host's certificate (its common name: the host's name)")
    parser.add_argument("--tls-key", metavar="PEM", help="... and its private key")
    parser.add_argument("--run-id", default="", help="which run (default: the one that answers)")
    parser.add_argument("--host", default="itc", help="the host name to play (default itc)")
    parser.add_argument("--wait", type=float, default=60.0, metavar="S",
                        help="how long to look for the run (default 60 s)")
    args = parser.parse_args()
    tls = None
    if args.tls_ca:
        tls = {"root_ca_certificate": args.tls_ca, "enable_mtls": bool(args.tls_cert)}
        if args.tls_cert:
            tls.update(connect_certificate=args.tls_cert, connect_private_key=args.tls_key)
    prover = Prover(read_key(args.key_file), args.host)
    session = open_session(args.connect, tls)
    try:
        run = find_run(session, args.run_id, prover, args.wait)
        if run["protocol"] != PROTOCOL:
            raise SystemExit(f"the run speaks protocol {run['protocol']}, this host {PROTOCOL}")
        if args.host not in run["hosts"]:
            raise SystemExit(f"the run waits for no host {args.host!r}: {sorted(run['hosts'])}")
        steps = serve(session, run, prover)
    finally:
        session.close()
    print(f"served {steps} steps of run {run['run_id']} as host {args.host}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
