"""Attackers: vehicles whose on-board unit lies (docs/attacks.md).

An attack is configured like a fault (comms.fault_profile, docs/faults.md): its kind,
its parameters (units in their names), the vehicles it takes (`agents`: ids or station
types, and a `share` of them chosen by a keyed hash of the id, the same in every
process) and a window [t0_s, t1_s) of simulated time. The catalogue is the VeReMi
extension's (F2MD): constant and random position and their offsets, constant and random
speed and their offsets, eventual stop, data replay (and under pseudonyms), disruptive,
delayed messages, denial of service (beacon flooding: plain, with random or neighbours'
data, and those two under ghost names), grid Sybil; and those this protocol invites: a
car that claims the EV role without the credential, or with a stolen one, an EV's
frames replayed from another radio, and a rogue road-side unit that forges Reservation
and SignalState frames. (A jammer is a fault: docs/attacks.md.)

An attacker's vehicle drives as it would (its agent runs unchanged, on its own ground
truth); in the window, what its radio sends is rewritten: what its beacons claim, when
and how often they go out, beacons of ghosts, and others' frames sent again. The air
still knows where the vehicle really is. Every draw is keyed by (the run's attack key,
the attack's place in the list, the vehicle, the step), so a seed gives the same lies in
any process layout. Each attacker logs when its attack starts and ends (`/agents/log`,
topic `attack`): the ground truth a detection study scores against.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Any, TypeVar, Union

import msgspec
import numpy as np

from comms.agent import Agent, StepInput, StepOutput
from comms.frames import Beacon, Frame, Reservation, SignalState
from comms.junction_map import JunctionMap
from comms.keyed_random import id_hash, uniform
from comms.quantities import NonNegative, Positive, PositiveInt, Probability
from comms.targets import in_share, selects
from comms.units import s_to_ns
from comms.wire import AgentLog, Spawn

if TYPE_CHECKING:
    from comms.security.authority import Revocation

F = TypeVar("F", bound=Frame)
GHOST_SEP = "~"  # a ghost of a Sybil attacker is "<its id>~<j>"
LOG_TOPIC = "attack"
_PURPOSE_BASE = 5000  # keyed-random purposes of attack i: _PURPOSE_BASE + 16 * i + sub


class _Attack(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True,
              tag_field="kind"):
    """What every attack has: a name (for its records), its vehicles and a window."""

    name: str = ""  # default: "<kind>#<index in the list>"
    t0_s: NonNegative = 0.0
    t1_s: NonNegative | None = None  # None: to the end of the run
    agents: tuple[str, ...] = ("vehicle",)  # ids, or car, ev, vehicle (a car or an EV)
    share: Probability = 1.0

    def __post_init__(self) -> None:
        if self.t1_s is not None and not self.t1_s > self.t0_s:
            raise ValueError(f"t1_s ({self.t1_s}) must be after t0_s ({self.t0_s})")

    @property
    def kind(self) -> str:
        return str(type(self).__struct_config__.tag)

    @property
    def ghost_count(self) -> int:
        """How many ghost names ("<id>~<j>", j from 1) it sends under."""
        return 0


class ConstPos(_Attack, frozen=True, kw_only=True, tag="const_pos"):
    """Its beacons claim one position (network coordinates); unset, where it was when
    the attack began."""

    x_m: float | None = None
    y_m: float | None = None


class ConstPosOffset(_Attack, frozen=True, kw_only=True, tag="const_pos_offset"):
    """Its beacons claim its position moved by a fixed offset (east, north)."""

    dx_m: float = 70.0
    dy_m: float = 70.0


class RandomPos(_Attack, frozen=True, kw_only=True, tag="random_pos"):
    """Each beacon claims a position drawn anew, uniformly in a disk of radius_m around
    the junction's centre."""

    radius_m: Positive = 300.0


