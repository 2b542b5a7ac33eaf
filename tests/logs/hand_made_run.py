"""A few steps of a run written by hand, in the recorder's order, for the replay tests.

The junction of tests.factories (centre (0, 0), four one-lane approaches, a light C), a
car v1 coming south on N_in and an EV e1 coming north on S_in. At 0.1 s the ITC sends
v1 a reservation (p1, valid until 0.35 s), delivered at 0.2 s; v1 crosses the stop line
between 0.2 s and 0.3 s and has left after 0.4 s. Each step v1 sends a beacon, delivered
to the ITC; e1's beacon of 0.2 s is lost.
"""

from __future__ import annotations

from pathlib import Path

import msgspec

from comms.frames import AnyFrame
from logs import records as rec
from logs.recorder import Recorder
from tests import factories

STEP_NS = 100_000_000
NS_PER_S = 1_000_000_000
ZONE_M = 150.0
V1_LENGTH_M = 4.0
RESERVATION = factories.reservation(dest=("v1",), seq=0, t_ns=STEP_NS, platoon_id="p1",
                                    arrive_t_ns=3 * STEP_NS, valid_until_ns=int(3.5 * STEP_NS),
                                    revision=7)

Record = tuple[str, msgspec.Struct, int]


def setup(controller: str = "vtl-ev") -> rec.RunSetup:
    return rec.RunSetup(run_name="hand-made", controller=controller, seed=1, step_ns=STEP_NS,
                        segments_s=(1.0,), segments_pcu_per_lane_h=(400.0,),
                        zone_radius_m=ZONE_M, inbound_lanes=4,
                        pcu_by_type={"car": 1.0, "ev": 1.0})


def lanes() -> list[rec.LaneShape]:
    """The four approach lanes, 200 m long up to 10 m from the centre."""
    ends = {"N_in": ((0.0, 210.0), (0.0, 10.0)), "E_in": ((210.0, 0.0), (10.0, 0.0)),
            "S_in": ((0.0, -210.0), (0.0, -10.0)), "W_in": ((-210.0, 0.0), (-10.0, 0.0))}
    return [rec.LaneShape(lane_id=f"{edge}_0", edge_id=edge, shape=list(shape), width_m=3.2,
                          speed_mps=13.89) for edge, shape in ends.items()]


def junction() -> rec.JunctionRecord:
    return rec.JunctionRecord(junction=factories.junction_map(), conflict_zones=[],
                              lanes=lanes())


def truth(k: int, rows: list[tuple[str, float, float, float, float, str, float]],
          ) -> rec.GroundTruth:
    """rows: (id, x, y, heading, speed, lane, dist to the stop line)."""
    return rec.GroundTruth(
        k=k, ids=[r[0] for r in rows], x_m=[r[1] for r in rows], y_m=[r[2] for r in rows],
        heading_deg=[r[3] for r in rows], speed_mps=[r[4] for r in rows],
        accel_mps2=[0.0] * len(rows), lane_id=[r[5] for r in rows],
        lane_pos_m=[0.0] * len(rows), dist_to_stop_m=[r[6] for r in rows])


def _tx(*frames: AnyFrame) -> rec.Transmitted:
    return rec.Transmitted(frames=list(frames))


def records(with_map: bool = True, light: bool = False) -> list[Record]:
    t1, t2, t3, t4 = STEP_NS, 2 * STEP_NS, 3 * STEP_NS, 4 * STEP_NS
    car = msgspec.structs.replace(factories.spawn("v1"), length_m=V1_LENGTH_M)
    ev = factories.spawn("e1", station="ev", route=("S_in", "N_out"))
    out: list[Record] = [("/run/setup", setup(), 0)]
    if with_map:
        out.append(("/map/junction", junction(), 0))
    out += [
        ("/sim/departed", rec.Departed(vehicles=[car, ev]), t1),
        ("/sim/ground_truth", truth(1, [("v1", 0.0, 12.0, 180.0, 10.0, "N_in_0", 2.0),
                                        ("e1", 0.0, -100.0, 0.0, 15.0, "S_in_0", 90.0)]), t1),
    ]
    if light:
        out.append(("/sim/light", rec.LightState(tls_id="C", state=factories.NS_GREEN), t1))
    out += [
        ("/v2x/tx", _tx(RESERVATION, factories.beacon("v1", 0, t1, (0.0, 12.0))), t1),
        ("/sim/ground_truth", truth(2, [("v1", 0.0, 11.0, 180.0, 10.0, "N_in_0", 1.0),
                                        ("e1", 0.0, -98.5, 0.0, 15.0, "S_in_0", 88.5)]), t2),
        ("/v2x/tx", _tx(factories.beacon("e1", 0, t2, (0.0, -98.5), station="ev"),
                        factories.beacon("v1", 1, t2, (0.0, 11.0))), t2),
        ("/v2x/delivered", rec.Delivered(frame_type=["Beacon", "Reservation"],
                                         sender=["v1", "itc"], seq=[0, 0],
                                         receiver=["itc", "v1"],
                                         latency_ns=[2_000_000, 3_000_000]), t2),
        ("/v2x/dropped", rec.Dropped(frame_type=["Beacon"], sender=["e1"], seq=[0],
                                     receiver=["itc"], reason=["loss"]), t2),
    ]
    if light:
        out.append(("/sim/light", rec.LightState(tls_id="C", state=factories.NS_YELLOW), t2))
    out += [
        ("/sim/ground_truth", truth(3, [("v1", 0.0, 10.0, 180.0, 10.0, ":C_1_0", -1.0),
                                        ("e1", 0.0, -97.0, 0.0, 15.0, "S_in_0", 87.0)]), t3),
        ("/agents/log", rec.AgentLogs(logs=[]), t3),
        ("/v2x/delivered", rec.Delivered(frame_type=["Beacon"], sender=["v1"], seq=[1],
                                         receiver=["itc"], latency_ns=[2_000_000]), t3),
        ("/sim/ground_truth", truth(4, [("e1", 0.0, -95.5, 0.0, 15.0, "S_in_0", 85.5)]), t4),
        ("/sim/arrived", rec.Arrived(ids=["v1"]), t4),
        ("/run/progress", rec.Progress(segment=rec.RUN_ENDED, wall_s=0.5), t4),
    ]
    return out


def write(path: Path, with_map: bool = True, light: bool = False) -> Path:
    recorder = Recorder(path)
    for topic, record, t_ns in records(with_map, light):
        recorder.write(topic, record, t_ns)
    recorder.write_summary({}, 4 * STEP_NS)  # after the end: a run that ended
    recorder.finish()
    return path
