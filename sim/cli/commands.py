"""The `vtl` command line: `vtl run`,
`vtl replay metrics|evs|arrivals|foxglove|plot|redrive|unpack`, `vtl sweep`, `vtl report`,
`vtl config`, `vtl bench`."""

from __future__ import annotations

import argparse
import collections
import json
import logging
import os
import select
import sys
import textwrap
from pathlib import Path

from comms.transport import HostFailure
from logs.ev_trips import PLACES, EvTrip
from logs.foxglove_topics import DEFAULT_FRAMES_SHARE, TOPICS
from logs.reader import LogError, RunLog
from sim.cli.bench import add_parser as add_bench_parser
from sim.cli.bench import command as bench_command
from sim.config import ConfigError, resolve_config
from sim.controllers import controller_names
from sim.profiles import PROFILES
from sim.sumo.driver import SumoError
from sim.sumo.network import ScenarioError
from sim.termination import sigterm_as_interrupt

DESCRIPTION = """\
vtl: message-level co-simulation of intersection control for connected, autonomous
vehicles with emergency-vehicle priority. Every vehicle and the intersection
controller (ITC) are agents that talk only through 802.11p-style frames over Zenoh,
through a channel with configurable latency and loss; SUMO is the ground truth for
motion; every run is recorded to one MCAP file.
"""

RUN_EPILOG = """\
configuration: defaults, then --config FILE (TOML), then each --set KEY=VALUE in
order, then the short forms (--controller, --loss, ...). Keys are dotted paths of the
resolved configuration, e.g. --set channel.frames.EvRequest.loss=1.0,
--set scenario.lanes_per_approach=1, --set itc.fixed.green_s=20. See docs/config.md.

output: runs/<name>/run.mcap, summary.json, the SUMO network (*.net.xml) and routes
(*.rou.xml) it used; <name> is made from the resolved configuration.
"""


class _Progress:
    """One line of progress on stderr, rewritten in place on a terminal."""

    _PACE_WINDOW_S = 10.0  # the time left is estimated from the pace of the last 10 s

    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self._last_line_wall = -1e9
        self._recent: collections.deque[tuple[float, float]] = collections.deque()

    def __call__(self, p: object) -> None:
        from sim.pipeline.run import ProgressInfo

        assert isinstance(p, ProgressInfo)
        rtf = p.t_s / p.wall_s if p.wall_s > 0 else 0.0
        # The pace falls as the network fills: the recent one says more than the mean.
        self._recent.append((p.wall_s, p.t_s))
        while self._recent[0][0] < p.wall_s - self._PACE_WINDOW_S:
            self._recent.popleft()
        wall0, t0 = self._recent[0]
        pace = (p.t_s - t0) / (p.wall_s - wall0) if p.wall_s > wall0 else rtf
        left_s = (p.end_s - p.t_s) / pace if pace > 0 else 0.0
        # Less if the network empties before the drain's end.
        line = (f"t = {p.t_s:7.1f} / {p.end_s:.0f} s sim  {p.vehicles:4d} vehicles  "
                f"{rtf:5.1f}x real time  ~{left_s:4.0f} s left at this pace")
        if self.tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        elif p.wall_s - self._last_line_wall >= 10:
            self._last_line_wall = p.wall_s
            print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=sys.stderr)