class RandomPosOffset(_Attack, frozen=True, kw_only=True, tag="random_pos_offset"):
    """Each beacon claims its position moved by an offset drawn anew, uniform in
    [-max_offset_m, max_offset_m] per axis (F2MD: 70 m)."""

    max_offset_m: Positive = 70.0


class ConstSpeed(_Attack, frozen=True, kw_only=True, tag="const_speed"):
    """Its beacons claim one speed; unset, its speed when the attack began."""

    speed_mps: NonNegative | None = None


class ConstSpeedOffset(_Attack, frozen=True, kw_only=True, tag="const_speed_offset"):
    """Its beacons claim its speed plus a fixed offset (at least 0)."""

    dv_mps: float = 5.0


class RandomSpeed(_Attack, frozen=True, kw_only=True, tag="random_speed"):
    """Each beacon claims a speed drawn anew, uniform in [0, max_speed_mps] (F2MD's
    plausible maximum: 40 m/s)."""

    max_speed_mps: Positive = 40.0


class RandomSpeedOffset(_Attack, frozen=True, kw_only=True, tag="random_speed_offset"):
    """Each beacon claims its speed plus an offset drawn anew, uniform in
    [-max_offset_mps, max_offset_mps] (at least 0)."""

    max_offset_mps: Positive = 5.0


class EventualStop(_Attack, frozen=True, kw_only=True, tag="eventual_stop"):
    """From the window's start its beacons claim it stopped where it was then: that
    position, lane and distance to the line, speed and acceleration 0."""


class DataReplay(_Attack, frozen=True, kw_only=True, tag="data_replay"):
    """It listens to beacons, takes the first vehicle it hears as its target (of those
    heard first, the smallest id) and sends under its own name what the target's newest
    beacon said (position, heading, speed, lane, distance, intent, length)."""


class Disruptive(_Attack, frozen=True, kw_only=True, tag="disruptive"):
    """It listens to beacons, and each of its beacons claims, under its own name, what the
    newest beacon of a neighbour drawn anew (of those heard within the last second) said."""


class DataReplaySybil(_Attack, frozen=True, kw_only=True, tag="data_replay_sybil"):
    """data_replay under pseudonyms: its beacons claim what its target's newest beacon
    said, each under one of `pseudonyms` ghost names ("<id>~<j>"), the next every
    pseudonym_s; under its own name it is silent."""

    pseudonyms: PositiveInt = 5
    pseudonym_s: Positive = 1.0

    @property
    def ghost_count(self) -> int:
        return self.pseudonyms


class DelayedMessages(_Attack, frozen=True, kw_only=True, tag="delayed_messages"):
    """Its beacons go out delay_s late, as they were made (their send time and content of
    then); those still held when the window ends are never sent."""

    delay_s: Positive = 1.0


class DenialOfService(_Attack, frozen=True, kw_only=True, tag="dos"):
    """Beacon flooding: every beacon goes out rate_factor times (F2MD: 4), each with a
    sequence number of its own."""

    rate_factor: Annotated[int, msgspec.Meta(ge=2)] = 4


class DosRandom(_Attack, frozen=True, kw_only=True, tag="dos_random"):
    """Flooding with random data: each beacon goes out rate_factor times, each copy
    claiming a position drawn in a disk of radius_m around the junction's centre and a
    speed in [0, max_speed_mps]."""

    rate_factor: Annotated[int, msgspec.Meta(ge=2)] = 4
    radius_m: Positive = 300.0
    max_speed_mps: Positive = 40.0


class DosDisruptive(_Attack, frozen=True, kw_only=True, tag="dos_disruptive"):
    """Flooding with neighbours' data: each beacon goes out rate_factor times, each copy
    claiming what a neighbour drawn anew last said (as `disruptive`)."""

    rate_factor: Annotated[int, msgspec.Meta(ge=2)] = 4


