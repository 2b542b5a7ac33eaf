"""The medium's columnar copies equal the plain one-copy-at-a-time rule on a random case."""

from __future__ import annotations

import random
from dataclasses import dataclass, field

from comms.channel import DELIVERED, DROP_REASONS, ChannelConfig, ChannelModel
from comms.frames import Beacon, EvRequest, Frame, Reservation, SignalState
from comms.keyed_random import id_hash
from comms.medium import RECEIVER_LEFT, Medium, StepRadioLog
from comms.radio import Radio
from comms.wire import Deliveries, Delivery
from tests import factories as f

STEP = f.STEP_NS


class PlainMedium:
    """The rule written out copy by copy, each fate decided on its own, one tuple per copy."""

    def __init__(self, model: ChannelModel, step_ns: int) -> None:
        self.model, self.step_ns = model, step_ns
        self.listeners: dict[str, tuple[str, frozenset[str], tuple[float, float] | None]] = {}
        self.pending: dict[int, list[tuple[int, str, int, str, Frame]]] = {}

    def join(self, agent_id: str, host: str, listens: tuple[str, ...],
             fixed_xy: tuple[float, float] | None = None) -> None:
        self.listeners[agent_id] = (host, frozenset(listens), fixed_xy)

    def leave(self, agent_id: str) -> None:
        self.listeners.pop(agent_id, None)

    def listen(self, agent_id: str, listens: tuple[str, ...]) -> None:
        if agent_id in self.listeners:
            host, _, fixed = self.listeners[agent_id]
            self.listeners[agent_id] = (host, frozenset(listens), fixed)

    def transmit(self, k: int, frames: list[Frame], positions: dict[str, tuple[float, float]],
                 log: PlainLog) -> None:
        frames = sorted(frames, key=lambda x: (type(x).__name__, x.sender_id, x.seq))
        for frame in frames:
            frame_type = type(frame).__name__
            for rx in sorted(self.listeners):
                _, listens, fixed = self.listeners[rx]
                xy = fixed or positions.get(rx)
                topic = f"{frame_type}:{frame.station_type}"
                if frame_type not in listens and topic not in listens:
                    continue
                if xy is None or rx == frame.sender_id:
                    continue
                if frame.dest and rx not in frame.dest:
                    continue
                sender = self.listeners[frame.sender_id][2] or positions[frame.sender_id]
                reason, arrival = self.model.fate(
                    frame_type, id_hash(frame.sender_id), frame.seq, frame.send_t_ns,
                    sender, id_hash(rx), xy)
                if reason != DROP_REASONS[DELIVERED]:
                    log.dropped.append((frame, rx, reason))
                    continue
                step = max(k + 1, -(-arrival // self.step_ns))
                self.pending.setdefault(step, []).append(
                    (arrival, frame.sender_id, frame.seq, rx, frame))

    def due(self, k: int, log: PlainLog) -> dict[str, Deliveries]:
        named: dict[str, list[tuple[int, tuple[str, ...], Frame]]] = {}
        for arrival, _, _, rx, frame in sorted(self.pending.pop(k, []), key=lambda p: p[:4]):
            if rx not in self.listeners:
                log.dropped.append((frame, rx, RECEIVER_LEFT))
                continue
            log.delivered.append((frame, rx, arrival))
            mine = named.setdefault(self.listeners[rx][0], [])
            if mine and mine[-1][2] is frame and mine[-1][0] == arrival:
                mine[-1] = (arrival, (*mine[-1][1], rx), frame)
            else:
                mine.append((arrival, (rx,), frame))
        out = {}
        for host, copies in named.items():  # receivers by their index among the host's
            receivers = tuple(sorted({rx for _, to, _ in copies for rx in to}))
            index = {rx: i for i, rx in enumerate(receivers)}
            out[host] = Deliveries(receivers=receivers, items=tuple(
                Delivery(arrival_t_ns=a, to=tuple(index[rx] for rx in to),
                         frame=frame)  # type: ignore[arg-type]
                for a, to, frame in copies))
        return out


@dataclass
class PlainLog:
    delivered: list[tuple[Frame, str, int]] = field(default_factory=list)
    dropped: list[tuple[Frame, str, str]] = field(default_factory=list)


def _traffic(medium: Medium | PlainMedium) -> tuple[list, list, list]:
    rng = random.Random(5)
    model_ids = [f"v{i}" for i in range(16)]
    topics = ["Beacon", "Beacon:ev", "SignalState", "SignalState:car", "EvRequest", "EvRequest:ev",
              "Reservation"]
    listens = {v: tuple(rng.sample(topics, rng.randint(1, 4))) for v in model_ids}
    listens["v7"] = ("Beacon",)  # it leaves with copies on their way: receiver_left
    for i, v in enumerate(model_ids):
        medium.join(v, f"h{i % 3}", listens[v])
    medium.join("itc", "itc", ("Beacon", "EvRequest"), fixed_xy=(0.0, 0.0))
    medium.join("ghost", "h0", ())  # sends, never listens
    # v0..v3 are EVs (for the narrowed topics)
    radios = {v: Radio(v, "ev" if v in ("v0", "v1", "v2", "v3") else "car")
              for v in [*model_ids, "ghost"]}
    itc = Radio("itc", "rsu")
    received: list = []
    log: StepRadioLog | PlainLog = StepRadioLog() if isinstance(medium, Medium) else PlainLog()
    for k in range(1, 16):
        for host, deliveries in sorted(medium.due(k, log).items()):  # type: ignore[arg-type]
            received += [(k, host, d.arrival_t_ns, deliveries.to(d), d.frame.sender_id,
                          d.frame.seq) for d in deliveries]
        # Some vehicles are not in the network this step (no position): they send nothing.
        positions = {v: (rng.uniform(-250, 250), rng.uniform(-250, 250))
                     for v in [*model_ids, "ghost"] if rng.random() < 0.9
                     and not (v == "v7" and k >= 8)}  # v7 leaves the air in step 8
        frames: list[Frame] = []
        for v, radio in radios.items():
            if v not in positions:
                continue
            # What a header claims is content: the air goes by the sender's true place.
            xy = (rng.uniform(-250, 250), rng.uniform(-250, 250))
            if rng.random() < 0.7:
                frames.append(radio.frame(Beacon, k * STEP, xy, heading_deg=0.0, speed_mps=5.0,
                                          accel_mps2=0.0, lane_id="N_in_0", dist_to_stop_m=9.0,
                                          next_edge_id="S_out", turn="s", length_m=5.0))
            if rng.random() < 0.1:
                frames.append(radio.frame(SignalState, k * STEP, xy, tls_id="C",
                                          state=f.NS_GREEN, phase=0, next_change_t_ns=-1))
            if rng.random() < 0.05:
                frames.append(radio.frame(EvRequest, k * STEP, xy, lane_id="N_in_0",
                                          dist_to_stop_m=50.0, next_edge_id="S_out", eta_ns=0,
                                          dest=tuple(rng.sample([*model_ids, "nobody"], 2))))
        dest = tuple(rng.sample([*model_ids, "nobody", "itc"], 4))
        frames.append(itc.frame(Reservation, k * STEP, (0.0, 0.0), dest=dest, platoon_id="p",
                                arrive_t_ns=0, clear_t_ns=0, target_speed_mps=1.0,
                                valid_until_ns=0))
        if k == 8:
            medium.leave("v7")
        if k in (4, 9):  # listen sets change during the run
            for v in rng.sample([v for v in model_ids if v != "v7"], 5):
                medium.listen(v, tuple(rng.sample(topics, rng.randint(0, 3))))
        medium.transmit(k, frames, positions, log)  # type: ignore[arg-type]
    return received, log.delivered, log.dropped


def test_vectorised_pairs_equal_the_plain_rule() -> None:
    def channel() -> ChannelModel:
        return ChannelModel(ChannelConfig(loss=0.3, latency_ms=40.0, jitter_ms=150.0,
                                          range_m=300.0), 11)

    fast = _traffic(Medium(channel(), STEP))
    plain = _traffic(PlainMedium(channel(), STEP))
    assert fast == plain
    received, delivered, dropped = fast
    assert len(received) > 200 and {why for _, _, why in dropped} == {
        "loss", "out_of_range", "receiver_left"}
    assert len({rx for d in received for rx in d[3]}) > 10  # many receivers took part
