"""What the ITC knows: only what reached it over the channel (docs/design.md §3).

With misbehaviour detection on (itc.misbehaviour, docs/detection.md) the view is also told
which senders are flagged, and applies the policy (`FlagPolicy`): `ignore`, a flagged
sender's beacons and EV requests are not used (it is forgotten at once); `obstacle`, its
beacons are kept, so that it is planned for as an ordinary vehicle, but it is never taken
for an EV and its EV requests are not used; `record` (or none), nothing changes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from comms.frames import Beacon, EvClear, EvRequest, Frame

FlagPolicy = Literal["record", "ignore", "obstacle"]


@dataclass(frozen=True)
class HeardVehicle:
    beacon: Beacon  # the newest beacon received from it
    received_t_ns: int
    flagged: bool = False  # its sender is flagged (policy `obstacle`): never an EV

    @property
    def is_ev(self) -> bool:
        return self.beacon.station_type == "ev" and not self.flagged

    def age_ns(self, t_ns: int) -> int:
        return t_ns - self.beacon.send_t_ns


@dataclass
class ItcView:
    """The ITC's picture of the junction, built from received frames alone."""

    view_timeout_ns: int  # a vehicle unheard for longer than this is forgotten
    policy: FlagPolicy = "record"  # what a flagged sender's frames count for
    t_ns: int = 0
    vehicles: dict[str, HeardVehicle] = field(default_factory=dict)
    ev_requests: dict[str, EvRequest] = field(default_factory=dict)  # newest per EV
    new_ev_requests: list[EvRequest] = field(default_factory=list)  # arrived this step
    ev_clears: list[EvClear] = field(default_factory=list)  # arrived this step
    flagged: frozenset[str] = frozenset()  # senders flagged by misbehaviour detection
    # Newest EvRequest/EvClear sequence number applied per EV: a late (reordered) frame
    # must not undo a newer request or clear.
    _ev_seq: dict[str, int] = field(default_factory=dict)

    def update(self, t_ns: int, inbox: tuple[Frame, ...],
               flagged: frozenset[str] = frozenset()) -> None:
        self.t_ns = t_ns
        self.new_ev_requests = []
        self.ev_clears = []
        self.flagged = flagged if self.policy != "record" else frozenset()
        for frame in inbox:
            if isinstance(frame, Beacon):
                if self.policy == "ignore" and frame.sender_id in self.flagged:
                    continue
                known = self.vehicles.get(frame.sender_id)
                if known is None or frame.seq > known.beacon.seq:
                    self.vehicles[frame.sender_id] = HeardVehicle(frame, t_ns)
            elif isinstance(frame, EvRequest | EvClear):
                if isinstance(frame, EvRequest) and frame.sender_id in self.flagged:
                    continue  # no priority for a flagged sender
                if frame.seq <= self._ev_seq.get(frame.sender_id, -1):
                    continue  # older than what we already know of this EV
                self._ev_seq[frame.sender_id] = frame.seq
                if isinstance(frame, EvRequest):
                    self.ev_requests[frame.sender_id] = frame
                    self.new_ev_requests.append(frame)
                else:
                    self.ev_requests.pop(frame.sender_id, None)
                    self.ev_clears.append(frame)
        stale = [v for v, h in self.vehicles.items() if h.age_ns(t_ns) > self.view_timeout_ns]
        for vehicle_id in stale:
            del self.vehicles[vehicle_id]
        if self.flagged:
            self._apply_flags()

    def _apply_flags(self) -> None:
        for vehicle_id in self.flagged & self.ev_requests.keys():
            del self.ev_requests[vehicle_id]
        for vehicle_id in self.flagged & self.vehicles.keys():
            if self.policy == "ignore":
                del self.vehicles[vehicle_id]
            elif not self.vehicles[vehicle_id].flagged:
                heard = self.vehicles[vehicle_id]
                self.vehicles[vehicle_id] = HeardVehicle(heard.beacon, heard.received_t_ns,
                                                         flagged=True)