class DosRandomSybil(DosRandom, frozen=True, kw_only=True, tag="dos_random_sybil"):
    """dos_random whose extra copies go out under ghost names: copy j (1 to
    rate_factor - 1) as "<id>~<j>"."""

    @property
    def ghost_count(self) -> int:
        return self.rate_factor - 1


class DosDisruptiveSybil(DosDisruptive, frozen=True, kw_only=True,
                         tag="dos_disruptive_sybil"):
    """dos_disruptive whose extra copies go out under ghost names, as dos_random_sybil."""

    @property
    def ghost_count(self) -> int:
        return self.rate_factor - 1


class GridSybil(_Attack, frozen=True, kw_only=True, tag="grid_sybil"):
    """With each beacon, beacons of `ghosts` vehicles that are not there (F2MD: 5
    pseudonyms): ghost j, named "<id>~<j>", claims to be j * spacing_m behind it on its
    lane, at its speed, in a column that queues up to the line with it."""

    ghosts: PositiveInt = 5
    spacing_m: Positive = 7.5

    @property
    def ghost_count(self) -> int:
        return self.ghosts


class RogueRsu(_Attack, frozen=True, kw_only=True, tag="rogue_rsu"):
    """It forges the road-side unit's frames, as a station of type rsu under its own id:
    each step a SignalState showing every link of the junction's light green, and to each
    vehicle it heard within the last second a Reservation of its own, a slot lead_s
    ahead, valid for valid_s, of a revision above any the ITC gives."""

    lead_s: NonNegative = 1.0
    valid_s: Positive = 10.0
    target_speed_mps: NonNegative = 13.89  # what its slots ask (50 km/h)


class FakeEv(_Attack, frozen=True, kw_only=True, tag="fake_ev"):
    """A car that departs in the window claims the EV role for its whole trip: it runs an
    EV's agent (its beacons say `ev`, it asks for priority with EvRequests) though its
    credential, in a secured run, is a car's."""

    agents: tuple[str, ...] = ("car",)


class StolenEv(FakeEv, frozen=True, kw_only=True, tag="stolen_ev"):
    """fake_ev with a stolen credential: it holds a copy of an EV's pseudonym certificate
    and key (its host provisions it as an EV), so in a secured run its EV frames verify
    and carry the EV role's permission. reported_s: when the theft is reported to the
    authority, which revokes the credentials this attack stole (receivers know it
    `security.crl_delay_s` later: comms.security.authority.Revocation); None: never."""

    reported_s: NonNegative | None = None


class EvReplay(_Attack, frozen=True, kw_only=True, tag="ev_replay"):
    """It records the frames of EVs it hears (beacons, EvRequests, EvClears: what claims
    station type `ev`), as they arrived, envelope and all, and sends each again delay_s
    later from its own radio, unchanged: the EV's name, sequence number, generation time
    and signature."""

    delay_s: Positive = 5.0


AnyAttack = Union[  # noqa: UP007
    ConstPos, ConstPosOffset, RandomPos, RandomPosOffset, ConstSpeed, ConstSpeedOffset,
    RandomSpeed, RandomSpeedOffset, EventualStop, DataReplay, Disruptive, DataReplaySybil,
    DelayedMessages, DenialOfService, DosRandom, DosDisruptive, DosRandomSybil,
    DosDisruptiveSybil, GridSybil, RogueRsu, FakeEv, StolenEv, EvReplay]
ATTACK_KINDS: dict[str, type[_Attack]] = {
    str(cls.__struct_config__.tag): cls for cls in AnyAttack.__args__}  # type: ignore[attr-defined]
_LISTENS_BEACONS = (DataReplay, RogueRsu, Disruptive, DataReplaySybil, DosDisruptive)
_EV_FRAMES = ("Beacon", "EvRequest", "EvClear")  # what an EV sends, which ev_replay records
FORGED_REVISION = 2**50  # above any revision an ITC numbers (from its start time, in ms)
_HEARD_NS = 1_000_000_000  # a rogue road-side unit grants the vehicles it heard this lately


