"""The order book and the vehicle's pure logic, without a broker: the standard's rejection rules,
update stitching, cancel, and the messages' validity against the official schemas."""

from __future__ import annotations

import json

import numpy as np
import pytest

from robot.geometry import Pose2D
from robot.params import DEFAULT_PARAMS
from robot.runtime import interface as ri
from robot.vda5050 import messages, schema
from robot.vda5050.order import OrderBook
from robot.vda5050.protocol import DIALECTS, VdaConfig, timestamp
from robot.vda5050.vehicle import Vehicle
from tests.vda_support import node, order

V3 = VdaConfig(mqtt_url="mqtt://127.0.0.1:1", serial_number="FL-1")
V2 = VdaConfig(mqtt_url="mqtt://127.0.0.1:1", serial_number="FL-1", version="2.0.0")


def chain(cfg, *xs, horizon_from=None, oid="o", uid=0, first_seq=0):
    nodes = [node(cfg, f"n{first_seq + 2 * i}", first_seq + 2 * i, x, 0.0) for i, x in enumerate(xs)]
    return order(cfg, oid, uid, nodes, horizon_from=horizon_from)


def test_topics_and_settings():
    assert V3.topic("order") == "vda5050/v3/forklift-station/FL-1/order"
    assert V2.topic("state") == "uagv/v2/forklift-station/FL-1/state"
    assert VdaConfig(mqtt_url="mqtt://h", interface_name="fleet").topic("state") == \
        "fleet/v3/forklift-station/FL-1/state"
    for bad in ({"serial_number": "FL/1"}, {"version": "1.1.0"}, {"mqtt_url": "http://h"},
                {"interface_name": "a+b"}):
        with pytest.raises(ValueError):
            VdaConfig(**{"mqtt_url": "mqtt://h", **bad})


def book(cfg=V3):
    return OrderBook(cfg.dialect, "room")


def test_new_order_start_node_and_other_order_rules():
    b = book()
    assert b.receive(chain(V3, 0.0, 1.0, 2.0), 3.0, 0.0)[0] == "rejected"
    assert b.errors[0].error_type == "START_NODE_OUT_OF_RANGE" and b.order_id == ""
    verdict, _ = b.receive(chain(V3, 0.0, 1.0, 2.0), 0.1, 0.0)
    assert verdict == "accepted" and b.errors == [] and b.last_node_id == "n0"
    assert [n["nodeId"] for n in b.nodes] == ["n2", "n4"] and len(b.edges) == 2
    assert b.receive(chain(V3, 0.0, 1.0, oid="other"), 0.0, 0.0)[0] == "rejected"
    assert b.errors[0].error_type == "OTHER_ORDER_ACTIVE" and b.order_id == "o"
    b.traverse()
    b.traverse()
    assert b.idle and b.last_node_id == "n4" and b.last_node_sequence_id == 4
    assert b.receive(chain(V3, 2.0, 3.0, oid="next"), 2.0, 0.0)[0] == "accepted"  # idle: a new order


def test_update_rules_and_stitching():
    b = book()
    b.receive(chain(V3, 0.0, 1.0, 2.0, 3.0, horizon_from=2), 0.0, 0.0)
    assert b.decision_point == ("n2", 2) and b.has_horizon
    assert b.next_node()["nodeId"] == "n2"
    b.traverse()  # at the decision point: the horizon is not driven
    assert b.next_node() is None and [n["released"] for n in b.nodes] == [False, False]
    # not starting at the decision point
    assert b.receive(chain(V3, 1.0, 2.0, uid=1, first_seq=0), 0.0, 0.0)[0] == "rejected"
    assert b.errors[0].error_type == "VALIDATION_FAILURE" and "decision point" in b.errors[0].description
    # stitched at n2: the old horizon replaced by a new route
    upd = chain(V3, 1.0, 5.0, 6.0, uid=1, first_seq=2)
    assert b.receive(upd, 0.0, 0.0)[0] == "accepted" and b.errors == []
    assert [(n["nodeId"], n["nodePosition"]["x"]) for n in b.nodes] == [("n4", 5.0), ("n6", 6.0)]
    assert [e["sequenceId"] for e in b.edges] == [3, 5] and b.order_update_id == 1
    assert b.receive(upd, 0.0, 0.0)[0] == "ignored" and b.errors == []  # a resend
    other = chain(V3, 1.0, 5.5, 6.0, uid=1, first_seq=2)
    assert b.receive(other, 0.0, 0.0)[0] == "rejected" and b.errors[0].error_type == "SAME_ORDER_UPDATE_ID"
    assert b.receive(chain(V3, 0.0, 1.0, uid=0), 0.0, 0.0)[0] == "rejected"
    assert b.errors[0].error_type == "OUTDATED_ORDER_UPDATE"
    assert [n["nodeId"] for n in b.nodes] == ["n4", "n6"]  # the order kept as it was
    # 2.0 names, and a same-id resend with other content is ignored there
    b2 = OrderBook(V2.dialect, "room")
    b2.receive(chain(V2, 0.0, 1.0), 0.0, 0.0)
    assert b2.receive(chain(V2, 0.0, 1.5), 0.0, 0.0)[0] == "ignored"
    b2.receive(chain(V2, 0.0, 1.0, oid="x", uid=0), 9.0, 0.0)
    b2.traverse()
    assert b2.receive(chain(V2, 5.0, 1.0, oid="y"), 0.0, 0.0)[0] == "rejected"
    assert b2.errors[0].error_type == "orderError"


