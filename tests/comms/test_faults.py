"""Each fault kind on hand-made copies: its statistics, determinism, window and targets."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from comms.fault_profile import AnyFault, describe_kinds, fault_names
from comms.faults import (
    NO_COPY,
    CopyBatch,
    FaultEngine,
    GilbertElliottTrack,
    in_polygon,
    segment_crossings,
)
from comms.keyed_random import id_hash, uniform
from comms.units import NS_PER_MS, NS_PER_S

BASE = 10  # the first fault's drop code in these tests


def faults(*specs: dict) -> list[AnyFault]:
    return msgspec.convert(list(specs), list[AnyFault])


def batch(n: int, *, t_s: float = 1.0, distance_m: float = 50.0, frame_type: str = "Beacon",
          sender: str = "v1", sender_station: str = "car", receivers: list[str] | None = None,
          receiver_station: str = "car", seqs: np.ndarray | None = None) -> CopyBatch:
    """n copies from one sender to n receivers (or n frames to one), at one distance."""
    rx = receivers or [f"r{i}" for i in range(n)]
    seq = np.arange(n, dtype=np.uint64) if seqs is None else seqs
    return CopyBatch(
        frame_type=frame_type,
        send_t_ns=np.full(n, round(t_s * NS_PER_S), dtype=np.int64),
        sender=np.array([sender] * n, dtype=object),
        sender_station=np.array([sender_station] * n, dtype=object),
        receiver=np.array(rx, dtype=object),
        receiver_station=np.array([receiver_station] * n, dtype=object),
        sender_hash=np.full(n, id_hash(sender), dtype=np.uint64),
        seq=seq,
        receiver_hash=np.fromiter((id_hash(r) for r in rx), np.uint64, n),
        tx_xy=np.zeros((n, 2)),
        rx_xy=np.column_stack([np.full(n, distance_m), np.zeros(n)]),
        reason=np.zeros(n, dtype=np.int8),
        arrival_ns=np.full(n, round(t_s * NS_PER_S) + 2 * NS_PER_MS, dtype=np.int64),
    )


def engine(*specs: dict, seed: int = 7) -> FaultEngine:
    return FaultEngine(faults(*specs), seed, BASE)


def test_iid_loss_is_its_probability_and_the_same_every_time() -> None:
    b1, b2 = batch(100_000), batch(100_000)
    engine({"kind": "iid_loss", "loss": 0.3}).apply(b1)
    engine({"kind": "iid_loss", "loss": 0.3}).apply(b2)
    assert np.mean(b1.reason == BASE) == pytest.approx(0.3, abs=0.005)
    assert np.array_equal(b1.reason, b2.reason)  # deterministic per seed and copy
    b3 = batch(100_000)
    engine({"kind": "iid_loss", "loss": 0.3}, seed=8).apply(b3)
    assert not np.array_equal(b1.reason, b3.reason)


def test_gilbert_elliott_has_its_mean_loss_and_burst_length_in_simulated_time() -> None:
    """10^5 looks at 100 links every 0.1 s: the share of bad looks is the mean loss, and
    a burst (bad looks in a row) lasts the mean burst length, within sampling error."""
    track = GilbertElliottTrack(seed=3, purpose=1000, mean_loss=0.2, mean_burst_s=1.0)
    links = np.arange(1, 101, dtype=np.uint64)
    looks = np.array([track.bad(links, np.full(100, k * NS_PER_S // 10, dtype=np.int64))
                      for k in range(1000)])  # 1000 steps x 100 links
    assert looks.mean() == pytest.approx(0.2, abs=0.02)
    bursts = []
    for column in looks.T:
        edges = np.flatnonzero(np.diff(np.concatenate([[0], column.astype(int), [0]])))
        bursts += list((edges[1::2] - edges[::2]) * 0.1)
    assert np.mean(bursts) == pytest.approx(1.0, abs=0.1)
    # The state is a function of (seed, link, time): asked again, the same answers.
    again = GilbertElliottTrack(seed=3, purpose=1000, mean_loss=0.2, mean_burst_s=1.0)
    assert np.array_equal(again.bad(links, np.full(100, 50 * NS_PER_S, dtype=np.int64)),
                          looks[500])


def _chain_one_by_one(track: GilbertElliottTrack, key: int, t_ns: float) -> bool:
    """A link's state at t_ns, its sojourns taken one at a time from time 0 (the
    definition the track's block-wise catch-up must match to the bit)."""
    keys = np.array([key], dtype=np.uint64)
    bad = bool(uniform(track.seed, track.purpose, keys, np.uint64(0))[0] < track.mean_loss)
    index = 0
    end = float(track._sojourn(keys, np.array([index]), np.array([bad]))[0])
    while end < t_ns:
        index, bad = index + 1, not bad
        end += float(track._sojourn(keys, np.array([index]), np.array([bad]))[0])
    return bad