def attack_names(attacks: tuple[AnyAttack, ...]) -> tuple[str, ...]:
    """Each attack's name: its own, or "<kind>#<index>"; unique."""
    names = tuple(a.name or f"{a.kind}#{i}" for i, a in enumerate(attacks))
    if len(set(names)) != len(names):
        twice = next(n for n in names if names.count(n) > 1)
        raise ValueError(f"attacks: two attacks are named {twice!r}; names must differ")
    return names


def attack_key(seed: int) -> int:
    """The key of a run's attack draws, from its seed (a host is given this, not the
    seed: it keys the attackers' choices and nothing else)."""
    return id_hash(f"vtl-attacks/{seed}")


def attacks_of(attacks: tuple[AnyAttack, ...], key: int, vehicle_id: str,
               station: str) -> list[int]:
    """The places in the list of the attacks that take this vehicle."""
    ids, stations = np.array([vehicle_id], dtype=object), np.array([station], dtype=object)
    return [i for i, a in enumerate(attacks)
            if selects(a.agents, ids, stations)[0] and in_share(ids, a.share, key + i)[0]]


def ghosts_of(attacks: tuple[AnyAttack, ...], key: int, spawn: Spawn) -> tuple[str, ...]:
    """The ids of the ghosts a vehicle's Sybil attacks send as (the driver lets its host
    speak for them, from the vehicle's true place)."""
    out: list[str] = []
    for i in attacks_of(attacks, key, spawn.vehicle_id, spawn.station_type):
        out += [ghost_id(spawn.vehicle_id, j) for j in range(1, attacks[i].ghost_count + 1)]
    return tuple(dict.fromkeys(out))


def revocations(attacks: tuple[AnyAttack, ...], key: int, crl_delay_s: float,
                ) -> tuple[Revocation, ...]:
    """The authority's revocation list: the credentials of each stolen_ev attack whose
    theft is reported, known to every receiver crl_delay_s after the report."""
    from comms.security.authority import Revocation  # a secured run's only

    out = []
    for i, a in enumerate(attacks):
        if isinstance(a, StolenEv) and a.reported_s is not None:
            t0_ns, t1_ns = _window_ns(a)
            out.append(Revocation(agents=a.agents, share=a.share, salt=key + i, t0_ns=t0_ns,
                                  t1_ns=-1 if math.isinf(t1_ns) else int(t1_ns),
                                  known_from_ns=s_to_ns(a.reported_s + crl_delay_s)))
    return tuple(out)


def ghost_id(vehicle_id: str, j: int) -> str:
    return f"{vehicle_id}{GHOST_SEP}{j}"


AgentFactory = Callable[[Spawn, int], Agent]


def with_attackers(make: AgentFactory, attacks: tuple[AnyAttack, ...], key: int,
                   jmap: JunctionMap, step_ns: int) -> AgentFactory:
    """A vehicle host's agent factory whose attackers' agents lie: each vehicle an attack
    takes gets its agent wrapped in an Attacker per attack, in the list's order; a car a
    fake_ev attack takes as it departs in the window runs an EV's agent."""
    names = attack_names(attacks)

    def made(spawn: Spawn, k: int) -> Agent:
        mine = attacks_of(attacks, key, spawn.vehicle_id, spawn.station_type)
        t_ns = k * step_ns
        fake = [i for i in mine if isinstance(attacks[i], FakeEv)
                and _window_ns(attacks[i])[0] <= t_ns < _window_ns(attacks[i])[1]]
        agent = make(msgspec.structs.replace(spawn, station_type="ev") if fake else spawn, k)
        for i in mine:
            if not isinstance(attacks[i], FakeEv) or i in fake:
                agent = Attacker(agent, attacks[i], i, names[i], key, jmap)
        return agent

    return made


def _window_ns(attack: _Attack) -> tuple[int, float]:
    return (s_to_ns(attack.t0_s),
            math.inf if attack.t1_s is None else s_to_ns(attack.t1_s))


