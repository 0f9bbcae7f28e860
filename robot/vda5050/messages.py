"""VDA 5050 messages as plain dicts, built from the stack's ``RobotState`` and the order book.

Pure functions: the header's ``headerId`` and the wall-clock time come in as arguments. Each
message is shaped for the configured version (``Dialect``) and is valid against that version's
official schema (the tests check every one the vehicle sends).

Figures the robot does not measure are reported as such: the battery's state of charge is a
required field, so a robot without a battery measurement (the simulated forklift) reports 0 %
and an ``information`` entry ``BATTERY_NOT_MEASURED``.
"""

from __future__ import annotations

import math
from typing import Any

from robot.footprint import footprint_outline
from robot.params import RobotParams
from robot.runtime.interface import RobotState
from robot.vda5050.protocol import Dialect, VdaConfig, timestamp

# The pack the station's forklift carries: robot/payload.py (issue 13) where it exists, else the
# figures of issue 13's contract
try:
    from robot.payload import PACK_CENTRE_X_M, PACK_LENGTH_M, PACK_MASS_KG, PACK_WIDTH_M
except ImportError:  # before the battery-exchange station's robot side is merged
    PACK_MASS_KG, PACK_LENGTH_M, PACK_WIDTH_M, PACK_CENTRE_X_M = 600.0, 0.70, 0.60, 0.40
MAX_LOAD_MASS_KG = 650.0  # the product's lift (DESIGN: 650 kg in the product)
CHASSIS_HEIGHT_M = 0.50  # *assumed*: top of the chassis above the floor
DRIVING_EPS = 0.01  # m/s and rad/s below which the robot counts as standing


def header(cfg: VdaConfig, header_id: int, now: float) -> dict[str, Any]:
    return {"headerId": header_id, "timestamp": timestamp(now), "version": cfg.version,
            "manufacturer": cfg.manufacturer, "serialNumber": cfg.serial_number}


def _theta(yaw: float) -> float:
    """Yaw in the schema's [-pi, pi] (its bound is pi rounded to 11 decimals)."""
    return max(-3.14159265358, min(3.14159265358, math.atan2(math.sin(yaw), math.cos(yaw))))


def position(d: Dialect, s: RobotState, map_id: str) -> dict[str, Any]:
    return {"x": float(s.pose.x), "y": float(s.pose.y), "theta": _theta(s.pose.yaw), "mapId": map_id,
            d.position_ok: bool(s.localized),
            "localizationScore": max(0.0, min(1.0, float(s.localization_score)))}


def velocity(s: RobotState) -> dict[str, float]:
    return {"vx": float(s.v), "vy": 0.0, "omega": float(s.w)}


def driving(s: RobotState) -> bool:
    return abs(s.v) > DRIVING_EPS or abs(s.w) > DRIVING_EPS


def robot_errors(d: Dialect, s: RobotState) -> list[dict[str, Any]]:
    """The stack's own errors (drive faults, localization, refused commands) as VDA 5050 errors."""
    return [{"errorType": e.code, "errorLevel": d.level(e.level), "errorDescription": e.message}
            for e in s.errors]


def loads(s: RobotState) -> list[dict[str, Any]]:
    """The forks' load as the robot senses it (``load_detected``: the lift drive's current)."""
    if not getattr(s, "load_detected", False):  # the field comes with issue 13's load sensing
        return []
    return [{"loadType": "battery_pack", "loadPosition": "forks", "weight": PACK_MASS_KG,
             "loadDimensions": {"length": PACK_LENGTH_M, "width": PACK_WIDTH_M},
             "boundingBoxReference": {"x": PACK_CENTRE_X_M, "y": 0.0, "z": float(s.lift_height_m)}}]


def node_state(d: Dialect, n: dict[str, Any]) -> dict[str, Any]:
    out = {"nodeId": n["nodeId"], "sequenceId": n["sequenceId"], "released": n["released"]}
    pos = n.get("nodePosition")
    if pos is not None:
        p = {"x": pos["x"], "y": pos["y"], "mapId": pos["mapId"]}
        if "theta" in pos:
            p["theta"] = pos["theta"]
        out["nodePosition"] = p
    return out


