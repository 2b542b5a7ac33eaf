"""The signatures of a secured run: ECDSA P-256 (`signed`) or a keyed hash (`modelled`).

Both have one shape: a key pair from a secret (deterministic, so that a run's
certificates follow from its seed), `sign`, `load` (a verification key from a
certificate's `key`, None if it is not one) and `verify`. Signed signatures are RFC 6979
deterministic ECDSA over SHA-256, written as 1609.2 writes them: r || s, 64 bytes
(base64 here). The modelled stand-in has the same sizes (a 33-byte "key", a 64-byte
"signature": BLAKE2b of the key and the data, keyed with the run's secret), so that frames
are as large as signed ones, and the same rules apply to them; it costs ~1 us instead of
~50 (signature) and ~140 us (check).
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
from typing import Any, Protocol

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.asymmetric.utils import (
    decode_dss_signature,
    encode_dss_signature,
)

_P256_ORDER = 0xFFFFFFFF00000000FFFFFFFFFFFFFFFFBCE6FAADA7179E84F3B9CAC2FC632551


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def unb64(text: str) -> bytes | None:
    """The bytes of a base64 text, None if it is not base64."""
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        return None


class Crypto(Protocol):
    def keypair(self, secret: bytes) -> tuple[Any, str]:
        """(signing key, verification key as a certificate carries it) of a secret."""
        ...

    def sign(self, signing_key: Any, data: bytes) -> str: ...

    def load(self, key: str) -> Any | None:
        """A certificate's verification key, ready to verify with; None if it is none."""
        ...

    def verify(self, key: Any, signature: str, data: bytes) -> bool: ...


class SignedCrypto:
    """ECDSA P-256 with SHA-256 (IEEE 1609.2's ecdsaNistP256), through `cryptography`."""

    _sign = ec.ECDSA(hashes.SHA256(), deterministic_signing=True)
    _verify = ec.ECDSA(hashes.SHA256())

    def keypair(self, secret: bytes) -> tuple[Any, str]:
        scalar = int.from_bytes(secret, "big") % (_P256_ORDER - 1) + 1
        key = ec.derive_private_key(scalar, ec.SECP256R1())
        point = key.public_key().public_bytes(serialization.Encoding.X962,
                                              serialization.PublicFormat.CompressedPoint)
        return key, b64(point)

    def sign(self, signing_key: Any, data: bytes) -> str:
        r, s = decode_dss_signature(signing_key.sign(data, self._sign))
        return b64(r.to_bytes(32, "big") + s.to_bytes(32, "big"))

    def load(self, key: str) -> Any | None:
        point = unb64(key)
        if point is None or len(point) != 33:
            return None
        try:
            return ec.EllipticCurvePublicKey.from_encoded_point(ec.SECP256R1(), point)
        except (ValueError, TypeError):
            return None

    def verify(self, key: Any, signature: str, data: bytes) -> bool:
        raw = unb64(signature)
        if raw is None or len(raw) != 64:
            return False
        r, s = int.from_bytes(raw[:32], "big"), int.from_bytes(raw[32:], "big")
        if not (0 < r < _P256_ORDER and 0 < s < _P256_ORDER):
            return False
        try:
            key.verify(encode_dss_signature(r, s), data, self._verify)
        except InvalidSignature:
            return False
        return True


class ModelledCrypto:
    """A stand-in with the same interface and sizes: a "signature" is BLAKE2b-512 of the
    signer's 33-byte key and the data, keyed with the run's secret (which every host of
    the run holds and no agent sees). It breaks when a byte of the data, the key or the
    signature changes, as a signature does; it is not unforgeable to a host, which the
    modelled mode trusts."""

    def __init__(self, run_key: bytes) -> None:
        self._run_key = run_key[:64]

    def keypair(self, secret: bytes) -> tuple[Any, str]:
        point = b"\x02" + hashlib.blake2b(secret, digest_size=32, person=b"vtl-pk").digest()
        return point, b64(point)

    def _tag(self, key: bytes, data: bytes) -> bytes:
        return hashlib.blake2b(key + data, key=self._run_key, digest_size=64).digest()

    def sign(self, signing_key: Any, data: bytes) -> str:
        return b64(self._tag(signing_key, data))

    def load(self, key: str) -> Any | None:
        point = unb64(key)
        return point if point is not None and len(point) == 33 else None

    def verify(self, key: Any, signature: str, data: bytes) -> bool:
        raw = unb64(signature)
        return raw is not None and hmac.compare_digest(raw, self._tag(key, data))


def make_crypto(mode: str, run_key: bytes = b"") -> Crypto:
    if mode == "signed":
        return SignedCrypto()
    if mode == "modelled":
        return ModelledCrypto(run_key)
    raise ValueError(f"security mode {mode!r} has no cryptography (modelled or signed)")
