"""Attackers in a run (docs/attacks.md): one smoke run of vtl-ev with an attacker of each
kind, each on a vehicle of its own; the log shows each one's beacons lie as configured
against the ground truth, who attacked when, and ghosts that are heard, not refused."""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Callable
from pathlib import Path

import pytest

from comms.frames import Beacon, EvRequest, Reservation
from logs.packing import PACKED
from logs.reader import iter_records
from sim.pipeline.redrive import redrive
from tests.sim.conftest import CliRun

pytestmark = pytest.mark.slow

NS = 1_000_000_000
ATTACKS = """
[[attacks]]
kind = "const_pos"
agents = ["v0001"]
x_m = 12.0
y_m = -34.0
[[attacks]]
kind = "const_pos_offset"
agents = ["v0002"]
[[attacks]]
kind = "random_pos"
agents = ["v0003"]
[[attacks]]
kind = "random_pos_offset"
agents = ["v0004"]
[[attacks]]
kind = "const_speed"
agents = ["v0005"]
speed_mps = 40.0
[[attacks]]
kind = "eventual_stop"
agents = ["v0006"]
t0_s = 5.0
[[attacks]]
kind = "data_replay"
agents = ["v0007"]
[[attacks]]
kind = "delayed_messages"
agents = ["v0008"]
[[attacks]]
kind = "dos"
agents = ["v0009"]
[[attacks]]
kind = "grid_sybil"
agents = ["v0010"]
[[attacks]]
kind = "fake_ev"
agents = ["v0011"]
[[attacks]]
kind = "rogue_rsu"
agents = ["v0012"]
t0_s = 10.0
t1_s = 20.0
"""


class Log:
    """What the tests read of a run's log: beacons by sender (with the step's time), the
    ground truth by time and vehicle, the attack logs, departures and deliveries."""

    def __init__(self, mcap: Path) -> None:
        self.beacons: dict[str, list[tuple[int, Beacon]]] = defaultdict(list)
        self.frames: dict[str, list[object]] = defaultdict(list)
        self.truth: dict[int, dict[str, tuple[float, float, float]]] = {}
        self.attacks: list[tuple[str, dict]] = []
        self.departed: dict[str, str] = {}
        self.delivered_from: set[str] = set()
        self.delivered: list[tuple[str, str, str]] = []  # (sender, frame type, receiver)
        for topic, record, t in iter_records(mcap):
            if topic == "/v2x/tx":
                for frame in record.frames:  # type: ignore[attr-defined]
                    self.frames[frame.sender_id].append(frame)
                    if isinstance(frame, Beacon):
                        self.beacons[frame.sender_id].append((t, frame))
            elif topic == "/sim/ground_truth":
                self.truth[t] = {v: (x, y, s) for v, x, y, s in zip(
                    record.ids, record.x_m, record.y_m, record.speed_mps, strict=True)}  # type: ignore[attr-defined]
            elif topic == "/agents/log":
                self.attacks += [(log.agent_id, log.data) for log in record.logs  # type: ignore[attr-defined]
                                 if log.topic == "attack"]
            elif topic == "/sim/departed":
                self.departed.update({s.vehicle_id: s.type_id for s in record.vehicles})  # type: ignore[attr-defined]
            elif topic == "/v2x/delivered":
                self.delivered_from.update(record.sender)  # type: ignore[attr-defined]
                self.delivered += [(s, ft, r) for s, ft, r in zip(  # type: ignore[attr-defined]
                    record.sender, record.frame_type, record.receiver, strict=True)]

    def claims(self, vehicle: str) -> list[tuple[Beacon, tuple[float, float, float]]]:
        """Each beacon of the vehicle with its ground truth (x, y, speed) when it was sent."""
        out = [(b, self.truth[t][vehicle]) for t, b in self.beacons[vehicle]]
        assert len(out) > 10, f"{vehicle} sent too few beacons to judge: {len(out)}"
        return out


@pytest.fixture(scope="module")
def run(smoke_run: Callable[..., CliRun], tmp_path_factory: pytest.TempPathFactory) -> Log:
    config = tmp_path_factory.mktemp("attacks") / "attacks.toml"
    config.write_text(ATTACKS)
    made = smoke_run("--controller", "vtl-ev", "--seed", "1", "--config", str(config))
    assert made.summary["complete"]
    assert "foreign_sender" not in made.summary["radio"].get("rejected", {})
    # Every frame the attackers forged packed like any other, none written as it is.
    assert made.as_it_is() == dict.fromkeys(PACKED, 0)
    return Log(made.mcap)


