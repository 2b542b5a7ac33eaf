"""Proofs of origin (comms.bus_auth): what they bind, and the key files."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from comms import bus_auth
from comms.bus_auth import DONE, TICK

KEY = bytes(range(32))
BODY = b'{"host":"itc","k":3}'


def test_a_proof_verifies_and_gives_its_nonce() -> None:
    proof = bus_auth.proof(KEY, DONE, "run-1", "itc", 7, BODY)
    assert proof.startswith(b"7:") and len(proof) == 2 + 64
    assert bus_auth.verify(KEY, DONE, "run-1", "itc", BODY, proof) == "7"


@pytest.mark.parametrize(("key", "kind", "run", "host", "body"), [
    (bytes(32), DONE, "run-1", "itc", BODY),  # another key
    (KEY, TICK, "run-1", "itc", BODY),  # another kind: a Done is no tick
    (KEY, DONE, "run-2", "itc", BODY),  # another run
    (KEY, DONE, "run-1", "vehicles", BODY),  # another host
    (KEY, DONE, "run-1", "itc", BODY.replace(b"3", b"4")),  # another body
])
def test_a_proof_binds_key_kind_run_host_and_body(key: bytes, kind: str, run: str, host: str,
                                                   body: bytes) -> None:
    proof = bus_auth.proof(KEY, DONE, "run-1", "itc", 7, BODY)
    assert bus_auth.verify(key, kind, run, host, body, proof) is None


@pytest.mark.parametrize("attachment", [
    None, b"", b"7", b"7:", b"8:" + bus_auth.proof(KEY, DONE, "run-1", "itc", 7, BODY)[2:],
    b"\xff:00", b"7:" + b"0" * 64, b"a b:" + b"0" * 64, b"7:" + b"0" * 500,
])
def test_no_proof_a_made_up_one_or_another_nonce_does_not_verify(
        attachment: bytes | None) -> None:
    assert bus_auth.verify(KEY, DONE, "run-1", "itc", BODY, attachment) is None


def test_key_files_are_made_private_and_refused_when_others_may_read_them(
        tmp_path: Path) -> None:
    path = tmp_path / "bus.key"
    key = bus_auth.new_key()
    bus_auth.write_key_file(path, key)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert bus_auth.read_key_file(path) == key
    with pytest.raises(FileExistsError):
        bus_auth.write_key_file(path, key)  # never over an existing file
    os.chmod(path, 0o644)
    with pytest.raises(ValueError, match="may be read by others .*chmod 600"):
        bus_auth.read_key_file(path)
    os.chmod(path, 0o600)
    path.write_text("not hex\n")
    with pytest.raises(ValueError, match="64 hex digits"):
        bus_auth.read_key_file(path)
    path.write_text("abcd\n")
    with pytest.raises(ValueError, match="64 hex digits, this one 4"):
        bus_auth.read_key_file(path)
