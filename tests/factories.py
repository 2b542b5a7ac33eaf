"""Hand-made frames, states and a small junction map for unit tests (no SUMO)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import msgspec

from comms.frames import Beacon, EvAck, EvClear, EvRequest, Reservation, SignalState, StationType
from comms.junction_map import Approach, JunctionMap, Movement
from comms.kinematics import VehicleLimits
from comms.wire import Deliveries, Delivery, Spawn, VehicleState

NS_PER_S = 1_000_000_000
NS_PER_MS = 1_000_000
STEP_NS = 100 * NS_PER_MS  # the default 0.1 s step
# SUMO's passenger car (accel, decel) at the generated junction's 50 km/h: what a vehicle
# is told of itself, and what the ITC is told of the fleet.
CAR = VehicleLimits(accel_mps2=2.6, decel_mps2=4.5, max_speed_mps=13.89)
FLEET = CAR

# Four legs, one lane each; per approach the movements right, straight, left (SUMO link order).
LEGS = (("N_in", "NS", 180.0), ("E_in", "EW", 270.0), ("S_in", "NS", 0.0), ("W_in", "EW", 90.0))
# Where each turn from each approach leads.
EXITS = {
    "N_in": {"r": "W_out", "s": "S_out", "l": "E_out"},
    "E_in": {"r": "N_out", "s": "W_out", "l": "S_out"},
    "S_in": {"r": "E_out", "s": "N_out", "l": "W_out"},
    "W_in": {"r": "S_out", "s": "E_out", "l": "N_out"},
}
TURNS = ("r", "s", "l")
# Link states written out by hand (not computed with comms.signal_groups), 12 links:
# N_in r s l | E_in r s l | S_in r s l | W_in r s l
NS_GREEN = "GGgrrrGGgrrr"
NS_YELLOW = "yyyrrryyyrrr"
EW_GREEN = "rrrGGgrrrGGg"
EW_YELLOW = "rrryyyrrryyy"
ALL_RED = "rrrrrrrrrrrr"


def _foes(i: int) -> tuple[int, ...]:
    """Movements of the crossing axis conflict with each other; opposing lefts with straights."""
    leg, turn = divmod(i, 3)
    crossing = [j for j in range(12) if (j // 3) % 2 != leg % 2]
    opposite = (leg + 2) % 4
    if turn == 2:  # a left turn yields to the opposing straight and right
        crossing += [opposite * 3, opposite * 3 + 1]
    if turn in (0, 1):
        crossing.append(opposite * 3 + 2)
    return tuple(sorted(crossing))


def junction_map(tls_id: str = "C", center_xy: tuple[float, float] = (0.0, 0.0)) -> JunctionMap:
    approaches = tuple(
        Approach(edge_id=edge, lane_ids=(f"{edge}_0",), length_m=200.0, heading_deg=heading,
                 axis=axis)
        for edge, axis, heading in LEGS
    )
    movements = []
    for leg, (edge, _, _) in enumerate(LEGS):
        for t, turn in enumerate(TURNS):
            i = leg * 3 + t
            to_edge = EXITS[edge][turn]
            movements.append(Movement(
                index=i, tls_link_index=i, from_edge=edge, from_lane=f"{edge}_0",
                to_edge=to_edge, to_lane=f"{to_edge}_0", via_lane=f":C_{i}_0", turn=turn,
                length_m=12.0, foes=_foes(i),
            ))
    return JunctionMap(
        junction_id="C", tls_id=tls_id, center_x_m=center_xy[0], center_y_m=center_xy[1],
        approaches=approaches, movements=tuple(movements),
        outbound_edges=("N_out", "E_out", "S_out", "W_out"),
    )


def config_error(*sets: str) -> str:
    """The one-line error a run's configuration with these --set values gives."""
    from sim.config import ConfigError, resolve_config

    try:
        resolve_config(sets=sets)
    except ConfigError as exc:
        message = str(exc)
        assert "\n" not in message
        return message
    raise AssertionError(f"no error for {sets}")


def turns_of(jmap: JunctionMap) -> dict[tuple[str, str], str]:
    return {(m.from_edge, m.to_edge): m.turn for m in jmap.movements}


