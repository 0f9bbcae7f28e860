"""The VDA 5050 vehicle end to end: a real amqtt broker, real paho clients, the real robot process
driving the simulated forklift. Every message the vehicle sends is checked against the official
schema of its version (``Master.invalid``); navigation is judged by the simulator's ground truth.

The 3.0.0 tests share one robot process and run in file order (each starts where the last ended).
"""

from __future__ import annotations

import math
import os
import signal

import pytest

from robot.runtime.config import RuntimeConfig
from robot.vda5050.protocol import VdaConfig
from server.mqtt_broker import EmbeddedBroker
from tests.server_support import free_port, wait_until
from tests.test_stack import START, make_room
from tests.vda_support import Master, RobotProc, node, order

pytestmark = pytest.mark.integration

SIM_SPEED = 4.0


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    return make_room(tmp_path_factory.mktemp("vda_room"))


def start_vehicle(room, version: str, serial: str):
    port = free_port()
    broker = EmbeddedBroker(port)
    broker.start()
    cfg = VdaConfig(mqtt_url=f"mqtt://127.0.0.1:{port}", serial_number=serial, version=version,
                    visualization_interval_s=0.2)
    master = Master(cfg, port)
    robot = RobotProc(RuntimeConfig(str(room), sim=True, backend="direct", sim_speed=SIM_SPEED, seed=7,
                                    vda5050=cfg))
    robot.wait(lambda s: not s.warming_up, 180.0, "navigator warm-up")
    master.wait_state(lambda s: True, 30.0, "first state")
    return cfg, broker, master, robot


@pytest.fixture(scope="module")
def v3(room):
    cfg, broker, master, robot = start_vehicle(room, "3.0.0", "FL-3")
    box = {"cfg": cfg, "broker": broker, "master": master, "robot": robot, "port": broker.port}
    yield box
    box["master"].close()
    box["robot"].stop()
    box["broker"].stop()


def errors_of(state, kind=None):
    return [e for e in state["errors"] if kind is None or e["errorType"] == kind]


def truth_distance(robot, x, y):
    t = robot.state().sim_truth
    return math.hypot(t.x - x, t.y - y)


def test_vehicle_comes_online_with_factsheet_and_state(v3):
    m, cfg = v3["master"], v3["cfg"]
    assert cfg.topic("order") == "vda5050/v3/forklift-station/FL-3/order"
    conn = m.of("connection")
    assert conn and conn[-1]["connectionState"] == "ONLINE"
    fs = wait_until(lambda: m.of("factsheet"), 10.0, what="factsheet")[-1]
    assert fs["typeSpecification"]["mobileRobotClass"] == "FORKLIFT"
    assert fs["physicalParameters"]["maximumSpeed"] == 1.0
    assert {a["actionType"] for a in fs["protocolFeatures"]["mobileRobotActions"]} >= {
        "cancelOrder", "startPause", "stopPause", "initializePosition", "stateRequest", "factsheetRequest",
        "pick", "drop"}
    s = m.last_state()
    assert s["mobileRobotPosition"]["mapId"] == "room" and s["orderId"] == ""
    wait_until(lambda: len(m.of("visualization")) >= 3, 10.0, what="visualization")
    assert m.invalid == []


def test_malformed_order_is_rejected_and_nothing_runs(v3):
    m, robot, cfg = v3["master"], v3["robot"], v3["cfg"]
    before = robot.state().sim_truth
    n0, n1 = node(cfg, "n0", 0, START.x, START.y), node(cfg, "n1", 2, 4.0, START.y)
    bad = order(cfg, "bad", 0, [n0, n1])
    del bad["nodes"][1]["released"]  # schema violation
    m.send("order", bad)
    s = m.wait_state(lambda s: errors_of(s, "VALIDATION_FAILURE"), 10.0, "validation error")
    err = errors_of(s, "VALIDATION_FAILURE")[0]
    assert err["errorLevel"] == "WARNING" and "released" in err["errorDescription"]
    assert {"referenceKey": "orderId", "referenceValue": "bad"} in err["errorReferences"]
    # a schema-valid order that breaks the standard's rules: a gap in the sequenceIds
    gap = order(cfg, "gap", 0, [n0, dict(n1, sequenceId=4)])
    m.send("order", gap)
    s = m.wait_state(lambda s: any("sequenceId" in e["errorDescription"] for e in s["errors"]), 10.0)
    assert s["orderId"] == "" and s["nodeStates"] == [] and s["edgeStates"] == []
    after = robot.wait(lambda r: r.stamp > 0, 5.0).sim_truth
    assert after.distance_to(before) < 0.02 and robot.state().nav_state in ("idle",)
    assert m.invalid == []


