"""A car's neighbours: its own map and its row of its host's beacon table agree on every
sequence of beacons heard, times asked, cars come and gone, and compactions."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from agents.ldm import BeaconTable, DictNeighbours
from tests import factories as f

S = f.NS_PER_S
ZONE_M = 100.0
TIMEOUT_NS = 1 * S
EDGES = {"N_in_0": "N_in", "N_in_1": "N_in", "S_in_0": "S_in"}
LANES = [*EDGES, "C_out_0"]  # the last is off the approaches
CARS = ["a", "b", "c", "d"]
SENDERS = ["a", "b", "c", "d", "e", "f"]


def _beacon(sender: str, seq: int, t_ns: int, lane: str, dist_m: float):  # type: ignore[no-untyped-def]
    return f.beacon(sender, seq=seq, t_ns=t_ns, lane_id=lane, dist_to_stop_m=dist_m)


# One event: a beacon heard by some cars, sent `age` steps ago (its seq is its send
# step: a sender's beacon of one seq is one beacon, whoever hears it, whenever), a car
# leaving and another taking its row, the clock moving on, or a compaction. Copies may
# come late, twice or out of order, by up to 3 s.
beacon_event = st.tuples(st.just("beacon"), st.sampled_from(SENDERS), st.integers(0, 30),
                         st.lists(st.sampled_from(CARS), min_size=1, max_size=4, unique=True))
events = st.lists(st.one_of(
    beacon_event,
    st.tuples(st.just("tick"), st.integers(1, 8)),
    st.tuples(st.just("replace"), st.sampled_from(CARS)),
    st.tuples(st.just("compact")),
), max_size=60)
PLACES = [(lane, dist) for lane in LANES for dist in (-1.0, 0.0, 40.0, 99.9, 100.0, 100.1)]


def _sent(sender: str, step: int):  # type: ignore[no-untyped-def]
    """The beacon `sender` sent in `step`: where it was then is its own business."""
    lane, dist = PLACES[(SENDERS.index(sender) * 7 + step * 5) % len(PLACES)]
    return _beacon(sender, step, step * f.STEP_NS, lane, dist)


@settings(max_examples=300, deadline=None)
@given(events)
def test_the_table_reads_as_each_cars_own_map(script: list[tuple]) -> None:
    table = BeaconTable()
    own = {car: DictNeighbours(ZONE_M, EDGES, TIMEOUT_NS) for car in CARS}
    rows = {car: table.view(car, ZONE_M, EDGES, TIMEOUT_NS) for car in CARS}
    step = 50
    for event in script:
        if event[0] == "beacon":
            _, sender, age_steps, receivers = event
            b = _sent(sender, max(0, step - age_steps))
            heard = [r for r in receivers if r != sender]
            for r in heard:
                own[r].heard(b)
            if heard:
                table.heard(b, heard)
        elif event[0] == "tick":
            step += event[1]
        elif event[0] == "replace":  # a car leaves; a new one (same id here) takes a row
            car = event[1]
            table.drop(car)
            own[car] = DictNeighbours(ZONE_M, EDGES, TIMEOUT_NS)
            rows[car] = table.view(car, ZONE_M, EDGES, TIMEOUT_NS)
        else:  # as a host compacts: what is older than any car could still know
            table.compact(step * f.STEP_NS, TIMEOUT_NS + 10 * S)
        t_ns = step * f.STEP_NS
        for car in CARS:
            own[car].expire(t_ns)
            rows[car].expire(t_ns)
            assert sorted(own[car].in_zone()) == sorted(rows[car].in_zone()), car
            assert len(own[car]) == len(rows[car])
            for sender in SENDERS:
                assert (sender in own[car]) == (sender in rows[car])


def test_a_car_knows_only_what_it_heard() -> None:
    table = BeaconTable()
    a = table.view("a", ZONE_M, EDGES, TIMEOUT_NS)
    b = table.view("b", ZONE_M, EDGES, TIMEOUT_NS)
    table.heard(_beacon("x", 3, 0, "N_in_0", 20.0), ["a"])
    a.expire(0)
    b.expire(0)
    assert a.in_zone() == [(20.0, "x", "N_in")] and "x" in a
    assert b.in_zone() == [] and "x" not in b
    table.heard(_beacon("x", 2, 0, "N_in_0", 50.0), ["a"])  # older: not taken
    assert a.in_zone() == [(20.0, "x", "N_in")]
    table.heard(_beacon("x", 4, 0, "C_out_0", 5.0), ["a"])  # newer, off the approaches
    assert a.in_zone() == [] and len(a) == 0
    a.expire(TIMEOUT_NS + 1)


def test_rows_and_columns_grow_and_are_reused() -> None:
    table = BeaconTable()
    views = [table.view(f"c{i}", ZONE_M, EDGES, TIMEOUT_NS) for i in range(150)]
    for i in range(200):
        table.heard(_beacon(f"s{i}", 1, 0, "S_in_0", 10.0), [f"c{i % 150}"])
    assert views[149].in_zone() == [(10.0, "s149", "S_in")]
    cols = table.seq.shape[1]
    table.compact(10 * S, TIMEOUT_NS)  # nobody heard any of them for 10 s: all freed
    for i in range(200):
        table.heard(_beacon(f"t{i}", 1, 10 * S, "S_in_0", 10.0), ["c0"])
    assert table.seq.shape[1] == cols  # the freed columns were taken again
    views[0].expire(10 * S)
    assert len(views[0]) == 200
    table.drop("c3")
    again = table.view("c3", ZONE_M, EDGES, TIMEOUT_NS)
    again.expire(10 * S)
    assert len(again) == 0  # a new car in an old row has heard nothing


batch = st.lists(st.tuples(st.sampled_from(SENDERS), st.integers(0, 40),
                           st.lists(st.sampled_from([*CARS, "itc"]), min_size=1, max_size=5,
                                    unique=True)), max_size=30)


@settings(max_examples=200, deadline=None)
@given(batch, batch)
def test_a_steps_beacons_filed_at_once_are_as_filed_one_by_one(first: list[tuple],
                                                              second: list[tuple]) -> None:
    """A host files a step's beacons in one call; a receiver without a row (the ITC) is
    skipped; a car that hears a sender twice in a step keeps the newer."""
    at_once, one_by_one = BeaconTable(), BeaconTable()
    views = {car: (at_once.view(car, ZONE_M, EDGES, TIMEOUT_NS),
                   one_by_one.view(car, ZONE_M, EDGES, TIMEOUT_NS)) for car in CARS}
    for step in (first, second):
        beacons, rows, counts = [], [], []
        for sender, seq, receivers in step:
            b = _sent(sender, seq)
            beacons.append(b)
            rows += [at_once.members.get(r, -1) for r in receivers]
            counts.append(len(receivers))
            cars = [r for r in receivers if r in one_by_one]
            if cars:
                one_by_one.heard(b, cars)
        at_once.file(beacons, rows, counts)
        for a, b in views.values():
            a.expire(5 * S)
            b.expire(5 * S)
            assert sorted(a.in_zone()) == sorted(b.in_zone())
