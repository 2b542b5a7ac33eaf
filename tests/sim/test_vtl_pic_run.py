"""End to end: vtl-pic is safe, pre-empts for EVs, and gives none without EvRequests."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable

import msgspec
import pytest

from comms.frames import SignalState
from logs.packing import PACKED
from logs.reader import iter_records
from tests.sim.conftest import CliRun, comparable

pytestmark = pytest.mark.slow

EV_PHASES_FROM = 6  # phases 3 x 2 + ...: a green of one approach alone (an EV's)
# The EV comparison runs on the smoke ramp with 10 % EVs and a drain: short enough for CI.
# vtl-pic's run of these is made once (shared_run) for the tests that only read it.
MANY_EVS = ("--set", "demand.ev_share=0.1", "--set", "drain_s=40")


def _sent(run: CliRun) -> tuple[Counter[str], set[int]]:
    """Frames sent per type, and the phases the virtual lights broadcast."""
    kinds: Counter[str] = Counter()
    phases: set[int] = set()
    for topic, record, _ in iter_records(run.mcap):
        if topic == "/v2x/tx":
            for frame in record.frames:  # type: ignore[attr-defined]
                kinds[type(frame).__name__] += 1
                if isinstance(frame, SignalState):
                    phases.add(frame.phase)
    return kinds, phases


def test_vtl_pic_smoke_is_safe_and_the_cars_run_the_light(
        smoke_run: Callable[..., CliRun]) -> None:
    run = smoke_run("--controller", "vtl-pic", "--set", "drain_s=40")  # > one 70 s cycle
    assert run.summary["controller"] == "vtl-pic"
    assert run.summary["collisions"] == 0
    assert run.summary["arrived"] > 0
    kinds, phases = _sent(run)
    assert kinds["SignalState"] > 0 and {0, 3} <= phases  # both greens were shown
    assert run.as_it_is() == dict.fromkeys(PACKED, 0)  # the cars' lights packed too


def test_vtl_pic_ev_waits_less_than_fixed_and_not_without_requests(
        smoke_run: Callable[..., CliRun], shared_run: Callable[..., CliRun]) -> None:
    fixed = smoke_run("--controller", "fixed", *MANY_EVS)
    pic = shared_run("--controller", "vtl-pic", *MANY_EVS)
    deaf = smoke_run("--controller", "vtl-pic", *MANY_EVS,
                     "--set", "channel.frames.EvRequest.loss=1.0")
    assert fixed.summary["mean_wait_s_ev"] is not None  # the seed has EVs
    assert pic.summary["collisions"] == 0 and deaf.summary["collisions"] == 0
    assert pic.summary["mean_wait_s_ev"] < fixed.summary["mean_wait_s_ev"]
    kinds, phases = _sent(pic)
    assert kinds["EvAck"] > 0 and max(phases) >= EV_PHASES_FROM
    # No request arrives: no ack, no EV green, and the EV waits as long as the cycle makes it.
    kinds, phases = _sent(deaf)
    assert kinds["EvRequest"] > 0 and kinds["EvAck"] == 0
    assert max(phases) < EV_PHASES_FROM
    assert deaf.summary["mean_wait_s_ev"] > pic.summary["mean_wait_s_ev"]


def test_vtl_pic_in_separate_processes_gives_the_same_run(
        smoke_run: Callable[..., CliRun]) -> None:
    """Listen sets change every step under vtl-pic; they travel in each host's Done."""
    args = ("--controller", "vtl-pic", *MANY_EVS, "--set", "vehicle_hosts=2")
    one = smoke_run(*args)
    procs = smoke_run(*args, "--layout", "procs")
    assert comparable(procs.summary) == comparable(one.summary)
    assert one.summary["collisions"] == 0 and one.summary["evs"] > 0


MOTION = ("/v2x/tx", "/cmd", "/sim/ground_truth", "/sim/light", "/sim/collisions")


