"""The medium: causal delivery on step boundaries, membership, addressing, layout independence."""

from __future__ import annotations

import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from comms.channel import ChannelConfig, ChannelModel, FrameChannelConfig
from comms.frames import Beacon, EvRequest, Frame, Reservation, SignalState
from comms.medium import RECEIVER_LEFT, Medium, StepRadioLog, _order, _unique_small
from comms.radio import Radio
from comms.wire import Deliveries
from tests import factories as f

STEP = f.STEP_NS
MS = f.NS_PER_MS
VEHICLE_LISTENS = ("Reservation", "SignalState", "EvAck")
ITC_LISTENS = ("Beacon", "EvRequest", "EvClear")


def _medium(seed: int = 1, **channel: object) -> Medium:
    return Medium(ChannelModel(ChannelConfig(**channel), seed), STEP)  # type: ignore[arg-type]


def _beacon(radio: Radio, k: int, xy: tuple[float, float] = (0.0, 50.0)) -> Beacon:
    return radio.frame(Beacon, k * STEP, xy, heading_deg=180.0, speed_mps=10.0, accel_mps2=0.0,
                       lane_id="N_in_0", dist_to_stop_m=40.0, next_edge_id="S_out", turn="s",
                       length_m=5.0)


def _received(due: dict[str, Deliveries]) -> dict[str, list[Frame]]:
    """receiver -> frames, in the order the host would hand them over."""
    out: dict[str, list[Frame]] = {}
    for deliveries in due.values():
        for d in deliveries:
            for rx in deliveries.to(d):
                out.setdefault(rx, []).append(d.frame)
    return out


def test_zero_latency_frame_waits_for_the_next_step() -> None:
    medium = _medium(latency_ms=0.0)
    medium.join("itc", "itc", ITC_LISTENS, fixed_xy=(0.0, 0.0))
    medium.join("v1", "h1", VEHICLE_LISTENS)
    log = StepRadioLog()
    medium.transmit(5, [f.beacon("v1", t_ns=5 * STEP)], {"v1": (0.0, 50.0)}, log)
    assert medium.due(5, log) == {}
    assert medium.in_flight == 1
    due = medium.due(6, log)
    assert [d.frame.sender_id for d in due["itc"]] == ["v1"]
    assert due["itc"][0].arrival_t_ns == 5 * STEP
    assert medium.in_flight == 0


@pytest.mark.parametrize(("latency_ms", "steps_later"),
                         [(0, 1), (50, 1), (100, 1), (150, 2), (250, 3)])
def test_latency_delivers_at_first_step_not_before_arrival(latency_ms: int,
                                                           steps_later: int) -> None:
    medium = _medium(latency_ms=float(latency_ms))
    medium.join("itc", "itc", ITC_LISTENS, fixed_xy=(0.0, 0.0))
    k0 = 10
    log = StepRadioLog()
    medium.transmit(k0, [f.beacon("v1", t_ns=k0 * STEP)], {"v1": (0.0, 50.0)}, log)
    when = {}
    for k in range(k0, k0 + 6):
        due = medium.due(k, log)
        if due:
            when[k] = due["itc"]
    assert list(when) == [k0 + steps_later]
    (delivery,) = when[k0 + steps_later]
    assert delivery.arrival_t_ns == k0 * STEP + latency_ms * MS
    assert delivery.arrival_t_ns <= (k0 + steps_later) * STEP
    assert log.delivered == [(delivery.frame, "itc", delivery.arrival_t_ns)]


def test_receiver_that_left_before_arrival_is_a_receiver_left_drop() -> None:
    medium = _medium(latency_ms=250.0)
    medium.join("itc", "itc", fixed_xy=(0.0, 0.0))  # on the air, listening to nothing
    medium.join("v1", "h1", VEHICLE_LISTENS)
    medium.join("v2", "h1", VEHICLE_LISTENS)
    log = StepRadioLog()
    frame = f.signal_state(t_ns=STEP)
    medium.transmit(1, [frame], {"v1": (0.0, 10.0), "v2": (0.0, 20.0)}, log)
    medium.leave("v2")
    for k in (2, 3):
        assert medium.due(k, log) == {}
    assert _received(medium.due(4, log)) == {"v1": [frame]}
    assert log.dropped == [(frame, "v2", RECEIVER_LEFT)]
    assert [rx for _, rx, _ in log.delivered] == ["v1"]