@pytest.mark.parametrize("breakage, kind", [
    (lambda o: o["edges"][0].update(released=True) or o["nodes"][1].update(released=False),
     "VALIDATION_FAILURE"),
    (lambda o: o["edges"].pop(), "VALIDATION_FAILURE"),
    (lambda o: o["nodes"][0].update(released=False), "VALIDATION_FAILURE"),
    (lambda o: o["nodes"][1]["nodePosition"].update(mapId="elsewhere"), "UNKNOWN_MAP_ID"),
    (lambda o: o["nodes"][1].pop("nodePosition"), "VALIDATION_FAILURE"),
    (lambda o: o["edges"][0].update(trajectory={"controlPoints": [{"x": 0, "y": 0}]}),
     "UNSUPPORTED_PARAMETER"),
    (lambda o: o["edges"][0].update(maximumSpeed=0.2), "UNSUPPORTED_PARAMETER"),
    (lambda o: o["nodes"][1]["actions"].append({"actionId": "a", "actionType": "dance",
                                                "blockingType": "HARD"}), "INVALID_ORDER_ACTION"),
])
def test_orders_the_vehicle_cannot_run_are_refused_whole(breakage, kind):
    b = OrderBook(V3.dialect, "room", max_edge_speed_floor=0.5)
    o = chain(V3, 0.0, 1.0)
    breakage(o)
    assert schema.errors("3.0.0", "order", {**_hdr(V3), **o}) == []  # valid against the schema
    assert b.receive(o, 0.0, 0.0)[0] == "rejected"
    assert b.errors[0].error_type == kind and b.order_id == "" and b.nodes == []
    err = b.errors[0].as_error(V3.dialect)
    assert err["errorReferences"][0] == {"referenceKey": "orderId", "referenceValue": "o"}


def test_cancel_fails_waiting_actions_and_keeps_ids():
    b = book()
    o = chain(V3, 0.0, 1.0)
    o["nodes"][1]["actions"] = [{"actionId": "p", "actionType": "pick", "blockingType": "HARD"}]
    b.receive(o, 0.0, 0.0)
    assert b.action_states["p"]["actionStatus"] == "WAITING" and not b.idle
    assert b.cancel() == [] and b.action_states["p"]["actionStatus"] == "FAILED"
    assert b.idle and b.nodes == [] and b.order_id == "o" and b.last_node_id == "n0"
    assert b.receive(chain(V3, 0.0, 1.0, uid=1), 0.0, 0.0)[0] == "rejected"
    assert b.errors[0].error_type == "ORDER_UPDATE_FOLLOWING_CANCEL"


def _hdr(cfg):
    return {"headerId": 1, "timestamp": timestamp(0.0), "version": cfg.version,
            "manufacturer": cfg.manufacturer, "serialNumber": cfg.serial_number}


def _state(**kw):
    base = dict(stamp=1.0, pose=Pose2D(0.0, 0.0, 0.0), covariance=np.eye(3), localized=True,
                localization_score=0.9, v=0.0, w=0.0, steering_rad=0.0, lift_height_m=0.0, drives_ok=True,
                homed=True, estop=False, nav_state="idle", map_yaml="/maps/room-v3/room.yaml")
    base.update(kw)
    return ri.RobotState(**base)