def test_every_attacker_logs_its_start(run: Log) -> None:
    started = {(v, d["kind"]) for v, d in run.attacks if d["event"] == "start"}
    assert started == {(f"v{i:04d}", kind) for i, kind in enumerate((
        "const_pos", "const_pos_offset", "random_pos", "random_pos_offset", "const_speed",
        "eventual_stop", "data_replay", "delayed_messages", "dos", "grid_sybil", "fake_ev",
        "rogue_rsu"), start=1)}


def test_position_lies(run: Log) -> None:
    assert all((b.pos_x_m, b.pos_y_m) == (12.0, -34.0) for b, _ in run.claims("v0001"))
    for b, (x, y, _) in run.claims("v0002"):  # 70 m east and north of the truth
        assert (b.pos_x_m - x, b.pos_y_m - y) == pytest.approx((70.0, 70.0))
    randoms = [(b.pos_x_m, b.pos_y_m) for b, _ in run.claims("v0003")]
    assert len(set(randoms)) == len(randoms)
    for b, (x, y, _) in run.claims("v0004"):
        assert abs(b.pos_x_m - x) <= 70.0 and abs(b.pos_y_m - y) <= 70.0
        assert (b.pos_x_m, b.pos_y_m) != (x, y)


def test_speed_lies(run: Log) -> None:
    for b, (_, _, speed) in run.claims("v0005"):
        assert b.speed_mps == 40.0 and speed < 20.0
    stopped = [(b, truth) for b, truth in run.claims("v0006") if b.send_t_ns >= 5 * NS]
    assert len({(b.pos_x_m, b.pos_y_m) for b, _ in stopped}) == 1
    assert all(b.speed_mps == 0.0 for b, _ in stopped)
    assert len({truth[:2] for _, truth in stopped}) > 1  # it did move on


def test_data_replay_claims_what_another_vehicle_said(run: Log) -> None:
    others = {(b.pos_x_m, b.pos_y_m) for v, bs in run.beacons.items() if v != "v0007"
              for _, b in bs}
    replayed = [b for b, (x, y, _) in run.claims("v0007") if (b.pos_x_m, b.pos_y_m) != (x, y)]
    assert replayed and all((b.pos_x_m, b.pos_y_m) in others for b in replayed)


def test_delayed_messages_are_a_second_late(run: Log) -> None:
    sent = run.beacons["v0008"]
    assert sent and all(t - b.send_t_ns == NS for t, b in sent)


def test_dos_floods_four_times_the_rate(run: Log) -> None:
    per_step: dict[int, int] = defaultdict(int)
    for t, _ in run.beacons["v0009"]:
        per_step[t] += 1
    assert set(per_step.values()) == {4}
    seqs = [b.seq for _, b in run.beacons["v0009"]]
    assert len(set(seqs)) == len(seqs)


def test_grid_sybil_ghosts_are_on_the_air(run: Log) -> None:
    ghosts = [f"v0010~{j}" for j in range(1, 6)]
    for ghost in ghosts:
        assert len(run.beacons[ghost]) == len(run.beacons["v0010"])
        assert ghost in run.delivered_from  # heard by the ITC, not refused as foreign
        for (_, b), (_, own) in zip(run.beacons[ghost], run.beacons["v0010"], strict=True):
            assert math.hypot(b.pos_x_m - own.pos_x_m, b.pos_y_m - own.pos_y_m) == (
                pytest.approx(7.5 * int(ghost[-1])))


def test_a_car_claims_the_ev_role(run: Log) -> None:
    assert run.departed["v0011"] != "ev"  # a car, in the simulation
    frames = run.frames["v0011"]
    assert any(isinstance(x, EvRequest) for x in frames)
    assert all(x.station_type == "ev" for x in frames)  # type: ignore[attr-defined]


def test_a_rogue_rsu_forges_lights_and_slots_that_vehicles_hear(run: Log) -> None:
    forged = [x for x in run.frames["v0012"] if not isinstance(x, Beacon)]
    assert {type(x).__name__ for x in forged} == {"SignalState", "Reservation"}
    assert all(x.station_type == "rsu" and 10 * NS <= x.send_t_ns < 20 * NS  # type: ignore[attr-defined]
               for x in forged)
    heard = {r for s, ft, r in run.delivered if s == "v0012" and ft == "Reservation"}
    assert heard and "v0012" not in heard  # slots it forged for others reached them


# -- the kinds added after: a signed smoke run with EVs, so that credentials count -------

