"""The rules of a secured run: its configuration, application ids, permissions, verdicts.

docs/security.md says why each is what it is. Nothing here needs cryptography.
"""

from __future__ import annotations

from typing import Literal

import msgspec

from comms.quantities import NonNegative, Positive
from comms.security.envelope import Permission

Mode = Literal["off", "modelled", "signed"]

# Application ids (IEEE 1609.12 PSIDs) a frame type is sent under: a beacon is a BSM
# (32); the EV's request and clear belong to the emergency-vehicle application (133); what
# the intersection says (its light, its reservations, its answer to an EV) to the SPaT/MAP
# application of the intersection (130).
PSID_BSM = 32
PSID_INTERSECTION = 130
PSID_EMERGENCY = 133
PSID_OF: dict[str, int] = {
    "Beacon": PSID_BSM,
    "EvRequest": PSID_EMERGENCY,
    "EvClear": PSID_EMERGENCY,
    "SignalState": PSID_INTERSECTION,
    "Reservation": PSID_INTERSECTION,
    "EvAck": PSID_INTERSECTION,
}

# Verdicts on a copy handed to a host, in the order they are checked (docs/security.md).
ACCEPTED = "accepted"
UNSIGNED = "unsigned"  # no envelope
UNKNOWN_CERTIFICATE = "unknown_certificate"  # not issued by the run's authority
REVOKED = "revoked"  # on the authority's revocation list, as its receiver knows it
EXPIRED = "expired"  # its certificate is not valid at the receiver's time
NO_PERMISSION = "no_permission"  # its certificate does not permit what the frame claims
# A beacon claiming a role its certificate does not permit, from a certificate that
# permits a plain car's beacon: the claim is refused (flagged, as SAE J3287's checks flag
# a BSM claiming a role its SSP does not allow) and the beacon handed over as a car's.
ROLE_REFUSED = "role_refused"
PLAIN_ROLE = "car"  # the role a refused claim falls back to (never a more privileged one)
WRONG_SENDER = "wrong_sender"  # a frame of another sender than its certificate names
STALE = "stale"  # generated too long before (or after) the receiver's time
BAD_SIGNATURE = "bad_signature"
REPLAY = "replay"  # its receiver took this very frame already
VERDICTS: tuple[str, ...] = (ACCEPTED, UNSIGNED, UNKNOWN_CERTIFICATE, REVOKED, EXPIRED,
                             NO_PERMISSION, ROLE_REFUSED, WRONG_SENDER, STALE, BAD_SIGNATURE,
                             REPLAY)
REJECTIONS: tuple[str, ...] = VERDICTS[1:]


class SecurityConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How frames are secured (docs/security.md). `off`: not at all, as before security
    existed (and a run's name is as it was); `signed`: ECDSA P-256 signatures and
    certificates; `modelled`: the same rules and verdicts with a keyed hash in place of
    the signatures, its cost counted (`sign_cost_us`, `verify_cost_us`), not paid."""

    mode: Mode = "off"
    # A frame generated more than this before or after its receiver's time is stale.
    time_tolerance_s: Positive = 2.0
    # How long a certificate is valid from its issue (a week: SCMS pseudonym certificates).
    cert_lifetime_s: Positive = 604_800.0
    # Modelled mode's cost of one signature and one check, us (cryptography's P-256 on one
    # core of this project's machines: ~21 k signatures/s, ~7.3 k checks/s).
    sign_cost_us: NonNegative = 48.0
    verify_cost_us: NonNegative = 137.0
    # How long after a credential is reported stolen (a `stolen_ev` attack's
    # `reported_s`) its revocation reaches every receiver (the authority's CRL), s.
    crl_delay_s: NonNegative = 0.0


def station_permissions(station: str, virtual_light: bool = False) -> tuple[Permission, ...]:
    """What the certificate of a station of this type permits: a car beacons as a car; an
    EV beacons as an EV and requests and clears priority; the road-side unit sends the
    intersection's frames. Under vtl-pic (`virtual_light`) any car may be elected to run
    the light, so every car's certificate permits a light and an EV's ack too."""
    if station == "ev":
        return (Permission(PSID_BSM, ("ev",), ("Beacon",)),
                Permission(PSID_EMERGENCY, ("ev",), ("EvRequest", "EvClear")))
    if station == "rsu":
        return (Permission(PSID_INTERSECTION, ("rsu",), ("SignalState", "Reservation", "EvAck")),)
    leader = (Permission(PSID_INTERSECTION, ("car",), ("SignalState", "EvAck")),)
    return (Permission(PSID_BSM, ("car",), ("Beacon",)), *(leader if virtual_light else ()))


def permits(permissions: tuple[Permission, ...], psid: int, role: str, frame_type: str) -> bool:
    """Whether a certificate with these permissions may send this frame type under psid,
    claiming this station type."""
    return any(p.psid == psid and role in p.roles and frame_type in p.frames
               for p in permissions)


def within(granted: tuple[Permission, ...], allowed: tuple[Permission, ...]) -> bool:
    """Whether every permission granted is one the issuer may issue."""
    return all(any(a.psid == g.psid and set(g.roles) <= set(a.roles)
                   and set(g.frames) <= set(a.frames) for a in allowed) for g in granted)