def _header(sender: str, seq: int, t_ns: int, xy: tuple[float, float],
            station: StationType, dest: tuple[str, ...]) -> dict[str, Any]:
    return dict(sender_id=sender, station_type=station, seq=seq, send_t_ns=t_ns,
                pos_x_m=xy[0], pos_y_m=xy[1], dest=dest)


def beacon(sender: str = "v1", seq: int = 0, t_ns: int = 0, xy: tuple[float, float] = (0.0, 50.0),
           station: StationType = "car", **fields: Any) -> Beacon:
    values: dict[str, Any] = dict(
        heading_deg=180.0, speed_mps=10.0, accel_mps2=0.0, lane_id="N_in_0",
        dist_to_stop_m=40.0, next_edge_id="S_out", turn="s", length_m=5.0,
    )
    values.update(fields)
    return Beacon(**_header(sender, seq, t_ns, xy, station, ()), **values)


def reservation(dest: tuple[str, ...] = ("v1",), seq: int = 0, t_ns: int = 0,
                **fields: Any) -> Reservation:
    values: dict[str, Any] = dict(
        platoon_id="p1", arrive_t_ns=t_ns + 4 * NS_PER_S, clear_t_ns=t_ns + 6 * NS_PER_S,
        target_speed_mps=8.5, valid_until_ns=t_ns + 5 * NS_PER_S,
    )
    values.update(fields)
    return Reservation(**_header("itc", seq, t_ns, (0.0, 0.0), "rsu", dest), **values)


def ev_request(sender: str = "ev1", seq: int = 0, t_ns: int = 0,
               xy: tuple[float, float] = (0.0, 150.0)) -> EvRequest:
    return EvRequest(**_header(sender, seq, t_ns, xy, "ev", ()), lane_id="N_in_0",
                     dist_to_stop_m=140.0, next_edge_id="S_out", eta_ns=t_ns + 10 * NS_PER_S)


def ev_ack(ev_id: str = "ev1", seq: int = 0, t_ns: int = 0, request_seq: int = 0) -> EvAck:
    return EvAck(**_header("itc", seq, t_ns, (0.0, 0.0), "rsu", (ev_id,)), ev_id=ev_id,
                 request_seq=request_seq)


def ev_clear(sender: str = "ev1", seq: int = 0, t_ns: int = 0) -> EvClear:
    return EvClear(**_header(sender, seq, t_ns, (0.0, -20.0), "ev", ()), lane_id="N_in_0")


def signal_state(seq: int = 0, t_ns: int = 0, state: str = NS_GREEN) -> SignalState:
    return SignalState(**_header("itc", seq, t_ns, (0.0, 0.0), "rsu", ()), tls_id="C",
                       state=state, phase=0, next_change_t_ns=t_ns + 3 * NS_PER_S)


def spawn(vehicle_id: str = "v1", station: StationType = "car",
          route: tuple[str, ...] = ("N_in", "S_out"), limits: VehicleLimits = CAR) -> Spawn:
    return Spawn(vehicle_id=vehicle_id, type_id="ev" if station == "ev" else "car",
                 station_type=station, route=route, length_m=5.0, limits=limits)


def state(vehicle_id: str = "v1", lane_id: str = "N_in_0", dist_to_stop_m: float = 40.0,
          xy: tuple[float, float] = (0.0, 50.0), speed_mps: float = 10.0) -> VehicleState:
    return VehicleState(vehicle_id=vehicle_id, x_m=xy[0], y_m=xy[1], speed_mps=speed_mps,
                        accel_mps2=0.5, heading_deg=180.0, lane_id=lane_id, lane_pos_m=160.0,
                        dist_to_stop_m=dist_to_stop_m)


def by_index(deliveries: Iterable[Delivery]) -> Deliveries:
    """Deliveries written with their receivers by name in `to`, as a tick carries them:
    the receivers sorted, each delivery's `to` their indices."""
    deliveries = tuple(deliveries)
    receivers = tuple(sorted({rx for d in deliveries for rx in d.to}))  # type: ignore[misc]
    index = {rx: i for i, rx in enumerate(receivers)}
    return Deliveries(receivers=receivers, items=tuple(
        msgspec.structs.replace(d, to=tuple(index[rx] for rx in d.to))  # type: ignore[index]
        for d in deliveries))
