"""Fuzzing the decoders of the bus and the air: mutated bytes and mutated JSON of every
message either decode or are refused with msgspec's error, never anything else; a frame
decodes exactly when its numbers are in the frames' domain; a host's clock and the
driver's end count every message they refuse (`radio.rejected`: malformed, foreign_host,
duplicate, stale_step), and the check of the answers every frame it refuses
(malformed_frames, foreign_sender), and they go on.

Each hypothesis example draws a seed, and a batch of cases follows from it (fast
mutators: a case costs microseconds); a failure names its case's bytes."""

from __future__ import annotations

import random

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from comms import wire
from comms.frames import MAX_ABS_INTEGER, MAX_ABS_QUANTITY
from comms.keys import RunKeys
from comms.zenoh_transport import HostClock, ZenohTransport
from sim.pipeline.answers import FOREIGN_SENDER, MALFORMED_FRAMES, collect_answers
from sim.pipeline.roster import FixedAgent, Roster
from tests import factories as f
from tests.fuzz import cases
from tests.fuzz.strategies import (
    DECODERS,
    fast,
    mutate,
    mutate_json,
    numbers,
    random_frame,
    seed_messages,
)

SEEDS = seed_messages()
SEED = st.integers(0, 2**32 - 1)


def _decodes(kind: str, data: bytes) -> bool:
    """Whether it decoded; any error but msgspec's is a crash (named with its bytes)."""
    try:
        DECODERS[kind](data)
    except msgspec.DecodeError:  # ValidationError is one too
        return False
    except Exception as exc:
        raise AssertionError(f"decoding {kind} {data!r} raised {exc!r}") from exc
    return True


@pytest.mark.parametrize("kind", sorted(SEEDS))
@fast(9)
@given(seed=SEED)
def test_mutated_bytes_decode_or_are_refused(kind: str, seed: int) -> None:
    rng = random.Random(seed)
    refused = sum(not _decodes(kind, mutate(rng, SEEDS[kind])) for _ in range(1000))
    assert refused > 500  # most mutations break a message
    cases.count("test_mutated_bytes_decode_or_are_refused", 1000)


@pytest.mark.parametrize("kind", sorted(SEEDS))
@fast(5)
@given(seed=SEED)
def test_mutated_json_decodes_or_is_refused(kind: str, seed: int) -> None:
    rng = random.Random(seed)
    for _ in range(400):
        _decodes(kind, mutate_json(rng, SEEDS[kind]))
    cases.count("test_mutated_json_decodes_or_is_refused", 400)


ROSTER = Roster([FixedAgent("itc", "itc", (0.0, 0.0))], ["vehicles"])
ROSTER.admit([f.spawn("v1"), f.spawn("ev1", station="ev")])


def _items(frames: bytes) -> int | None:
    """How many frames a list holds, whether or not they decode; None if it is no list."""
    try:
        return len(wire.split_frames(frames))
    except msgspec.DecodeError:
        return None


@fast(9)
@given(seed=SEED)
def test_an_answer_with_mutated_frames_is_counted_not_fatal(seed: int) -> None:
    """Every frame of a host's answer is kept (and recorded as it was sent), or counted as
    malformed or foreign; a list that is no list counts once."""
    rng = random.Random(seed)
    for _ in range(250):
        frames = (mutate if rng.random() < 0.6 else mutate_json)(rng, SEEDS["frames"])
        done = wire.Done(host="vehicles", k=1, frames=msgspec.Raw(frames))
        answers = collect_answers({"vehicles": done}, ROSTER, frozenset({"itc"}))
        items = _items(frames)
        if items is None:
            assert answers.rejected == {MALFORMED_FRAMES: 1} and not answers.frames
        else:
            assert len(answers.frames) + answers.rejected[FOREIGN_SENDER] + answers.rejected[
                MALFORMED_FRAMES] == items
        recorded = b"[" + b",".join(answers.frames_json) + b"]"
        assert wire.unpack_frames(recorded) == answers.frames
    cases.count("test_an_answer_with_mutated_frames_is_counted_not_fatal", 250)


@fast(9)
@given(seed=SEED)
def test_a_frame_decodes_exactly_when_its_numbers_are_in_the_domain(seed: int) -> None:
    rng = random.Random(seed)
    for _ in range(500):
        frame = random_frame(rng, beyond=True)
        data = wire.encode(frame)
        floats, ints = numbers(frame)
        inside = (all(-MAX_ABS_QUANTITY <= x <= MAX_ABS_QUANTITY for x in floats)
                  and all(-MAX_ABS_INTEGER <= x <= MAX_ABS_INTEGER for x in ints))
        assert _decodes("frame", data) == inside, frame
    cases.count("test_a_frame_decodes_exactly_when_its_numbers_are_in_the_domain", 500)


