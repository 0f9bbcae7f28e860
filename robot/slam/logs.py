"""Laser logs for offline mapping: the one record type every log reader returns.

A log is a list of ``ScanRecord`` in the log's order, one per laser scan, each with the wheel
odometry at the scan's time. ``read_carmen`` reads CARMEN ``FLASER`` logs (the classic Radish
2-D SLAM data); ``robot.recording.mcap_log.read_mcap`` returns the same records from MCAP.

Conventions (REP-103): ranges in metres; beam ``i`` points at ``angle_min + i * angle_increment``
in the *laser* frame, counter-clockwise from the laser's x axis (forward). ``laser_pose`` is the
laser's mount pose in base_link (x forward, y left, yaw CCW); ``odom`` is base_link's pose in the
odometry frame. A range that is not finite, <= 0, or >= ``range_max`` means "no return".

CARMEN's angle convention (``FLASER n r_1 .. r_n x y theta odom_x odom_y odom_theta ipc_ts host
logger_ts``): the front laser (a SICK LMS mounted upright) scans counter-clockwise, so ``r_1``
looks to the robot's right (-90 deg) and the readings go counter-clockwise to the left. CARMEN
guesses the beam spacing from the count (``carmen_laser_guess_fov``): 181 or 361 readings span the
full 180 deg (1 or 0.5 deg apart, the last at +90 deg); 180 or 360 readings are 1 or 0.5 deg apart
with the last beam at +89 or +89.5 deg (the sensor's final beam dropped); any other count is
spread over 180 deg (``pi / (n - 1)`` apart). Checked on real data (ACES: 180 beams; MIT CSAIL:
361 beams): the map built from the corrected poses is sharpest with exactly this convention, and
the opposite sign gives a mirrored, smeared map (see docs/mapping.md). ``theta`` is CCW in radians.
``x y theta`` in FLASER is the laser's pose, ``odom_*`` the robot's odometry; the laser's forward
offset is the ``robot_frontlaser_offset`` PARAM (0 when absent).
"""

from __future__ import annotations

import gzip
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robot.geometry import Pose2D

# The SICK LMS's "no return" value as CARMEN logs it (81.91 m); used when the log says nothing.
CARMEN_DEFAULT_RANGE_MAX = 81.91
# FLASER fields besides the n ranges: "FLASER", n, x, y, theta, odom x, y, theta, ipc_ts, host, logger_ts.
_FLASER_EXTRA = 11


class LogError(ValueError):
    """A log that cannot be read; the message names the file and line (or channel) and says why."""


@dataclass(frozen=True)
class ScanRecord:
    """One laser scan with the odometry at its time.

    ``timestamp``: seconds (the log's own scan time; may repeat in logs that round it).
    ``ranges``: metres, shape (n,), float64. ``angle_min``/``angle_increment``: radians in the laser
    frame (REP-103, CCW from forward). ``range_max``: readings at or beyond it are no-returns.
    ``odom``: base_link in the odometry frame. ``laser_pose``: the laser's mount pose in base_link.
    """

    timestamp: float
    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    range_max: float
    odom: Pose2D
    laser_pose: Pose2D = field(default_factory=Pose2D)

    def angles(self) -> np.ndarray:
        """Each beam's angle in the laser frame."""
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))

    def valid(self) -> np.ndarray:
        """Mask of the beams that hit something (finite, > 0 and < range_max)."""
        r = self.ranges
        return np.isfinite(r) & (r > 0.0) & (r < self.range_max)

    def points_base(self, max_range: float | None = None) -> np.ndarray:
        """The valid hits as (N, 2) points in base_link, optionally only those below ``max_range``."""
        ok = self.valid()
        if max_range is not None:
            ok &= self.ranges < max_range
        a = self.angles()[ok]
        r = self.ranges[ok]
        pts = np.column_stack((r * np.cos(a), r * np.sin(a)))
        return self.laser_pose.transform_points(pts)


def carmen_beam_geometry(n: int) -> tuple[float, float]:
    """``(angle_min, angle_increment)`` for an n-beam CARMEN FLASER scan (see the module doc)."""
    if n in (180, 181):
        inc = math.radians(1.0)
    elif n in (360, 361):
        inc = math.radians(0.5)
    else:
        inc = math.pi / max(n - 1, 1)
    return -math.pi / 2.0, inc


