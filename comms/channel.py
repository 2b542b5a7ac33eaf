"""Channel models: what happens to a frame between a sender and one receiver.

A model is pure: given the frame's metadata, the sender's and the receiver's
positions and the send time, it returns the frame's fate (dropped with a
reason, or its arrival time). Randomness is keyed (`comms.keyed_random`), so a
fate does not depend on process layout or on the order in which pairs are
decided. `fates()` decides many (frame, receiver) pairs of one frame type at
once with numpy; `fate()` is the same rule for one pair.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec
import numpy as np
import numpy.typing as npt

from comms.frames import FRAME_TYPES
from comms.keyed_random import uniform
from comms.quantities import NonNegative, Probability
from comms.units import ms_to_ns

# Drop reasons, as recorded. The index of a reason is its code in `Fates.reason`.
DROP_REASONS: tuple[str, ...] = ("delivered", "out_of_range", "loss")
DELIVERED, OUT_OF_RANGE, LOSS = 0, 1, 2

# Purposes of keyed random draws, so that loss and jitter use independent numbers.
_PURPOSE_LOSS = 1
_PURPOSE_JITTER = 2


class FrameChannelConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Per-frame-type overrides; a field left unset takes the channel-wide value."""

    loss: Probability | None = None
    latency_ms: NonNegative | None = None
    jitter_ms: NonNegative | None = None
    range_m: NonNegative | None = None


class ChannelConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The radio channel: range cutoff, i.i.d. loss, fixed latency plus uniform jitter."""

    loss: Probability = 0.0  # i.i.d. probability that a frame does not reach a receiver
    # One-hop 802.11p latency at low channel load is a few milliseconds.
    latency_ms: NonNegative = 2.0
    jitter_ms: NonNegative = 0.0  # extra latency, uniform in [0, jitter_ms)
    # Reliable 802.11p range in urban line of sight is roughly 300 m.
    range_m: NonNegative = 300.0
    frames: dict[str, FrameChannelConfig] = {}  # keyed by frame type name, e.g. "Beacon"

    def __post_init__(self) -> None:
        unknown = sorted(set(self.frames) - set(FRAME_TYPES))
        if unknown:
            raise ValueError(
                f"frames.{unknown[0]} is not a frame type; choose from {', '.join(FRAME_TYPES)}"
            )

    def link(self, frame_type: str) -> LinkParams:
        """The resolved parameters for one frame type."""
        over = self.frames.get(frame_type, FrameChannelConfig())

        def pick(value: float | None, default: float) -> float:
            return default if value is None else value

        return LinkParams(
            loss=pick(over.loss, self.loss),
            latency_ns=ms_to_ns(pick(over.latency_ms, self.latency_ms)),
            jitter_ns=ms_to_ns(pick(over.jitter_ms, self.jitter_ms)),
            range_m=pick(over.range_m, self.range_m),
        )


@dataclass(frozen=True)
class LinkParams:
    loss: float
    latency_ns: int
    jitter_ns: int
    range_m: float


@dataclass(frozen=True)
class Fates:
    """Fates of n (frame, receiver) pairs: reason code per pair (0 = delivered), arrival time."""

    reason: npt.NDArray[np.int8]
    arrival_t_ns: npt.NDArray[np.int64]


class ChannelModel:
    """Range cutoff, i.i.d. loss and latency + jitter, configurable per frame type."""

    def __init__(self, config: ChannelConfig, seed: int) -> None:
        self.config = config
        self.seed = seed
        self._links = {name: config.link(name) for name in FRAME_TYPES}

    def fates(
        self,
        frame_type: str,
        sender_hash: npt.ArrayLike,
        seq: npt.ArrayLike,
        send_t_ns: npt.ArrayLike,
        tx_xy: npt.ArrayLike,
        receiver_hash: npt.ArrayLike,
        rx_xy: npt.ArrayLike,
    ) -> Fates:
        """Decide n pairs at once; every argument has n rows (xy arrays are n x 2)."""
        link = self._links[frame_type]
        tx = np.asarray(tx_xy, dtype=np.float64).reshape(-1, 2)
        rx = np.asarray(rx_xy, dtype=np.float64).reshape(-1, 2)
        distance_m = np.hypot(rx[:, 0] - tx[:, 0], rx[:, 1] - tx[:, 1])
        keys = (
            np.asarray(sender_hash, dtype=np.uint64),
            np.asarray(seq, dtype=np.uint64),
            np.asarray(receiver_hash, dtype=np.uint64),
        )
        reason = np.zeros(distance_m.shape, dtype=np.int8)
        if link.loss > 0.0:
            lost = uniform(self.seed, _PURPOSE_LOSS, *keys) < link.loss
            reason[lost] = LOSS
        reason[distance_m > link.range_m] = OUT_OF_RANGE
        arrival = np.asarray(send_t_ns, dtype=np.int64) + link.latency_ns
        if link.jitter_ns > 0:
            jitter = uniform(self.seed, _PURPOSE_JITTER, *keys) * link.jitter_ns
            arrival = arrival + jitter.astype(np.int64)
        return Fates(reason=reason, arrival_t_ns=np.broadcast_to(arrival, reason.shape).copy())

    def fate(
        self,
        frame_type: str,
        sender_hash: int,
        seq: int,
        send_t_ns: int,
        tx_xy: tuple[float, float],
        receiver_hash: int,
        rx_xy: tuple[float, float],
    ) -> tuple[str, int]:
        """One pair: (reason, arrival_t_ns); reason is "delivered" or why it was dropped."""
        f = self.fates(frame_type, [sender_hash], [seq], [send_t_ns], [tx_xy], [receiver_hash],
                       [rx_xy])
        return DROP_REASONS[int(f.reason[0])], int(f.arrival_t_ns[0])