def test_two_node_order_reaches_the_last_node_in_ground_truth(v3):
    m, robot, cfg = v3["master"], v3["robot"], v3["cfg"]
    n0 = node(cfg, "n0", 0, START.x, START.y)
    n1 = node(cfg, "n1", 2, 3.6, START.y, dev=0.15)
    o = order(cfg, "o1", 0, [n0, n1])
    m.send("order", o)
    s = m.wait_state(lambda s: s["orderId"] == "o1", 10.0, "order taken")
    assert s["errors"] == [] and [n["nodeId"] for n in s["nodeStates"]] == ["n1"]
    s = m.wait_state(lambda s: s["lastNodeId"] == "n1" and not s["nodeStates"] and not s["driving"], 60.0,
                     "n1 reached")
    assert s["lastNodeSequenceId"] == 2 and s["edgeStates"] == []
    assert truth_distance(robot, 3.6, START.y) <= 0.15
    # the same order again (a resend) is ignored without an error ...
    m.send("order", o)
    m.send("instantActions", {"actions": [{"actionId": "sr1", "actionType": "stateRequest",
                                           "blockingType": "NONE"}]})
    s = m.wait_state(lambda s: any(a["actionId"] == "sr1" for a in s["instantActionStates"]), 10.0)
    assert s["errors"] == [] and s["orderUpdateId"] == 0
    # ... the same orderUpdateId with other content is SAME_ORDER_UPDATE_ID, the order kept
    other = order(cfg, "o1", 0, [n0, node(cfg, "n1", 2, 3.0, START.y)])
    m.send("order", other)
    s = m.wait_state(lambda s: errors_of(s, "SAME_ORDER_UPDATE_ID"), 10.0)
    assert s["lastNodeId"] == "n1" and s["nodeStates"] == []
    assert m.invalid == []


def test_stop_at_end_of_base_while_broker_down_then_reconnect_and_stitch(v3):
    """Base n1 -> n2, horizon n3. The broker dies while the forklift drives: it goes on to n2 (the
    end of its base) and stops there; the broker comes back, the vehicle reconnects and reports
    CONNECTION_BROKEN then ONLINE, its state holds the whole order; an update stitched at n2
    releases n3 and the forklift drives on."""
    m, robot, cfg = v3["master"], v3["robot"], v3["cfg"]
    y = START.y
    n1, n2, n3 = node(cfg, "n1", 0, 3.6, y), node(cfg, "n2", 2, 5.0, y, dev=0.15), node(cfg, "n3", 4, 6.4, y)
    m.send("order", order(cfg, "o2", 0, [n1, n2, n3], horizon_from=2))
    s = m.wait_state(lambda s: s["orderId"] == "o2", 10.0)
    assert [(n["nodeId"], n["released"]) for n in s["nodeStates"]] == [("n2", True), ("n3", False)]
    assert s["newBaseRequest"] is True  # the last released node is the one it drives to
    robot.wait(lambda r: abs(r.v) > 0.05, 30.0, "driving")
    v3["master"].close()
    v3["broker"].stop()
    # stops at n2 and stays: the horizon is never driven without a release
    robot.wait(lambda r: r.nav_state == "succeeded" and abs(r.v) < 0.01, 60.0, "stopped at n2")
    stamp = robot.state().stamp
    robot.wait(lambda r: r.stamp > stamp + 2.0, 20.0, "2 s robot time")
    assert truth_distance(robot, 5.0, y) <= 0.15 and abs(robot.state().v) < 0.01
    broker = EmbeddedBroker(v3["port"])
    broker.start()
    v3["broker"] = broker
    m = v3["master"] = Master(cfg, v3["port"])
    wait_until(lambda: "ONLINE" in [c["connectionState"] for c in m.of("connection")], 20.0,
               what="ONLINE after the reconnection")
    seen = [c["connectionState"] for c in m.of("connection")]
    assert seen[:2] == ["CONNECTION_BROKEN", "ONLINE"], seen
    s = m.wait_state(lambda s: s["orderId"] == "o2", 20.0, "state after reconnect")
    assert s["lastNodeId"] == "n2" and [n["nodeId"] for n in s["nodeStates"]] == ["n3"]
    assert s["newBaseRequest"] is True and not s["driving"]
    # an update that does not start at the decision point is refused, the order kept
    wrong = order(cfg, "o2", 1, [dict(n1), node(cfg, "n3", 2, 6.4, y)])
    m.send("order", wrong)
    s = m.wait_state(lambda s: errors_of(s, "VALIDATION_FAILURE"), 10.0)
    assert "decision point" in s["errors"][0]["errorDescription"] and s["orderUpdateId"] == 0
    # the stitched update: decision point n2 resent, n3 released
    m.send("order", order(cfg, "o2", 1, [n2, n3]))
    s = m.wait_state(lambda s: s["lastNodeId"] == "n3" and not s["driving"], 60.0, "n3 reached")
    assert s["orderUpdateId"] == 1 and s["errors"] == [] and s["newBaseRequest"] is False
    assert truth_distance(robot, 6.4, y) <= 0.25
    # an older update now is OUTDATED_ORDER_UPDATE
    m.send("order", order(cfg, "o2", 0, [n1, n2, n3], horizon_from=2))
    s = m.wait_state(lambda s: errors_of(s, "OUTDATED_ORDER_UPDATE"), 10.0)
    assert s["orderUpdateId"] == 1
    assert m.invalid == []