@pytest.mark.parametrize(("mean_loss", "mean_burst_s"), [(0.2, 1.0), (0.5, 0.2), (0.02, 3.0)])
def test_gilbert_elliott_catches_up_new_and_seen_links_as_one_sojourn_at_a_time(
        mean_loss: float, mean_burst_s: float) -> None:
    """Links first asked about late in the run (hundreds of sojourns behind) and links
    asked every step give the states of the one-by-one chain, whatever the order."""
    track = GilbertElliottTrack(seed=5, purpose=77, mean_loss=mean_loss,
                                mean_burst_s=mean_burst_s)
    rng = np.random.default_rng(1)
    links = rng.integers(1, 2**63, 60, dtype=np.uint64)
    for t_s in (0.05, 0.1, 0.2, 30.0, 30.1, 95.0, 180.0, 180.1):
        asked = rng.choice(links, 25)  # with repeats, a different set each time
        t_ns = np.full(len(asked), int(t_s * NS_PER_S), dtype=np.int64)
        t_ns += rng.integers(0, 1_000_000, len(asked))
        got = track.bad(asked, t_ns)
        for key, t, state in zip(asked, t_ns, got, strict=True):
            latest = t_ns[asked == key].max()  # a link is advanced to its latest time
            assert state == _chain_one_by_one(track, int(key), float(latest)), (key, t)


def test_the_engine_counts_the_time_it_works() -> None:
    e = engine({"kind": "iid_loss", "loss": 0.3})
    assert e.busy_ns == 0
    e.apply(batch(10_000))
    after_apply = e.busy_ns
    assert after_apply > 0
    e.paused(0, ["itc"], ["rsu"])
    assert e.busy_ns > after_apply


def test_gilbert_elliott_loses_copies_in_bursts_per_link() -> None:
    e = engine({"kind": "gilbert_elliott", "mean_loss": 0.2, "mean_burst_s": 1.0})
    lost = []
    for k in range(2000):  # one link, a frame every 0.1 s
        b = batch(1, t_s=k / 10, seqs=np.array([k], dtype=np.uint64))
        e.apply(b)
        lost.append(bool(b.reason[0] == BASE))
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], lost, [0]]))))[::2]
    assert 0.1 < np.mean(lost) < 0.3
    assert np.mean(runs) > 5  # bursts of frames, not i.i.d. (that would be about 1.25)


def test_distance_pdr_is_one_half_at_the_midpoint_and_falls_with_distance() -> None:
    rates = {}
    for d in (100.0, 400.0, 700.0):
        b = batch(100_000, distance_m=d)
        engine({"kind": "distance_pdr", "midpoint_m": 400.0, "width_m": 50.0}).apply(b)
        rates[d] = np.mean(b.reason == 0)
    assert rates[400.0] == pytest.approx(0.5, abs=0.01)
    assert rates[100.0] > 0.99 and rates[700.0] < 0.01


def test_an_obstacle_attenuates_by_wall_and_metre() -> None:
    square = ((10.0, -5.0), (20.0, -5.0), (20.0, 5.0), (10.0, 5.0))
    walls, inside = segment_crossings(np.array([[0.0, 0.0], [0.0, 10.0]]),
                                      np.array([[30.0, 0.0], [30.0, 10.0]]), square)
    assert list(walls) == [2, 0] and inside == pytest.approx([10.0, 0.0])
    assert list(in_polygon(np.array([[15.0, 0.0], [25.0, 0.0]]), square)) == [True, False]
    spec = {"kind": "distance_pdr", "midpoint_m": 400.0, "width_m": 20.0,
            "obstacles": [{"polygon_m": square}]}
    clear, blocked = batch(20_000, distance_m=300.0), batch(20_000, distance_m=300.0)
    blocked.rx_xy[:, 0] = 300.0  # through the square: 2 walls, 10 m inside = 22 dB
    clear.tx_xy[:, 1] = clear.rx_xy[:, 1] = 50.0  # beside it
    engine(spec).apply(clear)
    engine(spec).apply(blocked)
    assert np.mean(clear.reason == 0) > 0.99  # 300 m in the open
    assert np.mean(blocked.reason == 0) < 0.01  # 300 m x 10^(22/20) = 3.8 km "away"


