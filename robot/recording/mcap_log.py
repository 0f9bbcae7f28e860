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
| ``/map`` | foxglove.Grid | the map the robot localizes on, once at the start (ROS occupancy values) |

Stamps are the robot's clock (simulated seconds in simulation), log time = stamp in ns.
Channels are registered at their first message, so a hardware run has no ``/sim/truth``.
``read_mcap`` turns a recording back into scans with odometry for mapping (``forklift map build
run.mcap --format mcap``).
"""

from __future__ import annotations

import json
import math
import os
import struct
from pathlib import Path
from typing import IO, Any

import numpy as np

from robot.geometry import Pose2D, wrap_angle
from robot.grid import OccupancyGrid
from robot.messages import LaserScan
from robot.recording import foxglove as fx
from robot.slam.logs import LogError, ScanRecord

SCAN, ODOM, POSE, TF, PLAN, TRUTH, MAP = "/scan", "/odom", "/pose", "/tf", "/plan", "/sim/truth", "/map"
CHANNELS = {SCAN: "foxglove.LaserScan", ODOM: "foxglove.PoseInFrame", POSE: "foxglove.PoseInFrame",
            TF: "foxglove.FrameTransforms", PLAN: "foxglove.PosesInFrame", TRUTH: "foxglove.PoseInFrame",
            MAP: "foxglove.Grid"}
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
        """Write ``scan`` unless it is not newer than the last one written; True when written."""
        if self._last_scan_stamp is not None and scan.stamp <= self._last_scan_stamp:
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

    def map(self, stamp: float, grid: OccupancyGrid) -> None:
        """The map the run is on (written once, at the start)."""
        self._write(MAP, stamp, fx.occupancy_grid(stamp, grid))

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


# --- reading back ------------------------------------------------------------------------------
def _stamp(msg: dict[str, Any], fallback_ns: int) -> float:
    t = msg.get("timestamp")
    if isinstance(t, dict) and "sec" in t:
        return float(t["sec"]) + float(t.get("nsec", 0)) * 1e-9
    return fallback_ns * 1e-9


def _odom_at(times: np.ndarray, poses: np.ndarray, t: float) -> Pose2D:
    """base_link in odom at ``t``, interpolated between the odometry messages around it (held
    at the first/last one outside them); yaw interpolated along the shorter way."""
    i = int(np.searchsorted(times, t))
    if i <= 0 or i >= len(times):
        x, y, yaw = poses[0 if i <= 0 else -1]
        return Pose2D(float(x), float(y), float(yaw))
    t0, t1 = times[i - 1], times[i]
    a = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
    p0, p1 = poses[i - 1], poses[i]
    dyaw = math.atan2(math.sin(p1[2] - p0[2]), math.cos(p1[2] - p0[2]))
    return Pose2D(float(p0[0] + a * (p1[0] - p0[0])), float(p0[1] + a * (p1[1] - p0[1])),
                  wrap_angle(float(p0[2] + a * dyaw)))


def read_mcap(path: str | Path) -> list[ScanRecord]:
    """The scans of a recording with the odometry at each scan's time, in the order recorded.

    Needs ``/scan`` (foxglove.LaserScan, frame ``laser``) and ``/odom`` (foxglove.PoseInFrame,
    base_link in ``odom``); the laser's mount is read from ``/tf`` (base_link -> laser; none: at
    base_link). A scan's odometry is interpolated at its own stamp. Raises ``LogError`` naming the
    file and the channel or byte offset: not an MCAP file, a file cut off (a chunk or record
    incomplete, or no footer: the recording was never finished), a missing channel, a channel
    with another schema, no scans, no odometry, a message that is not what its schema says.
    Nothing partial is returned.
    """
    from mcap.exceptions import InvalidMagic, McapError
    from mcap.records import Channel, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    p = Path(path)
    if not p.is_file():
        raise LogError(f"{p}: no such file")
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}  # id -> (topic, schema name)
    scans: list[tuple[int, dict[str, Any]]] = []
    odom: list[tuple[float, Pose2D]] = []
    laser_pose: Pose2D | None = None
    finished = False
    with open(p, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False, validate_crcs=True).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                elif isinstance(rec, Message):
                    topic = channels.get(rec.channel_id, ("", ""))[0]
                    if topic in (SCAN, ODOM, TF):
                        try:
                            msg = json.loads(rec.data)
                        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                            raise LogError(f"{p}: a message on {topic} is not JSON ({exc})") from exc
                        if topic == SCAN:
                            scans.append((rec.log_time, msg))
                        elif topic == ODOM:
                            odom.append((_stamp(msg, rec.log_time), _pose_field(p, topic, msg)))
                        elif laser_pose is None:
                            laser_pose = _laser_mount(msg)
                elif isinstance(rec, Footer):
                    finished = True
        except InvalidMagic as exc:
            raise LogError(f"{p}: not an MCAP file ({exc})") from exc
        except (McapError, struct.error, EOFError) as exc:
            raise LogError(f"{p}: cut off at byte {f.tell()} of {p.stat().st_size} in the middle of a "
                           f"chunk or record ({type(exc).__name__}): the recording is incomplete; no map "
                           "is built from part of a log") from exc
    if not finished:
        raise LogError(f"{p}: no MCAP footer: the recording was cut off (never finished); no map is built "
                       "from part of a log")
    topics = {t: s for t, s in channels.values()}
    for topic in (SCAN, ODOM):
        if topic not in topics:
            raise LogError(f"{p}: no channel {topic} ({CHANNELS[topic]}); the recording has: "
                           f"{', '.join(sorted(topics)) or 'no channels'}")
        if topics[topic] != CHANNELS[topic]:
            raise LogError(f"{p}: channel {topic} has schema {topics[topic]!r}, expected {CHANNELS[topic]}")
    if not scans:
        raise LogError(f"{p}: channel {SCAN} has no messages: no scans to map from")
    if not odom:
        raise LogError(f"{p}: channel {ODOM} has no messages: no odometry for the scans")
    odom.sort(key=lambda o: o[0])
    times = np.array([t for t, _ in odom])
    poses = np.array([q.as_tuple() for _, q in odom])
    mount = laser_pose or Pose2D()
    out = []
    for k, (log_time, msg) in enumerate(scans):
        try:
            ranges = np.asarray(msg["ranges"], dtype=float)
            a0, a1 = float(msg["start_angle"]), float(msg["end_angle"])
        except (KeyError, TypeError, ValueError) as exc:
            raise LogError(f"{p}: scan {k + 1} on {SCAN} is not a foxglove.LaserScan ({exc!r})") from exc
        if ranges.ndim != 1 or len(ranges) < 2:
            raise LogError(f"{p}: scan {k + 1} on {SCAN} has {ranges.size} ranges (at least 2 needed)")
        t = _stamp(msg, log_time)
        out.append(ScanRecord(timestamp=t, ranges=ranges, angle_min=a0,
                              angle_increment=(a1 - a0) / (len(ranges) - 1),
                              range_max=float(msg.get("range_max", math.inf)),
                              odom=_odom_at(times, poses, t), laser_pose=mount))
    return out


def _pose_field(path: Path, topic: str, msg: dict[str, Any]) -> Pose2D:
    try:
        return fx.pose2d_from(msg["pose"])
    except (KeyError, TypeError, ValueError) as exc:
        raise LogError(f"{path}: a message on {topic} is not a foxglove.PoseInFrame ({exc!r})") from exc


def _laser_mount(msg: dict[str, Any]) -> Pose2D | None:
    for tf in msg.get("transforms", []) if isinstance(msg, dict) else []:
        if tf.get("parent_frame_id") == "base_link" and tf.get("child_frame_id") == "laser":
            tr, q = tf["translation"], tf["rotation"]
            return fx.pose2d_from({"position": tr, "orientation": q})
    return None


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