def _fmt(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


TABLE_KEYS = (
    ("pcu_per_lane_h", "pcu/ln/h"), ("departed", "departed"), ("arrived", "arrived"),
    ("mean_wait_s_ev", "wait EV s"), ("mean_wait_s_nonev", "wait non-EV s"),
    ("mean_time_loss_s_ev", "loss EV s"), ("mean_time_loss_s_nonev", "loss non-EV s"),
    ("mean_depart_delay_s_ev", "enter delay EV s"),
    ("mean_depart_delay_s_nonev", "enter delay non-EV s"),
    # Time loss plus the wait to enter, of all the demand (docs/metrics.md: total delay).
    ("mean_total_delay_s_ev", "total delay EV s"),
    ("mean_total_delay_s_nonev", "total delay non-EV s"),
    ("never_entered", "never entered"),
    ("mean_queue_veh", "queue veh"), ("mean_waiting_to_enter_veh", "outside veh"),
    ("throughput_pcu_ln_h", "thru pcu/ln/h"),
    ("collisions", "collisions"), ("frames_sent", "frames tx"),
    ("frames_delivered", "delivered"), ("frames_dropped", "dropped"), ("rtf", "rtf"),
)


def settings_line(config: dict) -> str:
    """The run's main settings, then every other setting that is not the default."""
    from sim.config import RunConfig, flatten

    main = ("controller", "profile", "seed", "layout")
    head = ", ".join(f"{k} {config.get(k)}" for k in main)
    # Both through JSON, as a summary's config went: tuples become lists, so a list
    # field at its default compares equal to the default.
    defaults = dict(flatten(json.loads(json.dumps(RunConfig().to_dict()))))
    changed = [f"{k}={json.dumps(v)}" for k, v in flatten(json.loads(json.dumps(config)))
               if k not in main and defaults.get(k, object()) != v]
    return head + ("; non-default: " + ", ".join(changed) if changed else "; defaults otherwise")


def summary_table(summary: dict) -> str:
    rows = [["segment", *[title for _, title in TABLE_KEYS]]]
    for seg in summary["segments"]:
        rows.append([str(seg["segment"]), *[_fmt(seg.get(k)) for k, _ in TABLE_KEYS]])
    rows.append(["run", *[_fmt(summary.get(k)) for k, _ in TABLE_KEYS]])
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    head = (f"controller {summary['controller']}, seed {summary['seed']}, "
            f"{summary['sim_time_s']:.1f} s simulated in {_fmt(summary.get('wall_s'))} s "
            f"(rtf {_fmt(summary.get('rtf'))}), {summary['unfinished']} vehicles unfinished")
    outside = summary.get("waiting_to_enter_at_end")
    if outside and summary.get("complete", True):  # only the total delay counts them
        head += f", {outside} never entered (their entry lane stayed full)"
    if "config" in summary:
        head += "\n" + settings_line(summary["config"])
    return "\n".join([head, *lines])


def _add_run_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run", help="run one scenario and record it",
        description="Run one scenario (default: the built-in four-leg intersection, "
                    "controller fixed, profile short, seed 1) and record it to MCAP.",
        epilog=RUN_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_config_options(p)
    p.add_argument("--out", type=Path, default=Path("runs"), metavar="DIR",
                   help="directory for run outputs (default runs/)")
    p.add_argument("--json", action="store_true", help="print summary.json instead of a table")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")


def _add_config_options(p: argparse.ArgumentParser) -> None:
    """The options that shape a run's configuration (vtl run and vtl config)."""
    p.add_argument("--controller", metavar="NAME",
                   help=f"intersection controller: {', '.join(controller_names())} "
                        "(default fixed)")
    p.add_argument("--profile", metavar="NAME",
                   help=f"traffic volume profile: {', '.join(sorted(PROFILES))} (default short: "
                        "400, 800, 1600, 800, 400 pcu/lane/h, 60 s each; paper: 600 s each; "
                        "smoke: 10 s each, a check that a set-up works, too short for "
                        "results; capacity: the saturation test, 300-1000 pcu/lane/h stepped "
                        "up, 280 s each (capacity-short: 140 s); "
                        "other volumes: --set 'volumes_pcu_per_lane_h=[400, 800, 1000, 800, "
                        "400]')")
    p.add_argument("--seed", type=int, metavar="N", help="run seed: demand, SUMO, channel "
                   "(default 1)")
    p.add_argument("--fleet", choices=("cav", "human"),
                   help="driver model of every vehicle: cav, automated (default); human, "
                        "SUMO's human driver (imperfection 0.5, speed spread 0.1, 1 s "
                        "reaction time); explicit demand.car/demand.ev values win")
    p.add_argument("--layout", choices=("inproc", "procs"),
                   help="inproc: driver and agent hosts in one process, frames still over "
                        "Zenoh (default); procs: ITC and vehicle hosts as separate processes "
                        "connected over a unix socket of the run")
    p.add_argument("--config", type=Path, metavar="FILE", help="TOML file of config values")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                   help="set any config field by its dotted key (repeatable)")
    p.add_argument("--loss", type=float, metavar="P",
                   help="i.i.d. loss probability of every frame type (channel.loss)")
    p.add_argument("--latency-ms", type=float, metavar="L",
                   help="latency of every frame type in ms (channel.latency_ms)")
    p.add_argument("--net", type=Path, metavar="FILE", help="your own SUMO network")
    p.add_argument("--routes", type=Path, metavar="FILE",
                   help="your own SUMO routes for --net (default: generated demand)")
    p.add_argument("--junction", metavar="ID", help="the controlled junction of --net")
    p.add_argument("--end", type=float, metavar="S",
                   help="with --routes: the run's length in s (default: the file's last "
                        "departure)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="a Zenoh endpoint the run listens on, for hosts started elsewhere, "
                        "e.g. tcp/127.0.0.1:7447 (repeatable; docs/wire.md)")
    p.add_argument("--external-host", action="append", metavar="NAME", dest="external_hosts",
                   help="a host of the run that it does not start but waits for on --listen: "
                        "itc, or vehicles (repeatable; examples/ has one)")
    p.add_argument("--live", nargs="?", const=f"{LIVE_HOST}:{LIVE_PORT}", metavar="[HOST:]PORT",
                   help="serve the run to Foxglove as it goes, over its WebSocket protocol "
                        f"(default {LIVE_HOST}:{LIVE_PORT}; open Foxglove, Open connection, "
                        "Foxglove WebSocket, with docs/foxglove-layout.json); "
                        "record.foxglove=true writes the same scene to scene.mcap")
    p.add_argument("--pace", type=float, metavar="RTF",
                   help="run at most RTF simulated seconds per wall-clock second (1: real "
                        "time), to watch it --live; default: as fast as it goes")