class _Session:
    """A Zenoh session's part that the clock's two ends use, with nothing behind it: the
    tests put messages straight into their inboxes."""

    class _Pub:
        def put(self, data: bytes, **options: object) -> None:
            pass

        def undeclare(self) -> None:
            pass

    def declare_publisher(self, key: str) -> _Pub:
        return self._Pub()

    def declare_subscriber(self, key: str, callback: object) -> _Pub:
        return self._Pub()


KEYS = RunKeys("fuzz")


@fast(5)
@given(seed=SEED)
def test_a_host_counts_every_tick_that_does_not_decode(seed: int) -> None:
    """A host's clock gets mutated ticks: it yields those that decode, counts the rest
    (`malformed`), and goes on to the stop tick."""
    rng = random.Random(seed)
    clock = HostClock(_Session(), KEYS, "vehicles", timeout_s=5.0)  # type: ignore[arg-type]
    sent, refused = 0, 0
    for _ in range(300):
        data = (mutate if rng.random() < 0.5 else mutate_json)(rng, SEEDS["tick"])
        try:
            if wire.decode_tick(data).stop:
                continue  # a stop tick would end it early
            sent += 1
        except msgspec.DecodeError:
            refused += 1
        clock._inbox.put((data, None))  # (payload, attachment): a run without proofs
    clock._inbox.put((wire.encode(wire.Tick(k=9, t_ns=9 * f.STEP_NS, stop=True)), None))
    assert sum(1 for _ in clock.ticks(first_tick_timeout_s=5.0)) == sent
    assert clock.rejected == ({"malformed": refused} if refused else {})
    cases.count("test_a_host_counts_every_tick_that_does_not_decode", 300)


@fast(5)
@given(seed=SEED)
def test_the_driver_counts_every_answer_it_refuses(seed: int) -> None:
    """The driver's end gets mutated Done messages of both hosts before their true ones:
    it takes one answer from each host and counts every other message once (malformed,
    foreign_host, duplicate, stale_step); what it takes goes through the answers' check."""
    rng = random.Random(seed)
    transport = ZenohTransport(_Session(), KEYS, ("itc", "vehicles"), timeout_s=5.0)  # type: ignore[arg-type]
    for _ in range(300):
        data = (mutate if rng.random() < 0.5 else mutate_json)(rng, SEEDS["done"])
        transport._inbox.put((KEYS.done(rng.choice(transport.hosts)), data, None))
    for host in transport.hosts:
        transport._inbox.put((KEYS.done(host), wire.encode(wire.Done(host=host, k=3)), None))
    answers = transport.exchange(3, {h: b"" for h in transport.hosts})
    assert sorted(answers) == list(transport.hosts)
    collect_answers(answers, ROSTER, frozenset({"itc"}))
    taken = 300 + len(transport.hosts) - transport._inbox.qsize()  # the rest wait for step 4
    assert sum(transport.rejected.values()) == taken - len(transport.hosts)
    cases.count("test_the_driver_counts_every_answer_it_refuses", 300)


@fast(5)
@given(seed=SEED)
def test_the_driver_counts_every_announcement_it_refuses(seed: int) -> None:
    """Mutated Ready messages before the true ones: one that names the host of its key
    (a host repeats its Ready) is taken, every other is counted once."""
    rng = random.Random(seed)
    transport = ZenohTransport(_Session(), KEYS, ("itc", "vehicles"), timeout_s=5.0)  # type: ignore[arg-type]
    fed = []
    for _ in range(300):
        data = (mutate if rng.random() < 0.5 else mutate_json)(rng, SEEDS["ready"])
        if _other_protocol(data):
            continue  # a host of another protocol stops the run, by design (HostFailure)
        fed.append((KEYS.ready(rng.choice(transport.hosts)), data))
    fed += [(KEYS.ready(h), wire.encode(wire.Ready(host=h))) for h in transport.hosts]
    for key, data in fed:
        transport._inbox.put((key, data, None))
    transport.wait_ready(5.0)
    taken = fed[:len(fed) - transport._inbox.qsize()]
    assert sum(transport.rejected.values()) == sum(not _announces(*m) for m in taken)
    cases.count("test_the_driver_counts_every_announcement_it_refuses", len(fed))


def _announces(key: str, data: bytes) -> bool:
    try:
        return wire.decode_ready(data).host == KEYS.host_of(key)
    except msgspec.DecodeError:
        return False


def _other_protocol(data: bytes) -> bool:
    try:
        return wire.decode_ready(data).protocol != wire.PROTOCOL_VERSION
    except msgspec.DecodeError:
        return False
