"""The Foxglove scene converter fed a hand-made run: what each message holds, read back
through Foxglove's official schemas (tests.logs.foxglove_decode)."""

from __future__ import annotations

import math
from typing import Any

import jsonschema
import msgspec
import pytest

from logs import foxglove_shapes as shapes
from logs import records as rec
from logs.foxglove_scene import (
    MissingMap,
    SceneConverter,
    SceneMessage,
    VehicleStatus,
    frame_sampled,
    status_schema,
)
from logs.foxglove_topics import (
    TOPIC_FRAMES,
    TOPIC_JUNCTION,
    TOPIC_STATE,
    TOPIC_TF,
    TOPIC_VEHICLES,
)
from logs.reservation_book import ReservationBook
from tests import factories
from tests.logs import hand_made_run as run
from tests.logs.foxglove_decode import decode


def converted(share: float = 1.0, records: list[run.Record] | None = None,
              **kwargs: Any) -> list[SceneMessage]:
    conv = SceneConverter(frames_share=share, **kwargs)
    out: list[SceneMessage] = []
    for topic, record, t_ns in records if records is not None else run.records():
        out += conv.feed(topic, record, t_ns)
    return out + conv.finish()


def on(topic: str, messages: list[SceneMessage]) -> list[tuple[int, Any]]:
    """(log time, message decoded) of one topic."""
    return [(m.log_time_ns, m.message if topic == TOPIC_STATE else decode(m.message))
            for m in messages if m.topic == topic]


def entity(update: dict[str, Any], entity_id: str) -> dict[str, Any]:
    (found,) = [e for e in update.get("entities", []) if e["id"] == entity_id]
    return found


def xyz(v: dict[str, float]) -> tuple[float, float, float]:
    return v.get("x", 0.0), v.get("y", 0.0), v.get("z", 0.0)


def yaw_deg(q: dict[str, float]) -> float:
    return math.degrees(2 * math.atan2(q.get("z", 0.0), q.get("w", 0.0)))


def color(c: dict[str, float]) -> tuple[float, float, float]:
    return round(c.get("r", 0.0), 3), round(c.get("g", 0.0), 3), round(c.get("b", 0.0), 3)


def rgb(c: Any) -> tuple[float, float, float]:
    return color(decode(c))


def test_the_static_scene_comes_once_at_the_start_with_the_junction_frame() -> None:
    messages = converted()
    (tf,) = on(TOPIC_TF, messages)
    (scene,) = on(TOPIC_JUNCTION, messages)
    assert tf[0] == scene[0] == 0
    assert tf[1]["parent_frame_id"] == "network" and tf[1]["child_frame_id"] == "junction"
    assert xyz(tf[1].get("translation", {})) == (0.0, 0.0, 0.0)
    update = scene[1]
    lanes = entity(update, "lanes")
    assert len(lanes["lines"]) == 4
    assert {ln["thickness"] for ln in lanes["lines"]} == {3.2}  # as wide as the lanes
    assert [xyz(p)[:2] for p in lanes["lines"][0]["points"]] == [(0.0, 210.0), (0.0, 10.0)]
    assert all(e.get("lifetime", "0s") == "0s" for e in update["entities"])  # forever
    zone = entity(update, "control_zone")["lines"][0]
    radii = {round(math.hypot(*xyz(p)[:2]), 6) for p in zone["points"]}
    assert radii == {run.ZONE_M}
    rsu = entity(update, "rsu")
    assert xyz(rsu["cylinders"][0]["pose"]["position"])[:2] == (0.0, 0.0)
    # Stop lines: across each approach lane's end, one lane wide.
    north = entity(update, "stop_lines")["lines"][0]
    assert sorted(xyz(p)[:2] for p in north["points"]) == [(-1.6, 10.0), (1.6, 10.0)]


def test_a_vehicle_is_a_box_behind_its_front_bumper_turned_to_its_heading() -> None:
    (first, *_) = on(TOPIC_VEHICLES, converted())
    v1, e1 = entity(first[1], "v1"), entity(first[1], "e1")
    # v1 heads south (SUMO 180): yaw -90 deg, its centre half its length north of its front.
    box = v1["cubes"][0]
    assert yaw_deg(box["pose"]["orientation"]) == pytest.approx(-90.0)
    x, y, _ = xyz(box["pose"]["position"])
    assert (x, y) == pytest.approx((0.0, 12.0 + run.V1_LENGTH_M / 2))
    assert xyz(box["size"])[:2] == pytest.approx((run.V1_LENGTH_M, shapes.VEHICLE_WIDTH_M))
    # e1 heads north (SUMO 0): yaw +90 deg.
    assert yaw_deg(e1["cubes"][0]["pose"]["orientation"]) == pytest.approx(90.0)
    assert v1["texts"][0]["text"] == "v1" and e1["texts"][0]["text"] == "EV e1"
    assert v1["frame_id"] == "network"