def test_listeners_get_only_the_frame_types_they_listen_to() -> None:
    medium = _medium()
    medium.join("itc", "itc", ITC_LISTENS, fixed_xy=(0.0, 0.0))
    medium.join("v1", "h1", VEHICLE_LISTENS)
    medium.join("v2", "h1", VEHICLE_LISTENS)
    frames: list[Frame] = [
        f.beacon("v1", seq=0, t_ns=STEP),
        f.beacon("v2", seq=0, t_ns=STEP, xy=(0.0, 60.0)),
        f.signal_state(seq=0, t_ns=STEP),
        f.ev_request("v2", seq=1, t_ns=STEP),
    ]
    log = StepRadioLog()
    medium.transmit(1, frames, {"v1": (0.0, 50.0), "v2": (0.0, 60.0)}, log)
    got = _received(medium.due(2, log))
    assert sorted(type(x).__name__ for x in got["itc"]) == ["Beacon", "Beacon", "EvRequest"]
    for vid in ("v1", "v2"):
        assert [type(x) for x in got[vid]] == [SignalState]
    # A sender never hears itself, and no pair is made for a frame type nobody listens to.
    assert log.dropped == []
    assert len(log.delivered) == 5


def test_a_changed_listen_set_applies_to_frames_sent_from_then_on() -> None:
    medium = _medium(latency_ms=150.0)  # delivered two steps after sending
    radio = Radio("v1", "car")
    for vid in ("v1", "v2", "v3"):
        medium.join(vid, "h1", (*VEHICLE_LISTENS, "Beacon"))
    positions = {"v1": (0.0, 0.0), "v2": (0.0, 10.0), "v3": (0.0, 20.0)}
    log = StepRadioLog()
    first, second = _beacon(radio, 1), _beacon(radio, 2)
    medium.transmit(1, [first], positions, log)
    medium.listen("v2", VEHICLE_LISTENS)  # v2 stops taking beacons in
    medium.transmit(2, [second], positions, log)
    # The copy on its way when v2 stopped listening still arrives; no later one is made.
    assert _received(medium.due(3, log)) == {"v2": [first], "v3": [first]}
    assert _received(medium.due(4, log)) == {"v3": [second]}
    assert log.dropped == []


def test_only_current_listeners_get_copies_and_one_that_starts_gets_the_next_frames() -> None:
    medium = _medium(latency_ms=150.0)
    radio = Radio("v1", "car")
    for vid in ("v1", "v2"):
        medium.join(vid, "h1", VEHICLE_LISTENS)  # no beacons
    positions = {"v1": (0.0, 0.0), "v2": (0.0, 10.0)}
    log = StepRadioLog()
    first, second = _beacon(radio, 1), _beacon(radio, 2)
    medium.transmit(1, [first], positions, log)
    assert medium.in_flight == 0 and log.dropped == []  # no copy was even decided
    medium.listen("v2", (*VEHICLE_LISTENS, "Beacon"))
    medium.transmit(2, [second], positions, log)
    assert medium.due(3, log) == {}  # the frame sent before it listened never comes
    assert _received(medium.due(4, log)) == {"v2": [second]}
    assert [(x.seq, rx) for x, rx, _ in log.delivered] == [(second.seq, "v2")]


def test_a_narrowed_topic_takes_only_that_station_types_frames() -> None:
    medium = _medium()
    medium.join("all", "h1", ("Beacon",))
    medium.join("evs", "h1", ("Beacon:ev", "SignalState"))
    medium.join("deaf", "h2", ("Beacon:rsu",))
    car, ev = Radio("car1", "car"), Radio("ev1", "ev")
    log = StepRadioLog()
    frames = [_beacon(car, 1), _beacon(ev, 1)]
    medium.transmit(1, frames, {"car1": (0.0, 0.0), "ev1": (0.0, 5.0), "all": (0.0, 9.0),
                                "evs": (0.0, 9.0), "deaf": (0.0, 9.0)}, log)
    got = {rx: [x.sender_id for x in xs] for rx, xs in _received(medium.due(2, log)).items()}
    assert got == {"all": ["car1", "ev1"], "evs": ["ev1"]}


