"""Re-driving an agent from a run's log: every controller's ITC and its vehicles give what
they gave in the run, to the field; a changed parameter diverges where it should."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from logs import records as rec
from logs.reader import LogError, RunLog, iter_records
from sim.cli import main
from sim.pipeline.redrive import RedriveError, redrive
from tests.sim.conftest import CliRun

pytestmark = pytest.mark.slow

CONTROLLERS = ("fixed", "actuated", "etlsa", "vtl-ev", "vtl-pic")

# Burst loss, damaged reservations and a road-side unit that is out for 10 s and comes
# back with its state lost: the inbox order, the restart and the event rounds all count.
FAULTS = """
[[faults]]
kind = "gilbert_elliott"
mean_loss = 0.2
mean_burst_s = 1.0
[[faults]]
kind = "corrupt"
probability = 0.05
frame_types = ["Reservation"]
[[faults]]
kind = "duplicate"
probability = 0.05
[[faults]]
kind = "rsu_outage"
t0_s = 20
t1_s = 30
restart = true
"""


def vehicles(mcap: Path) -> tuple[str, str | None]:
    """A car that came in the middle of the run, and the first EV (if any)."""
    spawns = [s for _, r, _ in iter_records(mcap, RunLog(mcap), only=("/sim/departed",))
              if isinstance(r, rec.Departed) for s in r.vehicles]
    cars = [s.vehicle_id for s in spawns if s.station_type == "car"]
    evs = [s.vehicle_id for s in spawns if s.station_type == "ev"]
    return cars[len(cars) // 2], (evs[0] if evs else None)


@pytest.fixture(scope="module")
def faulty(smoke_run: Callable[..., CliRun], tmp_path_factory: pytest.TempPathFactory) -> CliRun:
    profile = tmp_path_factory.mktemp("profile") / "faults.toml"
    profile.write_text(FAULTS)
    return smoke_run("--controller", "vtl-ev", "--set", "demand.ev_share=0.1",
                     "--set", f'fault_profile="{profile}"')


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_every_controllers_agents_redrive_identically(
        controller: str, shared_run: Callable[..., CliRun]) -> None:
    mcap = shared_run("--controller", controller).mcap
    car, _ = vehicles(mcap)
    for agent in ("itc", car):
        result = redrive(mcap, agent)
        assert result.steps > 0 and result.outputs > 0, agent
        assert result.identical, (agent, result.to_dict())


def test_a_run_with_faults_and_a_restart_redrives_identically(faulty: CliRun) -> None:
    assert faulty.summary["config"]["faults"]  # the profile was read
    car, ev = vehicles(faulty.mcap)
    assert ev is not None
    for agent in ("itc", car, ev):
        result = redrive(faulty.mcap, agent)
        assert result.outputs > 0, agent
        assert result.identical, (agent, result.to_dict())


def test_a_changed_green_time_diverges_at_the_first_announcement(
        shared_run: Callable[..., CliRun]) -> None:
    mcap = shared_run("--controller", "fixed").mcap
    result = redrive(mcap, "itc", sets=["itc.fixed.green_s=40"])
    assert not result.identical
    first = result.first
    assert first is not None
    assert (first.what, first.field) == ("frame", "next_change_t_ns")
    assert first.new - first.recorded == 10 * 10**9  # 40 s of green in place of 30 s
    # with the announced times left out, nothing diverges before the light changed in the run
    later = redrive(mcap, "itc", sets=["itc.fixed.green_s=40"],
                    ignore_fields=["next_change_t_ns", "ends_t_ns"])
    assert later.first is not None and later.first.t_s >= 30.0


def test_the_command_says_identical_or_where_it_diverged(
        shared_run: Callable[..., CliRun], capsys: pytest.CaptureFixture[str]) -> None:
    mcap = str(shared_run("--controller", "fixed").mcap)
    assert main(["replay", "redrive", mcap]) == 0
    assert "identical" in capsys.readouterr().out
    assert main(["replay", "redrive", mcap, "--set", "itc.fixed.green_s=40"]) == 1
    assert "next_change_t_ns" in capsys.readouterr().out
    assert main(["replay", "redrive", mcap, "--agent", "v9999"]) == 2
    assert "no agent 'v9999'" in capsys.readouterr().err


def test_a_file_that_is_not_a_run_log_is_refused(tmp_path: Path) -> None:
    bogus = tmp_path / "x.mcap"
    bogus.write_bytes(b"not an mcap")
    with pytest.raises((RedriveError, LogError)):
        redrive(bogus)
    assert main(["replay", "redrive", str(bogus)]) == 2
