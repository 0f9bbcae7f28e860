"""Foxglove's message schemas (JSON Schema) and the messages of this robot in them, as plain dicts.

Foxglove Studio opens an MCAP channel whose schema is named ``foxglove.<Type>`` with encoding
``jsonschema`` and whose messages are JSON: it then shows laser scans, poses, paths and the
transform tree without any plugin. The schemas below are the subsets of Foxglove's published
ones (https://docs.foxglove.dev/docs/visualization/message-schemas) that this robot fills; we
write them out here instead of depending on ``foxglove-sdk``. Everything 2-D is put in the
z = 0 plane, yaw as a quaternion about z (REP-103).
"""

from __future__ import annotations

import base64
import json
import math
from typing import Any

import numpy as np

from robot.geometry import Pose2D, quaternion_from_yaw
from robot.grid import OccupancyGrid

_NUM = {"type": "number"}
TIME = {"type": "object", "title": "time",
        "properties": {"sec": {"type": "integer", "minimum": 0},
                       "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
VECTOR3 = {"title": "foxglove.Vector3", "type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
QUATERNION = {"title": "foxglove.Quaternion", "type": "object",
              "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}
POSE = {"title": "foxglove.Pose", "type": "object",
        "properties": {"position": VECTOR3, "orientation": QUATERNION}}
FRAME_TRANSFORM = {
    "title": "foxglove.FrameTransform", "type": "object",
    "properties": {"timestamp": TIME, "parent_frame_id": {"type": "string"},
                   "child_frame_id": {"type": "string"}, "translation": VECTOR3, "rotation": QUATERNION},
}

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.LaserScan": {
        "title": "foxglove.LaserScan", "type": "object",
        "properties": {"timestamp": TIME, "frame_id": {"type": "string"}, "pose": POSE,
                       "start_angle": _NUM, "end_angle": _NUM,
                       "ranges": {"type": "array", "items": _NUM},
                       "intensities": {"type": "array", "items": _NUM}},
    },
    "foxglove.FrameTransforms": {
        "title": "foxglove.FrameTransforms", "type": "object",
        "properties": {"transforms": {"type": "array", "items": FRAME_TRANSFORM}},
    },
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame", "type": "object",
        "properties": {"timestamp": TIME, "frame_id": {"type": "string"}, "pose": POSE},
    },
    "foxglove.Grid": {
        "title": "foxglove.Grid", "type": "object",
        "properties": {"timestamp": TIME, "frame_id": {"type": "string"}, "pose": POSE,
                       "column_count": {"type": "integer", "minimum": 0},
                       "cell_size": {"title": "foxglove.Vector2", "type": "object",
                                     "properties": {"x": _NUM, "y": _NUM}},
                       "row_stride": {"type": "integer", "minimum": 0},
                       "cell_stride": {"type": "integer", "minimum": 0},
                       "fields": {"type": "array", "items": {
                           "title": "foxglove.PackedElementField", "type": "object",
                           "properties": {"name": {"type": "string"},
                                          "offset": {"type": "integer", "minimum": 0},
                                          "type": {"type": "integer"}}}},
                       "data": {"type": "string", "contentEncoding": "base64"}},
    },
    "foxglove.PosesInFrame": {
        "title": "foxglove.PosesInFrame", "type": "object",
        "properties": {"timestamp": TIME, "frame_id": {"type": "string"},
                       "poses": {"type": "array", "items": POSE}},
    },
}


def schema_bytes(name: str) -> bytes:
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()


def time_of(stamp: float) -> dict[str, int]:
    """Seconds (robot clock, >= 0) as Foxglove's {sec, nsec}."""
    ns = max(0, round(stamp * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def pose_of(p: Pose2D) -> dict[str, Any]:
    qx, qy, qz, qw = quaternion_from_yaw(p.yaw)
    return {"position": {"x": p.x, "y": p.y, "z": 0.0}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}


def pose2d_from(d: dict[str, Any]) -> Pose2D:
    """The 2-D pose of a Foxglove Pose (yaw about z; roll and pitch are dropped)."""
    pos, q = d["position"], d["orientation"]
    x, y, z, w = (float(q.get(k, 0.0)) for k in ("x", "y", "z", "w"))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return Pose2D(float(pos["x"]), float(pos["y"]), yaw)


def transform(stamp: float, parent: str, child: str, p: Pose2D) -> dict[str, Any]:
    qx, qy, qz, qw = quaternion_from_yaw(p.yaw)
    return {"timestamp": time_of(stamp), "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": p.x, "y": p.y, "z": 0.0}, "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}}


def laser_scan(stamp: float, frame_id: str, angle_min: float, angle_increment: float,
               ranges: np.ndarray) -> dict[str, Any]:
    """A scan in its own frame. Foxglove has no "no return": such beams (inf, NaN) are written as
    0 (Foxglove draws nothing there), so a reader cannot tell them from a range of 0, which no
    laser reports (its range_min is above 0)."""
    r = np.asarray(ranges, dtype=float)
    r = np.where(np.isfinite(r), r, 0.0)
    return {"timestamp": time_of(stamp), "frame_id": frame_id, "pose": pose_of(Pose2D()),
            "start_angle": float(angle_min),
            "end_angle": float(angle_min + angle_increment * max(len(r) - 1, 0)),
            "ranges": np.round(r, 4).tolist(), "intensities": []}


def pose_in_frame(stamp: float, frame_id: str, p: Pose2D) -> dict[str, Any]:
    return {"timestamp": time_of(stamp), "frame_id": frame_id, "pose": pose_of(p)}


INT8 = 2  # foxglove.NumericType


def occupancy_grid(stamp: float, grid: OccupancyGrid) -> dict[str, Any]:
    """The map as a foxglove.Grid in ``map``: one INT8 field ``occupancy`` with the ROS values
    (-1 unknown, 0 free .. 100 occupied), row 0 at the origin (lowest y), as nav_msgs does."""
    data = np.ascontiguousarray(grid.data, dtype=np.int8)
    return {"timestamp": time_of(stamp), "frame_id": "map", "pose": pose_of(grid.origin),
            "column_count": int(grid.width), "cell_size": {"x": grid.resolution, "y": grid.resolution},
            "row_stride": int(grid.width), "cell_stride": 1,
            "fields": [{"name": "occupancy", "offset": 0, "type": INT8}],
            "data": base64.b64encode(data.tobytes()).decode()}


def poses_in_frame(stamp: float, frame_id: str, poses: np.ndarray) -> dict[str, Any]:
    """(N, >=3) rows of x, y, yaw (a plan) as a PosesInFrame, drawn by Foxglove as a path."""
    rows = np.asarray(poses, dtype=float).reshape(-1, np.asarray(poses).shape[-1] if len(poses) else 3)
    return {"timestamp": time_of(stamp), "frame_id": frame_id,
            "poses": [pose_of(Pose2D(float(r[0]), float(r[1]), float(r[2]))) for r in rows]}
