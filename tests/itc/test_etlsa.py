"""ETLSA: flows from beacons, phase choice, green time, EV pre-emption (hand-made frames)."""

from __future__ import annotations

import msgspec

from comms.frames import EvAck, Frame, SignalState
from comms.radio import Radio
from comms.signal_groups import approach_state
from itc.config import EtlsaConfig, ItcConfig
from itc.etlsa import (
    EtlsaController,
    PhaseDemand,
    choose_next,
    green_time_s,
    transition_states,
)
from itc.view import ItcView
from tests import factories as f

S = f.NS_PER_S
STEP = f.STEP_NS
CFG = EtlsaConfig(g_min_s=5.0, g_max_s=20.0, yellow_s=3.0, all_red_s=2.0, startup_lost_s=2.0,
                  sat_headway_s=2.0, max_wait_s=30.0)
CONFIG = ItcConfig(etlsa=CFG)
# Positions only matter for the header; the ready area is judged by dist_to_stop_m.
WEST_XY = (-50.0, 0.0)


def _demand(axis: str, density: float, queued: int = 0, wait_s: float = 0.0,
            to_serve: int = 0) -> PhaseDemand:
    return PhaseDemand(axis, density, queued, wait_s, to_serve)


def _queued_east(k: int, n: int) -> tuple[Frame, ...]:
    """n halted vehicles queued on E_in, 7.5 m apart, beaconing at step k."""
    return tuple(
        f.beacon(f"e{i}", seq=k, t_ns=k * STEP, xy=(10.0 + 7.5 * i, 0.0), lane_id="E_in_0",
                 dist_to_stop_m=1.0 + 7.5 * i, speed_mps=0.0, heading_deg=270.0,
                 next_edge_id="W_out")
        for i in range(n)
    )


class _Run:
    def __init__(self, config: ItcConfig = CONFIG) -> None:
        self.c = EtlsaController(f.junction_map(), config, STEP)
        self.view = ItcView(view_timeout_ns=S)
        self.radio = Radio("itc", "rsu")
        self.lights: list[tuple[float, str]] = []
        self.frames: list[tuple[float, Frame]] = []

    def step(self, k: int, inbox: tuple[Frame, ...] = ()) -> None:
        self.view.update(k * STEP, inbox)
        d = self.c.step(self.view, self.radio, (0.0, 0.0))
        if d.light_state is not None:
            self.lights.append((round(k * STEP / S, 1), d.light_state))
        self.frames += [(round(k * STEP / S, 1), x) for x in d.frames]


def test_green_time_is_lost_time_plus_headway_per_vehicle_within_bounds() -> None:
    assert green_time_s(CFG, 0) == 5.0  # G_min
    assert green_time_s(CFG, 4) == 10.0  # 2 + 2 x 4
    assert green_time_s(CFG, 50) == 20.0  # G_max


def test_highest_density_wins_ties_keep_the_current_phase() -> None:
    ns, ew = _demand("NS", 40.0), _demand("EW", 60.0)
    assert choose_next(CFG, {"NS": ns, "EW": ew}, "NS", 6.0) == ("EW", "demand")
    assert choose_next(CFG, {"NS": ew, "EW": ns}, "NS", 6.0)[0] == "EW"
    tie = {"NS": _demand("NS", 40.0), "EW": _demand("EW", 40.0)}
    assert choose_next(CFG, tie, "EW", 6.0) == ("EW", "demand")
    nothing = {"NS": _demand("NS", 0.0), "EW": _demand("EW", 0.0)}
    assert choose_next(CFG, nothing, "NS", 6.0) == ("NS", "no_demand")


def test_starvation_guard_and_max_green() -> None:
    busy, starving = _demand("NS", 200.0), _demand("EW", 5.0, queued=1, wait_s=31.0)
    assert choose_next(CFG, {"NS": busy, "EW": starving}, "NS", 6.0) == ("EW", "starvation")
    light = _demand("EW", 5.0, queued=1, wait_s=3.0)
    assert choose_next(CFG, {"NS": busy, "EW": light}, "NS", 6.0) == ("NS", "demand")
    assert choose_next(CFG, {"NS": busy, "EW": light}, "NS", 20.0) == ("EW", "max_green")


def test_flows_count_only_the_ready_area() -> None:
    run = _Run(ItcConfig(etlsa=EtlsaConfig(ready_area_m=100.0)))
    far = f.beacon("far", lane_id="N_in_0", dist_to_stop_m=150.0)
    near = f.beacon("near", lane_id="N_in_0", dist_to_stop_m=20.0, speed_mps=0.0)
    past = f.beacon("past", lane_id=":C_1_0", dist_to_stop_m=-1.0)
    run.step(0, (far, near, past))
    flows = {fl.lane_id: fl for fl in run.c.flows(run.view)}
    assert (flows["N_in_0"].vehicles, flows["N_in_0"].queued) == (1, 1)
    assert flows["N_in_0"].density_veh_per_km == 10.0  # 1 vehicle per 100 m
    assert sum(fl.vehicles for fl in flows.values()) == 1