def test_who_else_listens_does_not_change_a_copys_fate() -> None:
    def fates(listening: tuple[str, ...], topic: str = "Beacon",
              churn: bool = False) -> list[tuple[int, str]]:
        medium = _medium(seed=9, loss=0.5, jitter_ms=80.0)
        medium.join("v0", "h1", ("Beacon",))
        for vid in listening:
            medium.join(vid, "h1", (topic,) if vid == "v3" else ("Beacon",))
        radio = Radio("v0", "ev")
        log = StepRadioLog()
        for k in range(1, 40):
            if churn:  # the others start and stop listening as they go
                for i, vid in enumerate(v for v in listening if v != "v3"):
                    medium.listen(vid, ("Beacon",) if (k + i) % 3 else ())
            medium.transmit(k, [_beacon(radio, k)], {"v0": (0.0, 0.0)} | {
                v: (0.0, 5.0) for v in listening}, log)
            medium.due(k + 1, log)
        for k in range(40, 45):
            medium.due(k, log)
        return [(x.seq, why) for x, rx, why in log.dropped if rx == "v3"] + [
            (x.seq, f"at {arrival}") for x, rx, arrival in log.delivered if rx == "v3"]

    alone = fates(("v3",))
    crowd = fates(("v1", "v2", "v3", "v4"))
    churning = fates(("v1", "v2", "v3", "v4"), churn=True)
    narrowed = fates(("v1", "v3"), topic="Beacon:ev")
    assert sorted(alone) == sorted(crowd) == sorted(churning) == sorted(narrowed)
    assert len(alone) == 39 and "loss" in {why for _, why in alone}
    assert len({why for _, why in alone}) > 5  # jitter: many arrival times


def test_addressed_frames_reach_only_their_addressees() -> None:
    medium = _medium()
    medium.join("itc", "itc", fixed_xy=(0.0, 0.0))
    for vid in ("v1", "v2", "v3"):
        medium.join(vid, "h1", VEHICLE_LISTENS)
    medium.join("v4", "h2", VEHICLE_LISTENS)
    positions = {v: (0.0, 10.0 * i) for i, v in enumerate(("v1", "v2", "v3", "v4"))}
    to_v2 = f.reservation(dest=("v2",), seq=0, t_ns=STEP)
    to_v1_v4 = f.reservation(dest=("v1", "v4"), seq=1, t_ns=STEP)
    log = StepRadioLog()
    medium.transmit(1, [to_v1_v4, to_v2], positions, log)
    due = medium.due(2, log)
    assert _received(due) == {"v1": [to_v1_v4], "v2": [to_v2], "v4": [to_v1_v4]}
    assert set(due) == {"h1", "h2"}
    # One Delivery per frame per host, listing that host's addressees.
    assert sorted(due["h1"].to(d) for d in due["h1"]) == [("v1",), ("v2",)]
    assert [due["h2"].to(d) for d in due["h2"]] == [("v4",)]
    assert due["h1"].receivers == ("v1", "v2")  # what a Delivery's `to` indexes


def test_deliveries_per_host_are_ordered_by_arrival_sender_seq() -> None:
    medium = _medium(seed=3, latency_ms=0.0, jitter_ms=99.0)
    medium.join("itc", "itc", ITC_LISTENS, fixed_xy=(0.0, 0.0))
    radios = {s: Radio(s, "car") for s in ("c", "a", "b", "d")}
    frames: list[Frame] = [_beacon(r, 1) for r in radios.values() for _ in range(5)]
    random.Random(4).shuffle(frames)
    log = StepRadioLog()
    medium.transmit(1, frames, {s: (0.0, 50.0) for s in radios}, log)
    deliveries = medium.due(2, log)["itc"]
    keys = [(d.arrival_t_ns, d.frame.sender_id, d.frame.seq) for d in deliveries]
    assert len(keys) == 20
    assert keys == sorted(keys)
    assert len({k[0] for k in keys}) > 10  # the jitter really did reorder them


def test_equal_arrivals_are_ordered_by_sender_then_seq() -> None:
    medium = _medium(latency_ms=0.0)
    medium.join("itc", "itc", ITC_LISTENS, fixed_xy=(0.0, 0.0))
    radios = [Radio(s, "car") for s in ("v10", "v2", "v1")]
    frames: list[Frame] = [_beacon(r, 1) for _ in range(3) for r in radios]
    random.Random(1).shuffle(frames)
    log = StepRadioLog()
    medium.transmit(1, frames, {r.sender_id: (0.0, 50.0) for r in radios}, log)
    got = [(d.frame.sender_id, d.frame.seq) for d in medium.due(2, log)["itc"]]
    assert got == [(s, q) for s in ("v1", "v10", "v2") for q in range(3)]


