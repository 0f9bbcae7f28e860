"""Run history: one run per executed mission, its events and trajectories, written as they happen.

Every event and every trajectory sample is its own committed insert, so a crash of the server
loses at most the sample being written. Trajectories are downsampled in robot time (one sample
every ``period_s`` of the robot's clock), holding the estimate and, in simulation, the ground truth
of the same instant (``RobotState.sim_truth``), so the errors are estimate errors, not loop lag.

With ``recordings_dir`` every run is also recorded whole as MCAP (``robot.recording.mcap_log``,
Foxglove schemas): ``<recordings_dir>/run-<id>.mcap``, served at ``GET /api/runs/{id}/recording.mcap``.
It is written from the same ``RobotState`` stream, every state (not downsampled) with the raw
scans the robot process attaches (``RuntimeConfig.publish_scans``), so recording costs the control
loop nothing but handing over the scans it took. A file that reaches ``recording_max_bytes`` is
finished there (an event says so) while the run goes on; a write error ends the recording, never
the run. A server killed mid-run leaves the file without its summary (readable up to the last
written chunk; ``read_mcap`` says it was cut off).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from robot.grid import OccupancyGrid
from robot.runtime.interface import RobotState
from server.db import Store, utcnow

log = logging.getLogger("forklift.runs")


def recording_file(recordings_dir: Path, run_id: int) -> Path:
    return recordings_dir / f"run-{int(run_id)}.mcap"


class RunRecorder:
    """Records the one run that is open at a time (missions run one after the other)."""

    def __init__(self, store: Store, period_s: float = 0.2, recordings_dir: Path | None = None,
                 recording_max_bytes: int | None = None,
                 recordings_max_total_bytes: int | None = None,
                 map_grid: Callable[[], OccupancyGrid | None] | None = None) -> None:
        if not period_s > 0:
            raise ValueError("trajectory period must be positive")
        self.store = store
        self.period_s = period_s
        self.recordings_dir = recordings_dir
        self.recording_max_bytes = recording_max_bytes
        self.recordings_max_total_bytes = recordings_max_total_bytes
        self.map_grid = map_grid  # the active map, written into each recording at its start
        self._writer: Any = None  # robot.recording.mcap_log.McapRunWriter of the open run
        self.run_id: int | None = None
        self._last_t = -math.inf
        self._last_xy: tuple[float, float] | None = None
        self._distance = 0.0
        self._max_err: float | None = None
        self._last_err: float | None = None

    def open(self, mission_id: int | None, map_version_id: int | None, state: RobotState | None) -> int:
        if self.run_id is not None:
            raise RuntimeError("a run is already open")
        self.run_id = self.store.insert(
            "runs",
            {
                "mission_id": mission_id,
                "map_version_id": map_version_id,
                "started_at": utcnow(),
                "ended_at": None,
                "robot_t0": state.stamp if state else None,
                "robot_t1": None,
                "outcome": None,
                "reason": "",
                "distance_m": 0.0,
                "final_error_m": None,
                "max_error_m": None,
            },
        )
        self._last_t, self._last_xy, self._distance = -math.inf, None, 0.0
        self._max_err = self._last_err = None
        self._open_recording(mission_id, state)
        if state is not None:
            self.sample(state, force=True)
        return self.run_id

    def event(self, kind: str, message: str, robot_t: float | None = None, data: Any = None) -> None:
        if self.run_id is None:
            return
        self.store.insert(
            "run_events",
            {
                "run_id": self.run_id,
                "at": utcnow(),
                "robot_t": robot_t,
                "kind": kind,
                "message": message,
                "data_json": json.dumps(data or {}),
            },
        )

    # --- the MCAP recording -------------------------------------------------------------------
    @property
    def recording(self) -> bool:
        """Is the open run being recorded right now (its file not finished yet)?"""
        return self._writer is not None

    def _open_recording(self, mission_id: int | None, state: RobotState | None) -> None:
        if self.recordings_dir is None or self.run_id is None:
            return
        from robot.recording.mcap_log import McapRunWriter

        try:
            self._writer = McapRunWriter(recording_file(self.recordings_dir, self.run_id),
                                         max_bytes=self.recording_max_bytes,
                                         metadata={"run_id": str(self.run_id), "mission_id": str(mission_id)})
            grid = self.map_grid() if self.map_grid is not None else None
            if grid is not None:
                self._writer.map(state.stamp if state is not None else 0.0, grid)
        except OSError as exc:
            log.warning("run %s: cannot record: %s", self.run_id, exc)
            self.event("recording", f"not recorded: {exc}")

    def _record(self, state: RobotState) -> None:
        w = self._writer
        if w is None:
            return
        try:
            for scan in state.scans:
                w.scan(scan)
            if state.odom_pose is not None:
                w.state(state.stamp, state.pose, state.odom_pose, state.sim_truth)
            w.plan(state.stamp, state.global_path)
        except (OSError, ValueError) as exc:
            log.warning("run %s: recording stopped: %s", self.run_id, exc)
            self._writer = None
            self.event("recording", f"recording stopped: {exc}", state.stamp)
            return
        if w.full:
            self._finish_recording()
            self.event("recording", f"recording stopped at its size limit ({self.recording_max_bytes} bytes)",
                       state.stamp)

    def _finish_recording(self) -> None:
        w, self._writer = self._writer, None
        if w is not None:
            try:
                w.close()
            except (OSError, ValueError) as exc:
                log.warning("run %s: recording not finished: %s", self.run_id, exc)
            self._prune_recordings()

    def _prune_recordings(self) -> None:
        """Delete the oldest recordings (by run id) while all together exceed the total limit;
        never the one just finished."""
        cap, d = self.recordings_max_total_bytes, self.recordings_dir
        if cap is None or d is None:
            return
        files = []
        for p in d.glob("run-*.mcap"):
            try:
                files.append((int(p.stem[4:]), p, p.stat().st_size))
            except (ValueError, OSError):
                continue
        files.sort()
        total = sum(size for _, _, size in files)
        for run_id, p, size in files:
            if total <= cap or run_id == self.run_id:
                break
            try:
                p.unlink()
                total -= size
                log.info("recording of run %s deleted: recordings exceed %d bytes", run_id, cap)
            except OSError as exc:
                log.warning("cannot delete %s: %s", p, exc)

    def sample(self, state: RobotState, force: bool = False) -> None:
        """Append a trajectory sample if ``period_s`` of robot time passed since the last one
        (and record the state whole, when recording)."""
        if self.run_id is None:
            return
        self._record(state)
        p = state.pose
        if self._last_xy is not None:
            self._distance += math.hypot(p.x - self._last_xy[0], p.y - self._last_xy[1])
        self._last_xy = (p.x, p.y)
        truth = state.sim_truth
        if truth is not None:
            err = math.hypot(p.x - truth.x, p.y - truth.y)
            self._last_err = err
            self._max_err = err if self._max_err is None else max(self._max_err, err)
        if not force and state.stamp - self._last_t < self.period_s:
            return
        self._last_t = state.stamp
        self.store.insert(
            "trajectory",
            {
                "run_id": self.run_id,
                "t": state.stamp,
                "x": p.x,
                "y": p.y,
                "yaw": p.yaw,
                "true_x": truth.x if truth else None,
                "true_y": truth.y if truth else None,
                "true_yaw": truth.yaw if truth else None,
            },
        )

    def close(self, outcome: str, reason: str, state: RobotState | None) -> int | None:
        run_id = self.run_id
        if run_id is None:
            return None
        if state is not None:
            self.sample(state, force=True)
        self._finish_recording()
        self.event(
            "end", f"run {outcome}" + (f": {reason}" if reason else ""), state.stamp if state else None
        )
        self.store.update(
            "runs",
            run_id,
            {
                "ended_at": utcnow(),
                "robot_t1": state.stamp if state else None,
                "outcome": outcome,
                "reason": reason,
                "distance_m": round(self._distance, 4),
                "final_error_m": self._last_err,
                "max_error_m": self._max_err,
            },
        )
        self.run_id = None
        return run_id


def list_runs(store: Store, limit: int = 100, offset: int = 0) -> list[dict[str, Any]]:
    rows = store.query("select * from runs order by id desc limit ? offset ?", [limit, offset])
    for r in rows:
        t0, t1 = r.get("robot_t0"), r.get("robot_t1")
        r["duration_s"] = (t1 - t0) if (t0 is not None and t1 is not None) else None
    return rows


def recording_of(recorder: RunRecorder, run_id: int) -> Path | None:
    """The finished recording of run ``run_id``, or None (not recorded, or recording off).
    Raises ``RuntimeError`` while the run is still being recorded (the file is not complete)."""
    if recorder.recordings_dir is None:
        return None
    path = recording_file(recorder.recordings_dir, run_id)
    if not path.is_file():
        return None
    if recorder.run_id == run_id and recorder.recording:
        raise RuntimeError(f"run {run_id} is still being recorded: download it once it has ended")
    return path


def get_run(store: Store, run_id: int) -> dict[str, Any] | None:
    run = store.get("runs", run_id)
    if run is None:
        return None
    t0, t1 = run.get("robot_t0"), run.get("robot_t1")
    run["duration_s"] = (t1 - t0) if (t0 is not None and t1 is not None) else None
    run["map"] = None  # the map version the run ran on, so a client need not search all maps
    if run.get("map_version_id") is not None:
        rows = store.query(
            "select m.name, v.version from map_versions v join maps m on m.id = v.map_id where v.id = ?",
            [run["map_version_id"]],
        )
        if rows:
            run["map"] = {"name": rows[0]["name"], "version": rows[0]["version"]}
    events = store.query(
        "select at, robot_t, kind, message, data_json from run_events where run_id = ? order by id", [run_id]
    )
    for e in events:
        e["data"] = json.loads(e.pop("data_json") or "{}")
    traj = store.query(
        "select t, x, y, yaw, true_x, true_y, true_yaw from trajectory where run_id = ? order by id", [run_id]
    )
    run["events"] = events
    run["trajectory"] = {
        "t": [s["t"] for s in traj],
        "estimate": [[s["x"], s["y"], s["yaw"]] for s in traj],
        "truth": [[s["true_x"], s["true_y"], s["true_yaw"]] for s in traj if s["true_x"] is not None],
    }
    return run