def test_colours_say_ev_platoon_and_reservation() -> None:
    updates = on(TOPIC_VEHICLES, converted())
    by_time = {t: u for t, u in updates}
    ev = entity(by_time[run.STEP_NS], "e1")["cubes"][0]["color"]
    assert color(ev) == rgb(shapes.EV_COLOR)
    # Sent at 0.1 s, not delivered yet: grey; delivered at 0.2 s: the platoon's colour.
    before = entity(by_time[run.STEP_NS], "v1")["cubes"][0]["color"]
    after = entity(by_time[2 * run.STEP_NS], "v1")
    assert color(before) == rgb(shapes.NO_RESERVATION_COLOR)
    assert color(after["cubes"][0]["color"]) == rgb(shapes.platoon_color("p1"))
    assert after["texts"][0]["text"] == "v1\np1 @ 0.3 s"


def test_each_step_comes_out_once_its_records_are_all_in() -> None:
    conv = SceneConverter(frames_share=0.0)
    by_record = [conv.feed(topic, record, t) for topic, record, t in run.records()]
    truth_1 = next(i for i, (topic, _, _) in enumerate(run.records())
                   if topic == "/sim/ground_truth")
    assert not [m for m in by_record[truth_1] if m.topic == TOPIC_VEHICLES]
    # The first record of step 2 completes step 1 (its radio may follow its truth).
    later = next(i for i, (_, _, t) in enumerate(run.records()) if t > run.STEP_NS)
    assert {m.log_time_ns for m in by_record[later]} == {run.STEP_NS}
    assert [m.log_time_ns for m in conv.finish() if m.topic == TOPIC_VEHICLES] == [
        4 * run.STEP_NS]


def test_a_vehicle_that_left_is_deleted_by_its_id() -> None:
    updates = on(TOPIC_VEHICLES, converted())
    assert [t for t, _ in updates] == [k * run.STEP_NS for k in (1, 2, 3, 4)]
    last = updates[-1][1]
    assert [e["id"] for e in last["entities"]] == ["e1"]
    (deletion,) = last["deletions"]
    assert deletion["id"] == "v1" and deletion["timestamp"] == "1970-01-01T00:00:00.400Z"
    assert deletion.get("type", "MATCHING_ID") == "MATCHING_ID"  # protobuf omits the default
    assert all("deletions" not in u for _, u in updates[:-1])


def test_frames_are_arrows_from_sender_to_receiver_delivered_and_dropped_apart() -> None:
    updates = dict(on(TOPIC_FRAMES, converted(share=1.0)))
    step2 = updates[2 * run.STEP_NS]
    assert step2["deletions"][0]["type"] == "ALL"  # each message is the whole set
    ids = sorted(e["id"] for e in step2["entities"])
    assert ids == ["delivered/itc/0/v1", "delivered/v1/0/itc", "dropped/e1/0/itc"]
    # v1's beacon to the ITC: from v1 at step 2 (0, 11) to the junction's centre.
    beacon = entity(step2, "delivered/v1/0/itc")["arrows"][0]
    assert xyz(beacon["pose"]["position"])[:2] == (0.0, 11.0)
    assert yaw_deg(beacon["pose"]["orientation"]) == pytest.approx(-90.0)
    assert beacon["shaft_length"] + beacon["head_length"] == pytest.approx(11.0)
    assert color(beacon["color"]) == rgb(shapes.DELIVERED_COLOR)
    dropped = entity(step2, "dropped/e1/0/itc")
    assert color(dropped["arrows"][0]["color"]) == rgb(shapes.DROPPED_COLOR)
    assert {"key": "fate", "value": "dropped: loss"} in dropped["metadata"]