def test_cancel_order_stops_and_reports(v3):
    m, robot, cfg = v3["master"], v3["robot"], v3["cfg"]
    start = robot.state().sim_truth
    n0 = node(cfg, "c0", 0, start.x, start.y, dev=0.3)
    far = node(cfg, "c1", 2, 2.5, 3.5)
    m.send("order", order(cfg, "o3", 0, [n0, far]))
    robot.wait(lambda r: abs(r.v) > 0.05, 40.0, "driving")
    aid = m.instant("cancelOrder")
    s = m.wait_state(lambda s: any(a["actionId"] == aid and a["actionStatus"] == "FINISHED"
                                   for a in s["instantActionStates"]), 20.0, "cancel finished")
    assert not s["driving"] and s["nodeStates"] == [] and s["edgeStates"] == []
    assert s["orderId"] == "o3" and s["lastNodeId"] == "c0"
    r = robot.state()
    assert abs(r.v) < 0.02 and truth_distance(robot, 2.5, 3.5) > 0.5
    # nothing left to cancel: FAILED with NO_ORDER_TO_CANCEL; an update of the canceled order refused
    aid2 = m.instant("cancelOrder")
    s = m.wait_state(lambda s: errors_of(s, "NO_ORDER_TO_CANCEL"), 10.0)
    assert [a["actionStatus"] for a in s["instantActionStates"] if a["actionId"] == aid2] == ["FAILED"]
    m.send("order", order(cfg, "o3", 1, [n0, far]))
    m.wait_state(lambda s: errors_of(s, "ORDER_UPDATE_FOLLOWING_CANCEL"), 10.0)
    assert m.invalid == []


