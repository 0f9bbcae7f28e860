"""The VDA 5050 vehicle: orders and instant actions in, stack commands and messages out.

Pure, like the stack's algorithms: ``receive`` takes one message from the broker, ``step`` takes
the newest ``RobotState``; both return the ``robot.runtime.interface`` commands to apply (the
same ones the server's queue sends, so there is one rule set), and ``outbox`` holds the messages
to publish. The wall-clock time comes in as ``now`` (message timestamps, the 30 s state period);
action timeouts run on robot time (``RobotState.stamp``), so a loaded host cannot fail them.

Driving. The vehicle drives node by node along the released base: one ``NavigateTo`` per node,
to the node's position with its ``theta`` (else the heading of the edge, any final heading
accepted) and its ``allowedDeviationXY``/``allowedDeviationTheta`` as tolerances (never tighter
than the robot can do); the robot's own planner plans each edge with its kinematics. A node with
a ``pick`` or ``drop`` action is approached as a docking goal (``NavigateTo(docking=True)``). Each
``NavigateTo`` carries its own ``command_id`` (negative: the server's queue numbers its own with positive
ids, so the two never meet) and only a state echoing it (``RobotState.nav_command_id``) reports its
outcome, as in the server's mission executor: an earlier goal's "succeeded" (to the same node, say)
is never taken for this one's, and a state naming another command means ours was replaced. It stops at
each node and, at the decision point, waits for an order update (``newBaseRequest`` is set once
the last released node is the one it drives to and a horizon exists). Broker lost: nothing
changes here; the vehicle finishes its base and waits there.

Actions. ``pick`` raises the forks (``SetLift``, default 0.10 m) and finishes once the lift is up
and the robot senses the load (``RobotState.load_detected``, from the lift drive's current),
``drop`` lowers them and finishes once the load is gone; either fails after a timeout. Node
actions run one after another in the listed order; driving waits while a SOFT or HARD one is
left. ``cancelOrder`` cancels the navigation and the actions, and is FINISHED once the robot
stands still.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from pathlib import PurePath
from typing import Any

from robot.geometry import Pose2D
from robot.navstate import ACTIVE, NavState
from robot.params import RobotParams
from robot.runtime import interface as ri
from robot.vda5050 import messages, schema
from robot.vda5050.order import FINAL, OrderBook, Problem, xy_deviation
from robot.vda5050.protocol import POSITION_ACTIONS, VdaConfig

try:  # the lift height that carries a pack clear of its stand (issue 13)
    from robot.payload import CARRY_HEIGHT_M as PICK_HEIGHT_M
except ImportError:  # before the battery-exchange station's robot side is merged
    PICK_HEIGHT_M = 0.10
LIFT_REACHED_M = 0.01
LOAD_GRACE_S = 2.0  # robot time to sense the load (debounced) once the lift is at its height
LIFT_TIMEOUT_S = 20.0  # robot time for the whole pick/drop
MAX_INSTANT_STATES = 50  # the newest instant actions' states kept in the state message
RETRY_REFUSED_S = 2.0  # wall time before a refused NavigateTo is tried again (e.g. after an e-stop)


@dataclass
class Outgoing:
    topic: str  # order, state, visualization, connection, factsheet
    payload: dict[str, Any]
    qos: int = 0
    retain: bool = False


class LiftAction:
    """pick / drop by the lift: raise or lower, then wait for the load sensing to agree."""

    def __init__(self, action: dict[str, Any], lift_range: tuple[float, float]) -> None:
        self.action = action
        self.kind = action["actionType"]
        p = {kv["key"]: kv["value"] for kv in action.get("actionParameters", [])}
        default = PICK_HEIGHT_M if self.kind == "pick" else 0.0
        h = p.get("height", default)
        if not isinstance(h, int | float) or not lift_range[0] <= h <= lift_range[1]:
            raise ValueError(f"{self.kind}: height {h!r} m is outside the lift's stroke {lift_range} m")
        self.height = float(h)
        self.started_at: float | None = None
        self.reached_at: float | None = None
        self.status = "WAITING"
        self.result = ""

    def start(self, s: ri.RobotState) -> list[ri.Command]:
        self.started_at, self.status = s.stamp, "RUNNING"
        return [ri.SetLift(self.height)]

    def step(self, s: ri.RobotState) -> None:
        if self.status != "RUNNING" or self.started_at is None:
            return
        if self.reached_at is None and abs(s.lift_height_m - self.height) <= LIFT_REACHED_M:
            self.reached_at = s.stamp
        load = bool(getattr(s, "load_detected", False))  # issue 13's load sensing
        want = self.kind == "pick"
        if self.reached_at is not None and load == want:
            self.status, self.result = "FINISHED", f"load {'sensed' if want else 'gone'}"
        elif self.reached_at is not None and s.stamp - self.reached_at > LOAD_GRACE_S:
            self.status = "FAILED"
            self.result = "no load sensed on the forks" if want else "the load is still on the forks"
        elif s.stamp - self.started_at > LIFT_TIMEOUT_S:
            self.status, self.result = "FAILED", f"lift did not reach {self.height:.2f} m"

    def stop(self, s: ri.RobotState, lift_range: tuple[float, float]) -> list[ri.Command]:
        """Canceled: the lift holds where it is."""
        self.status, self.result = "FAILED", "canceled"
        return [ri.SetLift(min(max(s.lift_height_m, lift_range[0]), lift_range[1]))]


class Vehicle:
    def __init__(self, cfg: VdaConfig, params: RobotParams, map_id: str = "") -> None:
        self.cfg = cfg
        self.d = cfg.dialect
        self.params = params
        self.map_id = map_id or cfg.map_id
        self.book = OrderBook(self.d, self.map_id, max_edge_speed_floor=params.nominal_speed_mps)
        self.outbox: list[Outgoing] = []
        self.paused = False
        self.instant_states: list[dict[str, Any]] = []
        self.instant_errors: list[Problem] = []
        self.run_errors: list[Problem] = []  # e.g. a node the navigator could not reach
        self._ids = {"state": 0, "visualization": 0, "factsheet": 0}
        # (node, goal, command id, the robot has reported that id): the navigation in progress
        self._nav: tuple[dict[str, Any], Pose2D, int, bool] | None = None
        self._nav_ids = itertools.count(-1, -1)  # negative: never an id of the server's queue (> 0)
        self._nav_blocked_until = 0.0
        self._queue: list[LiftAction | Problem] = []  # node actions to run, in order
        self._running: LiftAction | None = None
        self._instant_lift: LiftAction | None = None
        self._cancel: dict[str, Any] | None = None  # the cancelOrder in progress
        self._pause_action: dict[str, Any] | None = None
        self._last_state_key = ""
        self._last_state_at = -1e9
        self._last_vis_at = -1e9
        self._state_due = True
        self._factsheet_due = True
        self._state: ri.RobotState | None = None

    # --- messages in ----------------------------------------------------------------------
    def observe(self, s: ri.RobotState) -> None:
        """The newest state, for judging an order that arrives before the next ``step``."""
        self._state = s

    def receive(self, topic: str, payload: bytes, now: float) -> list[ri.Command]:
        """One message from the broker (``order`` or ``instantActions``)."""
        try:
            msg = json.loads(payload)
        except (ValueError, UnicodeDecodeError) as exc:
            msg, problems = None, [f"not JSON: {exc}"]
        else:
            problems = schema.errors(self.cfg.version, topic, msg)
        self._state_due = True
        if problems:
            where = "order" if topic == "order" else "instantActions"
            refs = []
            if isinstance(msg, dict):
                for key in ("orderId", "orderUpdateId", "headerId"):
                    if isinstance(msg.get(key), str | int):
                        refs.append((key, str(msg[key])))
            refs.append(("topic", where))
            p = Problem(self.d.validation, f"{where} message is not valid VDA 5050 {self.cfg.version}: "
                                           + "; ".join(problems[:3]), references=refs)
            if topic == "order":
                self.book.errors = [p]
            else:
                self.instant_errors = [p]
            return []
        if topic == "order":
            return self._on_order(msg)
        return self._on_instant(msg, now)

    def _on_order(self, msg: dict[str, Any]) -> list[ri.Command]:
        s = self._state
        x, y = (s.pose.x, s.pose.y) if s is not None else (math.nan, math.nan)
        verdict, first_actions = self.book.receive(msg, x, y)
        if verdict == "accepted":
            self.run_errors = []
            if msg["orderUpdateId"] == self.book.order_update_id and first_actions:
                self._enqueue(first_actions)
        return []

    def _enqueue(self, actions: list[dict[str, Any]]) -> None:
        lo_hi = self.params.lift_stroke_m
        for a in actions:
            try:
                self._queue.append(LiftAction(a, lo_hi))
            except ValueError as exc:
                self.book.set_action_status(a["actionId"], "FAILED", str(exc))

    def _on_instant(self, msg: dict[str, Any], now: float) -> list[ri.Command]:
        cmds: list[ri.Command] = []
        for a in msg["actions"]:
            st = {"actionId": a["actionId"], "actionType": a["actionType"], "actionStatus": "RUNNING"}
            keep = [x for x in self.instant_states if x["actionId"] != a["actionId"]]
            self.instant_states = [*keep[-(MAX_INSTANT_STATES - 1):], st]
            cmds += self._instant(a, st)
        return cmds

    def _instant(self, a: dict[str, Any], st: dict[str, Any]) -> list[ri.Command]:
        kind = a["actionType"]
        p = {kv["key"]: kv["value"] for kv in a.get("actionParameters", [])}
        s = self._state
        self.instant_errors = []
        if kind == "cancelOrder":
            oid = p.get("orderId")
            if self.book.idle or self.book.canceled or (oid is not None and oid != self.book.order_id):
                st.update(actionStatus="FAILED", resultDescription="no order to cancel")
                self.instant_errors = [Problem(self.d.no_order_to_cancel, "no active order to cancel",
                                               references=[("actionId", a["actionId"])])]
                return []
            cmds: list[ri.Command] = [ri.CancelNavigation()]
            running = self.book.cancel()
            self._nav = None
            for job in [self._running, *self._queue]:
                if isinstance(job, LiftAction):
                    if s is not None and job is self._running:
                        cmds += job.stop(s, self.params.lift_stroke_m)
                    self.book.set_action_status(job.action["actionId"], "FAILED", "order canceled")
            for aid in running:
                self.book.set_action_status(aid, "FAILED", "order canceled")
            self._running, self._queue = None, []
            self._cancel = st
            return cmds
        if kind == "startPause":
            self.paused = True
            self._pause_action = st
            return [ri.PauseNavigation()]
        if kind == "stopPause":
            self.paused = False
            st["actionStatus"] = "FINISHED"
            return [ri.ResumeNavigation()] if s is not None and s.nav_state == NavState.PAUSED else []
        if kind in POSITION_ACTIONS:
            try:
                x, y, theta = float(p["x"]), float(p["y"]), float(p["theta"])
            except (KeyError, TypeError, ValueError):
                st.update(actionStatus="FAILED", resultDescription="x, y and theta are required numbers")
                return []
            if p.get("mapId", self.map_id) != self.map_id:
                st.update(actionStatus="FAILED", resultDescription=f"unknown map {p.get('mapId')!r}")
                return []
            if "lastNodeId" in p:
                self.book.last_node_id = str(p["lastNodeId"])
            st["actionStatus"] = "FINISHED"
            return [ri.SetInitialPose(Pose2D(x, y, theta))]
        if kind == "stateRequest":
            self._state_due = True
            self._last_state_at = -1e9
            st["actionStatus"] = "FINISHED"
            return []
        if kind == "factsheetRequest":
            self._factsheet_due = True
            st["actionStatus"] = "FINISHED"
            return []
        if kind in ("pick", "drop"):
            if self._instant_lift is not None or self._running is not None or s is None:
                st.update(actionStatus="FAILED", resultDescription="the lift is busy")
                return []
            try:
                job = LiftAction(a, self.params.lift_stroke_m)
            except ValueError as exc:
                st.update(actionStatus="FAILED", resultDescription=str(exc))
                return []
            self._instant_lift = job
            return job.start(s)
        st.update(actionStatus="FAILED", resultDescription=f"instant action {kind!r} is not supported")
        self.instant_errors = [Problem(self.d.invalid_instant, f"instant action {kind!r} is not supported",
                                       references=[("actionId", a["actionId"])])]
        return []

    def command_refused(self, cmd: ri.Command, reason: str, now: float) -> None:
        """The stack refused a command the vehicle gave (e.g. a goal during an e-stop)."""
        if isinstance(cmd, ri.NavigateTo) and self._nav is not None:
            self._nav = None
            self._nav_blocked_until = now + RETRY_REFUSED_S

    # --- the robot's state in ---------------------------------------------------------------
    def step(self, s: ri.RobotState, now: float) -> list[ri.Command]:
        """Follow the order by the newest state; queue the messages due."""
        self._state = s
        if not self.cfg.map_id and s.map_yaml:  # the map the robot runs on names the mapId
            self.map_id = self.book.map_id = PurePath(s.map_yaml).stem
        cmds: list[ri.Command] = []
        self._step_instants(s)
        self._step_driving(s, now, cmds)
        self._step_actions(s, cmds)
        self._publish_due(s, now)
        return cmds

    def _step_instants(self, s: ri.RobotState) -> None:
        if self._cancel is not None and not messages.driving(s) and s.nav_state not in ACTIVE:
            self._cancel["actionStatus"] = "FINISHED"
            self._cancel = None
        if self._pause_action is not None and not messages.driving(s):
            self._pause_action["actionStatus"] = "FINISHED"
            self._pause_action = None
        job = self._instant_lift
        if job is not None:
            job.step(s)
            if job.status in FINAL:
                for st in self.instant_states:
                    if st["actionId"] == job.action["actionId"]:
                        st.update(actionStatus=job.status, resultDescription=job.result)
                self._instant_lift = None

    def _step_actions(self, s: ri.RobotState, cmds: list[ri.Command]) -> None:
        if self._running is not None:
            self._running.step(s)
            aid = self._running.action["actionId"]
            if self._running.status in FINAL:
                self.book.set_action_status(aid, self._running.status, self._running.result)
                if self._running.status == "FAILED":
                    self.run_errors.append(Problem(self.d.action_failed, f"{self._running.kind}: "
                                                   f"{self._running.result}", level="CRITICAL",
                                                   references=[("actionId", aid)]))
                self._running = None
        if self._running is None and self._queue and not self.paused and self._instant_lift is None:
            job = self._queue.pop(0)
            if isinstance(job, LiftAction):
                self._running = job
                cmds += job.start(s)
                self.book.set_action_status(job.action["actionId"], "RUNNING")

    def _blocking(self) -> bool:
        jobs = [self._running, *self._queue]
        return any(isinstance(j, LiftAction) and j.action["blockingType"] in ("SOFT", "HARD") for j in jobs)

    def _step_driving(self, s: ri.RobotState, now: float, cmds: list[ri.Command]) -> None:
        if self._nav is not None:
            node, goal, cid, seen = self._nav
            if s.nav_command_id != cid:
                if not seen:
                    return  # not taken yet: the state predates our command
                self._nav = None
                self.run_errors.append(Problem(self.d.node_unreachable,
                                               f"navigation to node {node['nodeId']!r} was replaced by "
                                               "another command", level="CRITICAL",
                                               references=[("nodeId", node["nodeId"])]))
                return
            if not seen:
                self._nav = (node, goal, cid, True)
            if s.nav_state == NavState.SUCCEEDED:
                self._nav = None
                self._enqueue(self.book.traverse())
            elif s.nav_state in (NavState.ABORTED, NavState.CANCELED) and not self.book.canceled:
                self._nav = None
                self.run_errors.append(Problem(self.d.node_unreachable, f"node {node['nodeId']!r}: "
                                               f"{s.nav_state} ({s.nav_reason})", level="CRITICAL",
                                               references=[("nodeId", node["nodeId"])]))
            return
        if self.paused or self._blocking() or self.run_errors or s.estop or now < self._nav_blocked_until:
            return
        node = self.book.next_node()
        if node is None:
            return
        goal, xy_tol, yaw_tol = self._goal(node, s)
        if s.pose.distance_to(goal) <= xy_tol and abs(_wrap(s.pose.yaw - goal.yaw)) <= yaw_tol \
                and not messages.driving(s):
            self._enqueue(self.book.traverse())  # already there (e.g. a stitching node in place)
            return
        # a node where the forks pick or drop is approached as a dock: straight, slow, the tines
        # (only they) allowed into the pack's space
        docking = any(a["actionType"] in ("pick", "drop") for a in node.get("actions", []))
        cid = next(self._nav_ids)
        cmds.append(ri.NavigateTo(goal, xy_tol, yaw_tol, docking=docking, command_id=cid))
        self._nav = (node, goal, cid, False)

    def _goal(self, node: dict[str, Any], s: ri.RobotState) -> tuple[Pose2D, float, float]:
        pos = node["nodePosition"]
        x, y = float(pos["x"]), float(pos["y"])
        tech_xy, tech_yaw = self.params.goal_xy_tolerance_m, self.params.goal_yaw_tolerance_rad
        xy_tol = max(xy_deviation(node), tech_xy)
        if "theta" in pos:
            yaw_tol = max(float(pos.get("allowedDeviationTheta", 0.0)), tech_yaw)
            return Pose2D(x, y, float(pos["theta"])), xy_tol, yaw_tol
        dx, dy = x - s.pose.x, y - s.pose.y
        yaw = math.atan2(dy, dx) if math.hypot(dx, dy) > xy_tol else s.pose.yaw
        return Pose2D(x, y, yaw), xy_tol, math.pi  # no theta: any final heading

    # --- messages out -----------------------------------------------------------------------
    @property
    def new_base_request(self) -> bool:
        return self.book.has_horizon and self.book.released_left() <= 1

    def errors(self, s: ri.RobotState) -> list[dict[str, Any]]:
        problems = [*self.book.errors, *self.instant_errors, *self.run_errors]
        return [p.as_error(self.d) for p in problems] + messages.robot_errors(self.d, s)

    def _state_key(self, s: ri.RobotState) -> str:
        b = self.book
        return json.dumps([b.order_id, b.order_update_id, b.last_node_id, b.last_node_sequence_id,
                           [n["sequenceId"] for n in b.nodes], [e["sequenceId"] for e in b.edges],
                           [(k, v["actionStatus"]) for k, v in b.action_states.items()],
                           [(x["actionId"], x["actionStatus"]) for x in self.instant_states],
                           [(e["errorType"], e.get("errorDescription", "")) for e in self.errors(s)],
                           messages.driving(s), self.paused, self.new_base_request, s.estop, s.charging,
                           bool(getattr(s, "load_detected", False))])

    def _publish_due(self, s: ri.RobotState, now: float) -> None:
        if self._factsheet_due:
            self._factsheet_due = False
            self._ids["factsheet"] += 1
            self.outbox.append(Outgoing("factsheet", messages.factsheet(
                self.cfg, self._ids["factsheet"], now, self.params, self.cfg.state_interval_s,
                self.cfg.visualization_interval_s), retain=True))
        key = self._state_key(s)
        changed = key != self._last_state_key or self._state_due
        since = now - self._last_state_at
        if (changed and since >= self.cfg.min_state_interval_s) or since >= self.cfg.state_interval_s:
            self._ids["state"] += 1
            self.outbox.append(Outgoing("state", self.state_message(s, now)))
            self._last_state_key, self._last_state_at, self._state_due = key, now, False
        if now - self._last_vis_at >= self.cfg.visualization_interval_s:
            self._ids["visualization"] += 1
            self.outbox.append(Outgoing("visualization", messages.visualization(
                self.cfg, self._ids["visualization"], now, s, self.map_id, self._ids["state"])))
            self._last_vis_at = now

    def state_message(self, s: ri.RobotState, now: float) -> dict[str, Any]:
        return messages.state(self.cfg, self._ids["state"], now, s, self.map_id, self.book,
                              self.instant_states, self.errors(s), self.paused, self.new_base_request)

    def on_connected(self) -> None:
        """A (re)connection: the factsheet (retained) and a full state go out at once."""
        self._factsheet_due = True
        self._state_due = True
        self._last_state_at = -1e9

    def take_outbox(self) -> list[Outgoing]:
        out, self.outbox = self.outbox, []
        return out


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))
