"""Proof of origin for the messages of the step protocol (docs/wire.md "Security").

Every host of a run has a key of its own (32 random bytes), known to it and to the
driver only. Each message of the clock carries, in its Zenoh attachment, the proof

    attachment = NONCE ":" hex(HMAC-SHA256(key, "vtl/7" LF KIND LF RUN_ID LF HOST LF NONCE LF BODY))

where BODY is the message's payload as sent (its JSON bytes), KIND says what it is
(`tick`, `done`, `ready`, `setup`), HOST is the host it is for or from, and NONCE the
driver's exchange number (decimal): every tick the driver sends a host (a step's, an
event round's, the stop) has a larger one, and a Done carries the number of the tick it
answers. So a message cannot be moved to another run, host, kind or exchange, nor
changed, without the key: a Done of host A is no Done of host B, an old Done of a host is
no answer to a later tick (nor to another round of the same step), and a host obeys only
ticks newer than the last it obeyed. A Ready carries nonce 0; a reply to a query for the
run's set-up the nonce the querier chose.

Pure functions and the standard library only: a host written by someone else does the
same with its language's HMAC (examples/external_itc.py).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import re
import secrets
import stat
from pathlib import Path

KEY_BYTES = 32
VERSION = b"vtl/7"  # the protocol whose messages these proofs are for

TICK = "tick"
DONE = "done"
READY = "ready"
SETUP = "setup"

# Why a message was refused (transport `rejected`, summary radio.rejected).
BAD_PROOF = "bad_proof"  # no proof, a malformed one, or one that does not match
REPLAYED = "replayed"  # a valid proof, but for an exchange other than the one under way

_NONCE = re.compile(r"^[A-Za-z0-9]{1,64}$")


def new_key() -> bytes:
    return secrets.token_bytes(KEY_BYTES)


def proof(key: bytes, kind: str, run_id: str, host: str, nonce: str | int,
          body: bytes) -> bytes:
    """The attachment that proves `body` was sent with `key` (see the module's text)."""
    nonce = str(nonce)
    head = b"\n".join((VERSION, kind.encode(), run_id.encode(), host.encode(), nonce.encode(),
                       b""))
    mac = hmac.new(key, head, hashlib.sha256)
    mac.update(body)  # not joined to the head: a step's tick is ~100 KB, copied for nothing
    return f"{nonce}:{mac.hexdigest()}".encode("ascii")


def verify(key: bytes, kind: str, run_id: str, host: str, body: bytes,
           attachment: bytes | None) -> str | None:
    """The nonce of a valid proof of `body`, or None (no proof, or a wrong one)."""
    if not attachment or len(attachment) > 200:
        return None
    try:
        nonce = attachment.split(b":", 1)[0].decode("ascii")
    except UnicodeDecodeError:
        return None
    if not _NONCE.match(nonce):
        return None
    expected = proof(key, kind, run_id, host, nonce, body)
    return nonce if hmac.compare_digest(expected, attachment) else None


def key_hex(key: bytes) -> str:
    return key.hex()


def parse_key(text: str, where: str) -> bytes:
    """A key written as hex (64 digits; whitespace around it ignored)."""
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise ValueError(f"{where}: not a key (expected {2 * KEY_BYTES} hex digits)") from None
    if len(key) != KEY_BYTES:
        raise ValueError(f"{where}: a key has {2 * KEY_BYTES} hex digits, this one "
                         f"{2 * len(key)}")
    return key


def read_key_file(path: Path) -> bytes:
    """The key in a file only its owner may read (as ssh insists of a private key)."""
    try:
        st = path.stat()
    except OSError as exc:
        raise ValueError(f"key file {path}: {exc.strerror}") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ValueError(f"key file {path} may be read by others (mode "
                         f"{stat.S_IMODE(st.st_mode):o}): chmod 600 {path}")
    return parse_key(path.read_text(), f"key file {path}")


def write_key_file(path: Path, key: bytes) -> None:
    """A new file (never an existing one) holding `key` in hex, readable by its owner only."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as out:
        out.write(key_hex(key) + "\n")