def test_instant_actions(v3):
    m, robot = v3["master"], v3["robot"]
    aid = m.instant("startPause")
    s = m.wait_state(lambda s: s["paused"] and any(a["actionId"] == aid and a["actionStatus"] == "FINISHED"
                                                   for a in s["instantActionStates"]), 10.0)
    aid = m.instant("stopPause")
    m.wait_state(lambda s: not s["paused"], 10.0)
    n_fs = len(m.of("factsheet"))
    m.instant("factsheetRequest")
    wait_until(lambda: len(m.of("factsheet")) > n_fs, 10.0, what="factsheet on request")
    # initializePosition reaches the stack as an initial pose, which the robot refines by scan
    # matching before it trusts it: 0.4 m off ends within 5 cm of the truth
    truth = robot.state().sim_truth
    aid = m.instant("initializePosition", x=truth.x + 0.4, y=truth.y, theta=truth.yaw, mapId="room",
                    lastNodeId="p1")
    robot.wait(lambda r: r.pose.distance_to(truth) < 0.05 and r.localized, 20.0, "pose refined")
    s = m.wait_state(lambda s: s["lastNodeId"] == "p1", 10.0)
    assert [a["actionStatus"] for a in s["instantActionStates"] if a["actionId"] == aid] == ["FINISHED"]
    m.instant("initializePosition", x=truth.x, y=truth.y, theta=truth.yaw, mapId="room")
    robot.wait(lambda r: r.pose.distance_to(truth) < 0.05 and r.localized, 20.0, "pose back")
    aid = m.instant("initializePosition", x=1.0, y=1.0, theta=0.0, mapId="elsewhere")
    s = m.wait_state(lambda s: any(a["actionId"] == aid and a["actionStatus"] == "FAILED"
                                   for a in s["instantActionStates"]), 10.0, "unknown map refused")
    # pick lifts the forks; with no pack on them no load is sensed, so it fails (and says why)
    aid = m.instant("pick", height=0.1)
    s = m.wait_state(lambda s: any(a["actionId"] == aid and a["actionStatus"] in ("FINISHED", "FAILED")
                                   for a in s["instantActionStates"]), 30.0, "pick done")
    assert abs(robot.state().lift_height_m - 0.1) < 0.02
    pick = next(a for a in s["instantActionStates"] if a["actionId"] == aid)
    assert pick["actionStatus"] == "FAILED" and "no load" in pick["actionResult"]
    aid = m.instant("drop")
    m.wait_state(lambda s: any(a["actionId"] == aid and a["actionStatus"] == "FINISHED"
                               for a in s["instantActionStates"]), 30.0, "drop done")
    assert robot.state().lift_height_m < 0.02
    aid = m.instant("selfDestruct")
    s = m.wait_state(lambda s: errors_of(s, "INVALID_INSTANT_ACTION"), 10.0)
    assert errors_of(s, "INVALID_INSTANT_ACTION")[0]["errorReferences"] == [
        {"referenceKey": "actionId", "referenceValue": aid}]
    assert m.invalid == []


def test_pick_and_drop_node_actions_move_a_pack(v3):
    """The battery-exchange job's pick and drop as VDA 5050 node actions: dock forks-first under a
    pack, lift until the load is sensed; on the next node (the same place) lower until it is gone.
    Needs the station's robot side (packs in the simulated world, load sensing: ``robot.payload``);
    skipped without it."""
    payload = pytest.importorskip("robot.payload")
    from robot.geometry import Pose2D
    from robot.runtime import interface as ri

    m, robot, cfg = v3["master"], v3["robot"], v3["cfg"]
    dock = Pose2D(3.5, START.y, math.pi)
    robot.commands.put(ri.SimSpawnPack("P1", payload.pack_pose_for_dock(dock)))
    robot.wait(lambda r: r.sim_packs, 10.0, "pack spawned")
    here = robot.state().sim_truth
    pick = {"actionId": "pk", "actionType": "pick", "blockingType": "HARD"}
    drop = {"actionId": "dr", "actionType": "drop", "blockingType": "HARD"}
    nodes = [node(cfg, "p0", 0, here.x, here.y, dev=0.3),
             node(cfg, "dock", 2, dock.x, dock.y, dev=0.02, theta=dock.yaw, actions=[pick]),
             node(cfg, "dock2", 4, dock.x, dock.y, dev=0.05, theta=dock.yaw, actions=[drop])]
    m.send("order", order(cfg, "o4", 0, nodes))

    def status(s, aid):
        return next((a["actionStatus"] for a in s["actionStates"] if a["actionId"] == aid), None)

    s = m.wait_state(lambda s: status(s, "pk") in ("FINISHED", "FAILED"), 120.0, "pick done")
    assert status(s, "pk") == "FINISHED" and s["loads"] and s["loads"][0]["loadType"] == "battery_pack"
    assert robot.state().sim_packs[0].on_forks
    s = m.wait_state(lambda s: status(s, "dr") in ("FINISHED", "FAILED"), 120.0, "drop done")
    assert status(s, "dr") == "FINISHED" and s["loads"] == []
    assert [e for e in s["errors"] if e["errorType"] != "INVALID_INSTANT_ACTION"] == []  # that: the last test
    pack = robot.state().sim_packs[0]
    assert not pack.on_forks and pack.pose.distance_to(payload.pack_pose_for_dock(dock)) < 0.05
    assert m.invalid == []


def test_broker_sends_the_last_will_when_the_vehicle_dies(v3):
    m, robot = v3["master"], v3["robot"]
    os.kill(robot.proc.pid, signal.SIGKILL)
    robot.proc.join(10.0)
    wait_until(lambda: m.of("connection")[-1]["connectionState"] == "CONNECTION_BROKEN", 30.0,
               what="last will")
    assert m.invalid == []
