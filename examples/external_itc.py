"""An intersection controller that joins a vtl run from outside: a fixed-time light.

Written against the wire protocol of docs/wire.md alone (zenoh and json, nothing of
vtl), it plays the run's "itc" host: it finds the run, takes the junction's map and
its timing from the run's set-up, answers every tick of the lock-step clock, shows its
light and broadcasts it as SignalState frames. It does what vtl's own `fixed`
controller does, so a run with it gives the same results as one with the built-in host.

    vtl run --controller fixed --listen tcp/127.0.0.1:7447 --external-host itc
    python examples/external_itc.py --connect tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time

import zenoh

PROTOCOL = 5
NS_PER_S = 1_000_000_000
LISTENS = ["Beacon", "EvRequest", "EvClear"]  # what vtl's ITC listens to (radio load alike)


def open_session(connect: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([connect]))
    return zenoh.open(config)


def find_run(session: zenoh.Session, run_id: str, timeout_s: float) -> dict:
    """The run's set-up (RunInfo), asked of `vtl/<run>/setup` until a run answers."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for reply in session.get(f"vtl/{run_id or '*'}/setup", timeout=1.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        time.sleep(0.2)
    raise SystemExit(f"no vtl run answered on vtl/{run_id or '*'}/setup in {timeout_s:g} s")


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


def serve(session: zenoh.Session, run: dict, name: str) -> int:
    """Answer the run's ticks until it says stop; the number of steps served."""
    spec = run["hosts"][name]
    itc = FixedTimeItc(spec)
    prefix = f"vtl/{run['run_id']}"
    ticks: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    sub = session.declare_subscriber(f"{prefix}/clock/{name}",
                                     lambda sample: ticks.put(sample.payload.to_bytes()))
    done_pub = session.declare_publisher(f"{prefix}/done/{name}")
    ready_pub = session.declare_publisher(f"{prefix}/ready/{name}")
    ready = json.dumps({"host": name, "protocol": PROTOCOL})
    steps, said_listens = 0, False
    try:
        while True:
            try:
                data = ticks.get(timeout=0.1 if steps == 0 else 60.0)
            except queue.Empty:
                if steps:
                    raise SystemExit("the run sent no tick for 60 s") from None
                ready_pub.put(ready)  # announce until the first tick
                continue
            tick = json.loads(data)
            if tick.get("stop"):
                return steps
            if tick.get("event"):  # copies for agents that react at arrival: it has none
                done_pub.put(json.dumps({"host": name, "k": tick["k"]}))
                continue
            frames, commands = itc.step(tick["t_ns"])
            done = {"host": name, "k": tick["k"], "frames": frames, "commands": commands,
                    "listening": [] if said_listens else [
                        {"agent_id": "itc", "listens": LISTENS}], "logs": []}
            said_listens = True
            done_pub.put(json.dumps(done))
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
    parser.add_argument("--run-id", default="", help="which run (default: the one that answers)")
    parser.add_argument("--host", default="itc", help="the host name to play (default itc)")
    parser.add_argument("--wait", type=float, default=60.0, metavar="S",
                        help="how long to look for the run (default 60 s)")
    args = parser.parse_args()
    session = open_session(args.connect)
    try:
        run = find_run(session, args.run_id, args.wait)
        if run["protocol"] != PROTOCOL:
            raise SystemExit(f"the run speaks protocol {run['protocol']}, this host {PROTOCOL}")
        if args.host not in run["hosts"]:
            raise SystemExit(f"the run waits for no host {args.host!r}: {sorted(run['hosts'])}")
        steps = serve(session, run, args.host)
    finally:
        session.close()
    print(f"served {steps} steps of run {run['run_id']} as host {args.host}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
