"""A host's security (docs/security.md): it signs what its agents send, on their behalf,
with the credential each got at its creation, and screens every copy its agents are
handed, so that an agent only ever gets accepted frames.

Screening a copy checks, in this order: an envelope at all (`unsigned`); its signer's
certificate issued under the run's trust anchors and within what its issuer may grant
(`unknown_certificate`); not on the authority's revocation list as the receiver knows it
at its time (`revoked`); valid at the receiver's time (`expired`); the application id of
the frame's type, and the certificate's permissions (SSP) for it: the station type the
frame claims and the frame's type (`no_permission`); the frame's sender the certificate's
subject (`wrong_sender`); generated within `time_tolerance` of the receiver's clock
(`stale`); the signature (`bad_signature`); not taken by this receiver before (`replay`).
A beacon that claims a role its certificate does not permit, under a certificate that
permits a plain car's beacon, passes every other check and is handed over as a car's,
its claim refused and counted (`role_refused`): the receiver knows the vehicle is there,
and nothing of a role it has no right to.

What it costs: a certificate is checked once per host (cached by its content), a frame's
signature once per host however many of its agents receive it and in whichever tick
(cached by its signature, the content compared), and only for copies that pass the cheap
checks before it, for receivers that run in the tick.
"""

from __future__ import annotations

import base64
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import msgspec
from msgspec import UNSET

from comms.frames import AnyFrame, Beacon, Frame
from comms.security import policy as p
from comms.security.authority import (
    CA_UNTIL_NS,
    Credential,
    HostSecurity,
    certificate_tbs,
    hashed_id8,
    provision,
)
from comms.security.crypto import make_crypto, unb64
from comms.security.envelope import Certificate, Envelope, RejectedCopy, SecurityReport
from comms.wire import Delivery, decode_frame

_encoder = msgspec.json.Encoder()
_PURGE_EVERY_NS = 1_000_000_000
_CACHE_LIMIT = 200_000  # entries of the certificate and frame caches, then they start anew
_HANDED_OVER = (p.ACCEPTED, p.ROLE_REFUSED)  # a refused role claim's beacon, as a car's


def _decoded(damaged: str) -> AnyFrame | None:
    try:
        return decode_frame(base64.b64decode(damaged))
    except (msgspec.DecodeError, ValueError):
        return None


def frame_tbs(frame: Frame, psid: int, signer_digest: str) -> bytes:
    """What a frame's signature covers: its application id, its generation time (the
    frame's send_t_ns), its signer's HashedId8, and the frame's JSON without envelope."""
    body = _encoder.encode(frame if frame.security is UNSET
                           else msgspec.structs.replace(frame, security=UNSET))
    return b"vtl-1609.2|%d|%d|%s|" % (psid, frame.send_t_ns, signer_digest.encode()) + body


@dataclass(frozen=True)
class _Cert:
    """A checked certificate: None or the verdict that rejects it; its validity window
    (within its issuer's); its key, ready to verify with; its HashedId8."""

    cert: Certificate
    verdict: str | None
    valid_from_ns: int = 0
    valid_until_ns: int = -1
    key: object = None
    digest: str = ""
    revoked_from_ns: float = math.inf  # receivers know it revoked from then on


@dataclass
class _Frame:
    """A frame seen by this host: its verdict before the receiver's clock counts, and
    whether its signature holds (None: not checked yet)."""

    frame: Frame
    verdict: str | None
    cert: _Cert | None
    signature_ok: bool | None = None
    role_refused: bool = False  # a beacon whose role claim is refused: taken as a car's


@dataclass(frozen=True)
class _Signer:
    cert: Certificate
    digest: str
    key: object