def _open_text(path: Path):
    if path.suffix == ".gz":
        return gzip.open(path, "rt", encoding="utf-8", errors="replace")
    return open(path, encoding="utf-8", errors="replace")


def _floats(fields: list[str], where: str, what: str) -> list[float]:
    out = []
    for k, v in enumerate(fields):
        try:
            x = float(v)
        except ValueError:
            raise LogError(f"{where}: {what} field {k + 1} is not a number: {v!r}") from None
        if not math.isfinite(x):
            raise LogError(f"{where}: {what} field {k + 1} is not finite: {v!r}")
        out.append(x)
    return out


def read_carmen(path: str | Path) -> list[ScanRecord]:
    """Every FLASER scan of a CARMEN log (plain or .gz), in file order.

    Raises ``LogError`` naming the line for a FLASER line with the wrong number of fields or a
    field that is not a number, and for a log without FLASER lines or without odometry (no ODOM
    line and every FLASER odometry triple the same, i.e. the robot's motion was never logged).
    Lines of other messages (ODOM, PARAM, NEFF, comments) are skipped; ranges are not clipped.
    """
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    offset = 0.0
    range_max: float | None = None
    odom_lines = 0
    raw: list[tuple[float, np.ndarray, Pose2D]] = []
    with _open_text(path) as f:
        try:
            for lineno, line in enumerate(f, start=1):
                p = line.split()
                if not p or p[0].startswith("#"):
                    continue
                where = f"{path.name}: line {lineno}"
                if p[0] == "PARAM" and len(p) >= 3:
                    if p[1] == "robot_frontlaser_offset":
                        offset = _floats([p[2]], where, "PARAM robot_frontlaser_offset")[0]
                    elif p[1] == "robot_front_laser_max":
                        range_max = _floats([p[2]], where, "PARAM robot_front_laser_max")[0]
                    continue
                if p[0] == "ODOM":
                    odom_lines += 1
                    continue
                if p[0] != "FLASER":
                    continue
                if len(p) < 2:
                    raise LogError(f"{where}: FLASER line without a reading count")
                try:
                    n = int(p[1])
                except ValueError:
                    raise LogError(f"{where}: FLASER reading count is not an integer: {p[1]!r}") from None
                if n <= 0:
                    raise LogError(f"{where}: FLASER reading count must be positive, got {n}")
                if len(p) != n + _FLASER_EXTRA:
                    raise LogError(f"{where}: FLASER with {n} readings needs {n + _FLASER_EXTRA} fields, "
                                   f"got {len(p)} (truncated or malformed line)")
                ranges = np.array(_floats(p[2:2 + n], where, "FLASER range"), dtype=float)
                ox, oy, oth = _floats(p[n + 5:n + 8], where, "FLASER odometry")
                ts = _floats([p[-1]], where, "FLASER logger timestamp")[0]
                raw.append((ts, ranges, Pose2D(ox, oy, oth)))
        except (UnicodeDecodeError, EOFError, OSError) as exc:
            raise LogError(f"{path.name}: cannot read the log: {exc}") from exc
    if not raw:
        raise LogError(f"{path.name}: no FLASER lines (no laser scans in this log)")
    if odom_lines == 0 and len(raw) > 1 and all(r[2] == raw[0][2] for r in raw):
        raise LogError(f"{path.name}: no odometry (no ODOM line, and every FLASER odometry triple is "
                       f"{raw[0][2].x} {raw[0][2].y} {raw[0][2].yaw})")
    if range_max is None:
        range_max = _saturation(np.concatenate([r[1] for r in raw]))
    laser = Pose2D(offset, 0.0, 0.0)
    out = []
    for ts, ranges, odom in raw:
        a0, inc = carmen_beam_geometry(len(ranges))
        out.append(ScanRecord(ts, ranges, a0, inc, range_max, odom, laser))
    return out


def _saturation(ranges: np.ndarray) -> float:
    """The log's no-return value: its largest reading when that value repeats (a saturated
    sensor, e.g. 50.0 or 81.91), else the SICK's 81.91 m; readings at it count as no return."""
    top = float(ranges.max())
    if np.count_nonzero(ranges >= top - 1e-6) >= max(3, 0.001 * ranges.size):
        return top
    return max(CARMEN_DEFAULT_RANGE_MAX, top + 1e-3)
