"""What travels of security: a frame's envelope, certificates, a host's verdicts.

After IEEE 1609.2's signed data: a frame's `security` envelope carries the application
id it is sent under (`psid`), the signer's certificate in full (1609.2's signer
`certificate`, not its digest, so that every receiver can check every frame it hears, a
newcomer too) and the signature over the frame's content (docs/security.md). An off
run's frames carry no envelope: their field is unset and not encoded, so their bytes are
those of a run before security existed.
"""

from __future__ import annotations

import msgspec


class Permission(msgspec.Struct, frozen=True, array_like=True):
    """One application the certificate's holder may send under (1609.2's PsidSsp): the
    application id, and its service-specific permissions (SSP): the station types a frame
    may claim (its `station_type`) and the frame types it may send."""

    psid: int
    roles: tuple[str, ...]
    frames: tuple[str, ...]


class Certificate(msgspec.Struct, frozen=True, kw_only=True):
    """A certificate issued by the run's authority (comms.security.authority).

    `subject` is the station id its frames carry (a vehicle's pseudonym for its trip, the
    road-side unit's id); `issuer` the HashedId8 of the issuing certificate ("" for the
    self-signed root); `key` the verification key (a compressed P-256 point, base64; in
    modelled mode a stand-in); `issue` what a certificate authority may grant (empty for
    a station's); `signature` the issuer's over everything else."""

    subject: str
    issuer: str
    valid_from_ns: int
    valid_until_ns: int
    permissions: tuple[Permission, ...] = ()
    issue: tuple[Permission, ...] = ()
    key: str
    signature: str = ""


class Envelope(msgspec.Struct, frozen=True, kw_only=True):
    """A frame's security envelope: the application id it is sent under, the signer's
    certificate and the signature (r || s, base64) over (psid, generation time = the
    frame's send_t_ns, the signer's HashedId8, the frame's encoding without envelope)."""

    psid: int
    signer: Certificate
    signature: str


class RejectedCopy(msgspec.Struct, frozen=True, array_like=True):
    """A copy its receiver's host did not hand over, and why."""

    frame_type: str
    sender: str
    seq: int
    receiver: str
    verdict: str


class SecurityReport(msgspec.Struct, frozen=True, kw_only=True):
    """What a host's security did in one tick (Done.security): the copies it screened by
    verdict (`accepted` too), each rejected copy, the frames it signed and the signature
    checks it made (of frames and certificates)."""

    verdicts: dict[str, int] = {}
    rejected: tuple[RejectedCopy, ...] = ()
    signed: int = 0
    verified: int = 0


def merge_reports(reports: list[SecurityReport]) -> SecurityReport:
    """Several hosts' (or rounds') reports as one."""
    verdicts: dict[str, int] = {}
    rejected: list[RejectedCopy] = []
    for report in reports:
        for verdict, n in report.verdicts.items():
            verdicts[verdict] = verdicts.get(verdict, 0) + n
        rejected.extend(report.rejected)
    return SecurityReport(verdicts=dict(sorted(verdicts.items())), rejected=tuple(rejected),
                          signed=sum(r.signed for r in reports),
                          verified=sum(r.verified for r in reports))
