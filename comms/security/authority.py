"""The run's simulated certificate authority and the credentials it issues.

Set up at the run's start from the run's seed alone, so that a run's certificates (and,
signatures being deterministic, its frames' bytes) are the same every time: a root CA
(self-signed, the trust anchor), under it a pseudonym CA that issues the vehicles'
pseudonym certificates, and the road-side unit's certificate. A host gets what its
agents need (`HostSecurity`, in its spec): the trust anchors, the credentials of its
road-side units, and, for a vehicle host, the pseudonym CA's credential, with which it
provisions each vehicle when it departs, with the permissions of its station type as the
driver reports it (Spawn.station_type: the simulation's truth, not a claim). A vehicle's
pseudonym secret is derived from the pseudonym CA's and the vehicle's id, so any host
provisions it alike.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable

import msgspec
import numpy as np

from comms.frames import FRAME_TYPES
from comms.security.crypto import Crypto, b64, make_crypto, unb64
from comms.security.envelope import Certificate, Permission
from comms.security.policy import (
    PSID_EMERGENCY,
    PSID_OF,
    Mode,
    SecurityConfig,
    station_permissions,
)
from comms.targets import in_share, selects
from comms.units import s_to_ns

ROOT_CA = "root-ca"
PSEUDONYM_CA = "pseudonym-ca"
CA_UNTIL_NS = 2**62  # a CA's certificate outlives any run
_encoder = msgspec.json.Encoder()


class Credential(msgspec.Struct, frozen=True, kw_only=True):
    """A certificate and the secret its signing key derives from (base64): what a station
    (its host, on its behalf) signs with."""

    certificate: Certificate
    secret: str


class Revocation(msgspec.Struct, frozen=True, kw_only=True):
    """An entry of the authority's certificate revocation list: the EV credentials an
    attack stole, revoked at every receiver from `known_from_ns` (the theft's report plus
    `security.crl_delay_s`). The list names them as SCMS's names a device's pseudonyms
    (by linkage values, not one by one): here, the EV pseudonym certificates issued in
    [t0_ns, t1_ns) to the ids the attack took (`agents` with station type car, a keyed
    `share` of them with `salt`: comms.targets, as agents.attacks chooses them)."""

    agents: tuple[str, ...]
    share: float
    salt: int
    t0_ns: int
    t1_ns: int  # -1: to the end of the run
    known_from_ns: int

    def covers(self, cert: Certificate) -> bool:
        """Whether this certificate is one the entry revokes."""
        if not any(p.psid == PSID_EMERGENCY for p in cert.permissions):
            return False  # what was stolen is an EV's credential
        if cert.valid_from_ns < self.t0_ns or 0 <= self.t1_ns <= cert.valid_from_ns:
            return False
        ids = np.array([cert.subject], dtype=object)
        return bool(selects(self.agents, ids, np.array(["car"], dtype=object))[0]
                    and in_share(ids, self.share, self.salt)[0])


class HostSecurity(msgspec.Struct, frozen=True, kw_only=True):
    """What a host of a secured run holds (HostSpec.security): the trust anchors (root
    and pseudonym CA), its road-side units' credentials by agent id, and for a vehicle
    host the pseudonym CA's credential and what each station type's certificate permits."""

    mode: Mode
    trust: tuple[Certificate, ...]
    time_tolerance_ns: int
    cert_lifetime_ns: int
    credentials: dict[str, Credential] = {}
    provisioning: Credential | None = None
    roles: dict[str, tuple[Permission, ...]] = {}
    modelled_key: str = ""  # modelled mode: the run's secret its stand-in is keyed with
    revoked: tuple[Revocation, ...] = ()  # the authority's revocation list (every host's)


def hashed_id8(cert: Certificate) -> str:
    """1609.2's HashedId8 of a certificate: the last 8 bytes of its SHA-256, in hex."""
    return hashlib.sha256(_encoder.encode(cert)).digest()[-8:].hex()


def certificate_tbs(cert: Certificate) -> bytes:
    """What the issuer signs: the certificate without its signature."""
    return _encoder.encode(msgspec.structs.replace(cert, signature=""))


def derive_secret(parent: bytes, label: str) -> bytes:
    return hashlib.blake2b(label.encode(), key=parent[:64], digest_size=32).digest()