def test_latency_distributions_have_their_moments() -> None:
    cases = {
        "constant": ({"latency_ms": 80.0}, 80.0, 0.0),
        "uniform": ({"low_ms": 10.0, "high_ms": 30.0}, 20.0, 20.0 / math.sqrt(12)),
        "normal": ({"mean_ms": 50.0, "sd_ms": 5.0}, 50.0, 5.0),
        "gamma": ({"shape": 2.0, "scale_ms": 10.0}, 20.0, math.sqrt(2) * 10.0),
        "pareto": ({"shape": 3.0, "scale_ms": 20.0}, 10.0, None),
    }
    for name, (params, mean, sd) in cases.items():
        b = batch(100_000)
        engine({"kind": "latency", "distribution": name, **params}).apply(b)
        ms = (b.arrival_ns - b.send_t_ns) / NS_PER_MS
        assert ms.min() >= 0, name
        assert ms.mean() == pytest.approx(mean, rel=0.03, abs=0.05), name
        if sd is not None:
            assert ms.std() == pytest.approx(sd, rel=0.05, abs=0.05), name


def test_duplicate_reorder_and_corrupt_mark_their_share() -> None:
    b = batch(50_000)
    engine({"kind": "duplicate", "probability": 0.1, "delay_ms": 3.0},
           {"kind": "reorder", "probability": 0.2, "delay_ms": 50.0},
           {"kind": "corrupt", "probability": 0.05}).apply(b)
    twice = b.dup_arrival_ns != NO_COPY
    assert np.mean(twice) == pytest.approx(0.1, abs=0.01)
    assert np.all(b.dup_arrival_ns[twice] == b.send_t_ns[twice] + 5 * NS_PER_MS)  # 2 + 3 ms
    held = b.arrival_ns > b.send_t_ns + 2 * NS_PER_MS
    assert np.mean(held) == pytest.approx(0.2, abs=0.01)
    assert np.all(b.arrival_ns[held] == b.send_t_ns[held] + 52 * NS_PER_MS)
    assert np.mean(b.damage == BASE + 2) == pytest.approx(0.05, abs=0.005)
    assert np.all(b.reason == 0)  # none of these drops a copy


def test_a_fault_acts_only_in_its_window_and_on_its_targets() -> None:
    spec = {"kind": "iid_loss", "loss": 1.0, "t0_s": 10.0, "t1_s": 20.0,
            "frame_types": ["Beacon"], "receivers": ["rsu"], "direction": "to_itc"}
    for t_s, frame_type, station, lost in [(5.0, "Beacon", "rsu", False),
                                          (15.0, "Beacon", "rsu", True),
                                          (20.0, "Beacon", "rsu", False),
                                          (15.0, "EvRequest", "rsu", False),
                                          (15.0, "Beacon", "car", False)]:
        b = batch(10, t_s=t_s, frame_type=frame_type, receiver_station=station)
        engine(spec).apply(b)
        assert np.all((b.reason == BASE) == lost), (t_s, frame_type, station)


def test_a_region_targets_copies_sent_or_heard_inside_it() -> None:
    spec = {"kind": "iid_loss", "loss": 1.0, "region": {"circle_m": [100.0, 0.0, 20.0]},
            "region_of": "receiver"}
    near, far = batch(10, distance_m=105.0), batch(10, distance_m=150.0)
    engine(spec).apply(near)
    engine(spec).apply(far)
    assert np.all(near.reason == BASE) and np.all(far.reason == 0)
    approach = FaultEngine(faults({"kind": "iid_loss", "loss": 1.0,
                                   "region": {"approach": "E_in"}}), 1, BASE,
                           approaches={"E_in": [((200.0, 0.0), (10.0, 0.0))]})
    on_it = batch(5, distance_m=50.0)  # the receiver on the approach's centre line
    approach.apply(on_it)
    assert np.all(on_it.reason == BASE)
    with pytest.raises(ValueError, match="not an approach.*E_in"):
        FaultEngine(faults({"kind": "iid_loss", "loss": 1.0, "region": {"approach": "X"}}), 1,
                    BASE, approaches={"E_in": []})