def _add_replay_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="work with a recorded run.mcap",
                       description="Work with a recorded run.mcap.")
    rsub = p.add_subparsers(dest="replay_command", required=True, metavar="COMMAND")
    r = rsub.add_parser(
        "redrive", help="re-drive one agent from the log and diff what it does",
        description="Rebuild an agent (the ITC, or a vehicle's) as its host built it, from "
                    "the log's configuration (changed by --set) and map; step it open loop "
                    "with what the log says it was given (its inbox in the medium's order, "
                    "in a secured run screened by its host's security as the run made it; "
                    "its own ground truth, its clock, its pauses and restarts); and compare "
                    "what it sends, commands and logs, and the verdicts on its copies, with "
                    "what the log recorded, field by field. Says 'identical' or the first "
                    "divergence and the count of all. "
                    "A regression check of a controller against logs of an older version, "
                    "or 'what would it have decided with this parameter' on the same inputs.",
        epilog="exit status: 0 identical, 1 diverged, 2 an error")
    r.add_argument("file", type=Path, metavar="FILE.mcap")
    r.add_argument("--agent", default="itc", metavar="ID",
                   help="the agent to re-drive: itc (default) or a vehicle id, e.g. v0042")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                   help="change the agent's config, e.g. itc.fixed.green_s=20 (repeatable)")
    r.add_argument("--ignore-fields", default="", metavar="F1,F2",
                   help="fields to leave out of the comparison, e.g. send_t_ns,revision")
    r.add_argument("--json", action="store_true", help="print the result as JSON")
    m = rsub.add_parser("metrics", help="recompute the summary from the log alone",
                        description="Recompute the run's summary from the MCAP log alone and "
                                    "print it; it equals the run's summary.json.")
    m.add_argument("file", type=Path, metavar="FILE.mcap")
    m.add_argument("--json", action="store_true", help="print JSON instead of a table")
    e = rsub.add_parser("evs", help="each EV's trip: halts, waits, where it lost time",
                        description="For each EV of the run, from the MCAP log alone: when it "
                                    "came, its approach lane, when it crossed the stop line, "
                                    "its halts and wait, and its time loss split by where it "
                                    "was lost (beyond the control zone, in it, in the "
                                    "junction, elsewhere).")
    e.add_argument("file", type=Path, metavar="FILE.mcap")
    e.add_argument("--json", action="store_true", help="print JSON instead of a table")
    a = rsub.add_parser(
        "arrivals", help="how closely the vehicles kept their reservations",
        description="From the MCAP log alone, per turn and place in the platoon (leader, "
                    "follower): the vehicles' arrival error at the stop line against their "
                    "own time in the reservation they held (percentiles; > 0 late), how "
                    "many were early, more than 0.1 s late, or slower at the line than "
                    "their slot counted on, and the mean time a vehicle spent in one of "
                    "its conflict zones (docs/vtl-ev.md).")
    a.add_argument("file", type=Path, metavar="FILE.mcap")
    a.add_argument("--from", type=float, default=0.0, dest="t0_s", metavar="S",
                   help="only crossings from this simulated time on")
    a.add_argument("--to", type=float, default=float("inf"), dest="t1_s", metavar="S",
                   help="only crossings before this simulated time")
    a.add_argument("--json", action="store_true", help="print JSON instead of a table")
    f = rsub.add_parser(
        "foxglove", help="write a Foxglove scene (MCAP) of the run",
        description="Write the run as a scene that Foxglove opens and draws: the junction "
                    "(lanes, internal paths, stop lines, the control zone, the road-side "
                    "unit), every vehicle per step as a box coloured by EV (red), platoon "
                    "(the reservation it holds) or none (grey), a share of the frames as "
                    "arrows from sender to receiver (delivered green, dropped pink), and "
                    "each vehicle's speed, distance to the stop line and slot on "
                    "/vehicles/state for the Plot panel. Log times are the sim time. Open "
                    "it in Foxglove with docs/foxglove-layout.json (docs/replay.md).",
        epilog=FOXGLOVE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    f.add_argument("file", type=Path, metavar="FILE.mcap", help="a run's log (run.mcap)")
    f.add_argument("-o", "--out", type=Path, metavar="SCENE.mcap",
                   help="the scene file (default: scene.mcap beside the log)")
    f.add_argument("--frames-share", type=_share, default=DEFAULT_FRAMES_SHARE, metavar="P",
                   help="share of the frames drawn as arrows, all copies of each, chosen by a "
                        f"hash of (sender, seq) (default {DEFAULT_FRAMES_SHARE}; 0: none, 1: "
                        "all, a big file)")
    u = rsub.add_parser(
        "unpack", help="write the log again with every topic JSON",
        description="Write the run's log again as `record.packed = false` would have "
                    "written it: every topic JSON, each message readable on its own by any "
                    "MCAP tool (and Foxglove's raw message panel); the same records, "
                    "metadata, attachments and summary, several times the size. vtl reads "
                    "both alike (docs/replay.md).")
    u.add_argument("file", type=Path, metavar="FILE.mcap", help="a run's log (run.mcap)")
    u.add_argument("-o", "--out", type=Path, metavar="OUT.mcap",
                   help="the JSON log (default: run.json.mcap beside the log)")
    pl = rsub.add_parser(
        "plot", help="draw the run's time-space diagrams, delivery ratio and latency (PNG)",
        description="Draw, from the MCAP log alone: a time-space diagram per approach "
                    "(each vehicle's distance to the stop line against time, EVs in red, "
                    "the slots the controller granted at the stop line, fail-safe stops, "
                    "the light's states along the stop line), the packet delivery ratio "
                    "against the sender-receiver distance at send time per frame type, and "
                    "the latency distribution of delivered copies per frame type.")
    pl.add_argument("file", type=Path, metavar="FILE.mcap", help="a run's log (run.mcap)")
    pl.add_argument("-o", "--out", type=Path, metavar="DIR",
                    help="directory of the PNG files (default: plots/ beside the log)")


FOXGLOVE_EPILOG = "topics of the scene:\n" + "\n".join(
    textwrap.fill(what, width=88, initial_indent=f"  {topic:17}", subsequent_indent=" " * 19)
    for topic, what in TOPICS.items())


def _share(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number from 0 to 1, got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be from 0 to 1, got {value:g}")
    return value


def _add_config_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="print the resolved configuration with every key",
                       description="Print the resolved configuration (defaults, --config, "
                                   "--set, then the short forms, as vtl run takes them) as "
                                   "JSON: every key that --set accepts, and what a vtl run "
                                   "with the same options would use.")
    _add_config_options(p)
    p.add_argument("--faults", action="store_true",
                   help="list the kinds of fault a fault profile can hold, with their "
                        "parameters and defaults (docs/faults.md), instead")


SWEEP_EPILOG = """\
sweep file (TOML):
    name = "mini"           # the sweep's name: output in runs/<name>/ unless --out
    [base]                  # dotted config keys, as with --set
    profile = "short"
    [grid]                  # lists of values: every combination is one run
    controller = ["fixed", "vtl-ev"]
    seed = [1, 2]

Every combination is checked before anything runs. Each run is its own process with
its own SUMO and Zenoh prefix, in <out>/<run name>/; its log is <out>/logs/<run
name>.log. Run again, a sweep skips the runs that are done (summary.json present); a
run that fails is retried once and does not stop the others. The results of all
finished runs go to <out>/results.parquet and results.csv, one row per run and
volume segment with the run's config as columns. Exit status 1 if any run failed.

backends: `local` (default) starts the run processes on this machine. `ray` makes
each run a Ray task that starts the same process (pip install 'vtl[cluster]'): on a
local Ray instance of --workers CPUs, shut down at the end, or with --ray-address on
a running cluster, e.g. --ray-address auto, HEAD:6379 or ray://HEAD:10001. On a
cluster every node needs vtl and must see <out> at the same path (a shared
filesystem): the runs write there and this process reads their summaries. Ctrl-C
cancels the tasks and ends their runs.
See docs/experiments.md.
"""


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _add_sweep_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="run a grid of runs in parallel worker processes",
                       description="Run every combination of a sweep file's grid, in "
                                   "parallel worker processes, and collect the results.",
                       epilog=SWEEP_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path, metavar="FILE.toml", help="the sweep file")
    p.add_argument("--workers", type=_positive_int, metavar="N",
                   help="runs at the same time (default: the machine's cores; with "
                        "--ray-address, the cluster's CPUs)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="directory of the sweep's runs and results (default runs/<name>/)")
    p.add_argument("--backend", default="local", metavar="NAME",
                   help="where the runs are made: local (default: processes of this "
                        "machine) or ray (Ray tasks; see below)")
    p.add_argument("--ray-address", metavar="ADDR",
                   help="with --backend ray: the cluster to join (default: start a local "
                        "Ray instance)")
    p.add_argument("--only", action="append", default=[], metavar="KEY=VALUE[,VALUE]",
                   help="make only the runs with these values of a grid axis (or of "
                        "`case`, a case's name), e.g. --only seed=1 --only "
                        "controller=vtl-pic; repeat for several axes. The results still "
                        "hold every finished run of the sweep")
    p.add_argument("--list", action="store_true",
                   help="print the runs (done or to do) and exit without running")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress")


def _add_report_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="figures and a markdown report of a sweep",
                       description="Draw the paper's figures from a sweep's results (mean "
                                   "waiting time of non-EVs and of EVs, mean queue length, "
                                   "throughput against traffic volume per controller, 95 % "
                                   "confidence intervals over seeds; the queue over time from "
                                   "the runs' MCAP) and write report.md with the table.")
    p.add_argument("dir", type=Path, metavar="DIR",
                   help="a sweep's output directory (holding results.parquet)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="where the figures and report.md go (default DIR/report/)")
    p.add_argument("--no-timeseries", action="store_true",
                   help="skip the queue-over-time figure (it reads every run.mcap)")
    p.add_argument("--x", metavar="FIELD",
                   help="also draw each whole-run metric (throughput, delays, collisions, "
                        "PDR, latency, ...) against this swept field, e.g. channel.loss "
                        "(a study of [[cases]] is drawn against its families' intensities "
                        "anyway)")


def _add_results_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "results", help="docs/results.md: the paper's claims checked, from the sweeps",
        description="Write the results page (results.md, its figures under results/) from "
                    "the sweeps that back it: the paper's comparison and the servable ramp, "
                    "each with the table of the paper's claims (our figure, its 95 % "
                    "interval over seeds and a verdict), the saturation test and the fault "
                    "study's where-it-breaks table. A sweep not given is said to be missing. "
                    "`make results` runs every sweep, then this.")
    for key, what in (("paper", "experiments/paper.toml"),
                      ("servable", "experiments/servable.toml"),
                      ("capacity", "experiments/capacity.toml"),
                      ("faults", "experiments/faults.toml")):
        p.add_argument(f"--{key}", type=Path, metavar="DIR",
                       help=f"the output directory of `vtl sweep {what}`")
    p.add_argument("--out", type=Path, metavar="DIR", default=Path("docs"),
                   help="where results.md and results/ go (default: docs)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vtl", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_run_parser(sub)
    _add_replay_parser(sub)
    _add_config_parser(sub)
    _add_sweep_parser(sub)
    _add_report_parser(sub)
    _add_results_parser(sub)
    add_bench_parser(sub)
    return parser


def _overrides(args: argparse.Namespace) -> list[str]:
    sets = list(args.sets)
    for key, value in (("controller", args.controller), ("profile", args.profile),
                       ("seed", args.seed), ("fleet", args.fleet),
                       ("layout", args.layout),
                       ("channel.loss", args.loss), ("channel.latency_ms", args.latency_ms)):
        if value is not None:
            sets.append(f"{key}={json.dumps(value)}")
    if args.net is not None:
        sets.append(f"network.net_file={json.dumps(str(args.net))}")
    if args.routes is not None:
        sets.append(f"network.routes_file={json.dumps(str(args.routes))}")
    if args.junction is not None:
        sets.append(f"network.junction_id={json.dumps(args.junction)}")
    if args.end is not None:
        sets.append(f"end_s={json.dumps(args.end)}")
    if args.listen:
        sets.append(f"listen={json.dumps(args.listen)}")
    if args.external_hosts:
        sets.append(f"external_hosts={json.dumps(args.external_hosts)}")
    return sets


class OutDirError(Exception):
    """An output directory that cannot be made or written to."""


def writable_dir(path: Path) -> Path:
    """`path` as a directory the outputs can go to (made if need be), or a one-line error
    that says what to give instead."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutDirError(f"--out {path} is a file, not a directory: give a directory") from None
    except OSError as exc:
        raise OutDirError(f"--out {path} cannot be made ({exc.strerror}): give a directory "
                          "you can write to") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise OutDirError(f"--out {path} is not writable: give a directory you can write to")
    return path


def _note(message: str) -> None:
    print(f"vtl: note: {message}", file=sys.stderr, flush=True)


LIVE_HOST, LIVE_PORT = "127.0.0.1", 8765  # Foxglove's usual WebSocket port


def _live_address(value: str) -> tuple[str, int]:
    """--live's [HOST:]PORT."""
    host, _, port = value.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 < number < 65536:
        raise ConfigError(f"--live {value}: give [HOST:]PORT, e.g. {LIVE_HOST}:{LIVE_PORT}")
    return host or LIVE_HOST, number


def _cmd_run(args: argparse.Namespace) -> int:
    from sim.pipeline.run import run

    cfg = resolve_config(args.config, _overrides(args))
    writable_dir(args.out)
    live = _live_address(args.live) if args.live else None
    if args.pace is not None and not args.pace > 0:
        raise ConfigError(f"--pace must be > 0 (simulated s per wall-clock s), got {args.pace}")
    if not args.quiet:
        print(f"vtl run {cfg.run_name()}: {settings_line(cfg.to_dict())}", file=sys.stderr,
              flush=True)
    progress = None if args.quiet else _Progress()
    try:
        result = run(cfg, args.out, progress, _note, live, args.pace)
    finally:
        if progress is not None:
            progress.close()
    print(json.dumps(result.summary, indent=2) if args.json else summary_table(result.summary))
    if not args.json:
        scene = " scene.mcap," if cfg.record.foxglove else ""
        print(f"wrote {result.out_dir}/ (run.mcap,{scene} summary.json, network and routes)")
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from logs.ev_trips import trip_dict
    from logs.replay import ev_trips_from_log, metrics_from_log

    if args.replay_command == "redrive":
        return _cmd_replay_redrive(args)
    if args.replay_command == "foxglove":
        return _cmd_replay_foxglove(args)
    if args.replay_command == "plot":
        return _cmd_replay_plot(args)
    if args.replay_command == "unpack":
        return _cmd_replay_unpack(args)
    if args.replay_command == "arrivals":
        from logs.arrivals import arrivals_table, group_dict
        from logs.replay import arrivals_from_log

        groups, log = arrivals_from_log(args.file, args.t0_s, args.t1_s)
        text = (json.dumps([group_dict(g) for g in groups], indent=2) if args.json
                else arrivals_table(groups))
    elif args.replay_command == "evs":
        trips, log = ev_trips_from_log(args.file)
        text = (json.dumps([trip_dict(t) for t in trips], indent=2) if args.json
                else ev_table(trips))
    else:
        summary, log = metrics_from_log(args.file)
        text = json.dumps(summary, indent=2) if args.json else summary_table(summary)
    _warn_if_partial(args.file, log)
    print(text)
    return 0


def _warn_if_partial(path: Path, log: RunLog) -> None:
    if log.truncated:
        print(f"warning: {path} is cut off (its writer died); the figures cover what is "
              "there", file=sys.stderr)
    elif not log.ended:
        print(f"warning: the run in {path} did not end (it was interrupted or aborted, "
              "or its process died); the figures cover what is there", file=sys.stderr)


def _cmd_replay_redrive(args: argparse.Namespace) -> int:
    from sim.pipeline.redrive import RedriveError, redrive

    ignore = [f for f in args.ignore_fields.split(",") if f]
    try:
        result = redrive(args.file, args.agent, args.sets, ignore)
    except RedriveError as exc:
        print(f"vtl: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result.to_dict(), indent=2, default=str))
    elif result.identical:
        print(f"identical: {result.agent} re-driven over {result.steps} steps, "
              f"{result.outputs} outputs compared, in {result.wall_s:.1f} s")
    else:
        d = result.first
        assert d is not None
        print(f"diverged: {result.divergences} differences in {result.outputs} outputs of "
              f"{result.agent} over {result.steps} steps ({result.wall_s:.1f} s); the first "
              f"at step {d.k} (t = {d.t_s:g} s), {d.what} {d.index}, field "
              f"{d.field or '(the whole output: missing on one side)'}: recorded "
              f"{json.dumps(d.recorded, default=str)}, now {json.dumps(d.new, default=str)}")
    return 0 if result.identical else 1


def _cmd_replay_foxglove(args: argparse.Namespace) -> int:
    from logs.foxglove_output import write_scene

    out = args.out if args.out is not None else args.file.parent / "scene.mcap"
    if out.is_dir():
        raise OutDirError(f"-o {out} is a directory: give the scene's file name, e.g. "
                          f"{out / 'scene.mcap'}")
    writable_dir(out.parent)
    scene = write_scene(args.file, out, args.frames_share)
    _warn_if_partial(args.file, scene.log)
    print(f"wrote {scene.path} ({scene.size_bytes / 1e6:.1f} MB, {scene.steps} steps, "
          f"{scene.messages} messages, in {scene.wall_s:.1f} s); open it in Foxglove with "
          "docs/foxglove-layout.json")
    return 0


def _cmd_replay_unpack(args: argparse.Namespace) -> int:
    from logs.replay import unpack_log

    out = args.out if args.out is not None else args.file.parent / "run.json.mcap"
    if out.is_dir():
        raise OutDirError(f"-o {out} is a directory: give the log's file name, e.g. "
                          f"{out / 'run.json.mcap'}")
    if args.file.is_file():  # a missing log is the reader's one-line error
        writable_dir(out.parent)
    log = unpack_log(args.file, out)
    _warn_if_partial(args.file, log)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB, every topic JSON)")
    return 0


def _cmd_replay_plot(args: argparse.Namespace) -> int:
    from logs.figures import plot_log

    out = args.out if args.out is not None else args.file.parent / "plots"
    if args.file.is_file():  # a missing log is the reader's one-line error, not a new dir
        writable_dir(out)
    plots = plot_log(args.file, out)
    _warn_if_partial(args.file, plots.log)
    if plots.unplaced_copies:
        print(f"note: {plots.unplaced_copies} frame copies had no known distance (their "
              "send step is not in the log): they are in no distance bin", file=sys.stderr)
    print(f"wrote {len(plots.files)} figures to {out}/ in {plots.wall_s:.1f} s: "
          + ", ".join(p.name for p in plots.files))
    return 0


def ev_table(trips: list[EvTrip]) -> str:
    """The EVs' trips as a table (logs.ev_trips)."""
    if not trips:
        return "no EV in this run"
    head = ["EV", "departed s", "enter delay s", "lane", "crossed s", "halts", "wait s",
            "slowest m/s", "time loss s",
            *(f"{p.replace('_', ' ')} s" for p in PLACES)]
    rows = [head]
    for t in trips:
        split = t.loss_by_place_s if t.time_loss_s is not None else {}
        if t.departed_s is None:  # never entered: its enter delay is the time it waited
            rows.append([t.vehicle_id, "never", _fmt(t.depart_delay_s),
                         *["-"] * (len(head) - 3)])
            continue
        rows.append([t.vehicle_id, f"{t.departed_s:.1f}", _fmt(t.depart_delay_s),
                     t.lane_id or "-",
                     _fmt(t.crossed_s), str(t.halts), _fmt(t.wait_s), _fmt(t.slowest_mps),
                     _fmt(t.time_loss_s),
                     *(_fmt(split.get(p)) for p in PLACES)])
    widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True))
                     for row in rows)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from sim.studies.sweep import (
        ProgressDisplay,
        finished_summary,
        load_sweep,
        parse_only,
        plan,
        run_sweep,
        select,
        select_backend,
    )

    select_backend(args.backend, args.ray_address)  # a wrong name or no Ray: one line
    spec = load_sweep(args.file)
    runs = plan(spec)  # every combination is checked before anything runs
    only = parse_only(args.only, spec)
    out = args.out if args.out is not None else Path("runs") / spec.name
    if args.list:
        for run in select(runs, only):
            done = finished_summary(out, run) is not None
            print(f"{'done' if done else 'todo'}  {run.name}")
        return 0
    writable_dir(out)
    display = None if args.quiet else ProgressDisplay(spec.name)
    try:
        result = run_sweep(spec, out, args.workers, display, backend=args.backend,
                           ray_address=args.ray_address, only=only)
    finally:
        if display is not None:
            display.close()
    made = sum(o.ok and not o.skipped for o in result.outcomes)
    skipped = sum(o.skipped for o in result.outcomes)
    chosen = f" chosen of {len(runs)}" if only else ""
    print(f"sweep {spec.name}: {len(result.outcomes)} runs{chosen} ({made} made, "
          f"{skipped} skipped, {len(result.failed)} failed); {len(result.results)} result "
          f"rows in {out}/results.parquet and results.csv")
    for outcome in result.failed:
        print(f"vtl: error: run {outcome.run.name} failed: {outcome.error}", file=sys.stderr)
    return 1 if result.failed else 0


