"""Fuzzing the hosts and the agents of every controller: hosts fed mutated ticks (those
that still decode), the ITC agents and the vehicle agents fed frames that decode but say
anything, and a secured host fed mutated signed frames. Nothing crashes; what does not
decode is counted (`corrupt_frame`), what a secured host refuses is counted by verdict and
never reaches an agent."""

from __future__ import annotations

import base64
import binascii
import math
import random

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.host import CORRUPT_FRAME, AgentHost
from agents.vehicle import VehicleAgentConfig
from comms import wire
from comms.agent import StepInput, StepOutput
from comms.frames import Frame
from comms.junction_map import MapLane
from comms.security import policy as p
from comms.security.authority import Authority
from comms.security.layer import SecurityLayer
from comms.security.policy import SecurityConfig
from itc.config import ItcConfig
from itc.misbehaviour import DetectionConfig
from sim.controllers import VehicleContext, controller_names, controller_spec
from tests import factories as f
from tests.fuzz import cases
from tests.fuzz.strategies import (
    fast,
    mutate,
    mutate_json,
    plausible_frame,
    random_frame,
    seed_messages,
)

STEP = f.STEP_NS
JMAP = f.junction_map()
SEED = st.integers(0, 2**32 - 1)
TICK = seed_messages()["tick"]
CONTROLLERS = controller_names()


def _hosts(controller: str, mode: str = "off") -> list[AgentHost]:
    spec = controller_spec(controller)
    security: list[SecurityLayer | None] = [None, None]
    if mode != "off":
        authority = Authority(SecurityConfig(mode=mode), 1)  # type: ignore[arg-type]
        security = [SecurityLayer(authority.host(("itc",))),
                    SecurityLayer(authority.host(vehicles=True))]

    def itc(restarted: bool) -> object:
        return spec.itc_agent(JMAP, ItcConfig(), STEP, f.FLEET, restarted)

    factory = spec.vehicle_factory(VehicleContext(JMAP, VehicleAgentConfig(), STEP))
    return [AgentHost("itc", fixed_agents=[itc(False)], remake={"itc": itc},  # type: ignore[list-item, dict-item]
                      security=security[0]),
            AgentHost("vehicles", make_agent=factory, security=security[1])]


def _goes_out(out: StepOutput | wire.Done, truth_in_domain: bool = True) -> None:
    """What an agent (or a host) answers goes out: the host's Done encodes, and the driver
    decodes it and its frames (no NaN or infinity, which JSON writes as null; nothing
    outside the frames' domain), and every speed it commands is a number. A vehicle's
    frames say where its ground truth puts it: when a mutated tick put it beyond the
    domain, the driver counts those frames (malformed_frames) and takes the rest."""
    if isinstance(out, StepOutput):
        out = wire.Done(host="h", k=0, frames=wire.pack_frames(out.frames),  # type: ignore[arg-type]
                        commands=tuple(out.commands))
    done = wire.decode_done(wire.encode(out))
    if truth_in_domain:
        wire.unpack_frames(done.frames)
    else:
        wire.split_frames(done.frames)
    assert all(math.isfinite(c.speed_mps) for c in done.commands
               if isinstance(c, wire.SetSpeed))


def _corrupt(tick: wire.Tick, takers: set[str] | None = None) -> int:
    """The damaged copies of a tick that do not decode: what its host must count."""
    n = 0
    for d in tick.deliveries:
        if d.damaged:
            try:
                wire.decode_frame(base64.b64decode(d.damaged))
            except (msgspec.DecodeError, binascii.Error, ValueError):
                n += len(d.to)
    return n


@pytest.mark.parametrize("mode", ["off", "signed"])
@pytest.mark.parametrize("controller", CONTROLLERS)
@fast(5)
@given(seed=SEED)
def test_hosts_take_mutated_ticks(controller: str, mode: str, seed: int) -> None:
    rng = random.Random(seed)
    hosts = _hosts(controller, mode)
    done = 0
    for _ in range(300):
        data = (mutate if rng.random() < 0.5 else mutate_json)(rng, TICK)
        try:
            tick = wire.decode_tick(data)
        except msgspec.DecodeError:
            continue  # refused by the host's clock, which counts it (test_fuzz_wire)
        host = hosts[rng.randrange(2)]
        if host.name == "itc":  # a host of no vehicles refuses departures by design
            tick = msgspec.structs.replace(tick, spawned=())
        try:
            answer = host.handle(tick)
        except Exception as exc:
            raise AssertionError(f"host {host.name} on tick {data!r}: {exc!r}") from exc
        if not tick.event or tick.deliveries:
            assert answer.rejected.get(CORRUPT_FRAME, 0) == _corrupt(tick)
        _goes_out(answer, truth_in_domain=False)
        done += 1
    cases.count("test_hosts_take_mutated_ticks", done)