# -- layout independence ------------------------------------------------------------


def _scenario_outcome(host_of: dict[str, str]) -> tuple[list, list, list]:
    """Run a fixed traffic of frames through a medium; return what everyone got and why not."""
    medium = _medium(seed=77, loss=0.3, latency_ms=60.0, jitter_ms=170.0, range_m=150.0,
                     frames={"Reservation": FrameChannelConfig(loss=0.0)})
    rng = random.Random(123)
    vehicles = [f"v{i}" for i in range(12)]
    radios = {v: Radio(v, "car") for v in vehicles}
    itc = Radio("itc", "rsu")
    medium.join("itc", host_of["itc"], ITC_LISTENS, fixed_xy=(0.0, 0.0))
    for v in vehicles:
        medium.join(v, host_of[v], (*VEHICLE_LISTENS, "Beacon"))
    positions = {v: (rng.uniform(-200, 200), rng.uniform(-200, 200)) for v in vehicles}
    received: list[tuple[int, str, str, int, int]] = []
    log = StepRadioLog()
    for k in range(1, 40):
        for host, deliveries in sorted(medium.due(k, log).items()):
            assert {host_of[rx] for d in deliveries for rx in deliveries.to(d)} == {host}
            for d in deliveries:
                for rx in deliveries.to(d):
                    received.append((k, rx, d.frame.sender_id, d.frame.seq, d.arrival_t_ns))
        if k == 20:
            medium.leave("v3")
            vehicles.remove("v3")
        positions = {v: (x + rng.uniform(-3, 3), y + rng.uniform(-3, 3))
                     for v, (x, y) in positions.items() if v in vehicles}
        frames: list[Frame] = [_beacon(radios[v], k, positions[v]) for v in vehicles]
        if k % 5 == 0:
            dest = tuple(rng.sample(vehicles, 3))
            frames.append(itc.frame(Reservation, k * STEP, (0.0, 0.0), dest=dest,
                                    platoon_id=f"p{k}", arrive_t_ns=0, clear_t_ns=0,
                                    target_speed_mps=5.0, valid_until_ns=(k + 30) * STEP))
        rng.shuffle(frames)  # hosts may hand frames over in any order
        medium.transmit(k, frames, positions, log)
    # Per receiver, in the order its host hands them over.
    received.sort(key=lambda r: r[1])  # stable: keeps the per-receiver delivery order
    return received, log.delivered, log.dropped


def test_outcome_does_not_depend_on_how_agents_are_spread_over_hosts() -> None:
    ids = ["itc"] + [f"v{i}" for i in range(12)]
    one_host = {a: "h0" for a in ids}
    spread = {a: ("itc" if a == "itc" else f"h{int(a[1:]) % 3}") for a in ids}
    per_agent = {a: a for a in ids}  # every agent its own process
    a = _scenario_outcome(one_host)
    b = _scenario_outcome(spread)
    c = _scenario_outcome(per_agent)
    assert a == b == c
    received, delivered, dropped = a
    reasons = {reason for _, _, reason in dropped}
    assert reasons == {"loss", "out_of_range", "receiver_left"}  # the test exercises all fates
    assert len(received) == len(delivered) > 500


def test_itc_hears_no_beacon_when_beacons_are_all_lost() -> None:
    medium = _medium(frames={"Beacon": FrameChannelConfig(loss=1.0)})
    medium.join("itc", "itc", ITC_LISTENS, fixed_xy=(0.0, 0.0))
    radios = {f"v{i}": Radio(f"v{i}", "car") for i in range(10)}
    ev = Radio("ev1", "ev")
    for vid in (*radios, "ev1"):
        medium.join(vid, "h1", VEHICLE_LISTENS)
    positions = {vid: (0.0, 10.0 + i) for i, vid in enumerate((*radios, "ev1"))}
    log = StepRadioLog()
    heard: list[Frame] = []
    for k in range(1, 21):
        heard += _received(medium.due(k, log)).get("itc", [])
        frames: list[Frame] = [_beacon(r, k, positions[v]) for v, r in radios.items()]
        frames.append(_beacon(ev, k, positions["ev1"]))
        if k == 10:
            frames.append(ev.frame(EvRequest, k * STEP, positions["ev1"], lane_id="N_in_0",
                                   dist_to_stop_m=100.0, next_edge_id="S_out", eta_ns=0))
        medium.transmit(k, frames, positions, log)
    heard += _received(medium.due(21, log)).get("itc", [])
    assert not any(isinstance(x, Beacon) for x in heard)
    assert [type(x) for x in heard] == [EvRequest]  # the ITC is not simply deaf
    beacon_drops = [(rx, why) for x, rx, why in log.dropped if isinstance(x, Beacon)]
    assert beacon_drops == [("itc", "loss")] * (11 * 20)


