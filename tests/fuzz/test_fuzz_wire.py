"""Fuzzing the decoders of the bus and the air: mutated bytes and mutated JSON of every
message either decode or are refused with msgspec's error (which whoever decodes counts:
`radio.rejected`), never anything else; a driver's check of the hosts' answers counts a
malformed frame list and goes on.

Each hypothesis example draws a seed, and a batch of cases follows from it (fast
mutators: a case costs microseconds); a failure names its case's bytes."""

from __future__ import annotations

import random

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from comms import wire
from sim.pipeline.answers import FOREIGN_SENDER, MALFORMED_FRAMES, collect_answers
from sim.pipeline.roster import FixedAgent, Roster
from tests import factories as f
from tests.fuzz import cases
from tests.fuzz.strategies import DECODERS, fast, mutate, mutate_json, seed_messages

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
@fast(20)
@given(seed=SEED)
def test_mutated_bytes_decode_or_are_refused(kind: str, seed: int) -> None:
    rng = random.Random(seed)
    refused = sum(not _decodes(kind, mutate(rng, SEEDS[kind])) for _ in range(500))
    assert refused > 0  # most mutations break a message
    cases.count("test_mutated_bytes_decode_or_are_refused", 500)


@pytest.mark.parametrize("kind", sorted(SEEDS))
@fast(10)
@given(seed=SEED)
def test_mutated_json_decodes_or_is_refused(kind: str, seed: int) -> None:
    rng = random.Random(seed)
    for _ in range(200):
        _decodes(kind, mutate_json(rng, SEEDS[kind]))
    cases.count("test_mutated_json_decodes_or_is_refused", 200)


ROSTER = Roster([FixedAgent("itc", "itc", (0.0, 0.0))], ["vehicles"])
ROSTER.admit([f.spawn("v1"), f.spawn("ev1", station="ev")])


@fast(20)
@given(seed=SEED)
def test_an_answer_with_mutated_frames_is_counted_not_fatal(seed: int) -> None:
    rng = random.Random(seed)
    for _ in range(250):
        frames = (mutate if rng.random() < 0.6 else mutate_json)(rng, SEEDS["frames"])
        done = wire.Done(host="vehicles", k=1, frames=msgspec.Raw(frames))
        answers = collect_answers({"vehicles": done}, ROSTER, frozenset({"itc"}))
        try:
            decoded = wire.unpack_frames(frames)
        except msgspec.DecodeError:
            assert answers.rejected[MALFORMED_FRAMES] == 1 and not answers.frames
        else:  # what decodes is kept if its sender is the host's, else counted as foreign
            assert len(answers.frames) + answers.rejected[FOREIGN_SENDER] == len(decoded)
    cases.count("test_an_answer_with_mutated_frames_is_counted_not_fatal", 250)
