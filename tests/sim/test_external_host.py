"""A host started by someone else joins a run over TCP: examples/external_itc.py, written
against docs/wire.md alone, plays the ITC of a `fixed` run, and the results are those
of the run with the built-in ITC."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from sim.config import resolve_config
from sim.pipeline.run import Run, RunResult
from tests.sim.conftest import CliRun, comparable

pytestmark = pytest.mark.slow

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "external_itc.py"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_external_itc_example_gives_the_results_of_the_built_in_one(
        tmp_path: Path, reference: CliRun) -> None:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    cfg = resolve_config(sets=['profile="smoke"', "drain_s=0", "seed=1",
                               f'listen=["{endpoint}"]', 'external_hosts=["itc"]',
                               "external_timeout_s=60"])
    results: list[RunResult | BaseException] = []

    def go() -> None:
        try:
            results.append(Run(cfg, tmp_path).execute())
        except BaseException as exc:  # reported below
            results.append(exc)

    runner = threading.Thread(target=go, daemon=True)
    runner.start()
    host = subprocess.run([sys.executable, str(EXAMPLE), "--connect", endpoint, "--wait", "60"],
                          capture_output=True, text=True, timeout=180)
    runner.join(120)
    assert host.returncode == 0, host.stderr
    assert "served 500 steps" in host.stdout
    (result,) = results
    assert isinstance(result, RunResult), repr(result)
    assert result.summary["config"]["external_hosts"] == ["itc"]
    assert comparable(result.summary) == comparable(reference.summary)
    assert result.summary["radio"]["rejected"] == {}
