"""`vtl replay plot`: the files it writes, and the data behind them on a real run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from logs import records as rec
from logs.figures import latency_summary, plot_log
from logs.radio_stats import RadioStats
from logs.reader import LogError, iter_records
from logs.time_space import TimeSpace
from sim.cli import main
from tests.logs import hand_made_run as run

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGURES = ["time_space_N_in.png", "time_space_E_in.png", "time_space_S_in.png",
           "time_space_W_in.png", "pdr_distance.png", "latency.png"]


def test_the_command_writes_a_png_per_approach_and_the_radio_s(
        capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    log = run.write(tmp_path / "run.mcap", light=True)
    assert main(["replay", "plot", str(log)]) == 0  # default: plots/ beside the log
    captured = capsys.readouterr()
    assert captured.err == ""
    assert f"wrote 6 figures to {tmp_path / 'plots'}/" in captured.out
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == sorted(FIGURES)
    for name in FIGURES:
        data = (tmp_path / "plots" / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000


def test_a_log_without_the_map_is_one_line(capsys: pytest.CaptureFixture[str],
                                           tmp_path: Path) -> None:
    log = run.write(tmp_path / "old.mcap", with_map=False)
    assert main(["replay", "plot", str(log), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "format 1" in err and "make the run again" in err
    with pytest.raises(LogError, match="file not found"):
        plot_log(tmp_path / "missing.mcap", tmp_path / "out")
    assert main(["replay", "plot", str(tmp_path / "missing.mcap")]) == 2
    assert not (tmp_path / "plots").exists()  # nothing made for a missing log


def test_latency_summary_is_median_p95_and_max() -> None:
    values = np.arange(1.0, 101.0)
    assert latency_summary(values) == pytest.approx((50.5, 95.05, 100.0))


@pytest.mark.slow
def test_a_real_run_s_figures_rest_on_its_records(lossy_vtl_ev_log: Path,
                                                  tmp_path: Path) -> None:
    plots = plot_log(lossy_vtl_ev_log, tmp_path)
    assert [p.name for p in plots.files] == FIGURES and plots.unplaced_copies == 0
    space, radio = TimeSpace(), RadioStats()
    departed: list[str] = []
    evs: set[str] = set()
    failsafe = 0
    for topic, record, t_ns in iter_records(lossy_vtl_ev_log):
        space(topic, record, t_ns)
        radio(topic, record, t_ns)
        if isinstance(record, rec.Departed):
            departed += [s.vehicle_id for s in record.vehicles]
            evs |= {s.vehicle_id for s in record.vehicles if s.station_type == "ev"}
        elif isinstance(record, rec.AgentLogs):
            failsafe += sum(log.topic == "failsafe" for log in record.logs)
    data = space.data()
    assert sorted(t.vehicle_id for t in data.trajectories) == sorted(departed)
    assert {t.vehicle_id for t in data.trajectories if t.is_ev} == evs and evs
    assert len(data.stops) == failsafe > 0
    # Every vehicle that crossed had a final slot, which it met within its tolerance
    # (the ITC's late tolerance, 0.5 s) or missed by stopping.
    crossing = {t.vehicle_id: next(ts for ts, d in zip(t.t_s, t.dist_m, strict=True) if d < 0)
                for t in data.trajectories if min(t.dist_m) < 0}
    final = {s.vehicle_id: s.t_s for s in data.slots if s.final}
    assert set(crossing) <= set(final)
    on_time = [abs(crossing[v] - final[v]) <= 1.0 for v in crossing]
    assert sum(on_time) / len(on_time) > 0.9
    # vtl-ev runs no phases: SUMO's light, where the log records it, is green throughout.
    assert {b.state for b in data.bands} <= {"G", "g"}
    curves = radio.pdr_by_distance()
    # Reservations are lost 7 times in 10 (channel.frames.Reservation.loss), beacons never
    # within range (300 m).
    reservation = curves["Reservation"]
    assert reservation.delivered.sum() / reservation.total.sum() == pytest.approx(0.3, abs=0.1)
    beacon = curves["Beacon"]
    in_range = beacon.bin_start_m < 300.0
    assert beacon.delivered[in_range].sum() == beacon.total[in_range].sum() > 0
    latency = radio.latency_ms()
    assert all(np.allclose(v, 2.0) for v in latency.values())  # the default 2 ms channel
