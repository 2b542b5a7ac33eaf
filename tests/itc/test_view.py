"""The ITC's view: built only from received frames."""

from __future__ import annotations

from itc.view import ItcView
from tests import factories as f

S = f.NS_PER_S
STEP = f.STEP_NS


def test_keeps_the_newest_beacon_per_vehicle() -> None:
    view = ItcView(view_timeout_ns=S)
    b0 = f.beacon("v1", seq=0, t_ns=0, speed_mps=10.0)
    b1 = f.beacon("v1", seq=1, t_ns=STEP, speed_mps=9.0)
    b2 = f.beacon("v1", seq=2, t_ns=2 * STEP, speed_mps=8.0)
    other = f.beacon("v2", seq=0, t_ns=STEP, xy=(50.0, 0.0))
    view.update(2 * STEP, (b1, other, b0))  # b0 arrived after b1 (jitter): b1 stays
    assert view.vehicles["v1"].beacon == b1
    assert view.vehicles["v2"].beacon == other
    view.update(3 * STEP, (b2,))
    assert view.vehicles["v1"].beacon == b2
    assert view.vehicles["v1"].received_t_ns == 3 * STEP
    assert view.vehicles["v1"].age_ns(4 * STEP) == 2 * STEP
    view.update(4 * STEP, (b1,))  # a late duplicate does not roll the view back
    assert view.vehicles["v1"].beacon == b2
    assert view.t_ns == 4 * STEP


def test_forgets_a_vehicle_after_the_timeout() -> None:
    view = ItcView(view_timeout_ns=S)
    view.update(0, (f.beacon("v1", t_ns=0), f.beacon("v2", t_ns=0)))
    view.update(5 * STEP, (f.beacon("v2", seq=1, t_ns=5 * STEP),))
    view.update(S, ())
    assert set(view.vehicles) == {"v1", "v2"}  # v1 is exactly 1 s old: still known
    view.update(S + STEP, ())
    assert set(view.vehicles) == {"v2"}
    view.update(S + 6 * STEP, ())
    assert view.vehicles == {}


def test_evs_are_recognised_by_station_type_not_by_id() -> None:
    view = ItcView(view_timeout_ns=S)
    view.update(0, (
        f.beacon("ambulance7", station="ev"),
        f.beacon("ev_lookalike", station="car", xy=(10.0, 0.0)),
        f.beacon("v3", xy=(20.0, 0.0)),
    ))
    assert {v for v, h in view.vehicles.items() if h.is_ev} == {"ambulance7"}


def test_records_ev_requests_and_clears() -> None:
    view = ItcView(view_timeout_ns=S)
    r0 = f.ev_request("ev1", seq=0, t_ns=0)
    view.update(STEP, (r0,))
    assert view.ev_requests == {"ev1": r0}
    assert view.new_ev_requests == [r0]
    view.update(2 * STEP, ())
    assert view.ev_requests == {"ev1": r0}  # still pending
    assert view.new_ev_requests == []  # but nothing new this step
    r1 = f.ev_request("ev1", seq=5, t_ns=5 * STEP)
    r2 = f.ev_request("ev2", seq=0, t_ns=5 * STEP)
    view.update(6 * STEP, (r1, r2))
    assert view.ev_requests == {"ev1": r1, "ev2": r2}
    assert view.new_ev_requests == [r1, r2]
    clear = f.ev_clear("ev1", seq=9, t_ns=9 * STEP)
    view.update(10 * STEP, (clear,))
    assert view.ev_requests == {"ev2": r2}
    assert view.ev_clears == [clear]
    view.update(11 * STEP, ())
    assert view.ev_clears == []


def test_frames_the_itc_does_not_use_leave_the_view_alone() -> None:
    view = ItcView(view_timeout_ns=S)
    view.update(STEP, (f.signal_state(), f.reservation(), f.ev_ack()))
    assert (view.vehicles, view.ev_requests, view.ev_clears) == ({}, {}, [])


def test_a_late_ev_request_does_not_undo_a_newer_clear_or_request() -> None:
    # With jitter (or the reordering faults to come) an older EvRequest can arrive after the
    # EV's EvClear, or after a newer EvRequest. Beacons are compared by seq; EV frames must be
    # too, or the ITC keeps a priority for an EV that has already crossed.
    view = ItcView(view_timeout_ns=S)
    newer = f.ev_request("ev1", seq=7, t_ns=7 * STEP)
    older = f.ev_request("ev1", seq=5, t_ns=5 * STEP)
    view.update(8 * STEP, (newer,))
    view.update(9 * STEP, (older,))
    assert view.ev_requests == {"ev1": newer}
    view.update(12 * STEP, (f.ev_clear("ev1", seq=11, t_ns=11 * STEP),))
    view.update(13 * STEP, (f.ev_request("ev1", seq=10, t_ns=10 * STEP),))
    assert view.ev_requests == {}


# -- misbehaviour detection's flagged senders (docs/detection.md) ----------------------
def test_ignore_forgets_a_flagged_sender_and_takes_none_of_its_frames() -> None:
    view = ItcView(view_timeout_ns=S, policy="ignore")
    view.update(0, (f.beacon("liar", station="ev"), f.beacon("v2", xy=(10.0, 0.0)),
                    f.ev_request("liar")))
    assert set(view.vehicles) == {"liar", "v2"} and set(view.ev_requests) == {"liar"}
    view.update(STEP, (f.beacon("liar", seq=1, t_ns=STEP, station="ev"),
                       f.ev_request("liar", seq=1, t_ns=STEP)), flagged=frozenset({"liar"}))
    assert set(view.vehicles) == {"v2"}
    assert view.ev_requests == {} and view.new_ev_requests == []
    # cleared: its next beacon counts again
    view.update(2 * STEP, (f.beacon("liar", seq=2, t_ns=2 * STEP, station="ev"),))
    assert view.vehicles["liar"].is_ev


def test_obstacle_keeps_a_flagged_sender_but_never_as_an_ev() -> None:
    view = ItcView(view_timeout_ns=S, policy="obstacle")
    liar = f.beacon("liar", station="ev")
    view.update(0, (liar, f.ev_request("liar")), flagged=frozenset({"liar"}))
    assert view.vehicles["liar"].beacon == liar  # planned for where it says it is
    assert not view.vehicles["liar"].is_ev
    assert view.ev_requests == {} and view.new_ev_requests == []
    view.update(STEP, (f.ev_request("liar", seq=1, t_ns=STEP),), flagged=frozenset({"liar"}))
    assert view.new_ev_requests == [] and not view.vehicles["liar"].is_ev
    view.update(2 * STEP, (f.beacon("liar", seq=1, t_ns=2 * STEP, station="ev"),))
    assert view.vehicles["liar"].is_ev  # no longer flagged


def test_record_changes_nothing() -> None:
    view = ItcView(view_timeout_ns=S)  # policy "record"
    view.update(0, (f.beacon("liar", station="ev"), f.ev_request("liar")),
                flagged=frozenset({"liar"}))
    assert view.vehicles["liar"].is_ev and set(view.ev_requests) == {"liar"}
    assert view.flagged == frozenset()
