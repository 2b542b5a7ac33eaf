"""Frames signed as IEEE 1609.2 signs them: the authority, signing, and every verdict of a
host's screening, in signed and in modelled mode alike (docs/security.md)."""

from __future__ import annotations

import base64

import msgspec
import pytest

from comms.frames import Frame
from comms.security import policy as p
from comms.security.authority import Authority, Revocation, hashed_id8
from comms.security.layer import SecurityLayer
from comms.security.policy import SecurityConfig
from comms.wire import Delivery, damage, encode
from tests import factories as f

MODES = ("signed", "modelled")
MS = f.NS_PER_MS
S = f.NS_PER_S


def _layers(mode: str, seed: int = 1, **cfg: float) -> tuple[SecurityLayer, SecurityLayer]:
    """(the ITC's host's layer, a vehicle host's layer with v1 a car and ev1 an EV)."""
    authority = Authority(SecurityConfig(mode=mode, **cfg), seed)  # type: ignore[arg-type]
    itc = SecurityLayer(authority.host(("itc",)))
    vehicles = SecurityLayer(authority.host(vehicles=True))
    vehicles.enrol("v1", "car", 0)
    vehicles.enrol("ev1", "ev", 0)
    return itc, vehicles


def _signed(layer: SecurityLayer, frame: Frame) -> Frame:
    (out,) = layer.sign(frame.sender_id, [frame])
    return out


def _verdicts(layer: SecurityLayer, frames: list[Frame], at_ns: int, to: tuple[str, ...] = ("itc",),
              ) -> list[str]:
    """Each frame's verdict, delivered one by one at at_ns."""
    out = []
    for frame in frames:
        box = f.by_index([Delivery(arrival_t_ns=at_ns, to=to, frame=frame)])  # type: ignore[arg-type]
        layer.screen(box.receivers, box.items, {}, set(to))
        report = layer.report()
        out.extend(x.verdict for x in report.rejected)
        out.extend([p.ACCEPTED] * report.verdicts.get(p.ACCEPTED, 0))
    return out


def _flip_signature(frame: Frame) -> Frame:
    envelope = frame.security
    assert not isinstance(envelope, msgspec.UnsetType)
    raw = bytearray(base64.b64decode(envelope.signature))
    raw[10] ^= 0x01
    return msgspec.structs.replace(frame, security=msgspec.structs.replace(
        envelope, signature=base64.b64encode(bytes(raw)).decode()))


def _traffic(mode: str) -> list[str]:
    """Every kind of copy, honest and not, through the ITC's host: their verdicts."""
    itc, vehicles = _layers(mode, cert_lifetime_s=60.0)
    t = 10 * S
    beacon = _signed(vehicles, f.beacon("v1", seq=1, t_ns=t))
    request = _signed(vehicles, f.ev_request("ev1", seq=0, t_ns=t))
    foreign = SecurityLayer(Authority(SecurityConfig(mode=mode), 2).host(vehicles=True))  # type: ignore[arg-type]
    foreign.enrol("v1", "car", 0)
    frames = [
        beacon,  # accepted
        f.beacon("v1", seq=2, t_ns=t),  # unsigned
        _signed(foreign, f.beacon("v1", seq=3, t_ns=t)),  # another authority's certificate
        _signed(vehicles, f.beacon("v1", seq=4, t_ns=t, station="ev")),  # a car claims the EV role
        # (refused: handed over as a car's beacon)
        _signed(vehicles, f.ev_request("v1", seq=5, t_ns=t)),  # a car asks for priority
        vehicles.sign("v1", [f.beacon("v9", seq=6, t_ns=t)])[0],  # v1 signs as v9
        _signed(vehicles, f.beacon("v1", seq=7, t_ns=t - 3 * S)),  # generated 3 s ago
        _flip_signature(_signed(vehicles, f.beacon("v1", seq=8, t_ns=t))),
        msgspec.structs.replace(_signed(vehicles, f.beacon("v1", seq=9, t_ns=t)), speed_mps=3.0),
        request,  # accepted
        request,  # replayed
    ]
    at = _verdicts(itc, frames, t + 2 * MS)
    later = _verdicts(itc, [_signed(vehicles, f.beacon("v1", seq=10, t_ns=70 * S))], 70 * S + MS)
    return at + later  # the car's certificate expired at 60 s