def _cmd_results(args: argparse.Namespace) -> int:
    from sim.studies.report import ReportError
    from sim.studies.results_page import make_results_page

    writable_dir(args.out)
    sweeps = {key: getattr(args, key) for key in ("paper", "servable", "capacity", "faults")
              if getattr(args, key) is not None}
    try:
        page = make_results_page(sweeps, args.out)
    except ReportError as exc:
        print(f"vtl: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {page} (figures under {page.parent / 'results'}/)")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from sim.studies.report import ReportError, make_report

    if args.out is not None:
        writable_dir(args.out)
    try:
        report = make_report(args.dir, args.out, timeseries=not args.no_timeseries, x=args.x)
    except ReportError as exc:
        print(f"vtl: error: {exc}", file=sys.stderr)
        return 2
    if report.older:
        runs = "1 run was" if len(report.older) == 1 else f"{len(report.older)} runs were"
        print(f"warning: {runs} made with older metrics (no depart delay or total delay; "
              "report.md names them): delete their directories and run the sweep again to "
              "compare like with like", file=sys.stderr)
    if report.commits is not None:
        from sim.studies.sweep import commits_text
        print(f"warning: the runs were made by {len(report.commits)} versions of the code "
              f"({commits_text(report.commits)}); report.md says so", file=sys.stderr)
    if report.queue is not None:
        for name in report.queue.missing:
            print(f"warning: {name} has no run.mcap: it is not in the queue over time",
                  file=sys.stderr)
        for name in report.queue.cut_off:
            print(f"warning: the run.mcap of {name} is cut off (or unreadable past some "
                  "point): the queue over time has it up to there", file=sys.stderr)
    print(f"wrote {report.markdown} and {len(report.figures)} figures: "
          + ", ".join(p.name for p in report.figures))
    return 0


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    with sigterm_as_interrupt():  # a SIGTERM ends a run or a sweep as Ctrl-C does
        return _dispatch(args)