@pytest.mark.parametrize("cfg", [V3, V2], ids=["3.0.0", "2.0.0"])
def test_vehicle_drives_node_by_node_and_every_message_is_valid(cfg):
    veh = Vehicle(cfg, DEFAULT_PARAMS)
    s = _state()
    veh.step(s, 100.0)
    o = chain(cfg, 0.0, 2.0)
    o["nodes"][1]["actions"] = [{"actionId": "d1", "actionType": "drop", "blockingType": "HARD"}]
    veh.receive("order", json.dumps({**_hdr(cfg), **o}).encode(), 100.1)
    cmds = veh.step(s, 100.2)
    nav = [c for c in cmds if isinstance(c, ri.NavigateTo)]
    assert len(nav) == 1 and nav[0].goal.x == 2.0 and nav[0].xy_tolerance == pytest.approx(0.25)
    assert nav[0].yaw_tolerance == pytest.approx(np.pi)  # no theta given: any final heading
    cid = nav[0].command_id  # a robot echoes the id of the navigation its nav_state reports
    veh.step(_state(stamp=2.0, v=0.4, nav_state="following", goal=nav[0].goal, nav_command_id=cid), 100.3)
    cmds = veh.step(_state(stamp=3.0, pose=Pose2D(2.0, 0.0, 0.0), nav_state="succeeded", goal=nav[0].goal,
                           nav_command_id=cid), 100.4)
    assert veh.book.last_node_id == "n2" and cmds == [ri.SetLift(0.0)]  # the node's drop starts
    cmds = veh.step(_state(stamp=3.1, pose=Pose2D(2.0, 0.0, 0.0), nav_state="succeeded", goal=nav[0].goal,
                           nav_command_id=cid), 100.5)
    assert veh.book.action_states["d1"]["actionStatus"] == "FINISHED" and veh.book.idle
    veh.receive("instantActions", json.dumps({**_hdr(cfg), "actions": [
        {"actionId": "f", "actionType": "factsheetRequest", "blockingType": "NONE"}]}).encode(), 100.6)
    veh.step(_state(stamp=3.2, estop=True, errors=[ri.RobotError("drive_fault", "traction", "fatal")]), 131.0)
    out = veh.take_outbox()
    assert {m.topic for m in out} == {"state", "visualization", "factsheet"}
    for m in out:
        assert schema.errors(cfg.version, m.topic, m.payload) == [], m.topic
    last = [m.payload for m in out if m.topic == "state"][-1]
    assert last["safetyState"][cfg.dialect.estop_key] == "REMOTE"
    drive = {"errorType": "drive_fault", "errorLevel": "FATAL", "errorDescription": "traction"}
    assert drive in last["errors"]
    if cfg.version == "3.0.0":
        assert last["maps"] == [{"mapId": "room", "mapVersion": "3", "mapStatus": "ENABLED"}]
    for conn in ("ONLINE", "OFFLINE", "broken"):
        assert schema.errors(cfg.version, "connection", messages.connection(cfg, 1, 0.0, conn)) == []
    assert DIALECTS[cfg.version].connection_broken in json.dumps(messages.connection(cfg, 1, 0.0, "broken"))


def test_malformed_json_is_a_validation_error():
    veh = Vehicle(V2, DEFAULT_PARAMS)
    veh.step(_state(), 0.0)
    veh.receive("order", b"{not json", 0.1)
    assert veh.book.errors[0].error_type == "validationError" and veh.book.order_id == ""


def test_state_goes_out_on_change_and_at_least_every_30_s():
    veh = Vehicle(V3, DEFAULT_PARAMS)
    s = _state()
    veh.step(s, 0.0)
    assert [m.topic for m in veh.take_outbox() if m.topic == "state"] == ["state"]
    for t in (1.0, 10.0, 29.9):  # nothing changed: no state (visualization only)
        veh.step(_state(stamp=t), t)
        assert {m.topic for m in veh.take_outbox()} == {"visualization"}
    veh.step(_state(stamp=30.0), 30.0)
    assert "state" in {m.topic for m in veh.take_outbox()}
    veh.step(_state(stamp=30.05, v=0.3), 30.05)  # driving changed, but within the minimum interval
    assert "state" not in {m.topic for m in veh.take_outbox()}
    veh.step(_state(stamp=30.2, v=0.3), 30.2)
    out = [m.payload for m in veh.take_outbox() if m.topic == "state"]
    assert len(out) == 1 and out[0]["driving"] is True and out[0]["headerId"] == 3


