"""A host started by someone else joins a run: examples/external_itc.py, written against
docs/wire.md alone, plays the ITC of a `fixed` run with the key the run gave it, over
TCP and over mutual TLS with Zenoh's access control, and the results are those of the run
with the built-in ITC; with another key it is refused."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from comms import bus_auth, wire
from comms.keys import RunKeys
from comms.zenoh_transport import open_session
from sim.config import resolve_config
from sim.pipeline.run import READY_TIMEOUT_S, Run, RunAborted, RunResult
from tests.comms.tls_certs import make_certs
from tests.sim.conftest import CliRun, comparable

pytestmark = pytest.mark.slow

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "external_itc.py"
REFUSAL_TIMEOUT_S = 10.0  # how long the run of the refused host waits for it


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class RunThread:
    """Run.execute() in a thread; its result or its error."""

    def __init__(self, sets: list[str], out_root: Path) -> None:
        cfg = resolve_config(sets=['profile="smoke"', "drain_s=0", "seed=1", *sets])
        self.run = Run(cfg, out_root, notify=lambda message: None)
        self.outcome: list[RunResult | BaseException] = []
        self._thread = threading.Thread(target=self._go, daemon=True)
        self._thread.start()

    def _go(self) -> None:
        try:
            self.outcome.append(self.run.execute())
        except BaseException as exc:  # reported by the test
            self.outcome.append(exc)

    def join(self, timeout_s: float) -> RunResult | BaseException:
        self._thread.join(timeout_s)
        assert not self._thread.is_alive(), f"the run did not end within {timeout_s} s"
        (outcome,) = self.outcome
        return outcome


def _example(*args: str, timeout_s: float = 180) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(EXAMPLE), *args], capture_output=True,
                          text=True, timeout=timeout_s)


def _key_file(path: Path) -> Path:
    bus_auth.write_key_file(path, bus_auth.new_key())
    return path


def _same_as_the_built_in(result: RunResult | BaseException, reference: CliRun) -> None:
    assert isinstance(result, RunResult), repr(result)
    assert result.summary["config"]["external_hosts"] == ["itc"]
    assert comparable(result.summary) == comparable(reference.summary)
    assert result.summary["radio"]["rejected"] == {}


def test_the_external_itc_example_gives_the_results_of_the_built_in_one(
        tmp_path: Path, reference: CliRun) -> None:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    key = _key_file(tmp_path / "itc.key")
    run = RunThread([f'listen=["{endpoint}"]', 'external_hosts=["itc"]',
                     "external_timeout_s=60", f'bus.key_file="{key}"'], tmp_path)
    host = _example("--connect", endpoint, "--wait", "60", "--key-file", str(key))
    result = run.join(120)
    assert host.returncode == 0, host.stderr
    assert "served 500 steps" in host.stdout
    _same_as_the_built_in(result, reference)


def test_without_a_key_file_the_run_makes_one_for_itself_and_removes_it(
        tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    run = RunThread([f'listen=["{endpoint}"]', 'external_hosts=["itc"]',
                     "external_timeout_s=60"], tmp_path)
    key = run.run.out_dir / "external-hosts.key"
    deadline = time.monotonic() + 60
    while not key.exists():
        assert time.monotonic() < deadline, "the run wrote no key"
        time.sleep(0.05)
    assert key.stat().st_mode & 0o077 == 0
    host = _example("--connect", endpoint, "--wait", "60", "--key-file", str(key))
    result = run.join(120)
    assert host.returncode == 0, host.stderr
    assert isinstance(result, RunResult), repr(result)
    assert not key.exists()  # it was for this run only


def test_an_external_host_with_another_key_is_refused(tmp_path: Path) -> None:
    """The example does not take the run's set-up for the run's (its proof is made with
    the run's key), and a Ready made with another key does not let the run start: it
    waits for its host for external_timeout_s, not longer, and gives up, saying what it
    refused."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    key = _key_file(tmp_path / "itc.key")
    wrong = _key_file(tmp_path / "wrong.key")
    run = RunThread([f'listen=["{endpoint}"]', 'external_hosts=["itc"]',
                     f"external_timeout_s={REFUSAL_TIMEOUT_S:g}", f'bus.key_file="{key}"'],
                    tmp_path)
    # The example, meanwhile: it asks for the set-up while the run waits.
    host = subprocess.Popen([sys.executable, str(EXAMPLE), "--connect", endpoint,
                             "--wait", "4", "--key-file", str(wrong)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # A host that ignores the proof of the set-up and announces itself with its key.
    session = open_session(connect=(endpoint,))
    started = time.monotonic()
    try:
        keys = RunKeys(run.run.run_id)
        ready = wire.encode(wire.Ready(host="itc"))
        proof = bus_auth.proof(bus_auth.read_key_file(wrong), bus_auth.READY, keys.run_id,
                               "itc", 0, ready)
        pub = session.declare_publisher(keys.ready("itc"))
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            pub.put(ready, attachment=proof)
            time.sleep(0.1)
        _, stderr = host.communicate(timeout=180)
        outcome = run.join(60)
    finally:
        session.close()
        if host.poll() is None:
            host.kill()
    waited_s = time.monotonic() - started
    assert host.returncode != 0
    assert "with a valid proof for host itc" in stderr, stderr
    assert isinstance(outcome, RunAborted), repr(outcome)
    assert (f"itc did not answer the start-up handshake within {REFUSAL_TIMEOUT_S:g} s"
            in str(outcome)), str(outcome)
    assert "refused on their keys: itc:" in str(outcome) and "bad_proof" in str(outcome)
    # Its time, not the built-in hosts' (READY_TIMEOUT_S, 60 s): it once waited that long.
    assert waited_s < READY_TIMEOUT_S - 20, waited_s


def test_over_mutual_tls_with_access_control(tmp_path: Path, reference: CliRun) -> None:
    """tls/ with the run's certificate and the host's (CN itc) from a throwaway CA, Zenoh's
    access control on: the same results as the built-in ITC's."""
    certs = make_certs(tmp_path / "tls", ["itc"])
    endpoint = f"tls/localhost:{_free_port()}"
    key = _key_file(tmp_path / "itc.key")
    run = RunThread([f'listen=["{endpoint}"]', 'external_hosts=["itc"]',
                     "external_timeout_s=60", f'bus.key_file="{key}"',
                     f'bus.tls_ca="{certs.ca}"', f'bus.tls_cert="{certs.cert("run")}"',
                     f'bus.tls_key="{certs.key("run")}"', "bus.acl=true"], tmp_path)
    host = _example("--connect", endpoint, "--wait", "60", "--key-file", str(key),
                    "--tls-ca", str(certs.ca), "--tls-cert", str(certs.cert("itc")),
                    "--tls-key", str(certs.key("itc")))
    result = run.join(120)
    assert host.returncode == 0, host.stderr
    assert "served 500 steps" in host.stdout
    _same_as_the_built_in(result, reference)
