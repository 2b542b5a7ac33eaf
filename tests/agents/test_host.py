"""The agent host: agent lifecycle, run order, inboxes, own ground truth, listen sets."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import pytest

from agents.host import AgentHost
from comms.agent import StepInput, StepOutput
from comms.frames import AnyFrame
from comms.keys import RunKeys
from comms.radio import Radio
from comms.wire import Delivery, Done, SetSpeed, Spawn, Tick, encode, unpack_frames
from comms.zenoh_transport import HostClock, ZenohTransport, open_session
from tests import factories as f

STEP = f.STEP_NS


@dataclass
class FakeAgent:
    agent_id: str
    listens: tuple[str, ...] = ("Reservation",)
    rsu: bool = False
    calls: list[str] | None = None  # shared log of who ran, in order
    inputs: list[StepInput] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.radio = Radio(self.agent_id, "rsu" if self.rsu else "car")

    def step(self, step: StepInput) -> StepOutput:
        self.inputs.append(step)
        if self.calls is not None:
            self.calls.append(self.agent_id)
        out = StepOutput()
        out.frames.append(f.beacon(self.agent_id, seq=step.k, t_ns=step.t_ns))
        out.commands.append(SetSpeed(vehicle_id=self.agent_id, speed_mps=float(step.k)))
        return out


class Factory:
    def __init__(self, calls: list[str] | None = None) -> None:
        self.made: dict[str, tuple[Spawn, int]] = {}
        self.agents: dict[str, FakeAgent] = {}
        self.calls = calls

    def __call__(self, spawn: Spawn, k: int) -> FakeAgent:
        self.made[spawn.vehicle_id] = (spawn, k)
        agent = FakeAgent(spawn.vehicle_id, calls=self.calls)
        self.agents[spawn.vehicle_id] = agent
        return agent


def _senders(done: Done) -> list[str]:
    return [x.sender_id for x in unpack_frames(done.frames)]


def _tick(k: int, **kw: object) -> Tick:
    return Tick(k=k, t_ns=k * STEP, **kw)  # type: ignore[arg-type]


def _states(*ids: str) -> tuple:
    return tuple(f.state(v, xy=(float(i), 0.0)) for i, v in enumerate(ids))


def test_an_agent_per_spawn_and_gone_when_removed() -> None:
    make = Factory()
    host = AgentHost("h1", make)
    host.handle(_tick(1, spawned=(f.spawn("v1"), f.spawn("v2")), states=_states("v1", "v2")))
    assert sorted(host.agents) == ["v1", "v2"]
    assert {v: k for v, (_, k) in make.made.items()} == {"v1": 1, "v2": 1}
    assert make.made["v1"][0] == f.spawn("v1")
    done = host.handle(_tick(2, spawned=(f.spawn("v3"),), states=_states("v1", "v2", "v3")))
    assert make.made["v3"][1] == 2
    assert sorted(host.agents) == ["v1", "v2", "v3"]
    done = host.handle(_tick(3, removed=("v2", "not-mine"), states=_states("v1", "v3")))
    assert sorted(host.agents) == ["v1", "v3"]  # a removal it did not host changes nothing
    assert [i.k for i in make.agents["v2"].inputs] == [1, 2]  # not run after removal
    assert _senders(done) == ["v1", "v3"]


def test_agents_run_in_id_order_and_outputs_follow_that_order() -> None:
    calls: list[str] = []
    host = AgentHost("h1", Factory(calls))
    ids = ("v10", "v2", "ev1", "v1")
    done = host.handle(_tick(1, spawned=tuple(f.spawn(v) for v in ids), states=_states(*ids)))
    assert calls == sorted(ids)
    assert _senders(done) == sorted(ids)
    assert [c.vehicle_id for c in done.commands] == sorted(ids)  # type: ignore[union-attr]
    assert done.host == "h1" and done.k == 1


def test_each_agent_gets_only_its_own_inbox_in_delivery_order() -> None:
    make = Factory()
    host = AgentHost("h1", make)
    host.handle(_tick(1, spawned=(f.spawn("v1"), f.spawn("v2")), states=_states("v1", "v2")))
    frames: list[AnyFrame] = [f.reservation(dest=("v1",), seq=i, t_ns=STEP) for i in range(3)]
    frames.append(f.signal_state(seq=3, t_ns=STEP))
    box = f.by_index([
        Delivery(arrival_t_ns=STEP + 1, to=("v1", "v2"), frame=frames[3]),  # type: ignore[arg-type]
        Delivery(arrival_t_ns=STEP + 2, to=("v1",), frame=frames[2]),  # type: ignore[arg-type]
        Delivery(arrival_t_ns=STEP + 3, to=("v1",), frame=frames[0]),  # type: ignore[arg-type]
        Delivery(arrival_t_ns=STEP + 4, to=("v2", "gone"), frame=frames[1]),  # type: ignore[arg-type]
    ])
    host.handle(_tick(2, states=_states("v1", "v2"), receivers=box.receivers,
                      deliveries=box.items))
    assert make.agents["v1"].inputs[-1].inbox == (frames[3], frames[2], frames[0])
    assert make.agents["v2"].inputs[-1].inbox == (frames[3], frames[1])
    assert make.agents["v1"].inputs[0].inbox == ()
    # The next step starts with an empty inbox again.
    host.handle(_tick(3, states=_states("v1", "v2")))
    assert make.agents["v1"].inputs[-1].inbox == ()


def test_each_agent_sees_only_its_own_ground_truth() -> None:
    make = Factory()
    host = AgentHost("h1", make)
    states = _states("v1", "v2")
    host.handle(_tick(1, spawned=(f.spawn("v1"), f.spawn("v2")), states=states))
    assert make.agents["v1"].inputs[0].state == states[0]
    assert make.agents["v2"].inputs[0].state == states[1]
    host.handle(_tick(2, states=states[1:]))
    assert make.agents["v1"].inputs[1].state is None


def test_a_new_agents_listen_set_is_said_once_then_only_its_changes() -> None:
    itc = FakeAgent("itc", listens=("Beacon", "EvRequest"), rsu=True)
    make = Factory()
    host = AgentHost("h1", make, fixed_agents=[itc])
    assert list(host.agents) == ["itc"]
    first = host.handle(_tick(1, spawned=(f.spawn("v1"),), states=_states("v1")))
    assert [(c.agent_id, c.listens) for c in first.listening] == [
        ("itc", ("Beacon", "EvRequest")), ("v1", ("Reservation",))]
    second = host.handle(_tick(2, spawned=(f.spawn("v2"),), states=_states("v1", "v2")))
    assert [c.agent_id for c in second.listening] == ["v2"]
    make.agents["v1"].listens = ("Reservation", "Beacon")
    third = host.handle(_tick(3, states=_states("v1", "v2")))
    assert [(c.agent_id, c.listens) for c in third.listening] == [
        ("v1", ("Reservation", "Beacon"))]
    assert host.handle(_tick(4, states=_states("v1", "v2"))).listening == ()
    # A fixed agent runs from the first tick on, like the vehicles.
    assert [i.k for i in itc.inputs] == [1, 2, 3, 4]


def test_an_agent_that_listens_to_nothing_says_nothing() -> None:
    host = AgentHost("h1", fixed_agents=[FakeAgent("mute", listens=(), rsu=True)])
    assert host.handle(_tick(1)).listening == ()


def test_a_host_without_a_vehicle_factory_refuses_spawns() -> None:
    host = AgentHost("itc", None, fixed_agents=[FakeAgent("itc", rsu=True)])
    with pytest.raises(RuntimeError, match="itc.*v1"):
        host.handle(_tick(1, spawned=(f.spawn("v1"),)))


def test_serve_answers_every_tick_over_zenoh_until_stop() -> None:
    session = open_session()
    keys = RunKeys("test-host-serve")
    server = ZenohTransport(session, keys, ("h1",), timeout_s=2.0)
    clock = HostClock(session, keys, "h1", timeout_s=2.0)
    host = AgentHost("h1", Factory())
    served: list[int] = []
    thread = threading.Thread(target=lambda: served.append(host.serve(clock, 2.0)), daemon=True)
    thread.start()
    try:
        server.wait_ready(2.0)
        first = server.exchange(1, {"h1": encode(_tick(1, spawned=(f.spawn("v1"),),
                                                        states=_states("v1")))})["h1"]
        second = server.exchange(2, {"h1": encode(_tick(2, states=_states("v1")))})["h1"]
        server.stop(3, 3 * STEP)
        thread.join(2.0)
        assert [c.agent_id for c in first.listening] == ["v1"]
        assert _senders(first) == _senders(second) == ["v1"]
        assert [c.speed_mps for c in second.commands] == [2.0]  # type: ignore[union-attr]
        assert served == [2]
    finally:
        server.stop(3, 3 * STEP)
        thread.join(2.0)
        server.close()
        clock.close()
        session.close()
