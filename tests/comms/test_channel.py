"""The channel model: range, i.i.d. loss, latency and jitter, per frame type, keyed randomness."""

from __future__ import annotations

import re

import msgspec
import numpy as np
import pytest

from comms.channel import (
    DELIVERED,
    LOSS,
    OUT_OF_RANGE,
    ChannelConfig,
    ChannelModel,
    FrameChannelConfig,
)
from comms.frames import FRAME_TYPES
from comms.keyed_random import id_hash
from tests import factories as f

MS = 1_000_000


def _pairs(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """n distinct (sender, seq, receiver) pairs, all within 100 m."""
    rng = np.random.default_rng(seed)
    senders = np.array([id_hash(f"v{i}") for i in rng.integers(0, 50, n)], dtype=np.uint64)
    receivers = np.array([id_hash(f"r{i}") for i in rng.integers(0, 50, n)], dtype=np.uint64)
    return dict(
        sender_hash=senders,
        seq=np.arange(n, dtype=np.uint64),
        send_t_ns=rng.integers(0, 10**12, n),
        tx_xy=rng.uniform(0, 50, (n, 2)),
        receiver_hash=receivers,
        rx_xy=rng.uniform(0, 50, (n, 2)),
    )


def _one(model: ChannelModel, frame_type: str, distance_m: float = 10.0, seq: int = 0,
         send_t_ns: int = 0) -> tuple[str, int]:
    return model.fate(frame_type, id_hash("a"), seq, send_t_ns, (0.0, 0.0), id_hash("b"),
                      (distance_m, 0.0))


def test_beacon_loss_drops_every_beacon_and_nothing_else() -> None:
    config = ChannelConfig(frames={"Beacon": FrameChannelConfig(loss=1.0)})
    model = ChannelModel(config, seed=7)
    pairs = _pairs(2000)
    beacons = model.fates("Beacon", **pairs)
    assert (beacons.reason == LOSS).all()
    for name in FRAME_TYPES:
        if name != "Beacon":
            assert (model.fates(name, **pairs).reason == DELIVERED).all(), name


def test_range_cutoff() -> None:
    model = ChannelModel(ChannelConfig(range_m=300.0), seed=1)
    assert _one(model, "Beacon", 299.9)[0] == "delivered"
    assert _one(model, "Beacon", 300.0)[0] == "delivered"
    assert _one(model, "Beacon", 300.1)[0] == "out_of_range"
    # Distance is Euclidean in the plane, not per axis.
    reason, _ = model.fate("Beacon", 1, 0, 0, (0.0, 0.0), 2, (250.0, 250.0))
    assert reason == "out_of_range"
    fates = model.fates("Beacon", [1, 1], [0, 1], [0, 0], [(0, 0), (0, 0)], [2, 2],
                        [(0, 299), (0, 301)])
    assert fates.reason.tolist() == [DELIVERED, OUT_OF_RANGE]


def test_latency_is_added_to_send_time() -> None:
    model = ChannelModel(ChannelConfig(latency_ms=7.5), seed=1)
    reason, arrival = _one(model, "Beacon", send_t_ns=3_000_000_000)
    assert (reason, arrival) == ("delivered", 3_000_000_000 + 7_500_000)
    pairs = _pairs(500)
    fates = model.fates("EvRequest", **pairs)
    assert (fates.arrival_t_ns == pairs["send_t_ns"] + 7_500_000).all()


def test_jitter_stays_in_half_open_interval() -> None:
    latency_ms, jitter_ms = 20.0, 30.0
    model = ChannelModel(ChannelConfig(latency_ms=latency_ms, jitter_ms=jitter_ms), seed=3)
    pairs = _pairs(20000)
    delay = model.fates("Beacon", **pairs).arrival_t_ns - pairs["send_t_ns"]
    assert delay.min() >= latency_ms * MS
    assert delay.max() < (latency_ms + jitter_ms) * MS
    # It really is spread over the interval, not a constant.
    assert delay.max() - delay.min() > 0.95 * jitter_ms * MS
    assert abs(delay.mean() - (latency_ms + jitter_ms / 2) * MS) < 0.02 * jitter_ms * MS


def test_per_frame_type_override_touches_only_that_type() -> None:
    config = ChannelConfig(
        latency_ms=2.0,
        frames={
            "EvRequest": FrameChannelConfig(loss=1.0),
            "SignalState": FrameChannelConfig(latency_ms=50.0),
        },
    )
    model = ChannelModel(config, seed=11)
    pairs = _pairs(1000)
    assert (model.fates("EvRequest", **pairs).reason == LOSS).all()
    for name in FRAME_TYPES:
        fates = model.fates(name, **pairs)
        if name != "EvRequest":
            assert (fates.reason == DELIVERED).all(), name
        expected_ms = 50.0 if name == "SignalState" else 2.0
        assert (fates.arrival_t_ns - pairs["send_t_ns"] == expected_ms * MS).all(), name
    # Unset fields of an override fall back to the channel-wide values.
    link = config.link("EvRequest")
    assert (link.latency_ns, link.range_m, link.loss) == (2 * MS, 300.0, 1.0)


def test_same_seed_same_fates_different_seed_different_fates() -> None:
    config = ChannelConfig(loss=0.5, jitter_ms=10.0)
    pairs = _pairs(2000)
    a = ChannelModel(config, seed=42).fates("Beacon", **pairs)
    b = ChannelModel(config, seed=42).fates("Beacon", **pairs)
    c = ChannelModel(config, seed=43).fates("Beacon", **pairs)
    assert np.array_equal(a.reason, b.reason)
    assert np.array_equal(a.arrival_t_ns, b.arrival_t_ns)
    assert (a.reason != c.reason).mean() > 0.3  # about half differ for p = 0.5
    assert (a.arrival_t_ns != c.arrival_t_ns).mean() > 0.9


def test_fates_do_not_depend_on_batching_or_order() -> None:
    model = ChannelModel(ChannelConfig(loss=0.4, jitter_ms=25.0, range_m=60.0), seed=5)
    pairs = _pairs(300)
    pairs["rx_xy"] = pairs["rx_xy"] * 1.5  # some pairs are out of range too
    batch = model.fates("Beacon", **pairs)
    assert {DELIVERED, LOSS, OUT_OF_RANGE} <= set(batch.reason.tolist())
    one_by_one = [
        model.fate("Beacon", int(pairs["sender_hash"][i]), int(pairs["seq"][i]),
                   int(pairs["send_t_ns"][i]), tuple(pairs["tx_xy"][i]),
                   int(pairs["receiver_hash"][i]), tuple(pairs["rx_xy"][i]))
        for i in range(300)
    ]
    reasons = ["delivered", "out_of_range", "loss"]
    assert one_by_one == [
        (reasons[r], a) for r, a in zip(batch.reason.tolist(), batch.arrival_t_ns.tolist(),
                                        strict=True)
    ]
    order = np.random.default_rng(9).permutation(300)
    shuffled = model.fates("Beacon", **{k: v[order] for k, v in pairs.items()})
    assert np.array_equal(shuffled.reason, batch.reason[order])
    assert np.array_equal(shuffled.arrival_t_ns, batch.arrival_t_ns[order])
    # Split into two batches of another size: the same again.
    head = model.fates("Beacon", **{k: v[:117] for k, v in pairs.items()})
    tail = model.fates("Beacon", **{k: v[117:] for k, v in pairs.items()})
    assert np.array_equal(np.concatenate([head.reason, tail.reason]), batch.reason)


@pytest.mark.parametrize("p", [0.05, 0.3, 0.8])
def test_loss_fraction_is_near_p(p: float) -> None:
    n = 40000
    fates = ChannelModel(ChannelConfig(loss=p), seed=2024).fates("Beacon", **_pairs(n))
    lost = float((fates.reason == LOSS).mean())
    sigma = (p * (1 - p) / n) ** 0.5
    assert abs(lost - p) < 5 * sigma


def test_loss_of_one_sender_receiver_pair_over_sequence_numbers() -> None:
    # The same link over time (only seq changes) must lose about p, not all or nothing.
    n, p = 20000, 0.25
    model = ChannelModel(ChannelConfig(loss=p), seed=1)
    fates = model.fates("Beacon", np.full(n, id_hash("v1"), dtype=np.uint64), np.arange(n),
                        np.zeros(n), np.zeros((n, 2)), np.full(n, id_hash("itc"), dtype=np.uint64),
                        np.zeros((n, 2)))
    assert abs(float((fates.reason == LOSS).mean()) - p) < 0.02


def test_loss_and_jitter_draws_are_independent() -> None:
    n = 20000
    fates = ChannelModel(ChannelConfig(loss=0.5, jitter_ms=100.0), seed=8).fates(
        "Beacon", **_pairs(n))
    delay = fates.arrival_t_ns - _pairs(n)["send_t_ns"]
    lost = fates.reason == LOSS
    # If both used one number, lost pairs would have the short (or long) delays.
    assert abs(delay[lost].mean() - delay[~lost].mean()) < 3 * MS


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"loss": 1.5}, "loss"),
        ({"loss": -0.1}, "loss"),
        ({"latency_ms": -1.0}, "latency_ms"),
        ({"jitter_ms": -2.0}, "jitter_ms"),
        ({"range_m": -5.0}, "range_m"),
    ],
)
def test_invalid_channel_config_names_the_field(kwargs: dict, field: str) -> None:
    (value,) = kwargs.values()
    message = f.config_error(f"channel.{field}={value}")
    assert re.match(rf"^channel\.{field} must be [<>]=? [0-9]+, got {value}$", message)
    # In a per-frame-type override the message names the frame type too.
    message = f.config_error(f"channel.frames.EvRequest.{field}={value}")
    assert message.startswith(f"channel.frames.EvRequest.{field} must be "), message
    with pytest.raises(msgspec.ValidationError):  # the record's own type carries the check
        msgspec.convert(kwargs, ChannelConfig)


def test_unknown_frame_type_is_rejected_by_name() -> None:
    with pytest.raises(ValueError, match=r"frames\.Bacon is not a frame type.*Beacon"):
        ChannelConfig(frames={"Bacon": FrameChannelConfig(loss=0.1)})
    with pytest.raises(msgspec.ValidationError, match=r"frames\.Bacon"):
        msgspec.convert({"frames": {"Bacon": {}}}, ChannelConfig)
    with pytest.raises(msgspec.ValidationError, match="los"):
        msgspec.convert({"frames": {"Beacon": {"los": 0.5}}}, ChannelConfig)


def test_invalid_override_in_a_config_file_names_its_frame_type() -> None:
    # `channel.frames.EvRequest.loss = 1.5` in a TOML file: the message must say which override.
    message = f.config_error("channel.frames.EvRequest.loss=1.5")
    assert message == "channel.frames.EvRequest.loss must be <= 1, got 1.5"
