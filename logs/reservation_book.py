"""Which reservation each vehicle was sent, and which it holds, from a run's records.

vtl-ev's ITC grants a platoon a slot in a Reservation frame (`dest`: its members, front
first); member i's own time at the stop line is arrive_t_ns + i * headway_ns. Seen from
the log alone, a vehicle *was sent* the newest Reservation that lists it (/v2x/tx), and
*holds* the newest one that lists it and was delivered to it (/v2x/delivered), from its
delivery until its valid_until_ns. (The vehicle itself may refuse a newer one it can no
longer meet and keep the one it drives, agents.vehicle; its beacons' reservation_rev say
which. This book does not model that.)
"""

from __future__ import annotations

from dataclasses import dataclass

from comms.frames import Reservation
from logs.records import Delivered, Transmitted

_RESERVATION = "Reservation"


@dataclass(frozen=True)
class Grant:
    """One member's slot in one Reservation frame."""

    vehicle_id: str
    platoon_id: str
    revision: int
    index: int  # its place in the platoon, 0 the leader
    slot_t_ns: int  # its own time at the stop line: arrive_t_ns + index * headway_ns
    arrive_t_ns: int  # the platoon leader's time at the stop line
    valid_until_ns: int
    sent_t_ns: int


def grants(frame: Reservation) -> list[Grant]:
    """The frame's slot for each of its members."""
    return [Grant(vehicle_id=vid, platoon_id=frame.platoon_id, revision=frame.revision,
                  index=i, slot_t_ns=frame.arrive_t_ns + i * frame.headway_ns,
                  arrive_t_ns=frame.arrive_t_ns, valid_until_ns=frame.valid_until_ns,
                  sent_t_ns=frame.send_t_ns)
            for i, vid in enumerate(frame.dest)]


class ReservationBook:
    """Fed /v2x/tx and /v2x/delivered in order; says who was sent and who holds what."""

    def __init__(self) -> None:
        # Reservations still valid, by (sender, seq): their copies may yet be delivered.
        self._frames: dict[tuple[str, int], Reservation] = {}
        self._sent: dict[str, Grant] = {}
        self._held: dict[str, Grant] = {}

    def on_transmitted(self, record: Transmitted) -> list[Grant]:
        """The grants of the Reservation frames in the record, one per member."""
        new: list[Grant] = []
        for frame in record.frames:
            if isinstance(frame, Reservation):
                self._frames[(frame.sender_id, frame.seq)] = frame
                for grant in grants(frame):
                    newest = self._sent.get(grant.vehicle_id)
                    if newest is None or grant.revision > newest.revision:
                        self._sent[grant.vehicle_id] = grant
                    new.append(grant)
        return new

    def on_delivered(self, record: Delivered, t_ns: int) -> None:
        if _RESERVATION not in record.frame_type:
            return
        for kind, sender, seq, receiver in zip(record.frame_type, record.sender, record.seq,
                                               record.receiver, strict=True):
            if kind != _RESERVATION:
                continue
            frame = self._frames.get((sender, seq))
            if frame is None or receiver not in frame.dest:
                continue
            held = self._held.get(receiver)
            if held is None or frame.revision > held.revision:
                self._held[receiver] = grants(frame)[frame.dest.index(receiver)]
        self._prune(t_ns)

    def _prune(self, t_ns: int) -> None:
        """Forget the frames void by now: a copy delivered later would not be held."""
        void = [key for key, f in self._frames.items() if f.valid_until_ns < t_ns]
        for key in void:
            del self._frames[key]

    def sent(self, vehicle_id: str) -> Grant | None:
        """The newest grant sent to the vehicle (delivered or not, valid or not)."""
        return self._sent.get(vehicle_id)

    def held(self, vehicle_id: str, t_ns: int) -> Grant | None:
        """The grant the vehicle holds at t_ns: the newest delivered, until it is void."""
        grant = self._held.get(vehicle_id)
        return grant if grant is not None and t_ns <= grant.valid_until_ns else None

    def forget(self, vehicle_id: str) -> None:
        """The vehicle has left the network."""
        self._sent.pop(vehicle_id, None)
        self._held.pop(vehicle_id, None)