def _agents(controller: str) -> list[object]:
    spec = controller_spec(controller)
    factory = spec.vehicle_factory(VehicleContext(JMAP, VehicleAgentConfig(), STEP))
    return [spec.itc_agent(JMAP, ItcConfig(), STEP, f.FLEET),
            factory(f.spawn("v1"), 0), factory(f.spawn("ev1", station="ev"), 0),
            factory(f.spawn("v2", route=("W_in", "E_out")), 0)]


_LANES = {"v1": "N_in_0", "ev1": "N_in_0", "v2": "W_in_0"}


def _state(agent_id: str, k: int, rng: random.Random) -> wire.VehicleState | None:
    if agent_id not in _LANES:
        return None  # the road-side unit
    dist = 190.0 - 1.3 * k
    lane = _LANES[agent_id] if dist >= 0 else ":C_1_0"
    if rng.random() < 0.05:  # the odd fix that makes no sense
        return f.state(agent_id, lane_id=rng.choice(("", "ghost_0", ":C_99_0")),
                       dist_to_stop_m=rng.choice((-1.0, 0.0, 1e5)), speed_mps=-3.0)
    return f.state(agent_id, lane_id=lane, dist_to_stop_m=max(dist, -1.0),
                   speed_mps=rng.choice((0.0, 8.0, 13.9)))