def issue(crypto: Crypto, issuer: Credential | None, subject: str, secret: bytes,
          valid_from_ns: int, valid_until_ns: int, permissions: tuple[Permission, ...],
          may_issue: tuple[Permission, ...] = ()) -> Credential:
    """A credential for `subject` with the key pair of `secret`, signed by `issuer`
    (None: self-signed)."""
    _, key = crypto.keypair(secret)
    cert = Certificate(subject=subject, issuer=hashed_id8(issuer.certificate) if issuer else "",
                       valid_from_ns=valid_from_ns, valid_until_ns=valid_until_ns,
                       permissions=permissions, issue=may_issue, key=key)
    signer_secret = secret if issuer is None else _secret(issuer)
    signature = crypto.sign(crypto.keypair(signer_secret)[0], certificate_tbs(cert))
    return Credential(certificate=msgspec.structs.replace(cert, signature=signature),
                      secret=b64(secret))


def _secret(credential: Credential) -> bytes:
    secret = unb64(credential.secret)
    if secret is None:
        raise ValueError(f"the credential of {credential.certificate.subject} has no secret")
    return secret


class Authority:
    """The run's certificate authority (docs/security.md)."""

    def __init__(self, config: SecurityConfig, seed: int, virtual_light: bool = False) -> None:
        """virtual_light: the cars may be elected to run a virtual light (vtl-pic)."""
        if config.mode == "off":
            raise ValueError("a run with security off has no authority")
        self.config = config
        self.mode: Mode = config.mode
        root_secret = hashlib.blake2b(b"vtl-root-ca|%d" % seed, digest_size=32).digest()
        self._modelled_key = derive_secret(root_secret, "modelled")
        self.crypto = make_crypto(config.mode, self._modelled_key)
        self.lifetime_ns = s_to_ns(config.cert_lifetime_s)
        self.roles = {station: station_permissions(station, virtual_light)
                      for station in ("car", "ev")}
        everything = tuple(Permission(psid, ("car", "ev", "rsu"), tuple(
            sorted(t for t in FRAME_TYPES if PSID_OF[t] == psid)))
            for psid in sorted(set(PSID_OF.values())))
        self.root = issue(self.crypto, None, ROOT_CA, root_secret, 0, CA_UNTIL_NS, (),
                          everything)
        vehicles = _union(self.roles.values())
        self.pseudonym_ca = issue(self.crypto, self.root, PSEUDONYM_CA,
                                  derive_secret(root_secret, PSEUDONYM_CA), 0, CA_UNTIL_NS, (),
                                  vehicles)
        self._root_secret = root_secret

    @property
    def trust(self) -> tuple[Certificate, ...]:
        return (self.root.certificate, self.pseudonym_ca.certificate)

    def road_side_unit(self, agent_id: str) -> Credential:
        """A road-side unit's credential, valid from the run's start."""
        return issue(self.crypto, self.root, agent_id,
                     derive_secret(self._root_secret, f"rsu|{agent_id}"), 0, self.lifetime_ns,
                     station_permissions("rsu"))

    def host(self, road_side_units: tuple[str, ...] = (), vehicles: bool = False,
             revoked: tuple[Revocation, ...] = ()) -> HostSecurity:
        """What a host gets: the credentials of its road-side units; with `vehicles`, the
        pseudonym CA's, to provision the vehicles it hosts; the revocation list."""
        return HostSecurity(
            mode=self.mode, trust=self.trust,
            time_tolerance_ns=s_to_ns(self.config.time_tolerance_s),
            cert_lifetime_ns=self.lifetime_ns,
            credentials={a: self.road_side_unit(a) for a in road_side_units},
            provisioning=self.pseudonym_ca if vehicles else None,
            roles=self.roles if vehicles else {},
            modelled_key=b64(self._modelled_key) if self.mode == "modelled" else "",
            revoked=revoked)


def provision(crypto: Crypto, pseudonym_ca: Credential, vehicle_id: str,
              permissions: tuple[Permission, ...], t_ns: int, lifetime_ns: int) -> Credential:
    """A vehicle's pseudonym credential, issued at its departure (t_ns): its secret is
    derived from the pseudonym CA's and its id, so it is the same in every host."""
    return issue(crypto, pseudonym_ca, vehicle_id,
                 derive_secret(_secret(pseudonym_ca), f"pseudonym|{vehicle_id}"),
                 t_ns, t_ns + lifetime_ns, permissions)


def _union(sets: Iterable[tuple[Permission, ...]]) -> tuple[Permission, ...]:
    """Permissions of several station types merged per application id."""
    by_psid: dict[int, tuple[set[str], set[str]]] = {}
    for perms in sets:
        for p in perms:
            roles, frames = by_psid.setdefault(p.psid, (set(), set()))
            roles.update(p.roles)
            frames.update(p.frames)
    return tuple(Permission(psid, tuple(sorted(r)), tuple(sorted(f)))
                 for psid, (r, f) in sorted(by_psid.items()))