@pytest.mark.parametrize("mode", MODES)
def test_every_verdict(mode: str) -> None:
    assert _traffic(mode) == [
        p.ACCEPTED, p.UNSIGNED, p.UNKNOWN_CERTIFICATE, p.ROLE_REFUSED, p.NO_PERMISSION,
        p.WRONG_SENDER, p.STALE, p.BAD_SIGNATURE, p.BAD_SIGNATURE, p.ACCEPTED, p.REPLAY,
        p.EXPIRED]


def test_modelled_gives_the_verdicts_signed_gives() -> None:
    assert _traffic("modelled") == _traffic("signed")


def test_a_flipped_signature_byte_is_a_bad_signature() -> None:
    itc, vehicles = _layers("signed")
    frame = _signed(vehicles, f.ev_request("ev1", t_ns=S))
    assert _verdicts(itc, [_flip_signature(frame)], S + MS) == [p.BAD_SIGNATURE]
    assert _verdicts(itc, [frame], S + MS) == [p.ACCEPTED]  # the true one still passes


def test_a_replayed_request_is_rejected_soon_after_and_long_after() -> None:
    itc, vehicles = _layers("signed")
    request = _signed(vehicles, f.ev_request("ev1", t_ns=S))
    assert _verdicts(itc, [request], S + 2 * MS) == [p.ACCEPTED]
    assert _verdicts(itc, [request], 2 * S) == [p.REPLAY]
    assert _verdicts(itc, [request], 10 * S) == [p.STALE]
    # Another receiver of the same host takes it once, too.
    assert _verdicts(itc, [request], S + 3 * MS, to=("rsu2",)) == [p.ACCEPTED]


def test_the_authority_follows_from_the_seed() -> None:
    a, b = Authority(SecurityConfig(mode="signed"), 7), Authority(SecurityConfig(mode="signed"), 7)
    assert a.trust == b.trust and a.road_side_unit("itc") == b.road_side_unit("itc")
    assert Authority(SecurityConfig(mode="signed"), 8).trust != a.trust
    # Signatures are deterministic (RFC 6979): a run's frames are the same bytes every time.
    one, two = (_layers("signed")[1] for _ in range(2))
    frame = f.beacon("v1", seq=3, t_ns=S)
    assert encode(_signed(one, frame)) == encode(_signed(two, frame))


def test_certificates_permit_only_their_stations_roles() -> None:
    authority = Authority(SecurityConfig(mode="signed"), 1)
    rsu = authority.road_side_unit("itc").certificate.permissions
    car, ev = authority.roles["car"], authority.roles["ev"]
    for frame_type in ("Reservation", "SignalState", "EvAck"):
        assert p.permits(rsu, p.PSID_OF[frame_type], "rsu", frame_type)
        assert not p.permits(car, p.PSID_OF[frame_type], "car", frame_type)
    for frame_type in ("EvRequest", "EvClear"):
        assert p.permits(ev, p.PSID_OF[frame_type], "ev", frame_type)
        assert not p.permits(car, p.PSID_OF[frame_type], "car", frame_type)
    assert not p.permits(car, p.PSID_BSM, "ev", "Beacon")
    # Under vtl-pic an elected car runs the light and acks EVs: every car may.
    pic = Authority(SecurityConfig(mode="signed"), 1, virtual_light=True).roles["car"]
    assert p.permits(pic, p.PSID_INTERSECTION, "car", "SignalState")
    assert p.permits(pic, p.PSID_INTERSECTION, "car", "EvAck")
    assert not p.permits(pic, p.PSID_INTERSECTION, "car", "Reservation")