@pytest.mark.parametrize("controller", CONTROLLERS)
@fast(5)
@given(seed=SEED)
def test_every_controllers_agents_take_any_decodable_frame(controller: str, seed: int) -> None:
    """Random frames, and plausible ones with numbers at the edges of the frames' domain:
    every agent of the controller runs, and what it answers goes out."""
    rng = random.Random(seed)
    agents = _agents(controller)
    fed = 0
    for k in range(150):
        t = k * STEP
        for agent in agents:
            inbox: tuple[Frame, ...] = tuple(
                random_frame(rng) if rng.random() < 0.5 else plausible_frame(rng, t, k)
                for _ in range(rng.randrange(5)))
            fed += len(inbox)
            state = _state(agent.agent_id, k, rng)  # type: ignore[attr-defined]
            event = rng.random() < 0.1
            try:
                out = agent.step(StepInput(k, t + (STEP // 2 if event else 0), state, inbox,  # type: ignore[attr-defined]
                                           event=event))
                _goes_out(out)
            except Exception as exc:
                raise AssertionError(f"{controller} {type(agent).__name__} at step {k} on "
                                     f"{inbox!r}: {exc!r}") from exc
    cases.count("test_every_controllers_agents_take_any_decodable_frame", fed)


@pytest.mark.parametrize("mode", ["signed", "modelled"])
@fast(5)
@given(seed=SEED)
def test_a_secured_host_refuses_mutated_signed_frames(mode: str, seed: int) -> None:
    rng = random.Random(seed)
    authority = Authority(SecurityConfig(mode=mode), 1)  # type: ignore[arg-type]
    itc = SecurityLayer(authority.host(("itc",)))
    vehicles = SecurityLayer(authority.host(vehicles=True))
    vehicles.enrol("v1", "car", 0)
    vehicles.enrol("ev1", "ev", 0)
    originals = {wire.encode(x) for x in
                 vehicles.sign("v1", [f.beacon("v1", seq=i, t_ns=i * STEP) for i in range(5)])
                 + vehicles.sign("ev1", [f.ev_request("ev1", seq=i, t_ns=i * STEP)
                                         for i in range(5)])}
    seeds = sorted(originals)
    n = 0
    for _ in range(500):
        data = (mutate if rng.random() < 0.3 else mutate_json)(rng, rng.choice(seeds))
        try:
            frame = wire.decode_frame(data)
        except msgspec.DecodeError:
            continue
        n += 1
        out = itc.screen(("itc",), [wire.Delivery(arrival_t_ns=frame.send_t_ns + 10**6,
                                                  to=(0,), frame=frame)],  # type: ignore[arg-type]
                         {}, {"itc"})
        report = itc.report()
        assert sum(report.verdicts.values()) == 1
        if out:  # accepted: the very frame that was signed, its first copy
            assert wire.encode(frame) in originals and report.verdicts == {p.ACCEPTED: 1}
        else:
            (verdict,) = report.verdicts
            assert verdict in p.REJECTIONS and report.rejected[0].verdict == verdict
    cases.count("test_a_secured_host_refuses_mutated_signed_frames", n)


_VEHICLES = (f.spawn("v1"), f.spawn("ev1", station="ev"), f.spawn("v2", route=("W_in", "E_out")))


@pytest.mark.parametrize("controller", CONTROLLERS)
@fast(3)
@given(seed=SEED)
def test_every_controllers_hosts_take_any_decodable_frame(controller: str, seed: int) -> None:
    """The hosts of a run (the ITC's, the vehicles': with vtl-pic its beacon table) get
    ticks of random and plausible frames for their agents, with vehicles departing,
    arriving and departing anew: every answer goes out."""
    rng = random.Random(seed)
    itc, vehicles = _hosts(controller)
    fed = 0
    for k in range(80):
        t = k * STEP
        on = [v.vehicle_id for v in _VEHICLES[:1 + k // 2]]
        spawned = tuple(v for v in _VEHICLES if v.vehicle_id in on
                        and v.vehicle_id not in vehicles.agents)
        removed = ("v2",) if k == 60 else ()
        for host, to in ((itc, ("itc",)), (vehicles, tuple(on))):
            deliveries = tuple(
                wire.Delivery(arrival_t_ns=t - rng.randrange(STEP), to=tuple(range(len(to))),
                              frame=random_frame(rng) if rng.random() < 0.5  # type: ignore[arg-type]
                              else plausible_frame(rng, t, k))
                for _ in range(rng.randrange(6)))
            fed += len(deliveries)
            tick = wire.Tick(k=k, t_ns=t, receivers=tuple(sorted(to)), deliveries=deliveries,
                             spawned=spawned if host is vehicles else (),
                             removed=removed if host is vehicles else (),
                             states=tuple(s for v in on if host is vehicles
                                          and (s := _state(v, k, rng)) is not None))
            try:
                _goes_out(host.handle(tick))
            except Exception as exc:
                raise AssertionError(f"{controller} host {host.name} at step {k} on "
                                     f"{deliveries!r}: {exc!r}") from exc
    cases.count("test_every_controllers_hosts_take_any_decodable_frame", fed)


_LANED_JMAP = msgspec.structs.replace(JMAP, lanes=tuple(
    MapLane(lane_id=f"{a.edge_id}_0", width_m=3.2, shape=(
        (200 * math.sin(math.radians(a.heading_deg + 180)),
         200 * math.cos(math.radians(a.heading_deg + 180))), (0.0, 0.0)))
    for a in JMAP.approaches))


@pytest.mark.parametrize("controller", ["etlsa", "vtl-ev"])
@pytest.mark.parametrize("mode", ["record", "ignore", "obstacle"])
@fast(10)
@given(seed=SEED)
def test_an_itc_with_misbehaviour_detection_takes_any_decodable_frame(
        controller: str, mode: str, seed: int) -> None:
    """Its checks run on beacons that say anything (numbers at the domain's edges, copies,
    floods): nothing crashes, and every verdict it records names a sender."""
    rng = random.Random(seed)
    cfg = ItcConfig(detection=DetectionConfig(mode=mode))  # type: ignore[arg-type]
    itc = controller_spec(controller).itc_agent(_LANED_JMAP, cfg, STEP, f.FLEET)
    fed = 0
    for k in range(150):
        t = k * STEP
        inbox = tuple(random_frame(rng) if rng.random() < 0.3 else plausible_frame(rng, t, k)
                      for _ in range(rng.randrange(8)))
        inbox += inbox[:rng.randrange(2)]  # a copy
        fed += len(inbox)
        try:
            out = itc.step(StepInput(k, t, None, inbox))
            _goes_out(out)
        except Exception as exc:
            raise AssertionError(f"{controller}/{mode} at step {k} on {inbox!r}: "
                                 f"{exc!r}") from exc
        for entry in out.logs:
            if entry.topic == "detection" and entry.data["event"] != "on":
                assert isinstance(entry.data["sender"], str)
    cases.count("test_an_itc_with_misbehaviour_detection_takes_any_decodable_frame", fed)