def test_arrows_go_after_their_hold_and_none_are_drawn_at_share_0() -> None:
    updates = dict(on(TOPIC_FRAMES, converted(share=1.0, arrow_hold_s=0.05)))
    # Step 3's own arrow is there; step 2's are gone 0.05 s after they were drawn.
    assert [e["id"] for e in updates[3 * run.STEP_NS]["entities"]] == ["delivered/v1/1/itc"]
    assert "entities" not in updates[4 * run.STEP_NS]  # cleared, nothing left
    assert on(TOPIC_FRAMES, converted(share=0.0)) == []


def test_frames_are_drawn_by_a_hash_of_sender_and_seq() -> None:
    keys = [(f"v{i % 97:04d}", i) for i in range(20_000)]
    drawn = [frame_sampled(s, q, 0.05) for s, q in keys]
    assert sum(drawn) / len(drawn) == pytest.approx(0.05, abs=0.005)
    assert drawn == [frame_sampled(s, q, 0.05) for s, q in keys]  # the same every time
    low = {k for k, d in zip(keys, [frame_sampled(s, q, 0.01) for s, q in keys], strict=True)
           if d}
    assert low <= {k for k, d in zip(keys, drawn, strict=True) if d}  # nested shares


def test_vehicle_state_messages_are_plottable_and_match_their_schema() -> None:
    states = on(TOPIC_STATE, converted())
    assert len(states) == 2 + 2 + 2 + 1  # one per vehicle and step
    schema = status_schema()
    assert schema["type"] == "object" and schema["title"] == "vtl.VehicleStatus"
    for _, status in states:
        assert isinstance(status, VehicleStatus)
        jsonschema.validate(msgspec.to_builtins(status), schema)
    v1 = {t: s for t, s in states if s.id == "v1"}
    assert v1[run.STEP_NS].slot_t_s == pytest.approx(0.3)  # sent, not yet delivered
    assert not v1[run.STEP_NS].holds_reservation
    assert v1[2 * run.STEP_NS].holds_reservation and v1[2 * run.STEP_NS].platoon_id == "p1"
    assert v1[2 * run.STEP_NS].reservation_revision == 7
    assert v1[2 * run.STEP_NS].speed_mps == 10.0 and v1[2 * run.STEP_NS].dist_to_stop_m == 1.0
    e1 = [s for _, s in states if s.id == "e1"]
    assert all(s.slot_t_s is None and s.reservation_revision == -1 for s in e1)


def test_the_junction_is_sent_again_for_late_live_viewers() -> None:
    messages = converted(static_every_s=0.2)
    assert [t for t, _ in on(TOPIC_JUNCTION, messages)] == [0, 2 * run.STEP_NS,
                                                            4 * run.STEP_NS]


def test_a_log_without_the_junction_map_is_refused() -> None:
    with pytest.raises(MissingMap, match="format 1"):
        converted(records=run.records(with_map=False))


def test_a_share_outside_0_1_is_refused() -> None:
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        SceneConverter(frames_share=1.5)


def test_a_reservation_is_held_from_its_delivery_until_it_is_void() -> None:
    book = ReservationBook()
    first = factories.reservation(dest=("a", "b"), seq=0, t_ns=0, revision=1, headway_ns=2,
                                  arrive_t_ns=100, valid_until_ns=500)
    book.on_transmitted(rec.Transmitted(frames=[first]))
    grant_b = book.sent("b")
    assert grant_b is not None and grant_b.index == 1 and grant_b.slot_t_ns == 102
    assert book.held("b", 10) is None  # sent, not delivered
    book.on_delivered(rec.Delivered(frame_type=["Reservation", "Reservation"],
                                    sender=["itc", "itc"], seq=[0, 0], receiver=["b", "x"],
                                    latency_ns=[1, 1]), 20)
    assert book.held("b", 500) == grant_b and book.held("b", 501) is None
    assert book.held("a", 20) is None and book.held("x", 20) is None  # not delivered, not in
    # An older revision delivered later does not replace a newer one.
    newer = factories.reservation(dest=("b",), seq=1, t_ns=30, revision=2,
                                  valid_until_ns=900)
    book.on_transmitted(rec.Transmitted(frames=[newer]))
    book.on_delivered(rec.Delivered(frame_type=["Reservation"], sender=["itc"], seq=[1],
                                    receiver=["b"], latency_ns=[1]), 40)
    book.on_delivered(rec.Delivered(frame_type=["Reservation"], sender=["itc"], seq=[0],
                                    receiver=["b"], latency_ns=[1]), 41)
    held = book.held("b", 41)
    assert held is not None and held.revision == 2