def _command(args: argparse.Namespace) -> int:
    if args.command == "run":
        return _cmd_run(args)
    if args.command == "sweep":
        return _cmd_sweep(args)
    if args.command == "report":
        return _cmd_report(args)
    if args.command == "results":
        return _cmd_results(args)
    if args.command == "bench":
        return bench_command(args)
    if args.command == "config":
        if args.faults:
            from comms.fault_profile import describe_kinds

            print(json.dumps(describe_kinds(), indent=2))
            return 0
        cfg = resolve_config(args.config, _overrides(args))
        print(json.dumps(cfg.to_dict(), indent=2))
        return 0
    return _cmd_replay(args)


def _dispatch(args: argparse.Namespace) -> int:
    try:
        code = _command(args)
        sys.stdout.flush()  # a closed pipe shows here, not at exit where nothing catches it
        return code
    except (ConfigError, ScenarioError, SumoError, LogError, HostFailure, OutDirError) as exc:
        print(f"vtl: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # RunAborted and friends: the message names what failed
        print(f"vtl: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("vtl: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        if not _stdout_closed():
            raise  # another pipe (a worker's) broke: that is a failure to show
        # Whatever read the output stopped reading (`vtl replay metrics F | head`): end
        # quietly, as other command-line tools do. Python would still flush to the closed
        # pipe on exit and complain, so the output goes nowhere from here.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, what a shell reports for a tool ended so


def _stdout_closed() -> bool:
    """Whether standard output is a pipe that nobody reads any more."""
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & (select.POLLERR | select.POLLHUP) for _, events in poller.poll(0))
    except (OSError, ValueError, AttributeError):  # no poll(), or stdout without a descriptor
        return False


if __name__ == "__main__":
    sys.exit(main())