# -- where a sender is: the truth, not its header ------------------------------------


def test_a_frame_is_decided_on_its_senders_true_position_not_on_its_header() -> None:
    medium = _medium(range_m=100.0)
    medium.join("itc", "itc", ITC_LISTENS, fixed_xy=(0.0, 0.0))
    near_liar = f.beacon("v1", t_ns=STEP, xy=(900.0, 900.0))  # claims to be far away
    far_liar = f.beacon("v2", t_ns=STEP, xy=(0.0, 10.0))  # claims to be next to the ITC
    log = StepRadioLog()
    medium.transmit(1, [near_liar, far_liar], {"v1": (0.0, 50.0), "v2": (0.0, 500.0)}, log)
    assert _received(medium.due(2, log)) == {"itc": [near_liar]}
    assert log.dropped == [(far_liar, "itc", "out_of_range")]


def test_a_road_side_unit_sends_from_its_place_in_the_scenario() -> None:
    medium = _medium(range_m=100.0)
    medium.join("itc", "itc", fixed_xy=(0.0, 0.0))
    medium.join("v1", "h1", VEHICLE_LISTENS)
    medium.join("v2", "h1", VEHICLE_LISTENS)
    frame = f.signal_state(t_ns=STEP)  # its header says (0, 0) too: the place decides
    forged = SignalState(**{**_fields(frame), "pos_x_m": 0.0, "pos_y_m": 480.0})
    log = StepRadioLog()
    medium.transmit(1, [forged], {"v1": (0.0, 50.0), "v2": (0.0, 490.0)}, log)
    assert _received(medium.due(2, log)) == {"v1": [forged]}
    assert log.dropped == [(forged, "v2", "out_of_range")]


def test_a_frame_from_nobody_on_the_air_is_an_error() -> None:
    medium = _medium()
    medium.join("itc", "itc", ITC_LISTENS, fixed_xy=(0.0, 0.0))
    with pytest.raises(ValueError, match="ghost"):
        medium.transmit(1, [f.beacon("ghost", t_ns=STEP)], {}, StepRadioLog())


def test_only_members_change_their_listen_sets() -> None:
    medium = _medium()
    medium.join("v1", "h1")
    assert medium.listen("v1", VEHICLE_LISTENS) is True
    assert medium.listen("nobody", VEHICLE_LISTENS) is False
    assert medium.is_member("v1") and not medium.is_member("nobody")


def _fields(frame: Frame) -> dict[str, object]:
    return {name: getattr(frame, name) for name in frame.__struct_fields__}


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 5), st.integers(0, 3), st.integers(0, 4)),
                max_size=40),
       st.sampled_from([1, 10**8, 2**60]))
def test_copies_are_ordered_as_lexsort_orders_them(rows: list[tuple[int, int, int]],
                                                   spread_ns: int) -> None:
    """The one-key sort of a step's copies gives lexsort's order, ties in their order;
    arrivals too far apart for one key (spread 2**60) take lexsort itself."""
    arrival = np.array([10**12 + a * spread_ns for a, _, _ in rows], dtype=np.int64)
    frame = np.array([x for _, x, _ in rows], dtype=np.int64)
    name = np.array([x for _, _, x in rows], dtype=np.int64)
    got = _order(arrival, frame, 4, name, 5)
    assert got.tolist() == np.lexsort((name, frame, arrival)).tolist()


@given(st.lists(st.integers(0, 300), min_size=0, max_size=60))
def test_a_steps_receivers_are_numpys_unique(serials: list[int]) -> None:
    values = np.array(serials, dtype=np.int64)
    unique, index = _unique_small(values)
    if not serials:
        assert len(unique) == len(index) == 0
        return
    want_unique, want_index = np.unique(values, return_inverse=True)
    assert unique.tolist() == want_unique.tolist()
    assert index.tolist() == want_index.tolist()
