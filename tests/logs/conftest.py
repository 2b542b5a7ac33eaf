"""A real run shared by the replay tests that need one (made once per session)."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim.cli import main

# vtl-ev on the smoke ramp, with a tenth of the vehicles EVs and most reservations lost,
# so that the log has EVs, platoons, dropped copies and fail-safe stops.
# A run whose vehicles miss most of their slots and fail safe: with the windows' late
# budget at 0.5 s (its default until 2026-12-18; at 0.3 this run has no fail-safe stop,
# and 90 % of the reservations must be lost for a few).
VTL_EV_LOSSY = ("--profile", "smoke", "--controller", "vtl-ev", "--seed", "1",
                "--set", "demand.ev_share=0.1",
                "--set", "channel.frames.Reservation.loss=0.7",
                "--set", "itc.window_late_s=0.5")


@pytest.fixture(scope="session")
def lossy_vtl_ev_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The run.mcap of VTL_EV_LOSSY."""
    out = tmp_path_factory.mktemp("replay-run")
    assert main(["run", *VTL_EV_LOSSY, "--out", str(out), "-q"]) == 0
    (run_dir,) = [p for p in out.iterdir() if p.is_dir()]
    return run_dir / "run.mcap"