class SecurityLayer:
    def __init__(self, spec: HostSecurity) -> None:
        self.spec = spec
        self.crypto = make_crypto(spec.mode, unb64(spec.modelled_key) or b"")
        self.tolerance_ns = spec.time_tolerance_ns
        self._signers: dict[str, _Signer] = {a: self._signer(c)
                                             for a, c in spec.credentials.items()}
        self._provisioning: tuple[Credential, object] | None = None
        self._certs: dict[str, _Cert] = {}  # by the issuer's signature
        self._frames: dict[str, _Frame] = {}  # by the frame's signature
        self._seen: dict[str, dict[str, int]] = {}  # receiver -> signature -> generated
        self._clock: dict[str, int] = {}  # receiver -> its clock when it last took a frame
        self._purge_at = 0
        self._verdicts: dict[str, int] = {}
        self._rejected: list[RejectedCopy] = []
        self._signed = 0
        self._verified = 0
        self._trust: dict[str, _Cert] = {}  # the CAs, by HashedId8
        for cert in spec.trust:
            self._trust_ca(cert)
        self._verified = 0  # what a report counts is the run's traffic

    # -- credentials ------------------------------------------------------------
    def _trust_ca(self, cert: Certificate) -> None:
        """A trust anchor: the self-signed root, or a CA the anchors already trusted
        issued."""
        if cert.issuer:
            known = self._check(cert)
        else:
            key = self.crypto.load(cert.key)
            ok = key is not None and self.crypto.verify(key, cert.signature,
                                                        certificate_tbs(cert))
            known = _Cert(cert, None if ok else p.UNKNOWN_CERTIFICATE, cert.valid_from_ns,
                          cert.valid_until_ns, key, hashed_id8(cert))
        if known.verdict is not None:
            raise ValueError(f"the trust anchor {cert.subject} does not verify")
        self._trust[known.digest] = known

    def _signer(self, credential: Credential) -> _Signer:
        secret = unb64(credential.secret)
        if secret is None:
            raise ValueError(f"the credential of {credential.certificate.subject} has no secret")
        key, _ = self.crypto.keypair(secret)
        return _Signer(credential.certificate, hashed_id8(credential.certificate), key)

    def enrol(self, agent_id: str, station_type: str, t_ns: int) -> None:
        """A vehicle that departed: its pseudonym credential, for the permissions of its
        station type (a host without the pseudonym CA's credential gives it none: its
        frames go out unsigned)."""
        ca = self.spec.provisioning
        if ca is None or station_type not in self.spec.roles:
            return
        credential = provision(self.crypto, ca, agent_id, self.spec.roles[station_type],
                               t_ns, self.spec.cert_lifetime_ns)
        self._signers[agent_id] = self._signer(credential)

    def forget(self, agent_id: str) -> None:
        """A vehicle that arrived: its credential and what it took go."""
        self._signers.pop(agent_id, None)
        self._seen.pop(agent_id, None)
        self._clock.pop(agent_id, None)

    def credential_of(self, agent_id: str) -> Certificate | None:
        signer = self._signers.get(agent_id)
        return signer.cert if signer is not None else None

    # -- sending ----------------------------------------------------------------
    def sign(self, agent_id: str, frames: list[Frame]) -> list[Frame]:
        """An agent's frames, each signed with its credential. A frame that carries an
        envelope already (one it took from the air) goes out as it is: an agent signs
        with nothing but its own credential."""
        signer = self._signers.get(agent_id)
        if signer is None or not frames:
            return frames
        out = []
        for frame in frames:
            if frame.security is not UNSET:
                out.append(frame)
                continue
            psid = p.PSID_OF[type(frame).__name__]
            signature = self.crypto.sign(signer.key, frame_tbs(frame, psid, signer.digest))
            out.append(msgspec.structs.replace(frame, security=Envelope(
                psid=psid, signer=signer.cert, signature=signature)))
        self._signed += len(out)
        return out

    # -- receiving --------------------------------------------------------------
    def screen(self, receivers: tuple[str, ...], deliveries: Iterable[Delivery],
               offsets_ns: Mapping[str, int], takers: frozenset[str] | set[str],
               ) -> list[Delivery]:
        """The deliveries whose copies are accepted, for the receivers in `takers` (those
        that run in this tick); each receiver's clock is the arrival time plus its offset.
        `receivers`: the tick's, which a delivery's `to` indexes. A damaged copy that does
        not decode passes as it is (the host's decoder counts it); one that does is
        checked as any other."""
        out = []
        for delivery in deliveries:
            frame = delivery.frame
            if delivery.damaged:  # what the receiver's radio got: checked if it decodes
                frame = _decoded(delivery.damaged)
                if frame is None:  # it does not: the host's decoder counts it
                    out.append(delivery)
                    continue
                delivery = Delivery(arrival_t_ns=delivery.arrival_t_ns, to=delivery.to,
                                    frame=frame)  # type: ignore[arg-type]
            if frame is None:
                continue
            to = [i for i in delivery.to if receivers[i] in takers]
            if not to:
                continue
            if len(self._frames) > _CACHE_LIMIT:
                self._frames.clear()
            verdicts = [self._take(frame, receivers[i],
                                   delivery.arrival_t_ns + offsets_ns.get(receivers[i], 0))
                        for i in to]
            accepted = [i for i, v in zip(to, verdicts, strict=True) if v in _HANDED_OVER]
            if p.ROLE_REFUSED in verdicts:  # handed over as a car's beacon
                demoted = msgspec.structs.replace(frame, station_type=p.PLAIN_ROLE)
                out.append(Delivery(arrival_t_ns=delivery.arrival_t_ns, to=tuple(accepted),
                                    frame=demoted))  # type: ignore[arg-type]
            elif len(accepted) == len(delivery.to):
                out.append(delivery)
            elif accepted:
                out.append(msgspec.structs.replace(delivery, to=tuple(accepted)))
        return out

    def _take(self, frame: Frame, receiver: str, clock_ns: int) -> str:
        verdict = self._verdict(frame, receiver, clock_ns)
        self._verdicts[verdict] = self._verdicts.get(verdict, 0) + 1
        if verdict != p.ACCEPTED:  # a refused role claim too: what it claimed is refused
            self._rejected.append(RejectedCopy(type(frame).__name__, frame.sender_id,
                                               frame.seq, receiver, verdict))
        return verdict

    def _verdict(self, frame: Frame, receiver: str, clock_ns: int) -> str:
        envelope = frame.security
        if envelope is UNSET:
            return p.UNSIGNED
        self._purge(clock_ns)
        known = self._frames.get(envelope.signature)
        if known is None or known.frame != frame:
            known = self._static(frame, envelope)
            self._frames[envelope.signature] = known
        if known.verdict is not None:
            return known.verdict
        cert = known.cert
        assert cert is not None
        if clock_ns >= cert.revoked_from_ns:
            return p.REVOKED
        if not cert.valid_from_ns <= clock_ns <= cert.valid_until_ns:
            return p.EXPIRED
        if abs(clock_ns - frame.send_t_ns) > self.tolerance_ns:
            return p.STALE
        if known.signature_ok is None:
            self._verified += 1
            known.signature_ok = self.crypto.verify(
                cert.key, envelope.signature,
                frame_tbs(frame, envelope.psid, cert.digest))
        if not known.signature_ok:
            return p.BAD_SIGNATURE
        seen = self._seen.setdefault(receiver, {})
        if envelope.signature in seen:
            return p.REPLAY
        seen[envelope.signature] = frame.send_t_ns
        self._clock[receiver] = clock_ns
        return p.ROLE_REFUSED if known.role_refused else p.ACCEPTED

    def _static(self, frame: Frame, envelope: Envelope) -> _Frame:
        """What can be said of a frame before a receiver's clock counts: its certificate
        and its permissions."""
        cert = self._check(envelope.signer)
        if cert.verdict is not None:
            return _Frame(frame, cert.verdict, cert)
        frame_type = type(frame).__name__
        psid = p.PSID_OF[frame_type]
        perms = cert.cert.permissions
        refused = False
        if envelope.psid != psid:
            return _Frame(frame, p.NO_PERMISSION, cert)
        if not p.permits(perms, psid, frame.station_type, frame_type):
            if type(frame) is not Beacon or not p.permits(perms, psid, p.PLAIN_ROLE, frame_type):
                return _Frame(frame, p.NO_PERMISSION, cert)
            refused = True
        if cert.cert.subject != frame.sender_id:
            return _Frame(frame, p.WRONG_SENDER, cert)
        return _Frame(frame, None, cert, role_refused=refused)

    def _check(self, cert: Certificate) -> _Cert:
        """A certificate checked against its issuer (cached: once per host)."""
        known = self._certs.get(cert.signature)
        if known is not None and known.cert == cert:
            return known
        issuer = self._trust.get(cert.issuer)
        if issuer is None or not p.within(cert.permissions, issuer.cert.issue) or (
                cert.issue and not p.within(cert.issue, issuer.cert.issue)):
            known = _Cert(cert, p.UNKNOWN_CERTIFICATE)
        else:
            self._verified += 1
            key = self.crypto.load(cert.key)
            ok = key is not None and self.crypto.verify(issuer.key, cert.signature,
                                                        certificate_tbs(cert))
            known = _Cert(cert, None if ok else p.UNKNOWN_CERTIFICATE,
                          max(cert.valid_from_ns, issuer.valid_from_ns),
                          min(cert.valid_until_ns, issuer.valid_until_ns, CA_UNTIL_NS),
                          key, hashed_id8(cert),
                          min((r.known_from_ns for r in self.spec.revoked if r.covers(cert)),
                              default=math.inf))
        if len(self._certs) > _CACHE_LIMIT:
            self._certs.clear()
        self._certs[cert.signature] = known
        return known

    def _purge(self, now_ns: int) -> None:
        """Forget what can no longer be taken: frames generated more than twice the
        tolerance before a receiver's clock (a copy of them is stale to it: the margin of
        one tolerance is for a clock that is set back)."""
        if now_ns < self._purge_at:
            return
        self._purge_at = now_ns + _PURGE_EVERY_NS
        horizon = now_ns - 2 * self.tolerance_ns
        self._frames = {s: f for s, f in self._frames.items() if f.frame.send_t_ns >= horizon}
        for receiver, seen in self._seen.items():
            mine = self._clock.get(receiver, now_ns) - 2 * self.tolerance_ns
            self._seen[receiver] = {s: t for s, t in seen.items() if t >= mine}

    # -- what it did ----------------------------------------------------------------
    def report(self) -> SecurityReport:
        """What it did since the last report (Done.security), and start anew."""
        out = SecurityReport(verdicts=dict(sorted(self._verdicts.items())),
                             rejected=tuple(self._rejected), signed=self._signed,
                             verified=self._verified)
        self._verdicts, self._rejected, self._signed, self._verified = {}, [], 0, 0
        return out