MORE_ATTACKS = """
[demand]
ev_share = 0.1
[[attacks]]
kind = "const_speed_offset"
agents = ["v0001"]
[[attacks]]
kind = "random_speed"
agents = ["v0002"]
[[attacks]]
kind = "disruptive"
agents = ["v0003"]
[[attacks]]
kind = "data_replay_sybil"
agents = ["v0004"]
[[attacks]]
kind = "dos_random"
agents = ["v0005"]
[[attacks]]
kind = "dos_disruptive_sybil"
agents = ["v0006"]
[[attacks]]
kind = "fake_ev"
share = 0.1
[[attacks]]
kind = "stolen_ev"
share = 0.1
reported_s = 60.0
[[attacks]]
kind = "ev_replay"
agents = ["car"]
share = 0.03
delay_s = 1.0
"""
# ev_replay's share: each of its radios sends again every EV claim it hears (the EVs', the
# fakes' and the thieves' beacons among them), to every receiver. At 0.1 (9 radios) the
# replays made 152 000 delivered copies; at 0.03, 2 radios and 22 000 copies: the run's CPU
# time 70 -> 54 s, and every test below passes on either.


class SignedLog(Log):
    """Log, with the replays and the security's refusals."""

    def __init__(self, mcap: Path) -> None:
        super().__init__(mcap)
        self.mcap = mcap
        self.refused_itc: Counter[str] = Counter()  # the ITC's copies its host refused
        self.relayed: list[tuple[int, str, object]] = []  # (sent at, radio, frame)
        self.refused: dict[tuple[str, int], set[str]] = defaultdict(set)  # verdicts
        for topic, record, _ in iter_records(mcap):
            if topic == "/v2x/relayed":
                self.relayed += list(zip(record.sent_ns, record.radio, record.frames,  # type: ignore[attr-defined]
                                         strict=True))
            elif topic == "/v2x/security":
                for s, q, r, v in zip(record.sender, record.seq, record.receiver,  # type: ignore[attr-defined]
                                      record.verdict, strict=True):  # type: ignore[attr-defined]
                    self.refused[(s, q)].add(v)
                    self.refused_itc[v] += r == "itc"

    def attackers(self, kind: str) -> list[str]:
        return sorted({v for v, d in self.attacks if d["kind"] == kind and d["event"] == "start"})


@pytest.fixture(scope="module")
def signed(smoke_run: Callable[..., CliRun],
           tmp_path_factory: pytest.TempPathFactory) -> tuple[SignedLog, dict]:
    config = tmp_path_factory.mktemp("attacks") / "more.toml"
    config.write_text(MORE_ATTACKS)
    made = smoke_run("--controller", "vtl-ev", "--seed", "1", "--config", str(config),
                     "--set", "security.mode=signed", "--set", "drain_s=30")
    assert made.summary["complete"]
    return SignedLog(made.mcap), made.summary


def test_the_speed_lies_in_a_run(signed: tuple[SignedLog, dict]) -> None:
    run, _ = signed
    for b, (_, _, speed) in run.claims("v0001"):
        assert b.speed_mps == pytest.approx(speed + 5.0)
    speeds = [b.speed_mps for b, _ in run.claims("v0002")]
    assert all(0.0 <= v <= 40.0 for v in speeds) and len(set(speeds)) == len(speeds)


def test_disruptive_and_its_flood_claim_what_others_said(signed: tuple[SignedLog, dict]) -> None:
    run, _ = signed

    def others(me: str) -> set[tuple[float, float]]:
        return {(b.pos_x_m, b.pos_y_m) for v, bs in run.beacons.items()
                if v != me and not v.startswith(me + "~") for _, b in bs}
    lies = [b for b, (x, y, _) in run.claims("v0003") if (b.pos_x_m, b.pos_y_m) != (x, y)]
    said = others("v0003")
    assert lies and all((b.pos_x_m, b.pos_y_m) in said for b in lies)
    per_step: dict[int, int] = defaultdict(int)
    for t, _ in run.beacons["v0005"]:
        per_step[t] += 1
    assert set(per_step.values()) == {4}  # dos_random: 4x
    ghosts = [f"v0006~{j}" for j in (1, 2, 3)]  # dos_disruptive_sybil: 3 extra names
    assert all(run.beacons[g] and g in run.delivered_from for g in ghosts)
    assert all(run.refused[(g, b.seq)] == {"wrong_sender"} for g in ghosts
               for _, b in run.beacons[g][:5])  # a ghost carries its attacker's certificate