class Attacker:
    """A vehicle's agent whose radio lies in the attack's window: the agent inside runs
    as ever, and what it sends is rewritten (docs/attacks.md)."""

    def __init__(self, inner: Agent, attack: AnyAttack, index: int, name: str, key: int,
                 jmap: JunctionMap) -> None:
        self.inner = inner
        self.agent_id = inner.agent_id
        self.attack = attack
        self.name = name
        self._key = key
        self._purpose = _PURPOSE_BASE + 16 * index
        self._hash = np.uint64(id_hash(inner.agent_id))
        self._center = (jmap.center_x_m, jmap.center_y_m)
        self._tls_id = jmap.tls_id
        self._links = 1 + max((m.tls_link_index for m in jmap.movements), default=-1)
        self._t0_ns, self._t1_ns = _window_ns(attack)
        self._on = False
        self._frozen: Beacon | None = None  # its beacon when the attack began
        self._held: deque[Beacon] = deque()  # delayed_messages
        self._heard: dict[str, Beacon] = {}  # the newest beacon per sender it overheard
        self._target: str | None = None
        self._extra = 0  # frames it added: those it sends after are numbered past them
        self._tape: deque[tuple[int, Frame]] = deque()  # ev_replay: (heard at, frame)
        self._taped: set[tuple[str, int]] = set()  # ev_replay: (sender, seq) of those

    @property
    def listens(self) -> tuple[str, ...]:
        own = tuple(self.inner.listens)
        wanted = (("Beacon",) if isinstance(self.attack, _LISTENS_BEACONS)
                  else _EV_FRAMES if isinstance(self.attack, EvReplay) else ())
        return (*own, *(t for t in wanted if t not in own))

    @listens.setter
    def listens(self, topics: tuple[str, ...]) -> None:
        self.inner.listens = topics

    @property
    def reacts(self) -> tuple[str, ...]:
        return tuple(getattr(self.inner, "reacts", ()))

    @property
    def attach_beacon_table(self) -> Callable[[Any], None] | None:
        """The agent inside's (vtl-pic's cars read the cars' beacons from their host's
        table: agents.ldm); None for an attacker that overhears beacons itself, which
        needs them handed over one by one."""
        if isinstance(self.attack, _LISTENS_BEACONS):
            return None
        return getattr(self.inner, "attach_beacon_table", None)

    @property
    def credential_station(self) -> str | None:
        """The station type of the credential it holds, where it is not its own (a stolen
        EV's): its host provisions that one."""
        if isinstance(self.attack, StolenEv):
            return "ev"
        return getattr(self.inner, "credential_station", None)

    def step(self, step: StepInput) -> StepOutput:
        if isinstance(self.attack, _LISTENS_BEACONS):
            step = self._overhear(step)
        recorded: list[Frame] = []
        if isinstance(self.attack, EvReplay):
            step, recorded = self._recorded(step)
        out = self.inner.step(step)
        on = self._t0_ns <= step.t_ns < self._t1_ns
        if on != self._on:
            self._on = on
            self._frozen = None
            self._held.clear()
            self._tape.clear()
            out.logs.append(self._log(step.t_ns, "start" if on else "end"))
        if on:
            out.frames = self._lie(out.frames, step.k, step.t_ns)
            if isinstance(self.attack, EvReplay) and not step.event:  # sent at t_k
                out.relayed.extend(self._replay(recorded, step.t_ns))
        elif self._extra:
            out.frames = [self._numbered(f) for f in out.frames]
        return out

    def _recorded(self, step: StepInput) -> tuple[StepInput, list[Frame]]:
        """The EV frames of others it heard (to replay); the agent inside gets only what
        it listens to."""
        heard = [f for f in step.inbox if f.station_type == "ev" and f.sender_id != self.agent_id
                 and (f.sender_id, f.seq) not in self._taped]
        self._taped.update((f.sender_id, f.seq) for f in heard)  # its own replays come back
        own = set(self.inner.listens)
        inbox = tuple(f for f in step.inbox if type(f).__name__ in own
                      or f"{type(f).__name__}:{f.station_type}" in own)
        if len(inbox) != len(step.inbox):
            step = StepInput(step.k, step.t_ns, step.state, inbox, step.event)
        return step, heard

    def _replay(self, heard: list[Frame], t_ns: int) -> list[Frame]:
        """What it heard goes into its recorder; what it heard delay_s ago goes out."""
        assert isinstance(self.attack, EvReplay)
        due_ns = t_ns - s_to_ns(self.attack.delay_s)
        self._tape.extend((t_ns, f) for f in heard)
        out = []
        while self._tape and self._tape[0][0] <= due_ns:
            out.append(self._tape.popleft()[1])
        return out

    def _log(self, t_ns: int, event: str) -> AgentLog:
        data: dict[str, object] = {"attack": self.name, "kind": self.attack.kind,
                                   "event": event, "t_ns": t_ns}
        if self.attack.ghost_count:
            data["ghosts"] = [ghost_id(self.agent_id, j)
                              for j in range(1, self.attack.ghost_count + 1)]
        return AgentLog(agent_id=self.agent_id, topic=LOG_TOPIC, data=data)

    def _overhear(self, step: StepInput) -> StepInput:
        """Note the beacons it heard; the agent inside gets them only if it listens."""
        for frame in step.inbox:
            if isinstance(frame, Beacon) and frame.sender_id != self.agent_id:
                known = self._heard.get(frame.sender_id)
                if known is None or frame.seq > known.seq:
                    self._heard[frame.sender_id] = frame
        if "Beacon" in self.inner.listens:
            return step
        inbox = tuple(f for f in step.inbox if not isinstance(f, Beacon))
        return StepInput(step.k, step.t_ns, step.state, inbox, step.event)

    def _numbered(self, frame: F, more: int = 0) -> F:
        if not self._extra and not more:
            return frame
        return msgspec.structs.replace(frame, seq=frame.seq + self._extra + more)

    def _lie(self, frames: list[Frame], k: int, t_ns: int) -> list[Frame]:
        out: list[Frame] = []
        for frame in frames:
            if type(frame) is Beacon and frame.sender_id == self.agent_id:
                if self._frozen is None:
                    self._frozen = frame
                out += self._beacons(frame, k)
            else:
                out.append(self._numbered(frame))
        if isinstance(self.attack, DelayedMessages):
            out += self._due(t_ns)
        if isinstance(self.attack, RogueRsu) and frames:
            out += self._forged(self.attack, out[-1] if out else frames[-1], t_ns)
        return out

    def _draw(self, sub: int, k: int, j: int = 0) -> float:
        """A uniform draw of [0, 1) for this attack, vehicle and step; j tells apart the
        copies of a flood."""
        keys = (self._hash, np.uint64(k)) + ((np.uint64(j),) if j else ())
        return float(uniform(self._key, self._purpose + sub, *keys)[0])

    def _beacons(self, b: Beacon, k: int) -> list[Beacon]:
        """What goes out in place of its true beacon b."""
        a, first = self.attack, self._frozen
        assert first is not None
        replace = msgspec.structs.replace
        if isinstance(a, ConstPos):
            x = a.x_m if a.x_m is not None else first.pos_x_m
            y = a.y_m if a.y_m is not None else first.pos_y_m
            return [self._numbered(replace(b, pos_x_m=x, pos_y_m=y))]
        if isinstance(a, ConstPosOffset):
            return [self._numbered(replace(b, pos_x_m=b.pos_x_m + a.dx_m,
                                           pos_y_m=b.pos_y_m + a.dy_m))]
        if isinstance(a, RandomPos):
            r, angle = a.radius_m * math.sqrt(self._draw(1, k)), 2 * math.pi * self._draw(2, k)
            return [self._numbered(replace(
                b, pos_x_m=self._center[0] + r * math.sin(angle),
                pos_y_m=self._center[1] + r * math.cos(angle)))]
        if isinstance(a, RandomPosOffset):
            m = a.max_offset_m
            return [self._numbered(replace(
                b, pos_x_m=b.pos_x_m + m * (2 * self._draw(1, k) - 1),
                pos_y_m=b.pos_y_m + m * (2 * self._draw(2, k) - 1)))]
        if isinstance(a, ConstSpeed):
            speed = a.speed_mps if a.speed_mps is not None else first.speed_mps
            return [self._numbered(replace(b, speed_mps=speed))]
        if isinstance(a, ConstSpeedOffset):
            return [self._numbered(replace(b, speed_mps=max(b.speed_mps + a.dv_mps, 0.0)))]
        if isinstance(a, RandomSpeed):
            return [self._numbered(replace(b, speed_mps=a.max_speed_mps * self._draw(1, k)))]
        if isinstance(a, RandomSpeedOffset):
            offset = a.max_offset_mps * (2 * self._draw(1, k) - 1)
            return [self._numbered(replace(b, speed_mps=max(b.speed_mps + offset, 0.0)))]
        if isinstance(a, EventualStop):
            return [self._numbered(replace(
                b, pos_x_m=first.pos_x_m, pos_y_m=first.pos_y_m, heading_deg=first.heading_deg,
                lane_id=first.lane_id, dist_to_stop_m=first.dist_to_stop_m, speed_mps=0.0,
                accel_mps2=0.0))]
        if isinstance(a, DataReplay):
            return [self._numbered(self._replayed(b))]
        if isinstance(a, Disruptive):
            return [self._numbered(self._disrupted(b, k, 0))]
        if isinstance(a, DataReplaySybil):
            j = 1 + (b.send_t_ns // s_to_ns(a.pseudonym_s)) % a.pseudonyms
            return [replace(self._replayed(b), sender_id=ghost_id(self.agent_id, j),
                            reservation_rev=-1)]
        if isinstance(a, DosRandom | DosDisruptive):
            return self._flood(a, b, k)
        if isinstance(a, DelayedMessages):
            self._held.append(self._numbered(b))
            return []
        if isinstance(a, DenialOfService):
            flood = [self._numbered(b, more=j) for j in range(a.rate_factor)]
            self._extra += a.rate_factor - 1
            return flood
        if isinstance(a, GridSybil):
            return [self._numbered(b), *self._ghosts(b, a)]
        return [self._numbered(b)]  # fake_ev: its agent is an EV's

    def _flood(self, a: DosRandom | DosDisruptive, b: Beacon, k: int) -> list[Beacon]:
        """rate_factor beacons for one, each lying anew; a Sybil's extra ones under ghost
        names, the others numbered past its own."""
        sybil = isinstance(a, DosRandomSybil | DosDisruptiveSybil)
        out = []
        for j in range(a.rate_factor):
            if isinstance(a, DosRandom):
                r = a.radius_m * math.sqrt(self._draw(1, k, j))
                angle = 2 * math.pi * self._draw(2, k, j)
                lie = msgspec.structs.replace(
                    b, pos_x_m=self._center[0] + r * math.sin(angle),
                    pos_y_m=self._center[1] + r * math.cos(angle),
                    speed_mps=a.max_speed_mps * self._draw(3, k, j))
            else:
                lie = self._disrupted(b, k, j)
            if sybil and j:
                out.append(msgspec.structs.replace(lie, sender_id=ghost_id(self.agent_id, j),
                                                   reservation_rev=-1))
            else:
                out.append(self._numbered(lie, more=0 if sybil else j))
        if not sybil:
            self._extra += a.rate_factor - 1
        return out

    def _disrupted(self, b: Beacon, k: int, j: int) -> Beacon:
        """b claiming what a neighbour drawn anew (of those heard within the last second)
        last said; b itself when it heard none."""
        recent = sorted(v for v, seen in self._heard.items()
                        if seen.send_t_ns >= b.send_t_ns - _HEARD_NS)
        if not recent:
            return b
        pick = recent[min(int(self._draw(4, k, j) * len(recent)), len(recent) - 1)]
        return _as(b, self._heard[pick])

    def _forged(self, a: RogueRsu, own: Frame, t_ns: int) -> list[Frame]:
        """What a road-side unit would send, forged: an all-green light and a slot of its
        own for each vehicle it heard lately, numbered after `own`, the last it sends."""
        header: dict[str, Any] = {"sender_id": self.agent_id, "station_type": "rsu",
                  "pos_x_m": own.pos_x_m, "pos_y_m": own.pos_y_m}
        forged: list[Frame] = [SignalState(
            **header, seq=0, send_t_ns=t_ns, tls_id=self._tls_id, state="G" * self._links,
            phase=0, next_change_t_ns=-1)]
        arrive = t_ns + s_to_ns(a.lead_s)
        for vehicle in sorted(self._heard):
            if self._heard[vehicle].send_t_ns >= t_ns - _HEARD_NS:
                forged.append(Reservation(
                    **header, seq=0, send_t_ns=t_ns, dest=(vehicle,),
                    platoon_id=f"{self.agent_id}/{vehicle}", arrive_t_ns=arrive,
                    clear_t_ns=arrive + s_to_ns(a.valid_s), target_speed_mps=a.target_speed_mps,
                    valid_until_ns=t_ns + s_to_ns(a.valid_s),
                    revision=FORGED_REVISION + t_ns // 1_000_000,
                    late_tolerance_ns=s_to_ns(a.valid_s)))
        self._extra += len(forged)
        return [msgspec.structs.replace(frame, seq=own.seq + j)
                for j, frame in enumerate(forged, start=1)]

    def _replayed(self, b: Beacon) -> Beacon:
        if self._target is None and self._heard:
            self._target = min(self._heard)
        seen = self._heard.get(self._target) if self._target is not None else None
        if seen is None:
            return b  # no target heard yet: it behaves
        return _as(b, seen)

    def _due(self, t_ns: int) -> list[Beacon]:
        """The held beacons made delay_s ago or more: they go out now, as they were."""
        assert isinstance(self.attack, DelayedMessages)
        out = []
        late_ns = s_to_ns(self.attack.delay_s)
        while self._held and self._held[0].send_t_ns + late_ns <= t_ns:
            out.append(self._held.popleft())
        return out

    def _ghosts(self, b: Beacon, a: GridSybil) -> list[Beacon]:
        heading = math.radians(b.heading_deg)  # SUMO: 0 = north, clockwise
        east, north = math.sin(heading), math.cos(heading)
        out = []
        for j in range(1, a.ghosts + 1):
            back = j * a.spacing_m
            out.append(msgspec.structs.replace(
                b, sender_id=ghost_id(self.agent_id, j), pos_x_m=b.pos_x_m - back * east,
                pos_y_m=b.pos_y_m - back * north, reservation_rev=-1,
                dist_to_stop_m=b.dist_to_stop_m + back if b.dist_to_stop_m >= 0 else -1.0))
        return out


def _as(b: Beacon, seen: Beacon) -> Beacon:
    """b claiming what `seen` said (position, heading, speed, lane, distance, intent,
    length), under b's name."""
    return msgspec.structs.replace(
        b, pos_x_m=seen.pos_x_m, pos_y_m=seen.pos_y_m, heading_deg=seen.heading_deg,
        speed_mps=seen.speed_mps, accel_mps2=seen.accel_mps2, lane_id=seen.lane_id,
        dist_to_stop_m=seen.dist_to_stop_m, next_edge_id=seen.next_edge_id,
        turn=seen.turn, length_m=seen.length_m)
