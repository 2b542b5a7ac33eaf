"""Each EV's trip from hand-made records: where its time was lost, its halts, its delay
before entering, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import pytest

from logs import records as rec
from logs.ev_trips import EvTrips
from logs.recorder import Recorder
from sim.cli import main
from tests import factories

STEP_NS = 100_000_000

# (lane, distance to the stop line, speed, SUMO's time loss so far) of the EV, step by step
EV_STEPS = [
    ("N_in_1", 250.0, 10.0, 0.1),  # beyond the 200 m zone
    ("N_in_1", 240.0, 0.0, 0.3),  # halted there
    ("N_in_1", 150.0, 5.0, 0.6),  # in the zone
    ("N_in_1", 140.0, 0.0, 0.8),  # halted again
    ("N_in_1", 130.0, 0.0, 0.9),  # the same halt
    (":C_1_1", -1.0, 12.0, 0.95),  # crossed: in the junction
    ("S_out_1", -1.0, 13.0, 1.0),  # after it
]


def _records(with_loss: bool = True, steps: list[tuple[str, float, float, float]] = EV_STEPS,
             ) -> list[tuple[str, msgspec.Struct, int]]:
    out: list[tuple[str, msgspec.Struct, int]] = [("/run/setup", rec.RunSetup(
        run_name="t", controller="vtl-ev", seed=1, step_ns=STEP_NS, segments_s=(10.0,),
        segments_pcu_per_lane_h=(400.0,), zone_radius_m=200.0, inbound_lanes=8,
        pcu_by_type={"car": 1.0, "ev": 1.0}), 0)]
    out.append(("/sim/departed", rec.Departed(vehicles=[
        factories.spawn("c1"), factories.spawn("e1", station="ev")],
        depart_delay_s=[0.0, 12.5] if with_loss else []), STEP_NS))
    for k, (lane, dist, speed, loss) in enumerate(steps, start=1):
        out.append(("/sim/ground_truth", rec.GroundTruth(
            k=k, ids=["c1", "e1"], x_m=[0.0, 3.0], y_m=[9.0, 90.0], speed_mps=[0.0, speed],
            accel_mps2=[0.0, 0.0], heading_deg=[180.0, 180.0], lane_id=["N_in_0", lane],
            lane_pos_m=[1.0, 2.0], dist_to_stop_m=[5.0, dist],
            time_loss_s=[7.0, loss] if with_loss else []), k * STEP_NS))
    return out


def _trips(with_loss: bool = True,
           steps: list[tuple[str, float, float, float]] = EV_STEPS) -> EvTrips:
    trips = EvTrips()
    for topic, record, t in _records(with_loss, steps):
        trips(topic, record, t)
    return trips


def test_an_evs_time_loss_is_split_by_where_it_was_lost() -> None:
    (trip,) = _trips().trips()  # the car is not an EV
    # Recorded after the step it was inserted in (0.1 s), at that step's start.
    assert (trip.vehicle_id, trip.lane_id, trip.departed_s) == ("e1", "N_in_1", 0.0)
    assert trip.depart_delay_s == 12.5  # its own, not the car's
    assert trip.crossed_s == pytest.approx(0.6)  # the first step off the approach
    assert trip.halts == 2 and trip.wait_s == pytest.approx(0.3)
    assert trip.slowest_mps == 0.0
    assert trip.time_loss_s == pytest.approx(1.0)
    split = trip.loss_by_place_s
    assert split["beyond_zone"] == pytest.approx(0.3)
    assert split["zone"] == pytest.approx(0.6)
    assert split["junction"] == pytest.approx(0.05)
    assert split["elsewhere"] == pytest.approx(0.05)
    assert sum(split.values()) == pytest.approx(trip.time_loss_s)


def test_a_crawl_is_no_halt_and_its_slowest_speed_says_how_near_it_came() -> None:
    """Just above the halt speed (0.1 m/s) an EV neither halts nor waits; its slowest
    speed on the approach says it was as good as stopped. The junction's speeds after
    the line do not count."""
    crawl = [(lane, dist, 0.15 if speed == 0.0 else speed, loss)
             for lane, dist, speed, loss in EV_STEPS]
    crawl[-1] = ("S_out_1", -1.0, 0.12, 1.0)  # slower after the junction: not its approach
    (trip,) = _trips(steps=crawl).trips()
    assert trip.halts == 0 and trip.wait_s == 0.0
    assert trip.slowest_mps == pytest.approx(0.15)


def test_a_log_without_time_loss_still_gives_halts_and_waits() -> None:
    (trip,) = _trips(with_loss=False).trips()
    assert trip.time_loss_s is None and trip.halts == 2
    assert trip.depart_delay_s is None  # not recorded: unknown, not 0


def test_vtl_replay_evs_prints_each_ev(tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.mcap"
    recorder = Recorder(path)
    for topic, record, t in _records():
        recorder.write(topic, record, t)
    recorder.finish()
    assert main(["replay", "evs", str(path)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:3] == ["EV", "departed", "s"] and table[1].startswith("e1")
    assert main(["replay", "evs", "--json", str(path)]) == 0
    (trip,) = json.loads(capsys.readouterr().out)
    assert trip["halts"] == 2 and trip["time_loss_by_place_s"]["zone"] == 0.6
    assert trip["slowest_mps"] == 0.0 and table[0].split()[12:14] == ["slowest", "m/s"]
    assert trip["depart_delay_s"] == 12.5 and table[1].split()[2] == "12.50"


def test_a_depart_delay_column_of_the_wrong_length_is_an_error() -> None:
    trips = EvTrips()
    records = _records()
    records[1] = ("/sim/departed", rec.Departed(vehicles=[factories.spawn("e1", station="ev")],
                                                depart_delay_s=[1.0, 2.0]), STEP_NS)
    with pytest.raises(ValueError, match="0.1 s: 2 depart delays for 1 vehicles"):
        for topic, record, t in records:
            trips(topic, record, t)


def test_an_ev_that_never_entered_is_listed_with_its_wait_outside(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.mcap"
    recorder = Recorder(path)
    for topic, record, t in _records():
        recorder.write(topic, record, t)
    recorder.write("/sim/not_entered", rec.NotEntered(
        ids=["c9", "e9"], station_type=["car", "ev"], waited_s=[3.0, 40.5]), 8 * STEP_NS)
    recorder.finish()
    assert main(["replay", "evs", str(path)]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[1:]]
    assert [row[0] for row in rows] == ["e1", "e9"]  # the car is not an EV; last, it
    assert rows[1][1:4] == ["never", "40.50", "-"]