def _motion(run: CliRun) -> list[tuple[str, int, bytes]]:
    """Every frame transmitted, command, light and ground-truth record, encoded, in order."""
    return [(topic, t_ns, msgspec.json.encode(record))
            for topic, record, t_ns in iter_records(run.mcap) if topic in MOTION]


def test_listening_less_changes_nothing_a_car_does(smoke_run: Callable[..., CliRun],
                                                  shared_run: Callable[..., CliRun]) -> None:
    """The listen rule against every car taking every beacon: same frames, same motion."""
    rule = shared_run("--controller", "vtl-pic", *MANY_EVS)
    everything = smoke_run("--controller", "vtl-pic", *MANY_EVS,
                           "--set", "agents.vtl_pic.listen_all=true")
    assert _motion(rule) == _motion(everything)
    # Only the copies decided for cars that do not listen go: what is received changes,
    # and with it the reception figures (delivery ratio, latency, age of information).
    def received(key: str) -> bool:
        return (key in ("frames_delivered", "frames_dropped", "radio", "link")
                or key.startswith(("pdr", "latency_", "aoi_")))

    def same(summary: dict) -> dict:
        out = {k: v for k, v in comparable(summary).items() if not received(k)}
        out["segments"] = [{k: v for k, v in seg.items() if not received(k)}
                           for seg in out["segments"]]
        return out

    assert same(rule.summary) == same(everything.summary)
    assert rule.summary["frames_sent"] == everything.summary["frames_sent"]
    assert rule.summary["frames_delivered"] < 0.9 * everything.summary["frames_delivered"]
    assert rule.summary["collisions"] == 0 and rule.summary["evs"] > 0


def test_cars_that_never_hear_the_light_stop_before_the_line_and_are_counted(
        smoke_run: Callable[..., CliRun]) -> None:
    """Every SignalState lost: no car ever hears another's light. Each obeys only what it
    heard itself, so none crosses: they stop at their lines (fail-safe stops, counted),
    and nothing collides. Losing the light changes the run (it used not to: the
    junction's signal head, not each car, heard it)."""
    deaf = smoke_run("--controller", "vtl-pic", "--set", "channel.frames.SignalState.loss=1.0")
    s = deaf.summary
    assert s["collisions"] == 0
    assert s["failsafe_stops"] > 0
    assert s["throughput_pcu_ln_h"] == 0 and s["arrived"] == 0
    crossed = set()
    for topic, record, _ in iter_records(deaf.mcap):
        if topic == "/sim/ground_truth":
            crossed |= {vid for vid, d in zip(record.ids, record.dist_to_stop_m,  # type: ignore[attr-defined]
                                              strict=True) if d < 0}
    assert crossed == set()  # not one vehicle past its stop line
    sent, _ = _sent(deaf)
    assert sent["SignalState"] > 0  # the lights ran; nobody heard them


def test_under_burst_loss_second_lights_start_settle_and_nothing_collides(
        smoke_run: Callable[..., CliRun]) -> None:
    """Gilbert-Elliott loss, 20 % in 1 s bursts (the fault study's case): cars that miss
    the light elect and start second lights, which yield to the running one (a start-up
    lets nothing go); no collision, and the stops for want of a light are counted."""
    run = smoke_run("--controller", "vtl-pic", "--set", "drain_s=40", "--set",
                    'faults=[{kind = "gilbert_elliott", mean_loss = 0.2, mean_burst_s = 1.0}]')
    events: Counter[str] = Counter()
    for topic, record, _ in iter_records(run.mcap):
        if topic == "/agents/log":
            events.update(str(log.data["event"]) for log in record.logs  # type: ignore[attr-defined]
                          if log.topic == "vtl_pic")
    assert events["elected"] > 1 and events["yield"] > 0
    assert run.summary["collisions"] == 0
    assert run.summary["failsafe_stops"] > 0 and run.summary["arrived"] > 0
