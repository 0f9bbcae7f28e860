"""Runs recorded as MCAP: what the robot saw and believed, in Foxglove's schemas (JSON encoding).

``McapRunWriter`` writes one run; the scenario runner (``forklift sim run --record``) and the
server's run recorder (``server.runs``) feed it. Channels (REP-105 frames ``map -> odom ->
base_link -> laser``):

| topic | schema | what |
|---|---|---|
| ``/scan`` | foxglove.LaserScan | every scan the stack used, frame ``laser`` (+ ``range_min``/``max``) |
| ``/odom`` | foxglove.PoseInFrame | base_link in ``odom`` (wheel odometry) |
| ``/pose`` | foxglove.PoseInFrame | the localization's estimate of base_link in ``map`` |
| ``/tf`` | foxglove.FrameTransforms | map->odom (estimate's correction), odom->base_link, base_link->laser |
| ``/plan`` | foxglove.PosesInFrame | the navigator's global plan in ``map``, each time it changes |
| ``/sim/truth`` | foxglove.PoseInFrame | simulation only: the true base_link in ``map`` |

Stamps are the robot's clock (simulated seconds in simulation), log time = stamp in ns.
Channels are registered at their first message, so a hardware run has no ``/sim/truth``.
``read_mcap`` turns a recording back into scans with odometry for mapping (``forklift map build
run.mcap --format mcap``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import IO, Any

import numpy as np

from robot.geometry import Pose2D
from robot.messages import LaserScan
from robot.recording import foxglove as fx

SCAN, ODOM, POSE, TF, PLAN, TRUTH = "/scan", "/odom", "/pose", "/tf", "/plan", "/sim/truth"
CHANNELS = {SCAN: "foxglove.LaserScan", ODOM: "foxglove.PoseInFrame", POSE: "foxglove.PoseInFrame",
            TF: "foxglove.FrameTransforms", PLAN: "foxglove.PosesInFrame", TRUTH: "foxglove.PoseInFrame"}
PROFILE = ""  # no ROS profile: plain JSON channels
DEFAULT_CHUNK_BYTES = 256 * 1024  # a recording cut off by a crash loses at most about this much


class McapRunWriter:
    """One run as an MCAP file. ``max_bytes``: stop writing (``full`` True) once the file is this big;
    what was written stays a valid, finished recording."""

    def __init__(self, output: str | Path | IO[bytes], *, max_bytes: int | None = None,
                 metadata: dict[str, str] | None = None, chunk_size: int = DEFAULT_CHUNK_BYTES) -> None:
        from mcap.writer import CompressionType, Writer

        self._own = isinstance(output, str | Path)
        if self._own:
            Path(output).parent.mkdir(parents=True, exist_ok=True)
        self._stream: IO[bytes] = open(output, "wb") if self._own else output  # noqa: SIM115 (closed in close)
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library="forklift-station")
        if metadata:
            self._writer.add_metadata("run", {str(k): str(v) for k, v in metadata.items()})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq = 0
        self.max_bytes = max_bytes
        self.full = False
        self.closed = False
        self.messages = 0
        self._sensor_pose: Pose2D | None = None
        self._last_scan_stamp: float | None = None
        self._last_plan: np.ndarray | None = None

    # --- low level ------------------------------------------------------------------------
    def _channel(self, topic: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            name = CHANNELS[topic]
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._schemas[name] = self._writer.register_schema(name, "jsonschema",
                                                                         fx.schema_bytes(name))
            ch = self._channels[topic] = self._writer.register_channel(topic, "json", sid)
        return ch

    def _write(self, topic: str, stamp: float, msg: dict[str, Any]) -> None:
        if self.closed or self.full:
            return
        t = max(0, round(stamp * 1e9))
        self._seq += 1
        self._writer.add_message(self._channel(topic), log_time=t, publish_time=t, sequence=self._seq,
                                 data=json.dumps(msg, separators=(",", ":")).encode())
        self.messages += 1
        if self.max_bytes is not None and self.bytes_written >= self.max_bytes:
            self.full = True

    @property
    def bytes_written(self) -> int:
        """Bytes in the file so far: the chunks written (the open chunk, at most ``chunk_size``
        before compression, is not counted yet)."""
        try:
            return int(self._stream.tell())
        except (OSError, ValueError):
            return 0

    # --- what a run holds -------------------------------------------------------------------
    def scan(self, scan: LaserScan) -> bool:
        """Write ``scan`` unless it is the one written last (same stamp); True when written."""
        if self._last_scan_stamp is not None and scan.stamp == self._last_scan_stamp:
            return False
        self._last_scan_stamp = scan.stamp
        self._sensor_pose = scan.sensor_pose
        msg = fx.laser_scan(scan.stamp, scan.frame_id or "laser", scan.angle_min, scan.angle_increment,
                            scan.ranges)
        msg["range_min"], msg["range_max"] = float(scan.range_min), float(scan.range_max)
        self._write(SCAN, scan.stamp, msg)
        return True

    def state(self, stamp: float, estimate: Pose2D, odom: Pose2D, truth: Pose2D | None = None) -> None:
        """Odometry, the estimate, the frames it implies and (simulation) the truth of one instant."""
        self._write(ODOM, stamp, fx.pose_in_frame(stamp, "odom", odom))
        self._write(POSE, stamp, fx.pose_in_frame(stamp, "map", estimate))
        tfs = [fx.transform(stamp, "map", "odom", estimate.compose(odom.inverse())),
               fx.transform(stamp, "odom", "base_link", odom)]
        if self._sensor_pose is not None:
            tfs.append(fx.transform(stamp, "base_link", "laser", self._sensor_pose))
        self._write(TF, stamp, {"transforms": tfs})
        if truth is not None:
            self._write(TRUTH, stamp, fx.pose_in_frame(stamp, "map", truth))

    def plan(self, stamp: float, poses: np.ndarray | None) -> bool:
        """Write the plan if it differs from the last one written (None or empty: nothing)."""
        if poses is None or len(poses) == 0:
            return False
        p = np.asarray(poses, dtype=float)
        last = self._last_plan
        if last is not None and last.shape == p.shape and np.array_equal(last, p):
            return False
        self._last_plan = p.copy()
        self._write(PLAN, stamp, fx.poses_in_frame(stamp, "map", p[:, :3]))
        return True

    def close(self) -> None:
        """Finish the file (summary, index): after this it is a complete recording."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
        finally:
            if self._own:
                self._stream.close()


def recording_path(target: str | Path, name: str, multiple: bool) -> Path:
    """Where ``forklift sim run --record TARGET`` writes a trial named ``name``: TARGET itself when it
    is a ``.mcap`` file and only one trial runs; else ``TARGET/<name>.mcap`` (TARGET a directory) or
    ``<stem>_<name>.mcap`` beside a ``.mcap`` TARGET."""
    t = Path(target)
    if t.suffix.lower() == ".mcap":
        return t if not multiple else t.with_name(f"{t.stem}_{name}.mcap")
    if t.exists() and not t.is_dir():
        raise ValueError(f"--record {t}: not a directory and not a .mcap file")
    return t / f"{name}.mcap"


def file_size(path: str | Path) -> int:
    return os.stat(path).st_size
