"""Configuration of the intersection side: the ITC and its controllers."""

from __future__ import annotations

from typing import Annotated

import msgspec

from comms.quantities import NonNegative, Positive
from itc.misbehaviour import DetectionConfig

PlatoonSize = Annotated[int, msgspec.Meta(ge=1, le=50)]


class FixedTimeConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A two-phase (N-S, E-W) fixed-time plan."""

    green_s: Positive = 30.0  # per phase; a common urban cycle is 60-90 s
    yellow_s: Positive = 3.0  # ITE guidance for 50 km/h approaches is about 3 s
    all_red_s: NonNegative = 2.0  # clearance between conflicting greens



class EtlsaConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """ETLSA (Bani Younes and Boukerche 2017): an adaptive light fed by beacons."""

    # Only beacons of vehicles within this distance of their stop line are counted (the
    # paper's "ready area"; here the ITC's control zone, inside the 300 m radio range).
    ready_area_m: Positive = 200.0
    # Green of a phase: start-up lost time + saturation headway x vehicles to serve, within
    # [g_min, g_max]. 2 s lost time and 1.9 s headway (1900 pc/h/ln) are the HCM base values.
    startup_lost_s: NonNegative = 2.0
    sat_headway_s: Positive = 1.9
    g_min_s: Positive = 5.0  # the common minimum green of a through phase (Signal Timing Manual)
    g_max_s: Positive = 50.0  # a through phase's maximum green (Signal Timing Manual: 30-60 s)
    yellow_s: Positive = 3.0  # as in `fixed`
    all_red_s: NonNegative = 2.0  # as in `fixed`
    queue_speed_mps: Positive = 1.4  # slower than this (5 km/h) a vehicle counts as queued
    # Starvation guard: a red phase whose longest-waiting vehicle has waited this long (time at
    # < 0.1 m/s, as the beacons tell it) is served next, whatever the demand elsewhere.
    max_wait_s: Positive = 60.0
    ev_hold_max_s: Positive = 60.0  # an EV's green is held at most this long (a stuck EV)

    def __post_init__(self) -> None:
        if self.g_max_s < self.g_min_s:
            raise ValueError(f"g_max_s ({self.g_max_s}) must be >= g_min_s ({self.g_min_s})")


class ItcConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The ITC at the road-side unit, and the VTL+EV planner's parameters."""

    # Control zone: vehicles within this distance of the stop line are planned. Inside the
    # ~300 m range in which urban 802.11p is reliable.
    zone_radius_m: Positive = 200.0
    view_timeout_s: Positive = 1.0  # forget a vehicle not heard for this long (10 missed beacons)
    spat_interval_s: Positive = 1.0  # SignalState is broadcast this often and on every change
    # An ITC made anew after a restart (its state lost) starts its light with every link
    # yellow, then all red, as `fixed`'s change of phase: it does not know what was shown.
    restart_yellow_s: Positive = 3.0
    restart_all_red_s: NonNegative = 2.0
    fixed: FixedTimeConfig = FixedTimeConfig()
    etlsa: EtlsaConfig = EtlsaConfig()
    # Misbehaviour detection on the beacons it receives, and what it does with a flagged
    # sender (docs/detection.md); off by default
    detection: DetectionConfig = DetectionConfig()

    # -- VTL+EV (controller vtl-ev) ------------------------------------------------
    max_platoon_size: PlatoonSize = 12  # the paper's cap (a ~35 m platoon crosses in one slot)
    merge_gap_m: Positive = 25.0  # a vehicle this close behind a platoon's tail joins it
    split_gap_m: Positive = 50.0  # a member this far behind the one ahead is split off
    # Time headway between platoon members at the stop line: SUMO Krauss tau (1 s) plus
    # the time to cover length + min gap (7.5 m) at the 50 km/h limit.
    member_headway_s: Positive = 1.6
    # Gap between conflicting platoons in a conflict zone, on top of windows that already
    # bound entry and exit pessimistically. Measured (short, seeds 1-4, turns at their
    # speed): with 0.5 s the smallest post-encroachment time was 1.4 s, no collision.
    clearance_buffer_s: NonNegative = 0.5
    zone_margin_m: NonNegative = 1.0  # added before and after each conflict zone of two paths
    plan_slack_s: NonNegative = 0.5  # a slot is never earlier than the earliest arrival + this
    late_tolerance_s: NonNegative = 0.5  # a member may enter this long after its own time
    # How late a member is budgeted to be in the table's windows of its conflict zones and
    # its slot's clear time (at most late_tolerance_s). A member that will be later than
    # this and is not re-planned for it (still within the tolerance, or unable to stop)
    # has its platoon's block grown to cover its real arrival (its late report, or its
    # beacon's state). Measured (`vtl replay arrivals`, short seed 1): 99 % of crossings
    # within 0.13 s of their time, the latest 0.21 s with 0.3 s (0.44 s with 0.5 s).
    # 0.3 s: on `short` seeds 1-2, clean and at 20 % loss, it serves no less than 0.5 s
    # (more on three of the four), and the EVs of the 1000 pcu/lane/h peak still do not
    # halt; 0.2 s serves a little more but one of those EVs halts (docs/vtl-ev.md).
    window_late_s: NonNegative = 0.3
    # The fleet's limits (the lowest acceleration, the hardest braking, the top speed) are
    # not set here: the ITC is told them from the vehicle types (kinematics.fleet_limits),
    # and caps the speed by the approaches' limits. A turn's internal lanes are slower
    # (netconvert: ~6.5 m/s right, ~9.3 m/s left) and SUMO brakes a turning vehicle to that
    # speed before the line at the hardest braking: its soonest arrival is planned so. A
    # vehicle early for its slot brakes at up to that rate to wait (to a halt at worst)
    # and accelerates to the line at the lowest acceleration: the lowest speed at the line
    # a slot counts on (kinematics.line_speed_floor) assumes the longest such braking.
    plan_decel_mps2: Positive = 3.0  # comfortable braking for plans (vehicles can do 4.5)
    # A platoon is first planned once its leader could reach the line within this time:
    # deciding later sees more platoons at once (better batching) and still leaves the
    # vehicle time before its fail-safe braking would begin (~30 m at 50 km/h).
    grant_horizon_s: Positive = 5.0
    reservation_refresh_s: Positive = 0.5  # resend a reservation until the beacons confirm it
    # EV priority ends at the latest once the EV has not been heard on its approach (nor
    # asking) for this long: it is gone and its EvClear was lost.
    ev_timeout_s: Positive = 60.0
    # An EV heard this close to the stop line but beyond the zone already has its lane's
    # platoons go first: at high volumes the queue ahead of it reaches out of the zone.
    # 0 (or anything up to zone_radius_m): EV priority starts in the zone, as in the
    # paper. 300 m, the radio's reach (channel.range_m), gives EVs the most; it costs the
    # others (docs/vtl-ev.md has the figures).
    ev_lane_priority_m: NonNegative = 0.0

    def __post_init__(self) -> None:
        if self.window_late_s > self.late_tolerance_s:
            raise ValueError(f"window_late_s ({self.window_late_s}) must be <= "
                             f"late_tolerance_s ({self.late_tolerance_s})")
        if self.split_gap_m < self.merge_gap_m:
            raise ValueError(f"split_gap_m ({self.split_gap_m}) must be >= merge_gap_m "
                             f"({self.merge_gap_m})")