def test_a_radio_off_silences_its_agents_both_ways() -> None:
    e = engine({"kind": "radio_off", "agents": ["v1"]})
    sent, heard = batch(5, sender="v1"), batch(5, sender="v2", receivers=["v1", "a", "b", "c",
                                                                           "d"])
    e.apply(sent)
    e.apply(heard)
    assert np.all(sent.reason == BASE)
    assert list(heard.reason == BASE) == [True, False, False, False, False]


def test_a_share_of_vehicles_is_the_same_agents_every_time() -> None:
    ids = [f"v{i}" for i in range(2000)]
    e = engine({"kind": "clock_offset", "agents": ["vehicle"], "share": 0.25, "offset_ms": 40})
    off = e.clock_offsets_ns(0, ids, ["car"] * len(ids))
    assert len(off) == pytest.approx(500, abs=60)
    assert set(off.values()) == {40 * NS_PER_MS}
    assert off == e.clock_offsets_ns(0, ids, ["car"] * len(ids))
    assert e.clock_offsets_ns(0, ["itc"], ["rsu"]) == {}


def test_gnss_error_is_a_bias_per_agent_plus_noise_per_step() -> None:
    e = engine({"kind": "gnss", "bias_m": 5.0, "noise_m": 0.0})
    ex, ey = e.position_errors(3, 0, ["v1", "v2"], ["car", "car"])
    assert np.hypot(ex, ey) == pytest.approx([5.0, 5.0])
    assert np.array_equal(np.array(e.position_errors(9, 0, ["v1"], ["car"])),
                          np.array([[ex[0]], [ey[0]]]))  # the same bias later
    noisy = engine({"kind": "gnss", "noise_m": 2.0})
    ids = [f"v{i}" for i in range(20_000)]
    ex, ey = noisy.position_errors(4, 0, ids, ["car"] * len(ids))
    assert ex.std() == pytest.approx(2.0, rel=0.05) and ey.std() == pytest.approx(2.0, rel=0.05)
    assert abs(ex.mean()) < 0.1
    later, _ = noisy.position_errors(5, 0, ids, ["car"] * len(ids))
    assert abs(np.corrcoef(ex, later)[0, 1]) < 0.05  # new noise every step


def test_an_outage_pauses_the_rsu_and_a_restart_comes_at_its_end() -> None:
    e = engine({"kind": "rsu_outage", "t0_s": 10.0, "t1_s": 20.0, "restart": True})
    ids, stations = ["itc", "v1"], ["rsu", "car"]
    assert e.paused(5 * NS_PER_S, ids, stations) == set()
    assert e.paused(15 * NS_PER_S, ids, stations) == {"itc"}
    assert e.restarts(19 * NS_PER_S, 20 * NS_PER_S, ids, stations) == {"itc"}
    assert e.restarts(20 * NS_PER_S, 21 * NS_PER_S, ids, stations) == set()
    assert [(t.name, t.event) for t in e.transitions(15 * NS_PER_S)] == [("rsu_outage#0",
                                                                          "start")]
    assert [(t.name, t.event) for t in e.transitions(20 * NS_PER_S)] == [("rsu_outage#0", "end")]


def test_every_kind_is_listed_with_its_parameters_and_names_are_unique() -> None:
    kinds = describe_kinds()
    assert {"iid_loss", "gilbert_elliott", "distance_pdr", "channel_load", "latency",
            "duplicate", "reorder", "corrupt", "radio_off", "rsu_outage", "gnss",
            "clock_offset"} == set(kinds)
    assert kinds["gilbert_elliott"]["parameters"]["mean_burst_s"] == "(required)"  # type: ignore[index]
    with pytest.raises(ValueError, match="two faults are named 'x'"):
        fault_names(tuple(faults({"kind": "corrupt", "probability": 0.1, "name": "x"},
                                 {"kind": "corrupt", "probability": 0.2, "name": "x"})))
    with pytest.raises(msgspec.ValidationError, match="t1_s"):
        faults({"kind": "corrupt", "probability": 0.1, "t0_s": 5.0, "t1_s": 1.0})