def edge_state(e: dict[str, Any]) -> dict[str, Any]:
    return {"edgeId": e["edgeId"], "sequenceId": e["sequenceId"], "released": e["released"]}


def action_state(d: Dialect, st: dict[str, Any]) -> dict[str, Any]:
    out = {"actionId": st["actionId"], "actionType": st["actionType"], "actionStatus": st["actionStatus"]}
    if st.get("resultDescription"):
        out["actionResult" if d.major >= 3 else "resultDescription"] = st["resultDescription"]
    return out


def state(cfg: VdaConfig, header_id: int, now: float, s: RobotState, map_id: str, book: Any,
          instant_states: list[dict[str, Any]], errors: list[dict[str, Any]], paused: bool,
          new_base_request: bool, distance_since_last_node: float | None = None) -> dict[str, Any]:
    """The ``state`` message: order progress from the order book, the rest from the robot."""
    d = cfg.dialect
    order_states = [action_state(d, a) for a in book.action_states.values()]
    instants = [action_state(d, a) for a in instant_states]
    info = []
    charge = s.battery_charge
    if charge is None:
        text_key = "infoDescriptor" if d.major >= 3 else "infoDescription"
        info.append({"infoType": "BATTERY_NOT_MEASURED", "infoLevel": "INFO",
                     text_key: "the robot does not measure its battery; stateOfCharge is reported as 0"})
    msg: dict[str, Any] = {
        **header(cfg, header_id, now),
        "orderId": book.order_id,
        "orderUpdateId": book.order_update_id,
        "lastNodeId": book.last_node_id,
        "lastNodeSequenceId": book.last_node_sequence_id,
        "nodeStates": [node_state(d, n) for n in book.nodes],
        "edgeStates": [edge_state(e) for e in book.edges],
        d.position: position(d, s, map_id),
        "velocity": velocity(s),
        "loads": loads(s),
        "driving": driving(s),
        "paused": paused,
        "newBaseRequest": new_base_request,
        "operatingMode": "AUTOMATIC",
        "errors": errors,
        "information": info,
        d.power: {d.charge: float(charge) if charge is not None else 0.0, "charging": bool(s.charging)},
        "safetyState": {d.estop_key: "REMOTE" if s.estop else "NONE", "fieldViolation": False},
    }
    if distance_since_last_node is not None:
        msg["distanceSinceLastNode"] = distance_since_last_node
    if d.major >= 3:
        msg["actionStates"] = order_states
        msg["instantActionStates"] = instants
        msg["maps"] = [{"mapId": map_id, "mapVersion": _map_version(s.map_yaml), "mapStatus": "ENABLED"}]
    else:
        msg["actionStates"] = order_states + instants
    return msg


def _map_version(map_yaml: str) -> str:
    """The station writes map versions as ``<name>-v<N>/<name>.yaml``: N, else "1"."""
    parent = map_yaml.replace("\\", "/").rsplit("/", 2)
    if len(parent) >= 2 and "-v" in parent[-2]:
        tail = parent[-2].rsplit("-v", 1)[1]
        if tail.isdigit():
            return tail
    return "1"


def visualization(cfg: VdaConfig, header_id: int, now: float, s: RobotState, map_id: str,
                  state_header_id: int) -> dict[str, Any]:
    d = cfg.dialect
    msg = {**header(cfg, header_id, now), d.position: position(d, s, map_id), "velocity": velocity(s)}
    if d.major >= 3:
        msg["referenceStateHeaderId"] = state_header_id
    return msg


def connection(cfg: VdaConfig, header_id: int, now: float, connection_state: str) -> dict[str, Any]:
    """``ONLINE``, ``OFFLINE`` or ``broken`` (this version's CONNECTION_BROKEN / CONNECTIONBROKEN)."""
    value = cfg.dialect.connection_broken if connection_state == "broken" else connection_state
    return {**header(cfg, header_id, now), "connectionState": value}


