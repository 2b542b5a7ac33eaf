"""The co-simulation's step, driven for real with a scripted truth source and the direct
transport: the run's own pipeline (sim.pipeline.step), no SUMO, no Zenoh.

Every tick and answer passes through the wire codec and the answers' checks, as in a
run; only the truth is scripted (vehicles drive down N_in at 10 m per step).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from agents.host import AgentHost
from agents.vehicle import VehicleAgentConfig
from comms import wire
from comms.channel import ChannelConfig, ChannelModel, FrameChannelConfig
from comms.frames import Beacon, EvAck, EvRequest, Frame
from comms.medium import Medium
from comms.transport import DirectTransport, HostFailure
from comms.wire import VehicleState
from itc.agent import ITC_ID, ItcAgent
from itc.config import FixedTimeConfig, ItcConfig
from itc.fixed import FixedTimeController
from sim.controllers import VehicleContext, controller_spec
from sim.pipeline.answers import FOREIGN_COMMAND, FOREIGN_LISTENER, FOREIGN_SENDER
from sim.pipeline.roster import FixedAgent, Roster, vehicle_host_of
from sim.pipeline.scripted import ScriptedTruth, ScriptedVehicle
from sim.pipeline.step import CoSimulation, StepRecord
from tests import factories as f

STEP = f.STEP_NS
ITC_CONFIG = ItcConfig(fixed=FixedTimeConfig(green_s=2.0, yellow_s=1.0, all_red_s=0.5))
# (vehicle, station type, departure step, last step): all drive down N_in at 10 m per step.
TRAFFIC = [("v1", "car", 1, 30), ("v2", "car", 2, 40), ("ev1", "ev", 3, 40),
           ("v3", "car", 5, 40), ("v4", "car", 6, 20), ("v5", "car", 9, 40)]
STEPS = 40


def _motion(vid: str, first: int, last: int):  # type: ignore[no-untyped-def]
    def at(k: int) -> VehicleState | None:
        if k > last:
            return None
        dist = 180.0 - 10.0 * (k - first)
        lane = "N_in_0" if dist >= 0 else "S_out_0"
        return VehicleState(vehicle_id=vid, x_m=-1.6, y_m=dist + 10.0 if dist >= 0 else dist,
                            speed_mps=10.0, accel_mps2=0.0, heading_deg=180.0, lane_id=lane,
                            lane_pos_m=20.0 + 10.0 * (k - first),
                            dist_to_stop_m=dist if dist >= 0 else -1.0)
    return at


def scripted() -> ScriptedTruth:
    return ScriptedTruth([ScriptedVehicle(vid, first, _motion(vid, first, last),
                                          station_type=station,  # type: ignore[arg-type]
                                          route=("N_in", "S_out"))
                          for vid, station, first, last in TRAFFIC], STEP)


@dataclass
class Outcome:
    records: list[StepRecord] = field(default_factory=list)
    itc_views: list[tuple[int, tuple[str, ...], tuple[str, ...]]] = field(default_factory=list)

    @property
    def transmitted(self) -> list[Frame]:
        return [x for r in self.records for x in r.answers.frames]

    @property
    def delivered(self) -> list[tuple[Frame, str, int]]:
        return [d for r in self.records for d in r.radio.delivered]

    @property
    def dropped(self) -> list[tuple[Frame, str, str]]:
        return [d for r in self.records for d in r.radio.dropped]

    @property
    def sent(self) -> dict[str, list[bytes]]:
        out: dict[str, list[bytes]] = {}
        for frame in self.transmitted:
            out.setdefault(frame.sender_id, []).append(wire.encode(frame))
        return out

    @property
    def commands(self) -> list[bytes]:
        return sorted(wire.encode(c) for r in self.records for c in r.answers.all_commands)


def pipeline(vehicle_hosts: tuple[str, ...], channel: ChannelConfig, seed: int = 5,
             transport: DirectTransport | None = None) -> tuple[CoSimulation, ItcAgent]:
    jmap = f.junction_map()
    itc = ItcAgent(jmap, FixedTimeController(jmap, ITC_CONFIG, STEP), ITC_CONFIG)
    ctx = VehicleContext(jmap=jmap, agents=VehicleAgentConfig(), step_ns=STEP)
    make = controller_spec("fixed").vehicle_factory(ctx)
    hosts = {name: AgentHost(name, make) for name in vehicle_hosts}
    hosts["itc"] = AgentHost("itc", fixed_agents=[itc])
    handlers = {name: _handler(host) for name, host in hosts.items()}
    roster = Roster([FixedAgent(ITC_ID, "itc", (0.0, 0.0))], vehicle_hosts)
    sim = CoSimulation(scripted(), Medium(ChannelModel(channel, seed), STEP),
                       transport or DirectTransport(handlers), roster,
                       light_hosts=frozenset({"itc"}))
    return sim, itc


def _handler(host: AgentHost):  # type: ignore[no-untyped-def]
    return lambda data: wire.encode(host.handle(wire.decode_tick(data)))


def drive(vehicle_hosts: tuple[str, ...], channel: ChannelConfig, seed: int = 5) -> Outcome:
    sim, itc = pipeline(vehicle_hosts, channel, seed)
    out = Outcome()
    for _ in range(STEPS):
        record = sim.step()
        out.records.append(record)
        out.itc_views.append((record.truth.k, tuple(sorted(itc.view.vehicles)),
                              tuple(sorted(itc.view.ev_requests))))
    return out


ONE_HOST = ("h0",)
THREE_HOSTS = ("h0", "h1", "h2")


def test_itc_sees_no_vehicle_when_every_beacon_is_lost() -> None:
    lossy = ChannelConfig(frames={"Beacon": FrameChannelConfig(loss=1.0)})
    out = drive(ONE_HOST, lossy)
    assert all(vehicles == () for _, vehicles, _ in out.itc_views)
    assert not any(isinstance(x, Beacon) and rx == ITC_ID for x, rx, _ in out.delivered)
    # Other frames still get through: the EV's request reaches the ITC.
    assert any(evs == ("ev1",) for _, _, evs in out.itc_views)
    assert any(isinstance(x, EvRequest) and rx == ITC_ID for x, rx, _ in out.delivered)
    # The vehicles did beacon; the channel took every one of them.
    beacons = [x for x in out.transmitted if isinstance(x, Beacon)]
    assert len(beacons) > 100
    assert [why for x, _, why in out.dropped if isinstance(x, Beacon)] == (
        ["loss"] * len(beacons))


def test_itc_sees_every_vehicle_over_a_clean_channel() -> None:
    out = drive(ONE_HOST, ChannelConfig(latency_ms=0.0))
    views = dict((k, vehicles) for k, vehicles, _ in out.itc_views)
    assert views[1] == ()  # a beacon sent in step 1 is delivered in step 2, not before
    assert views[2] == ("v1",)
    assert views[10] == ("ev1", "v1", "v2", "v3", "v4", "v5")
    # v4's last beacon is from step 20; after the 1 s view timeout it is forgotten.
    assert "v4" in views[30] and "v4" not in views[31]


def test_one_host_or_several_gives_the_same_run() -> None:
    channel = ChannelConfig(loss=0.3, latency_ms=40.0, jitter_ms=150.0, range_m=170.0)
    a, b = drive(ONE_HOST, channel), drive(THREE_HOSTS, channel)
    assert a.sent == b.sent
    assert a.commands == b.commands
    assert a.itc_views == b.itc_views
    assert a.delivered == b.delivered
    assert a.dropped == b.dropped
    assert {why for _, _, why in a.dropped} == {"loss", "out_of_range", "receiver_left"}


def test_membership_follows_the_truth_and_the_scenario() -> None:
    sim, _ = pipeline(ONE_HOST, ChannelConfig())
    assert sim.air.is_member(ITC_ID) and not sim.air.is_member("v1")
    sim.step()
    assert sim.air.is_member("v1")  # joined when it departed, before its host said a word
    for _ in range(30):
        sim.step()  # v1's last step is 30: in step 31 it has arrived
    assert not sim.air.is_member("v1") and "v1" not in sim.roster.host_of


def test_commands_reach_the_truth_source_after_the_step_that_decided_them() -> None:
    sim, _ = pipeline(ONE_HOST, ChannelConfig())
    for _ in range(25):
        sim.step()
    truth = sim.truth
    assert isinstance(truth, ScriptedTruth)
    lights = [c for cmds in truth.commands.values() for c in cmds if isinstance(c, wire.SetLight)]
    assert [c.state for c in lights[:2]] == ["GGgrrrGGgrrr", "yyyrrryyyrrr"]
    assert truth.commands[1] == lights[:1]  # applied after the step that decided it


class Liar:
    """A host that speaks for agents that are not its own, around an honest answer."""

    def __init__(self, host: AgentHost) -> None:
        self.host = host

    def __call__(self, data: bytes) -> bytes:
        done = self.host.handle(wire.decode_tick(data))
        forged = [f.beacon("v2", seq=10_000 + done.k, t_ns=done.k * STEP)]  # v2 is not ours
        frames = [*wire.unpack_frames(done.frames), *forged]
        return wire.encode(wire.Done(
            host=done.host, k=done.k, frames=wire.pack_frames(frames),  # type: ignore[arg-type]
            commands=(*done.commands, wire.SetSpeed(vehicle_id="v2", speed_mps=0.0),
                      wire.SetLight(tls_id="C", state="G" * 12)),
            listening=(*done.listening, wire.Listening(agent_id="v2", listens=("Beacon",))),
            logs=done.logs))


def test_a_host_may_speak_only_for_its_own_agents() -> None:
    jmap = f.junction_map()
    ctx = VehicleContext(jmap=jmap, agents=VehicleAgentConfig(), step_ns=STEP)
    make = controller_spec("fixed").vehicle_factory(ctx)
    roster = Roster([FixedAgent(ITC_ID, "itc", (0.0, 0.0))], ("a", "b"))
    itc = ItcAgent(jmap, FixedTimeController(jmap, ITC_CONFIG, STEP), ITC_CONFIG)
    hosts = {"a": AgentHost("a", make), "b": AgentHost("b", make),
             "itc": AgentHost("itc", fixed_agents=[itc])}
    liar = "a" if vehicle_host_of("v2", roster.vehicle_hosts) == "b" else "b"
    handlers = {n: (Liar(h) if n == liar else _handler(h)) for n, h in hosts.items()}
    sim = CoSimulation(scripted(), Medium(ChannelModel(ChannelConfig(), 1), STEP),
                       DirectTransport(handlers), roster, light_hosts=frozenset({"itc"}))
    rejected: dict[str, int] = {}
    for _ in range(5):
        record = sim.step()
        for reason, n in record.answers.rejected.items():
            rejected[reason] = rejected.get(reason, 0) + n
        assert all(x.seq < 10_000 for x in record.answers.frames)
        assert wire.SetSpeed(vehicle_id="v2", speed_mps=0.0) not in record.answers.all_commands
    assert rejected[FOREIGN_SENDER] == 5
    assert rejected[FOREIGN_COMMAND] == 10  # its v2 command and its light, each step
    assert rejected[FOREIGN_LISTENER] == 5


def test_a_host_that_fails_names_itself() -> None:
    def broken(_data: bytes) -> bytes:
        raise RuntimeError("out of cheese")

    sim, _ = pipeline(ONE_HOST, ChannelConfig())
    handlers = {"h0": broken, "itc": lambda data: wire.encode(wire.Done(
        host="itc", k=wire.decode_tick(data).k))}
    sim.transport = DirectTransport(handlers)
    with pytest.raises(HostFailure, match="host h0 failed: RuntimeError: out of cheese"):
        sim.step()


# -- sub-step events --------------------------------------------------------------------

def _ev_round_trips(latency_ms: float) -> list[float]:
    """EvRequest -> EvAck round trips (ms) of an EV asking an ETLSA ITC, from the air's
    own log: the ack's arrival at the EV less the request's send time."""
    jmap = f.junction_map()
    cfg = ItcConfig()
    itc = controller_spec("etlsa").itc_agent(jmap, cfg, STEP, f.FLEET)
    ctx = VehicleContext(jmap=jmap, agents=VehicleAgentConfig(), step_ns=STEP)
    hosts = {"h0": AgentHost("h0", controller_spec("etlsa").vehicle_factory(ctx)),
             "itc": AgentHost("itc", fixed_agents=[itc])}
    truth = ScriptedTruth([ScriptedVehicle("ev1", 1, _motion("ev1", 1, 30), station_type="ev",
                                           route=("N_in", "S_out"))], STEP)
    sim = CoSimulation(truth, Medium(ChannelModel(ChannelConfig(latency_ms=latency_ms), 1),
                                     STEP),
                       DirectTransport({n: _handler(h) for n, h in hosts.items()}),
                       Roster([FixedAgent(ITC_ID, "itc", (0.0, 0.0))], ("h0",)),
                       light_hosts=frozenset({"itc"}))
    sent: dict[int, int] = {}
    trips = []
    for _ in range(30):
        record = sim.step()
        for frame in record.answers.frames:
            if isinstance(frame, EvRequest):
                sent[frame.seq] = frame.send_t_ns
        for frame, receiver, arrival in record.radio.delivered:
            if isinstance(frame, EvAck) and receiver == "ev1":
                trips.append((arrival - sent[frame.request_seq]) / f.NS_PER_MS)
    return trips


@pytest.mark.parametrize("latency_ms", [2.0, 80.0])
def test_an_ev_request_is_answered_at_its_arrival_not_at_the_next_step(latency_ms: float,
                                                                        ) -> None:
    """The ITC reacts to an EvRequest when it arrives, within the step: the round trip is
    twice the latency (to 1 ms), not the 100 ms step plus the latency."""
    trips = _ev_round_trips(latency_ms)
    assert trips, "no EvAck reached the EV"
    assert trips[0] == pytest.approx(2 * latency_ms, abs=1.0)


def test_two_latencies_under_a_step_give_two_runs() -> None:
    assert _ev_round_trips(2.0) != _ev_round_trips(80.0)


def test_recording_while_the_hosts_work_records_the_same_steps_in_order() -> None:
    """overlap_record: step k is sunk while the hosts work on step k+1, and flush()
    sinks the last; the sink gets every record, in order, as without."""
    channel = ChannelConfig(loss=0.2, latency_ms=40.0)
    plain, _ = pipeline(ONE_HOST, channel)
    overlapped, _ = pipeline(ONE_HOST, channel)
    overlapped.overlap_record = True
    sunk: dict[str, list[int]] = {"plain": [], "overlapped": []}
    plain.sink = lambda r: sunk["plain"].append(r.truth.k)
    overlapped.sink = lambda r: sunk["overlapped"].append(r.truth.k)
    for k in range(1, STEPS + 1):
        a, b = plain.step(), overlapped.step()
        assert a.truth.k == b.truth.k == k
        assert sunk["overlapped"] == list(range(1, k))  # step k waits for step k+1
        assert [wire.encode(c) for c in a.answers.all_commands] == [
            wire.encode(c) for c in b.answers.all_commands]
    overlapped.flush()
    assert sunk["overlapped"] == sunk["plain"] == list(range(1, STEPS + 1))
    overlapped.flush()  # nothing left: nothing more
    assert len(sunk["overlapped"]) == STEPS
