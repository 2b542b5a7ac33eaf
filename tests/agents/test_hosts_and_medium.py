"""Agent hosts, the ITC and the medium stepped together by a tiny driver (no SUMO, no Zenoh).

The driver plays SUMO with scripted motion and passes every tick and answer through
the wire codec, as the real run loop does.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from agents.ev import EvAgent
from agents.host import AgentHost
from agents.vehicle import VehicleAgent, VehicleAgentConfig
from comms import wire
from comms.agent import Agent
from comms.channel import ChannelConfig, ChannelModel, FrameChannelConfig
from comms.frames import Beacon, EvRequest, Frame
from comms.medium import Medium, StepRadioLog
from comms.wire import Spawn, Tick, VehicleState
from itc.agent import ITC_ID, ItcAgent
from itc.config import FixedTimeConfig, ItcConfig
from itc.fixed import FixedTimeController
from tests import factories as f

STEP = f.STEP_NS
ITC_CONFIG = ItcConfig(fixed=FixedTimeConfig(green_s=2.0, yellow_s=1.0, all_red_s=0.5))
# (vehicle, station type, spawn step, last step): all drive down N_in at 10 m per step.
TRAFFIC = [("v1", "car", 1, 30), ("v2", "car", 2, 40), ("ev1", "ev", 3, 40),
           ("v3", "car", 5, 40), ("v4", "car", 6, 20), ("v5", "car", 9, 40)]
STEPS = 40


def _state(vid: str, spawn_k: int, k: int) -> VehicleState:
    dist = 180.0 - 10.0 * (k - spawn_k)
    lane = "N_in_0" if dist >= 0 else "S_out_0"
    return VehicleState(vehicle_id=vid, x_m=-1.6, y_m=dist + 10.0 if dist >= 0 else dist,
                        speed_mps=10.0, accel_mps2=0.0, heading_deg=180.0, lane_id=lane,
                        lane_pos_m=20.0 + 10.0 * (k - spawn_k),
                        dist_to_stop_m=dist if dist >= 0 else -1.0)


@dataclass
class Outcome:
    sent: dict[str, list[bytes]] = field(default_factory=dict)  # agent -> encoded frames
    commands: list[bytes] = field(default_factory=list)
    itc_views: list[tuple[int, tuple[str, ...], tuple[str, ...]]] = field(default_factory=list)
    delivered: list[tuple[Frame, str, int]] = field(default_factory=list)
    dropped: list[tuple[Frame, str, str]] = field(default_factory=list)
    transmitted: list[Frame] = field(default_factory=list)


def _make_agent(spawn: Spawn, k: int) -> Agent:
    kind = EvAgent if spawn.station_type == "ev" else VehicleAgent
    return kind(spawn, VehicleAgentConfig(), STEP, k, f.turns_of(f.junction_map()))


def drive(host_of: dict[str, str], channel: ChannelConfig, seed: int = 5) -> Outcome:
    jmap = f.junction_map()
    itc = ItcAgent(jmap, FixedTimeController(jmap, ITC_CONFIG, STEP), ITC_CONFIG)
    hosts = {name: AgentHost(name, _make_agent) for name in set(host_of.values())}
    hosts["itc"] = AgentHost("itc", None, fixed_agents=[itc])
    medium = Medium(ChannelModel(channel, seed), STEP)
    out = Outcome()
    for k in range(1, STEPS + 1):
        log = StepRadioLog()
        for vid, _, _, last in TRAFFIC:  # as in the run loop: arrivals leave the air first
            if k == last + 1:
                medium.leave(vid)
        due = medium.due(k, log)
        spawned = {h: [] for h in hosts}  # type: dict[str, list[Spawn]]
        removed = {h: [] for h in hosts}  # type: dict[str, list[str]]
        states = {h: [] for h in hosts}  # type: dict[str, list[VehicleState]]
        for vid, station, first, last in TRAFFIC:
            host = host_of[vid]
            if k == first:
                spawned[host].append(f.spawn(vid, station=station,  # type: ignore[arg-type]
                                             route=("N_in", "S_out")))
            if first <= k <= last:
                states[host].append(_state(vid, first, k))
            if k == last + 1:
                removed[host].append(vid)
        frames: list[Frame] = []
        for name in sorted(hosts):
            tick = Tick(k=k, t_ns=k * STEP, spawned=tuple(spawned[name]),
                        removed=tuple(removed[name]), states=tuple(states[name]),
                        deliveries=tuple(due.get(name, ())))
            done = wire.decode_done(wire.encode(hosts[name].handle(
                wire.decode_tick(wire.encode(tick)))))
            for joined in done.joined:
                fixed = (joined.fixed_x_m, joined.fixed_y_m) if joined.fixed_x_m is not None \
                    else None
                medium.join(joined.agent_id, name, joined.listens, fixed)  # type: ignore[arg-type]
            for change in done.listening:
                medium.listen(change.agent_id, change.listens)
            frames += wire.unpack_frames(done.frames)
            out.commands += [wire.encode(c) for c in done.commands]
        out.transmitted += frames
        for frame in frames:
            out.sent.setdefault(frame.sender_id, []).append(wire.encode(frame))
        positions = {s.vehicle_id: (s.x_m, s.y_m) for ss in states.values() for s in ss}
        medium.transmit(k, frames, positions, log)
        out.delivered += log.delivered
        out.dropped += log.dropped
        out.itc_views.append((k, tuple(sorted(itc.view.vehicles)),
                              tuple(sorted(itc.view.ev_requests))))
    out.commands.sort()  # hosts answer in any order; compare as a multiset
    return out


ALL_ON_ONE = {vid: "h0" for vid, *_ in TRAFFIC}
SPREAD = {vid: f"h{i % 3}" for i, (vid, *_) in enumerate(TRAFFIC)}


def test_itc_sees_no_vehicle_when_every_beacon_is_lost() -> None:
    lossy = ChannelConfig(frames={"Beacon": FrameChannelConfig(loss=1.0)})
    out = drive(ALL_ON_ONE, lossy)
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
    out = drive(ALL_ON_ONE, ChannelConfig(latency_ms=0.0))
    views = dict((k, vehicles) for k, vehicles, _ in out.itc_views)
    assert views[1] == ()  # a beacon sent in step 1 is delivered in step 2, not before
    assert views[2] == ("v1",)
    assert views[10] == ("ev1", "v1", "v2", "v3", "v4", "v5")
    # v4's last beacon is from step 20; after the 1 s view timeout it is forgotten.
    assert "v4" in views[30] and "v4" not in views[31]


def test_one_host_or_several_gives_the_same_run() -> None:
    channel = ChannelConfig(loss=0.3, latency_ms=40.0, jitter_ms=150.0, range_m=170.0)
    a, b = drive(ALL_ON_ONE, channel), drive(SPREAD, channel)
    assert a.sent == b.sent
    assert a.commands == b.commands
    assert a.itc_views == b.itc_views
    assert a.delivered == b.delivered
    assert a.dropped == b.dropped
    assert {why for _, _, why in a.dropped} == {"loss", "out_of_range", "receiver_left"}
