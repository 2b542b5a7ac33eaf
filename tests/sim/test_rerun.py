"""A run made again into the directory of an earlier one: while it is under way, and if it
is interrupted, the directory never reads as done."""

from __future__ import annotations

from pathlib import Path

import pytest

from logs.reader import RunLog, iter_records
from sim.config import resolve_config
from sim.pipeline import run as run_module
from sim.pipeline.run import Run
from sim.studies.sweep import PlannedRun, finished_summary
from sim.sumo.driver import SumoDriver

pytestmark = pytest.mark.slow


class Interrupted(SumoDriver):
    """A driver whose 100th step is cut short, as Ctrl-C (or a SIGTERM) would."""

    def step(self):  # type: ignore[no-untyped-def]
        if self._k == 99:
            raise KeyboardInterrupt("interrupted in the test")
        return super().step()


def test_an_interrupted_rerun_leaves_a_directory_no_sweep_counts_as_done(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = resolve_config(sets=['profile="smoke"', "drain_s=0"])
    planned = PlannedRun(cfg, {})
    first = Run(cfg, tmp_path).execute()
    assert finished_summary(tmp_path, planned) is not None  # done
    monkeypatch.setattr(run_module, "SumoDriver", Interrupted)
    with pytest.raises(KeyboardInterrupt):
        Run(cfg, tmp_path).execute()
    assert not (first.out_dir / "summary.json").exists()
    assert finished_summary(tmp_path, planned) is None  # a sweep makes it again
    log = RunLog(first.mcap_path)
    truth = [r for topic, r, _ in iter_records(first.mcap_path, log)
             if topic == "/sim/ground_truth"]
    assert len(truth) == 99 and not log.ended  # the new, partial run's log, readable
