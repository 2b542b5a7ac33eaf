"""The virtual lights a car has heard, and what its display shows of them (vtl-pic).

Under loss two leaders can each run a light without hearing the other: a split
brain, with a green of one conflicting with a green of the other. A car cannot
tell which of them is right, and every car obeys what it heard itself, so a car
that obeyed only the newest frame could go on one light's green while another car
goes on the other's (docs/baselines.md, "Two lights"). So a car keeps the newest
frame of every sender and shows, link by link, a green only where every live light
that lets something go agrees on it: a link green in one and not in another shows
yellow (stop before the line if it can, as at a light turning yellow), and a halt
on such a link is a fail-safe stop. A light is live for `light_timeout_s` after it
was sent (not after it arrived: a frame that took 500 ms lives 500 ms less), and a
green is shown only up to the change the frame announced.

A fresh light's start-up (every link yellow: it does not know what was shown) lets
nothing go and yields to any other light it hears (agents.vtl_pic): while a car
holds a live light that is past its start-up, a start-up frame does not replace it.
"""

from __future__ import annotations

from agents.virtual_light import HELD
from comms.frames import SignalState


def grants(state: str) -> bool:
    """Whether a link-state string lets some movement go."""
    return "G" in state or "g" in state


def starting_up(state: str) -> bool:
    """Whether it is a fresh light's start-up: every link yellow (a yellow of the cycle
    ends the greens of one axis only, the other stays red)."""
    return bool(state) and state.count("y") == len(state)


def shown_at(state: str, ends_ns: int, t_ns: int) -> str:
    """A light's states at t_ns: a green whose announced end has passed shows as the
    yellow it has turned into by then (no later frame has been heard)."""
    if ends_ns != HELD and t_ns >= ends_ns and grants(state):
        return state.replace("G", "y").replace("g", "y")
    return state


def is_newer(frame: SignalState, known: SignalState | None) -> bool:
    """Whether a light frame is newer than the one known: a later send time; of two sent
    at once, the smaller sender's (the rule by which two leaders settle)."""
    if known is None:
        return True
    return (frame.send_t_ns, known.sender_id) > (known.send_t_ns, frame.sender_id)


def agree(base: str, others: list[str]) -> tuple[str, frozenset[int]]:
    """`base`, with each of its green links that another granting light does not show
    green turned yellow (a 'G' that another shows 'g' turns 'g': it yields then);
    and the links so turned yellow."""
    rivals = [o for o in others if grants(o)]
    if not rivals:
        return base, frozenset()
    chars = list(base)
    vetoed: set[int] = set()
    for i, c in enumerate(base):
        if c not in "Gg":
            continue
        theirs = [o[i] for o in rivals]
        if any(x not in "Gg" for x in theirs):
            chars[i] = "y"
            vetoed.add(i)
        elif "g" in theirs:
            chars[i] = "g"
    return "".join(chars), frozenset(vetoed)


class HeardLights:
    """The newest SignalState of each sender at one junction, while live."""

    def __init__(self, tls_id: str, timeout_ns: int) -> None:
        self.tls_id = tls_id
        self.timeout_ns = timeout_ns
        self._newest: dict[str, SignalState] = {}

    def heard(self, frame: SignalState) -> None:
        if frame.tls_id == self.tls_id and frame.send_t_ns > self._sent_ns(frame.sender_id):
            self._newest[frame.sender_id] = frame

    def _sent_ns(self, sender_id: str) -> int:
        known = self._newest.get(sender_id)
        return -1 if known is None else known.send_t_ns

    def live(self, t_ns: int) -> list[SignalState]:
        """The frames heard within the timeout (the others are forgotten)."""
        dead = [s for s, f in self._newest.items() if t_ns - f.send_t_ns > self.timeout_ns]
        for sender in dead:
            del self._newest[sender]
        return list(self._newest.values())

    def display(self, t_ns: int, own: str | None = None) -> tuple[str, frozenset[int]]:
        """(what the display shows, the links held yellow because two lights disagree).

        The newest live light (one past its start-up, if any), or `own`, the states of
        the light the car runs itself while it leads; "" when there is none."""
        frames = self.live(t_ns)
        if own is not None:
            return agree(own, [shown_at(f.state, f.next_change_t_ns, t_ns) for f in frames])
        base: SignalState | None = None
        for f in [f for f in frames if not starting_up(f.state)] or frames:
            if is_newer(f, base):
                base = f
        if base is None:
            return "", frozenset()
        return agree(shown_at(base.state, base.next_change_t_ns, t_ns),
                     [shown_at(f.state, f.next_change_t_ns, t_ns) for f in frames
                      if f is not base])