def test_a_frame_is_checked_once_per_host_for_all_its_receivers() -> None:
    rsu, vehicles = _layers("signed")
    reservation = rsu.sign("itc", [f.reservation(dest=("a", "b", "c"), t_ns=S)])[0]
    box = f.by_index([Delivery(arrival_t_ns=S + MS, to=("a", "b"), frame=reservation),  # type: ignore[arg-type]
                      Delivery(arrival_t_ns=S + 2 * MS, to=("c",), frame=reservation)])  # type: ignore[arg-type]
    vehicles.screen(box.receivers, box.items, {}, {"a", "b", "c"})
    report = vehicles.report()
    assert report.verdicts == {p.ACCEPTED: 3}
    assert report.verified == 2  # the road-side unit's certificate, then the frame: once


def test_an_unsecured_frame_is_as_it_always_was() -> None:
    frame = f.beacon("v1", seq=3, t_ns=S)
    assert b"security" not in encode(frame)
    _, vehicles = _layers("signed")
    signed = _signed(vehicles, frame)
    envelope = signed.security
    assert not isinstance(envelope, msgspec.UnsetType)
    assert envelope.psid == p.PSID_BSM and envelope.signer.subject == "v1"
    assert envelope.signer.issuer == hashed_id8(
        Authority(SecurityConfig(mode="signed"), 1).pseudonym_ca.certificate)
    assert msgspec.structs.replace(signed, security=msgspec.UNSET) == frame


@pytest.mark.parametrize("mode", MODES)
def test_a_damaged_copy_that_still_decodes_is_screened(mode: str) -> None:
    """A copy's damaged bytes that happen to decode (a mutated tick's; the `corrupt`
    fault's never do) are what the receiver got: screened like any copy, not passed
    round the screen to the host's decoder. One that does not decode is the host's."""
    rsu, vehicles = _layers(mode)
    unsigned = f.beacon("v1", seq=1, t_ns=S)
    signed = _signed(vehicles, f.beacon("v1", seq=2, t_ns=S))
    copies = [Delivery(arrival_t_ns=S + MS, to=(0,),
                       damaged=base64.b64encode(encode(x)).decode()) for x in (unsigned, signed)]
    broken = Delivery(arrival_t_ns=S + MS, to=(0,), damaged=damage(encode(signed)))
    out = rsu.screen(("itc",), [*copies, broken], {}, {"itc"})
    assert [d.frame for d in out[:1]] == [signed] and out[1:] == [broken]
    report = rsu.report()
    assert report.verdicts == {p.ACCEPTED: 1, p.UNSIGNED: 1}


@pytest.mark.parametrize("mode", MODES)
def test_a_role_its_certificate_does_not_permit_is_refused_the_vehicle_kept(mode: str) -> None:
    """A car's beacon claiming the EV role reaches its receivers as a car's beacon, its
    claim counted as refused (SAE J3287's checks flag it, the role is not granted); its
    request for priority is refused outright; an EV's certificate is never read as a
    car's the other way round, and a refused claim is screened like any frame after."""
    itc, vehicles = _layers(mode)
    claim = _signed(vehicles, f.beacon("v1", seq=4, t_ns=S, station="ev"))
    box = f.by_index([Delivery(arrival_t_ns=S + MS, to=("a", "itc"), frame=claim)])  # type: ignore[arg-type]
    (out,) = itc.screen(box.receivers, box.items, {}, {"a", "itc"})
    assert out.to == (0, 1) and out.frame is not None
    assert out.frame.station_type == "car"
    assert msgspec.structs.replace(out.frame, station_type="ev") == claim  # nothing else
    report = itc.report()
    assert report.verdicts == {p.ROLE_REFUSED: 2}
    assert {(r.sender, r.seq, r.verdict) for r in report.rejected} == {("v1", 4, p.ROLE_REFUSED)}
    assert _verdicts(itc, [claim], S + 2 * MS) == [p.REPLAY]
    assert _verdicts(itc, [_flip_signature(claim)], S + 2 * MS) == [p.BAD_SIGNATURE]
    assert _verdicts(itc, [_signed(vehicles, f.ev_request("v1", seq=5, t_ns=S))],
                     S + MS) == [p.NO_PERMISSION]
    # An EV's certificate permits no car's beacon: not demoted (nor ever promoted).
    assert _verdicts(itc, [_signed(vehicles, f.beacon("ev1", seq=6, t_ns=S))],
                     S + MS) == [p.NO_PERMISSION]