def test_passwords_stay_out_of_logs():
    from server.settings import redact_url

    assert redact_url("mqtts://fleet:secret@broker:8883") == "mqtts://fleet:***@broker:8883"
    assert redact_url("mqtt://broker") == "mqtt://broker"


def test_mqtt_urls():
    from robot.vda5050.protocol import parse_url

    assert parse_url("mqtts://fleet:p%40ss@broker.local:8884") == {
        "host": "broker.local", "port": 8884, "username": "fleet", "password": "p@ss", "tls": True}
    assert parse_url("mqtt://127.0.0.1")["port"] == 1883 and parse_url("mqtts://h")["port"] == 8883
    for bad in ("mqtt://", "http://h:1883", "mqtt://h:99999"):
        with pytest.raises(ValueError):
            parse_url(bad)


def test_a_node_pick_blocks_driving_and_cancel_holds_the_lift():
    veh = Vehicle(V3, DEFAULT_PARAMS)
    veh.step(_state(), 0.0)
    o = chain(V3, 0.0, 2.0, 4.0)
    o["nodes"][1]["actions"] = [{"actionId": "p1", "actionType": "pick", "blockingType": "HARD"}]
    veh.receive("order", json.dumps({**_hdr(V3), **o}).encode(), 0.1)
    nav = next(c for c in veh.step(_state(stamp=1.0), 0.2) if isinstance(c, ri.NavigateTo))
    goal = nav.goal
    assert nav.docking  # a pick node is approached as a dock
    at = Pose2D(2.0, 0.0, 0.0)
    cid = nav.command_id
    veh.step(_state(stamp=2.0, pose=at, nav_state="following", goal=goal, nav_command_id=cid), 0.3)
    cmds = veh.step(_state(stamp=3.0, pose=at, nav_state="succeeded", goal=goal, nav_command_id=cid), 0.4)
    assert cmds == [ri.SetLift(0.10)] and veh.book.action_states["p1"]["actionStatus"] == "RUNNING"
    # HARD: no NavigateTo to the next node while the pick runs
    cmds = veh.step(_state(stamp=3.5, pose=at, nav_state="succeeded", goal=goal, lift_height_m=0.05,
                           nav_command_id=cid), 0.5)
    assert not any(isinstance(c, ri.NavigateTo) for c in cmds)
    cmds = veh.receive("instantActions", json.dumps({**_hdr(V3), "actions": [
        {"actionId": "c", "actionType": "cancelOrder", "blockingType": "NONE"}]}).encode(), 0.6)
    assert ri.CancelNavigation() in cmds and ri.SetLift(0.05) in cmds
    assert veh.book.action_states["p1"]["actionStatus"] == "FAILED" and veh.book.nodes == []
    veh.step(_state(stamp=3.6, pose=at, lift_height_m=0.05), 0.7)
    assert [x["actionStatus"] for x in veh.instant_states] == ["FINISHED"]


def test_server_settings_make_the_vehicle_config():
    from server.settings import Settings
    from server.station import vda_config

    assert vda_config(Settings()) is None  # no broker named: off (serve passes its embedded one)
    cfg = vda_config(Settings(mqtt_url="mqtts://u:pw@broker:8883", robot_serial="FL-5",
                              vda5050_version="2.0.0", vda5050_interface="fleet"))
    assert cfg.topic("state") == "fleet/v2/forklift-station/FL-5/state" and cfg.version == "2.0.0"
    assert vda_config(Settings(), "mqtt://127.0.0.1:1999").mqtt_url == "mqtt://127.0.0.1:1999"
    assert Settings(mqtt_url="mqtt://u:pw@b").public_dict()["mqtt_url"] == "mqtt://u:***@b"
    with pytest.raises(ValueError, match="serial_number"):
        vda_config(Settings(mqtt_url="mqtt://b", robot_serial="FL/5"))
    with pytest.raises(ValueError):
        Settings(vda5050_version="1.1.0")