def _action_spec(d: Dialect, action_type: str, description: str, scopes: list[str],
                 params: list[tuple[str, str, str]], blocking: list[str]) -> dict[str, Any]:
    spec: dict[str, Any] = {
        "actionType": action_type, "actionDescription": description, "actionScopes": scopes,
        "actionParameters": [{"key": k, "valueDataType": t, "description": desc, "isOptional": True}
                             for k, t, desc in params],
    }
    if d.major >= 3:
        spec["blockingTypes"] = blocking
        spec["pauseAllowed"] = False  # a running lift move is not paused (startPause stops driving)
        spec["cancelAllowed"] = action_type in ("pick", "drop")  # the lift holds where it is
    # 2.0.0: the published schema puts the enum on the array itself, so no list validates;
    # blockingTypes (optional) is left out there
    return spec


def factsheet(cfg: VdaConfig, header_id: int, now: float, params: RobotParams,
              state_interval_s: float, visualization_interval_s: float) -> dict[str, Any]:
    """The forklift's figures (``robot/params.py``, ``robot/footprint.py``) in the factsheet."""
    d = cfg.dialect
    outline = footprint_outline(params)
    xs, ys = outline[:, 0], outline[:, 1]
    length, width = float(xs.max() - xs.min()), float(ys.max() - ys.min())
    lift_lo, lift_hi = params.lift_stroke_m
    decel = params.max_accel_mps2
    omega_max = params.max_speed_mps / params.wheelbase_m  # pivot: rear wheel at full speed, 90 deg
    wheel_d = 2.0 * params.wheel_radius_m
    wheels = [
        {"type": "DRIVE", "isActiveDriven": True, "isActiveSteered": True,
         "position": {"x": -params.wheelbase_m, "y": 0.0, "theta": 0.0}, "diameter": wheel_d, "width": 0.08,
         "constraints": f"steering +-{math.degrees(params.steering_limit_rad):.0f} deg at "
                        f"{math.degrees(params.steering_rate_rad_s):.0f} deg/s"},
        *({"type": "FIXED", "isActiveDriven": False, "isActiveSteered": False,
           "position": {"x": 0.0, "y": y, "theta": 0.0}, "diameter": 0.08, "width": 0.06}
          for y in params.tine_centres_y_m),
    ]
    polygon = [{"x": float(x), "y": float(y)} for x, y in outline]
    actions = [
        _action_spec(d, "cancelOrder", "stop at once and clear the order", ["INSTANT"],
                     [("orderId", "STRING", "the order to cancel")], ["NONE"]),
        _action_spec(d, "startPause", "stop driving; the order is kept", ["INSTANT"], [], ["NONE"]),
        _action_spec(d, "stopPause", "resume the order", ["INSTANT"], [], ["NONE"]),
        _action_spec(d, d.init_position, "set the pose on the map", ["INSTANT"],
                     [("x", "NUMBER", "m"), ("y", "NUMBER", "m"), ("theta", "NUMBER", "rad"),
                      ("mapId", "STRING", "the robot's map"),
                      ("lastNodeId", "STRING", "node the robot is on")],
                     ["NONE"]),
        _action_spec(d, "stateRequest", "publish a state now", ["INSTANT"], [], ["NONE"]),
        _action_spec(d, "factsheetRequest", "publish the factsheet now", ["INSTANT"], [], ["NONE"]),
        _action_spec(d, "pick", "lift the forks under a pack until its load is sensed", ["INSTANT", "NODE"],
                     [("height", "NUMBER", "lift height in m (default 0.10)"),
                      ("loadId", "STRING", "the pack's id")], ["HARD", "SOFT"]),
        _action_spec(d, "drop", "lower the forks until the load is gone", ["INSTANT", "NODE"],
                     [("height", "NUMBER", "lift height in m (default 0.0)"),
                      ("loadId", "STRING", "the pack's id")], ["HARD", "SOFT"]),
    ]
    load_set = {"setName": "battery_pack", "loadType": "battery_pack", "loadPositions": ["forks"],
                "boundingBoxReference": {"x": PACK_CENTRE_X_M, "y": 0.0, "z": 0.0},
                "loadDimensions": {"length": PACK_LENGTH_M, "width": PACK_WIDTH_M},
                "description": "the van's traction battery, carried on the forks"}
    if d.major >= 3:
        load_set.update({"maximumWeight": MAX_LOAD_MASS_KG, "minimumLoadhandlingHeight": lift_lo,
                         "maximumLoadhandlingHeight": lift_hi})
    else:
        load_set.update({"maxWeight": MAX_LOAD_MASS_KG, "minLoadhandlingHeight": lift_lo,
                         "maxLoadhandlingHeight": lift_hi})
    optional = [{"parameter": "order.nodes.nodePosition", "support": "REQUIRED",
                 "description": "freely navigating: every node needs its position"},
                {"parameter": "order.nodes.nodePosition.theta", "support": "SUPPORTED"},
                {"parameter": "order.nodes.nodePosition.allowedDeviationXY", "support": "SUPPORTED"},
                {"parameter": "order.nodes.nodePosition.allowedDeviationTheta", "support": "SUPPORTED"}]
    msg: dict[str, Any] = {**header(cfg, header_id, now)}
    if d.major >= 3:
        msg["typeSpecification"] = {
            "seriesName": "forklift-station", "seriesDescription":
                "battery-exchange forklift: one steered and driven rear wheel, two fixed front rolls",
            "mobileRobotKinematics": "THREE_WHEEL", "mobileRobotClass": "FORKLIFT",
            "maximumLoadMass": MAX_LOAD_MASS_KG, "localizationTypes": ["NATURAL"],
            "navigationTypes": ["FREELY_NAVIGATING"]}
        msg["physicalParameters"] = {
            "minimumSpeed": 0.0, "maximumSpeed": params.max_speed_mps, "minimumAngularSpeed": 0.0,
            "maximumAngularSpeed": omega_max, "maximumAcceleration": params.max_accel_mps2,
            "maximumDeceleration": decel, "minimumHeight": CHASSIS_HEIGHT_M,
            "maximumHeight": CHASSIS_HEIGHT_M + lift_hi, "width": width, "length": length}
        msg["protocolLimits"] = {"maximumStringLengths": {}, "maximumArrayLengths": {}, "timing": {
            "minimumOrderInterval": 0.0, "minimumStateInterval": cfg.min_state_interval_s,
            "defaultStateInterval": state_interval_s, "visualizationInterval": visualization_interval_s}}
        msg["protocolFeatures"] = {"optionalParameters": optional, "mobileRobotActions": actions}
        msg["mobileRobotGeometry"] = {"wheelDefinitions": wheels, "envelopes2d": [
            {"envelope2dId": "unloaded", "vertices": polygon, "description": "chassis and tines, base_link"}]}
    else:
        msg["typeSpecification"] = {
            "seriesName": "forklift-station", "seriesDescription":
                "battery-exchange forklift: one steered and driven rear wheel, two fixed front rolls",
            "agvKinematic": "THREEWHEEL", "agvClass": "FORKLIFT", "maxLoadMass": MAX_LOAD_MASS_KG,
            "localizationTypes": ["NATURAL"], "navigationTypes": ["AUTONOMOUS"]}
        msg["physicalParameters"] = {
            "speedMin": 0.0, "speedMax": params.max_speed_mps, "accelerationMax": params.max_accel_mps2,
            "decelerationMax": decel, "heightMin": CHASSIS_HEIGHT_M, "heightMax": CHASSIS_HEIGHT_M + lift_hi,
            "width": width, "length": length}
        msg["protocolLimits"] = {"maxStringLens": {}, "maxArrayLens": {}, "timing": {
            "minOrderInterval": 0.0, "minStateInterval": cfg.min_state_interval_s,
            "defaultStateInterval": state_interval_s, "visualizationInterval": visualization_interval_s}}
        msg["protocolFeatures"] = {"optionalParameters": optional, "agvActions": actions}
        msg["agvGeometry"] = {"wheelDefinitions": wheels, "envelopes2d": [
            {"set": "unloaded", "polygonPoints": polygon, "description": "chassis and tines, base_link"}]}
    msg["loadSpecification"] = {"loadPositions": ["forks"], "loadSets": [load_set]}
    return msg
