"""What a vtl-pic car shows of the lights it heard: two live lights that disagree hold the
links they disagree on, a start-up does not replace a light, and a light lives from its
send time, not its arrival."""

from __future__ import annotations

from agents.heard_lights import HeardLights, agree, starting_up
from agents.junction import JunctionKnowledge
from agents.vehicle import VehicleAgentConfig
from agents.virtual_light import HELD, VtlPicConfig
from agents.vtl_pic import VtlPicVehicle
from comms.agent import StepInput
from comms.frames import SignalState
from comms.wire import AgentLog
from tests import factories as f

S = f.NS_PER_S
STEP = f.STEP_NS
TIMEOUT_NS = 3 * S
JMAP = f.junction_map()
NS_G, EW_G = f.NS_GREEN, f.EW_GREEN
START_UP = "y" * len(NS_G)


def _light(sender: str, t_ns: int, state: str, ends_ns: int | None = None,
           phase: int = 0) -> SignalState:
    return SignalState(sender_id=sender, station_type="car", seq=t_ns // STEP, send_t_ns=t_ns,
                       pos_x_m=0.0, pos_y_m=30.0, tls_id="C", state=state, phase=phase,
                       next_change_t_ns=t_ns + 20 * S if ends_ns is None else ends_ns,
                       leader_id=sender)


def _lights(*frames: SignalState) -> HeardLights:
    lights = HeardLights("C", TIMEOUT_NS)
    for frame in frames:
        lights.heard(frame)
    return lights


def test_two_live_lights_that_disagree_hold_the_links_they_disagree_on() -> None:
    # x runs N-S green, y (a leader that x never heard) E-W green: a split brain.
    lights = _lights(_light("x", 10 * S, NS_G), _light("y", 10 * S + STEP, EW_G))
    shown, held = lights.display(11 * S)
    # The newest (y's) is the base: its greens are yellow, x does not show them green;
    # x's greens are red in y's light, so they stay red. Nothing is green.
    assert shown == "rrryyyrrryyy"
    assert held == frozenset({3, 4, 5, 9, 10, 11})
    # Once x's light is dead (3 s after it was sent), y's green holds alone.
    assert lights.display(13 * S + STEP) == (EW_G, frozenset())


def test_lights_that_agree_are_shown_as_they_are() -> None:
    # A hand-over: the former leader and its successor broadcast the same light.
    lights = _lights(_light("x", 10 * S, NS_G), _light("y", 10 * S + STEP, NS_G))
    assert lights.display(11 * S) == (NS_G, frozenset())
    # A light that lets nothing go (all red) holds nothing of another.
    lights = _lights(_light("x", 10 * S, NS_G), _light("y", 10 * S + STEP, f.ALL_RED))
    assert lights.display(11 * S) == (f.ALL_RED, frozenset())


def test_a_protected_green_that_another_light_shows_permissive_yields() -> None:
    assert agree("GGG", ["GgG"]) == ("GgG", frozenset())
    assert agree("GGG", ["rrr", "GGr"]) == ("GGy", frozenset({2}))


def test_a_start_up_does_not_replace_a_live_light_but_is_shown_alone() -> None:
    assert starting_up(START_UP) and not starting_up(f.NS_YELLOW)
    newcomer = _light("a", 11 * S, START_UP, phase=1)
    lights = _lights(_light("x", 10 * S, NS_G), newcomer)
    assert lights.display(11 * S + STEP) == (NS_G, frozenset())
    assert _lights(newcomer).display(11 * S + STEP) == (START_UP, frozenset())


def test_a_light_lives_from_its_send_time_and_a_green_to_its_announced_end() -> None:
    # Heard through 500 ms of latency: it is 0.5 s old on arrival and dies 2.5 s later.
    late = _light("x", 10 * S, NS_G, ends_ns=20 * S)
    lights = _lights(late)
    assert lights.display(13 * S)[0] == NS_G
    assert lights.display(13 * S + 1) == ("", frozenset())
    # A green whose end has passed, with no newer frame: yellow, never green.
    ending = _lights(_light("x", 10 * S, NS_G, ends_ns=11 * S))
    assert ending.display(11 * S)[0] == f.NS_YELLOW
    # An EV's held green has no end.
    held = _lights(_light("x", 10 * S, "rrrGGGrrrrrr", ends_ns=HELD))
    assert held.display(12 * S)[0] == "rrrGGGrrrrrr"


def test_an_older_frame_of_a_sender_arriving_late_is_ignored() -> None:
    lights = _lights(_light("x", 10 * S, f.NS_YELLOW), _light("x", 9 * S, NS_G))
    assert lights.display(10 * S + STEP)[0] == f.NS_YELLOW


def _car(route: tuple[str, ...]) -> VtlPicVehicle:
    return VtlPicVehicle(f.spawn("a", route=route), VehicleAgentConfig(), STEP, 0,
                         JunctionKnowledge.from_map(JMAP), JMAP, VtlPicConfig())


def _failsafes(logs: list[AgentLog]) -> list[dict]:
    return [log.data for log in logs if log.topic == "failsafe"]


def test_a_car_held_at_its_line_by_two_lights_stops_and_is_counted() -> None:
    knowledge = JunctionKnowledge.from_map(JMAP)
    car = _car(("N_in", "S_out"))
    link = knowledge.link_of("N_in_0", "S_out")
    assert link is not None and NS_G[link] in "Gg" and EW_G[link] == "r"
    at_line = f.state("a", lane_id="N_in_0", dist_to_stop_m=1.0, speed_mps=0.0)
    x, y = _light("x", 10 * S, NS_G), _light("y", 10 * S, EW_G)
    out = car.step(StepInput(101, 101 * STEP, at_line, (x, y)))
    assert car.display(101 * STEP)[link] == "y"  # x's green is not y's: held
    assert _failsafes(out.logs) == [{"dist_m": 1.0, "had_light": True,
                                     "lights_disagree": True}]
    # One light only: the car goes on its green, and nothing is counted.
    alone = _car(("N_in", "S_out"))
    out = alone.step(StepInput(101, 101 * STEP, at_line, (x,)))
    assert alone.display(101 * STEP)[link] in "Gg" and _failsafes(out.logs) == []