def test_wait_is_halted_time_since_the_vehicle_last_moved() -> None:
    run = _Run()
    for k in range(11):  # halted for 1 s, beacons every step
        run.step(k, (f.beacon("v", seq=k, t_ns=k * STEP, speed_mps=0.0),))
    flow = {fl.lane_id: fl for fl in run.c.flows(run.view)}["N_in_0"]
    assert abs(flow.longest_wait_s - 1.0) < 1e-9
    run.step(11, (f.beacon("v", seq=11, t_ns=11 * STEP, speed_mps=2.0),))
    assert {fl.lane_id: fl for fl in run.c.flows(run.view)}["N_in_0"].longest_wait_s == 0.0


def test_queue_on_red_gets_the_next_green_for_its_vehicles() -> None:
    run = _Run()
    for k in range(200):  # 20 s, 4 vehicles queued on E_in all along, none on N-S
        run.step(k, _queued_east(k, 4))
    # NS green until G_min, yellow 3 s, all-red 2 s, then EW for 2 + 2 x 4 = 10 s.
    assert run.lights[:4] == [(0.0, f.NS_GREEN), (5.0, f.NS_YELLOW), (8.0, f.ALL_RED),
                              (10.0, f.EW_GREEN)]
    assert run.c.ends_ns == 20 * S
    spats = [x for _, x in run.frames if isinstance(x, SignalState)]
    assert spats[-1].state == f.EW_GREEN and spats[-1].phase == 3


def test_ev_cuts_a_conflicting_green_at_g_min_and_is_held_until_it_passed() -> None:
    run = _Run()
    ev_lane = dict(lane_id="W_in_0", heading_deg=90.0, next_edge_id="E_out", speed_mps=0.0,
                   station="ev")
    for k in range(300):
        t = k * STEP
        inbox: list[Frame] = []
        if k == 10:  # 1 s: its request, inside the ready area
            inbox.append(msgspec.structs.replace(f.ev_request("ev1", seq=0, t_ns=t),
                                                 lane_id="W_in_0", dist_to_stop_m=50.0))
        if k >= 10:
            crossed = k >= 250  # 25 s: it is on the junction
            inbox.append(f.beacon("ev1", seq=k, t_ns=t, xy=WEST_XY,
                                  dist_to_stop_m=-1.0 if crossed else 50.0,
                                  **{**ev_lane, "lane_id": ":C_9_0" if crossed else "W_in_0"}))
        run.step(k, tuple(inbox))
    west_only = approach_state(f.junction_map(), "W_in")
    assert west_only == "rrrrrrrrrGGG"
    yellow, all_red = transition_states(f.NS_GREEN, west_only)
    assert run.lights[:4] == [(0.0, f.NS_GREEN), (5.0, yellow), (8.0, all_red), (10.0, west_only)]
    # Held far beyond G_max (20 s) while the EV is in the ready area; released once it crossed.
    assert run.lights[4][0] == 25.0 and run.lights[4][1] != west_only
    acks = [x for _, x in run.frames if isinstance(x, EvAck)]
    assert [(a.ev_id, a.request_seq, a.dest) for a in acks] == [("ev1", 0, ("ev1",))]


def test_several_evs_are_served_in_the_order_they_arrived() -> None:
    run = _Run()
    jmap = f.junction_map()
    for k in range(300):
        t = k * STEP
        w_crossed = k >= 150  # ev_w reaches the junction at 15 s
        inbox = [f.beacon("ev_w", seq=k, t_ns=t, lane_id=":C_9_0" if w_crossed else "W_in_0",
                          dist_to_stop_m=-1.0 if w_crossed else 80.0, speed_mps=0.0,
                          station="ev")]
        if k >= 5:  # ev_e is nearer the line but came later
            inbox.append(f.beacon("ev_e", seq=k, t_ns=t, lane_id="E_in_0", dist_to_stop_m=30.0,
                                  speed_mps=0.0, station="ev"))
        run.step(k, tuple(inbox))
    greens = [(t, s) for t, s in run.lights if "G" in s]
    assert greens == [(0.0, f.NS_GREEN), (10.0, approach_state(jmap, "W_in")),
                      (20.0, approach_state(jmap, "E_in"))]  # 15 s + yellow + all-red


def test_transition_keeps_common_links_green() -> None:
    west_only = approach_state(f.junction_map(), "W_in")
    yellow, all_red = transition_states(f.EW_GREEN, west_only)
    # W_in right and straight stay green; its permissive left ('g') becomes protected via y/r.
    assert yellow == "rrryyyrrrGGy"
    assert all_red == "rrrrrrrrrGGr"