def _revoking(mode: str, entry: Revocation) -> tuple[SecurityLayer, SecurityLayer]:
    authority = Authority(SecurityConfig(mode=mode), 1)  # type: ignore[arg-type]
    itc = SecurityLayer(authority.host(("itc",), revoked=(entry,)))
    vehicles = SecurityLayer(authority.host(vehicles=True, revoked=(entry,)))
    vehicles.enrol("v1", "ev", 2 * S)  # a car holding an EV's credential (stolen)
    vehicles.enrol("v2", "car", 2 * S)
    vehicles.enrol("ev1", "ev", 0)
    return itc, vehicles


@pytest.mark.parametrize("mode", MODES)
def test_a_revoked_credential_is_refused_from_when_its_receivers_know(mode: str) -> None:
    """The authority's list revokes the EV credentials a stolen_ev attack took (here v1's,
    issued in its window) from known_from_ns on: before that they pass."""
    entry = Revocation(agents=("v1",), share=1.0, salt=0, t0_ns=S, t1_ns=-1,
                       known_from_ns=5 * S)
    itc, vehicles = _revoking(mode, entry)
    assert _verdicts(itc, [_signed(vehicles, f.ev_request("v1", seq=1, t_ns=4 * S))],
                     4 * S + MS) == [p.ACCEPTED]
    stolen = [_signed(vehicles, f.beacon("v1", seq=2, t_ns=5 * S, station="ev")),
              _signed(vehicles, f.ev_request("v1", seq=3, t_ns=5 * S))]
    assert _verdicts(itc, stolen, 5 * S + MS) == [p.REVOKED, p.REVOKED]
    # Not revoked: a car's credential, and an EV's issued before the attack's window.
    assert _verdicts(itc, [_signed(vehicles, f.ev_request("ev1", seq=1, t_ns=5 * S)),
                           _signed(vehicles, f.beacon("v2", seq=1, t_ns=5 * S))],
                     5 * S + MS) == [p.ACCEPTED, p.ACCEPTED]
    assert not Revocation(agents=("v1",), share=1.0, salt=0, t0_ns=0, t1_ns=S,
                          known_from_ns=0).covers(vehicles.credential_of("v1"))  # type: ignore[arg-type]


def test_the_revocation_list_names_the_stolen_credentials_as_the_attack_chose_them() -> None:
    """agents.attacks.revocations: the credentials of the reported stolen_ev attacks, from
    the report plus security.crl_delay_s; the same ids as the attack takes."""
    from agents import attacks as at
    from comms.security.authority import provision

    attacks: tuple[at.AnyAttack, ...] = (
        at.StolenEv(share=0.5, reported_s=30.0, t0_s=10.0), at.StolenEv(share=0.5),
        at.FakeEv())
    (entry,) = at.revocations(attacks, 99, crl_delay_s=2.5)
    assert entry.known_from_ns == 32_500 * MS and entry.t0_ns == 10 * S and entry.t1_ns == -1
    authority = Authority(SecurityConfig(mode="modelled"), 1)
    ids = [f"v{i:04d}" for i in range(200)]
    covered = {v for v in ids if entry.covers(provision(
        authority.crypto, authority.pseudonym_ca, v, authority.roles["ev"], 10 * S,
        authority.lifetime_ns).certificate)}
    taken = {v for v in ids if 0 in at.attacks_of(attacks, 99, v, "car")}
    assert covered == taken and 60 < len(taken) < 140
