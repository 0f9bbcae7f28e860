"""The mission queue: missions run one after the other, step by step, driven by robot states.

A mission is an ordered list of resolved steps (VDA 5050 would call them nodes with actions):
``navigate`` and ``dock`` send ``NavigateTo`` with a fresh ``command_id`` and wait for the robot to
report the outcome *of that command* (``RobotState.nav_command_id``); ``lift`` sends ``SetLift``
and waits until the forks are there; ``wait`` waits on
the robot's clock (so a fast simulation waits fast too). ``pick`` and ``drop`` (VDA 5050's load
actions, with its parameters ``loadId``, ``stationName``, ``stationType``) lift or lower the forks
and then *confirm* with the robot's load sensor (``RobotState.load_detected``, judged from the lift
drive's current): a pick succeeds only when the load is sensed (else the forks go down again and the
step fails), a drop only when the load is gone; a drop whose pack would land outside the
tolerance of its station (judged from the robot's pose estimate) is refused before the forks move.
A step's success and whatever ``on_step_done`` writes with it (the inventory) are one transaction.
Pause, resume and cancel are instant actions. Time comes only from the robot states' stamps; the
executor has no clock of its own.

Statuses: queued, running, paused, succeeded, failed, canceled (terminal: the last three).

E-stop (EN ISO 13850, ISO 3691-4: a reset must not start motion): pressing it fails the running
mission; queued missions, and missions submitted meanwhile, stay queued, and after the e-stop is
released the queue stays held until an operator resumes it (``resume_queue``). The flag is kept
across robot process restarts (a restarted robot reports no e-stop), not across server restarts.
Everything is persisted at each transition; the run recorder appends the trajectory as it goes.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from robot.geometry import Pose2D
from robot.navstate import RESULTS, NavState
from robot.runtime.interface import (
    CancelNavigation,
    Command,
    NavigateTo,
    PauseNavigation,
    ResumeNavigation,
    RobotState,
    SetLift,
)
from server.db import Store, utcnow
from server.runs import RunRecorder

log = logging.getLogger("forklift.missions")

TERMINAL = ("succeeded", "failed", "canceled")
ACTIVE = ("running", "paused")
LIFT_TOLERANCE_M = 0.005
LOAD_SETTLE_S = 0.5  # robot seconds at the pick/drop height before the load sensor is believed
LOAD_WAIT_S = 3.0  # robot seconds at that height for the sensor to confirm, else the step fails
HOLD_ESTOP = "e-stop is active (after its release an operator must resume the queue)"
HOLD_RESUME = "the e-stop was released: an operator must resume the queue"
HOLD_SERVER_START = "the server (re)started with missions queued: an operator must resume the queue"
HOLD_NOT_LOCALIZED = "robot is not localized"


class MissionError(ValueError):
    """A mission request that cannot be honoured (unknown id, wrong status); message says why."""


class MissionNotFound(MissionError):
    pass


@dataclass
class _Active:
    mission_id: int
    steps: list[dict[str, Any]]
    step_ids: list[int]
    index: int = -1
    step_started_t: float = 0.0
    paused_since: float | None = None
    paused_total: float = 0.0
    goal: Pose2D | None = None
    nav_id: int = 0  # the NavigateTo this step sent: only a state echoing it reports its outcome
    extra: dict[str, Any] = field(default_factory=dict)


def step_timeout_s(step: dict[str, Any]) -> float:
    """Robot-clock seconds a step may take before it fails."""
    if step["type"] in ("navigate", "dock"):
        return float(step.get("timeout_s") or 600.0)
    if step["type"] in ("lift", "pick", "drop"):
        return float(step.get("timeout_s") or 60.0)
    return float(step["seconds"]) + 60.0


def drop_refusal(step: dict[str, Any], state: RobotState) -> str:
    """Why a drop may not set its pack down here ("" : it may): the pack's pose implied by the
    robot's estimate (``robot.payload.pack_pose_for_dock``) against the station's, within
    ``xy_tolerance`` / ``yaw_tolerance``. Judged before lowering, so a refused pack stays on the forks."""
    from robot.payload import pack_pose_for_dock

    g = step.get("pack_goal")
    if g is None:
        return ""
    want = Pose2D(float(g["x"]), float(g["y"]), float(g["yaw"]))
    have = pack_pose_for_dock(state.pose)
    d = have.distance_to(want)
    dyaw = abs(math.remainder(have.yaw - want.yaw, 2 * math.pi))
    tol_xy, tol_yaw = float(step["xy_tolerance"]), float(step["yaw_tolerance"])
    if d <= tol_xy and dyaw <= tol_yaw:
        return ""
    return (
        f"drop of {step.get('loadId')} at {step.get('stationName')} refused: the pack would be "
        f"{d * 100:.1f} cm / {math.degrees(dyaw):.1f} deg off its place (tolerance {tol_xy * 100:.1f} cm / "
        f"{math.degrees(tol_yaw):.1f} deg); it stays on the forks"
    )


class MissionExecutor:
    """Feed it every ``RobotState`` (``on_state``); call the instant actions from any thread."""

    def __init__(
        self,
        store: Store,
        send: Callable[[Command], None],
        recorder: RunRecorder,
        map_version: Callable[[], int | None] = lambda: None,
    ) -> None:
        self.store = store
        self.send = send
        self.recorder = recorder
        self.map_version = map_version
        self._lock = threading.RLock()
        # NavigateTo command ids, unique across server starts too (a robot process may outlive one)
        self._nav_ids = itertools.count(time.time_ns() // 1_000_000 % 2**31 * 1000 + 1)
        self._active: _Active | None = None
        self._last_state: RobotState | None = None
        self.listeners: list[Callable[[int], None]] = []  # called with a mission id on every change
        # called inside the transaction that marks a step succeeded: (db, mission id, step index,
        # step, state); what it writes commits with the step, and if it raises neither is written
        self.on_step_done: Callable[[Any, int, int, dict[str, Any], RobotState], None] | None = None
        self._maybe_queued = True  # False once the queue was seen empty (saves a query per state)
        self.hold_reason = ""  # why queued missions do not start ("" = they would)
        self.resume_required = False  # an e-stop was seen: nothing starts until resume_queue()
        self._resume_why = HOLD_RESUME
        self._recover_after_restart()
        if self.store.query("select id from missions where status = 'queued' limit 1"):
            # missions queued before a server stop do not drive off by themselves at the next start:
            # nobody may be watching the robot that the last operator left (a reset never starts motion)
            self.resume_required, self._resume_why = True, HOLD_SERVER_START

    # --- queries -----------------------------------------------------------------------
    def get(self, mission_id: int) -> dict[str, Any]:
        m = self.store.get("missions", mission_id)
        if m is None:
            raise MissionNotFound(f"mission {mission_id} does not exist")
        steps = self.store.query(
            "select idx, type, params_json, status, reason, started_at, ended_at "
            "from mission_steps where mission_id = ? order by idx",
            [mission_id],
        )
        m["steps"] = [
            {
                "index": s["idx"],
                "type": s["type"],
                **json.loads(s["params_json"]),
                "status": s["status"],
                "reason": s["reason"],
                "started_at": s["started_at"],
                "ended_at": s["ended_at"],
            }
            for s in steps
        ]
        return m

    def list(self, status: str | None = None, limit: int = 100) -> list[dict[str, Any]]:
        if status:
            ids = self.store.query(
                "select id from missions where status = ? order by id desc limit ?", [status, limit]
            )
        else:
            ids = self.store.query("select id from missions order by id desc limit ?", [limit])
        return [self.get(r["id"]) for r in ids]

    @property
    def active_id(self) -> int | None:
        a = self._active
        return a.mission_id if a else None

    def active_step(self) -> tuple[int, int] | None:
        a = self._active
        return (a.mission_id, a.index) if a and a.index >= 0 else None

    def active_summary(self) -> dict[str, Any] | None:
        """The running mission from memory (no database read): id, step index and type, status."""
        a = self._active
        if a is None:
            return None
        step = a.steps[a.index]["type"] if 0 <= a.index < len(a.steps) else None
        return {
            "id": a.mission_id,
            "step": max(a.index, 0),
            "step_type": step,
            "steps": len(a.steps),
            "status": "paused" if a.paused_since is not None else "running",
        }

    @property
    def lock(self) -> threading.RLock:
        """Held while a state is handled: what is checked under it stays true until released."""
        return self._lock

    def estop_active(self) -> bool:
        """The last robot state reports the e-stop pressed."""
        s = self._last_state
        return s is not None and s.estop

    def busy(self) -> bool:
        """True while a mission is running or paused, or one is queued and about to start."""
        if self._active is not None:
            return True
        return bool(self.store.query("select id from missions where status = 'queued' limit 1"))

    # --- submission and instant actions ------------------------------------------------------
    def submit(self, steps: list[dict[str, Any]], who: str, name: str = "") -> int:
        """Queue a mission of already validated and resolved steps; returns its id."""
        if not steps:
            raise MissionError("a mission needs at least one step")
        with self.store.tx() as db:
            mid = int(
                db["missions"]
                .insert(
                    {
                        "name": name,
                        "status": "queued",
                        "current_step": None,
                        "reason": "",
                        "run_id": None,
                        "created_at": utcnow(),
                        "created_by": who,
                        "started_at": None,
                        "ended_at": None,
                    }
                )
                .last_pk
            )
            for i, s in enumerate(steps):
                params = {k: v for k, v in s.items() if k != "type"}
                db["mission_steps"].insert(
                    {
                        "mission_id": mid,
                        "idx": i,
                        "type": s["type"],
                        "params_json": json.dumps(params),
                        "status": "pending",
                        "reason": "",
                        "started_at": None,
                        "ended_at": None,
                    }
                )
        self._maybe_queued = True
        self._notify(mid)
        return mid

    def pause(self, mission_id: int) -> None:
        with self._lock:
            a = self._require_active(mission_id, "paused", ("running",))
            if a.index >= 0 and a.steps[a.index]["type"] in ("navigate", "dock"):
                self.send(PauseNavigation())
            a.paused_since = self._last_state.stamp if self._last_state else 0.0
            self._set_status(mission_id, "paused")
            self.recorder.event("paused", "mission paused", a.paused_since)

    def resume(self, mission_id: int) -> None:
        with self._lock:
            a = self._require_active(mission_id, "resumed", ("paused",))
            now = self._last_state.stamp if self._last_state else 0.0
            if a.paused_since is not None:
                a.paused_total += max(0.0, now - a.paused_since)
            a.paused_since = None
            if a.index >= 0 and a.steps[a.index]["type"] in ("navigate", "dock"):
                self.send(ResumeNavigation())
            self._set_status(mission_id, "running")
            self.recorder.event("resumed", "mission resumed", now)

    def cancel(self, mission_id: int, reason: str = "canceled by request") -> None:
        with self._lock:
            m = self.store.get("missions", mission_id)
            if m is None:
                raise MissionNotFound(f"mission {mission_id} does not exist")
            if m["status"] in TERMINAL:
                raise MissionError(f"mission {mission_id} is already {m['status']}")
            if self._active is not None and self._active.mission_id == mission_id:
                a = self._active
                if a.index >= 0 and a.steps[a.index]["type"] in ("navigate", "dock"):
                    try:
                        self.send(CancelNavigation())
                    except Exception as exc:  # robot down: the mission ends anyway
                        log.warning("cancel: could not reach the robot: %s", exc)
                self._finish("canceled", reason)
            else:
                self._end_pending_steps(mission_id, "canceled")
                self.store.update(
                    "missions", mission_id, {"status": "canceled", "reason": reason, "ended_at": utcnow()}
                )
                self._notify(mission_id)

    def robot_died(self, reason: str) -> None:
        """The robot process died: the running mission fails with that reason."""
        with self._lock:
            if self._active is not None:
                self.recorder.event(
                    "robot_died", reason, self._last_state.stamp if self._last_state else None
                )
                self._finish("failed", reason)

    def estop(self) -> None:
        with self._lock:
            self.resume_required, self._resume_why = True, HOLD_RESUME
            self.hold_reason = HOLD_ESTOP
            if self._active is not None:
                self._finish("failed", "e-stop pressed")

    def hold_for(self, state: RobotState | None) -> str:
        """Why a queued mission would not start on ``state`` ("" = it would)."""
        if state is not None and state.estop:
            return HOLD_ESTOP
        if self.resume_required:
            return self._resume_why
        if state is not None and not state.localized:
            return HOLD_NOT_LOCALIZED
        return ""

    def resume_queue(self) -> bool:
        """An operator's explicit start after an e-stop: queued missions may start again.
        Returns whether the queue was held for that; refused while the e-stop is still active."""
        with self._lock:
            s = self._last_state
            if s is not None and s.estop:
                raise MissionError("the e-stop is still active: release it first, then resume the queue")
            was = self.resume_required
            self.resume_required = False
            self._maybe_queued = True
            self.hold_reason = self.hold_for(s) if s is not None else ""
            return was

    # --- the loop ------------------------------------------------------------------------
    def on_state(self, state: RobotState) -> None:
        with self._lock:
            self._last_state = state
            if state.estop:
                self.resume_required, self._resume_why = True, HOLD_RESUME
            if self._active is None:
                self.hold_reason = self.hold_for(state)
                self._maybe_start(state)
                if self._active is None:
                    return
            a = self._active
            self.recorder.sample(state)
            if state.estop:
                self._finish("failed", "e-stop is active")
                return
            if a.paused_since is not None:
                return
            if a.index < 0:
                self._start_step(0, state)
                return
            self._progress(a, state)

    def start_queued(self, state: RobotState) -> bool:
        """Start the next queued mission now, on ``state`` (the newest, being handled), rather than
        at the next state: a caller that just submitted the next phase of a job (the swap jobs)
        gets its first command out before this state is acknowledged, so no robot time passes
        between two phases for want of a state. The queue's holds apply as in ``on_state``.
        Returns whether a mission started."""
        with self._lock:
            if self._active is not None:
                return False
            self._last_state = state
            self.hold_reason = self.hold_for(state)
            self._maybe_start(state)
            a = self._active
            if a is None:
                return False
            if a.index < 0 and a.paused_since is None:
                self._start_step(0, state)
            return True

    def _maybe_start(self, state: RobotState) -> None:
        if not self._maybe_queued:
            return
        # the queue holds (missions stay queued) while the robot cannot start one, and after an
        # e-stop until an operator resumes it (hold_reason is set by on_state)
        if self.hold_reason:
            return
        rows = self.store.query("select id from missions where status = 'queued' order by id limit 1")
        if not rows:
            self._maybe_queued = False
            return
        mid = int(rows[0]["id"])
        m = self.get(mid)
        steps = [
            {k: v for k, v in s.items() if k not in ("index", "status", "reason", "started_at", "ended_at")}
            for s in m["steps"]
        ]
        step_ids = [
            r["id"]
            for r in self.store.query("select id from mission_steps where mission_id = ? order by idx", [mid])
        ]
        run_id = self.recorder.open(mid, self.map_version(), state)
        self.store.update("missions", mid, {"status": "running", "started_at": utcnow(), "run_id": run_id})
        self._active = _Active(mid, steps, step_ids)
        self.recorder.event("start", f"mission {mid} started with {len(steps)} step(s)", state.stamp)
        self._notify(mid)

    def _start_step(self, index: int, state: RobotState) -> None:
        a = self._active
        assert a is not None
        if index >= len(a.steps):
            self._finish("succeeded", "")
            return
        a.index, a.step_started_t, a.paused_total = index, state.stamp, 0.0
        a.goal, a.nav_id, a.extra = None, 0, {}
        step = a.steps[index]
        self.store.update("mission_steps", a.step_ids[index], {"status": "running", "started_at": utcnow()})
        self.store.update("missions", a.mission_id, {"current_step": index})
        self.recorder.event("step", f"step {index + 1}: {step['type']}", state.stamp, step)
        if step["type"] in ("navigate", "dock"):
            g = step["goal"]
            a.goal = Pose2D(float(g["x"]), float(g["y"]), float(g["yaw"]))
            a.nav_id = next(self._nav_ids)
            self.send(
                NavigateTo(
                    a.goal,
                    xy_tolerance=float(step["xy_tolerance"]),
                    yaw_tolerance=float(step["yaw_tolerance"]),
                    docking=step["type"] == "dock",
                    command_id=a.nav_id,
                )
            )
        elif step["type"] == "lift" or step["type"] == "pick":
            self.send(SetLift(float(step["height"])))
        elif step["type"] == "drop":
            why = drop_refusal(step, state)
            if why:
                self._notify(a.mission_id)
                self._finish("failed", why)
                return
            self.send(SetLift(0.0))
        self._notify(a.mission_id)

    def _progress(self, a: _Active, state: RobotState) -> None:
        step = a.steps[a.index]
        elapsed = state.stamp - a.step_started_t - a.paused_total
        done, failure = False, ""
        if step["type"] in ("navigate", "dock"):
            # only the outcome of this step's own command counts: an earlier navigation's result
            # (to the same pose, say, before an e-stop) is never taken for this one's
            if state.nav_command_id == a.nav_id and state.nav_state in RESULTS:
                if state.nav_state == NavState.SUCCEEDED:
                    done = True
                elif state.nav_state == NavState.ABORTED:
                    failure = f"navigation aborted: {state.nav_reason or 'no reason given'}"
                elif state.nav_state == NavState.CANCELED:
                    failure = f"navigation canceled by the robot: {state.nav_reason or 'no reason given'}"
        elif step["type"] == "lift":
            done = abs(state.lift_height_m - float(step["height"])) <= LIFT_TOLERANCE_M
        elif step["type"] == "wait":
            done = elapsed >= float(step["seconds"])
        elif step["type"] in ("pick", "drop"):
            done, failure = self._load_step(a, step, state)
        if not done and not failure and elapsed > step_timeout_s(step):
            failure = f"step {a.index + 1} ({step['type']}) timed out after {elapsed:.0f} s"
        if failure:
            self._finish("failed", failure)
        elif done:
            try:
                with self.store.tx() as db:
                    db.execute(
                        "update mission_steps set status = 'succeeded', ended_at = ? where id = ?",
                        [utcnow(), a.step_ids[a.index]],
                    )
                    if self.on_step_done is not None:
                        self.on_step_done(db, a.mission_id, a.index, step, state)
            except Exception as exc:  # nothing of the step's outcome was written
                log.exception("step %s of mission %s: confirmation failed", a.index + 1, a.mission_id)
                why = f"step {a.index + 1} ({step['type']}): could not record its outcome: {exc}"
                self._finish("failed", why)
                return
            self._start_step(a.index + 1, state)

    def _load_step(self, a: _Active, step: dict[str, Any], state: RobotState) -> tuple[bool, str]:
        """(done, failure) of a pick or drop: at the height, the load sensor decides."""
        x = a.extra
        sensed = bool(getattr(state, "load_detected", False))
        where = step.get("stationName") or "?"
        if x.get("lowering"):  # a pick that sensed nothing: fail once the forks are down again
            if state.lift_height_m <= LIFT_TOLERANCE_M:
                return False, x["lowering"]
            return False, ""
        target = float(step["height"]) if step["type"] == "pick" else 0.0
        if abs(state.lift_height_m - target) > LIFT_TOLERANCE_M:
            x.pop("at_height_t", None)
            return False, ""
        t0 = x.setdefault("at_height_t", state.stamp)
        waited = state.stamp - t0
        if waited < LOAD_SETTLE_S:
            return False, ""
        if step["type"] == "pick":
            if sensed:
                return True, ""
            if waited >= LOAD_WAIT_S:
                x["lowering"] = (
                    f"pick of {step.get('loadId')} at {where}: no load sensed on the forks after lifting "
                    f"(the pack is not where the inventory says); forks lowered again"
                )
                self.send(SetLift(0.0))
            return False, ""
        if not sensed:
            why = drop_refusal(step, state)
            return (False, why) if why else (True, "")
        if waited >= LOAD_WAIT_S:
            return False, f"drop of {step.get('loadId')} at {where}: the load is still sensed, forks lowered"
        return False, ""

    # --- helpers -----------------------------------------------------------------------
    def _finish(self, status: str, reason: str) -> None:
        a = self._active
        if a is None:
            return
        if 0 <= a.index < len(a.step_ids):
            step_status = "succeeded" if status == "succeeded" else status
            self.store.update(
                "mission_steps",
                a.step_ids[a.index],
                {"status": step_status, "reason": reason, "ended_at": utcnow()},
            )
        self._end_pending_steps(a.mission_id, "canceled" if status != "succeeded" else "succeeded")
        self.recorder.close(status, reason, self._last_state)
        self.store.update(
            "missions", a.mission_id, {"status": status, "reason": reason, "ended_at": utcnow()}
        )
        self._active = None
        log.info("mission %s %s%s", a.mission_id, status, f": {reason}" if reason else "")
        self._notify(a.mission_id)

    def _end_pending_steps(self, mission_id: int, status: str) -> None:
        with self.store.lock:
            self.store.db.execute(
                "update mission_steps set status = ? where mission_id = ? and status = 'pending'",
                [status, mission_id],
            )
            self.store.db.conn.commit()

    def _require_active(self, mission_id: int, verb: str, allowed: tuple[str, ...]) -> _Active:
        m = self.store.get("missions", mission_id)
        if m is None:
            raise MissionNotFound(f"mission {mission_id} does not exist")
        if m["status"] not in allowed or self._active is None or self._active.mission_id != mission_id:
            raise MissionError(
                f"mission {mission_id} is {m['status']}: only a {' or '.join(allowed)} mission can be {verb}"
            )
        return self._active

    def _set_status(self, mission_id: int, status: str) -> None:
        self.store.update("missions", mission_id, {"status": status})
        self._notify(mission_id)

    def _recover_after_restart(self) -> None:
        """Missions left running or paused by a server that died are failed (their robot state is
        unknown), and so is the step that was running; the steps after it are canceled. Nothing
        may stay ``running`` with nobody running it."""
        reason = "server stopped while it ran"
        for r in self.store.query("select id from missions where status in ('running', 'paused')"):
            now = utcnow()
            with self.store.tx() as db:  # one mission at a time, all or nothing
                db.execute(
                    "update mission_steps set status = 'failed', reason = ?, ended_at = ? "
                    "where mission_id = ? and status = 'running'",
                    [reason, now, r["id"]],
                )
                db.execute(
                    "update mission_steps set status = 'canceled', reason = ?, ended_at = ? "
                    "where mission_id = ? and status = 'pending'",
                    [reason, now, r["id"]],
                )
                db["missions"].update(r["id"], {"status": "failed", "ended_at": now, "reason": reason})
        for r in self.store.query("select id from runs where outcome is null"):
            self.store.update(
                "runs",
                r["id"],
                {
                    "outcome": "failed",
                    "ended_at": utcnow(),
                    "reason": "server restarted while the run was open",
                },
            )

    def _notify(self, mission_id: int) -> None:
        for cb in list(self.listeners):
            try:
                cb(mission_id)
            except Exception:
                log.exception("mission listener failed")