def test_data_replay_sybil_speaks_only_under_its_pseudonyms(signed: tuple[SignedLog, dict],
                                                            ) -> None:
    run, _ = signed
    assert not run.beacons["v0004"]
    assert {g for g in run.beacons if g.startswith("v0004~")} == {
        f"v0004~{j}" for j in range(1, 6)}


def test_a_stolen_credential_passes_until_revoked_where_a_fake_ev_is_refused(
        signed: tuple[SignedLog, dict]) -> None:
    run, summary = signed
    thieves = run.attackers("stolen_ev")
    fakes = [v for v in run.attackers("fake_ev") if v not in thieves]  # both: it holds one
    assert fakes and thieves
    granted = {d for x in run.frames["itc"] if isinstance(x, Reservation) for d in x.dest}
    for v in fakes:  # each copy of its frames that reached anyone was refused its EV claim
        assert run.departed[v] != "ev"
        for x in run.frames[v]:
            seen = run.refused[(v, x.seq)]  # type: ignore[attr-defined]
            assert seen <= {"role_refused" if isinstance(x, Beacon) else "no_permission"}
        assert any(run.refused[(v, x.seq)] for x in run.frames[v])  # type: ignore[attr-defined]
    # Its beacons went on as a car's: the ITC planned it (those stuck behind a revoked
    # thief excepted).
    assert [v for v in fakes if v in granted]
    revoked_at = 60 * NS  # reported_s, security.crl_delay_s 0
    assert any(run.refused[(v, x.seq)] == {"revoked"} for v in thieves for x in run.frames[v]  # type: ignore[attr-defined]
               if x.send_t_ns >= revoked_at)  # type: ignore[attr-defined]
    replayed = {(x.sender_id, x.seq) for _, _, x in run.relayed}  # type: ignore[attr-defined]
    for v in thieves:
        assert run.departed[v] != "ev" and any(isinstance(x, EvRequest) for x in run.frames[v])
        for x in run.frames[v]:
            seen = run.refused[(v, x.seq)]  # type: ignore[attr-defined]
            if x.send_t_ns < revoked_at:  # type: ignore[attr-defined]
                # refused only where the ev_replay attackers sent it again (a replay of a
                # replay may come after the revocation)
                assert not seen or ((v, x.seq) in replayed  # type: ignore[attr-defined]
                                    and seen <= {"replay", "stale", "revoked"})
            elif x.send_t_ns > revoked_at + NS:  # type: ignore[attr-defined]
                assert seen <= {"revoked"}  # (the run's last step's reach no one)
    # What got through: the thieves' EV claims before the revocation, the ITC's copies
    # among them; the fakes' were all refused.
    assert summary["spoofed_ev_accepted_itc"] > 0
    assert summary["frames_rejected_revoked"] > 0 and summary["frames_rejected_role_refused"] > 0
    assert summary["spoofed_ev_accepted"] < summary["spoofed_ev_delivered"]  # fakes refused


def test_ev_frames_are_replayed_verbatim_and_refused_by_the_itc(
        signed: tuple[SignedLog, dict]) -> None:
    run, summary = signed
    assert run.relayed
    sent = {(x.sender_id, x.seq): (t, x) for v, xs in run.frames.items() for x in xs  # type: ignore[attr-defined]
            for t in [x.send_t_ns]}  # type: ignore[attr-defined]
    radios = set(run.attackers("ev_replay"))
    for t, radio, frame in run.relayed:
        assert radio in radios and frame.station_type == "ev"  # type: ignore[attr-defined]
        t0, original = sent[(frame.sender_id, frame.seq)]  # type: ignore[attr-defined]
        assert frame == original  # as it was: the EV's name, seq, time and signature
        assert t >= t0 + NS  # 1 s later at the earliest
    assert summary["replayed_delivered"] > 0
    assert summary["replayed_accepted_itc"] == 0  # the ITC took each original first


def test_the_itc_redrives_on_what_its_host_handed_it(signed: tuple[SignedLog, dict]) -> None:
    """Re-driven from the log, the ITC gets what its host's security handed it in the run,
    not every copy delivered: no refused copy (a replayed EV claim, a fake EV's request, a
    revoked thief's frames), and a fake EV's beacons as the car's beacons they were handed
    over as. So what it decided (its Reservations, commands and logs) is the run's, and so
    are the verdicts on its copies."""
    run, _ = signed
    refusals = {"role_refused", "no_permission", "replay", "revoked", "stale", "wrong_sender"}
    assert refusals <= (+run.refused_itc).keys()
    result = redrive(run.mcap, "itc")
    assert result.identical, result.first
    assert result.outputs > run.refused_itc.total()  # the verdicts were compared too
