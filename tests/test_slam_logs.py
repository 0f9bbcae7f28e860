"""CARMEN log reading: the record type, the beam convention and clear errors naming the line."""

from __future__ import annotations

import gzip
import math

import numpy as np
import pytest

from robot.slam.logs import LogError, ScanRecord, carmen_beam_geometry, read_carmen


def flaser(ranges, pose=(0.0, 0.0, 0.0), odom=None, ts=1.0) -> str:
    odom = odom or pose
    vals = " ".join(f"{r:.3f}" for r in ranges)
    p = " ".join(f"{v:.6f}" for v in (*pose, *odom))
    return f"FLASER {len(ranges)} {vals} {p} {ts:.6f} host {ts:.6f}"


def write(tmp_path, lines, name="log.log"):
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_read_carmen_excerpt(tmp_path):
    lines = ["# CARMEN log", "PARAM robot_frontlaser_offset 0.25 nohost 0",
             "ODOM 0 0 0 0 0 0 0.5 host 0.5",
             flaser([1.0] * 180, odom=(0.0, 0.0, 0.0), ts=1.0),
             "NEFF 30 1.0 host 1.0",
             flaser([2.0] * 179 + [50.0], odom=(1.0, 0.5, 0.1), ts=1.0),
             flaser([3.0] * 180, odom=(2.0, 1.0, 0.2), ts=2.5)]
    recs = read_carmen(write(tmp_path, lines))
    assert [r.timestamp for r in recs] == [1.0, 1.0, 2.5]  # repeated timestamps kept, in order
    assert isinstance(recs[0], ScanRecord)
    assert recs[1].odom.x == pytest.approx(1.0) and recs[1].odom.yaw == pytest.approx(0.1)
    assert recs[0].laser_pose.x == pytest.approx(0.25)
    assert recs[0].angle_min == pytest.approx(-math.pi / 2)
    assert recs[0].angle_increment == pytest.approx(math.radians(1.0))
    # first beam to the right (-y), beam 90 straight ahead, counter-clockwise (REP-103)
    pts = recs[0].points_base()
    assert pts[0] == pytest.approx([0.25, -1.0], abs=1e-9)
    assert pts[90] == pytest.approx([1.25, 0.0], abs=1e-9)
    assert pts[179][1] > 0.99
    # 50.0 repeats only once here: not a saturation value, so it is a hit below the SICK max
    assert recs[1].range_max == pytest.approx(81.91)


def test_gzip_and_saturated_max(tmp_path):
    path = tmp_path / "log.log.gz"
    lines = [flaser([1.0] * 170 + [50.0] * 10, ts=float(k), odom=(0.1 * k, 0, 0)) for k in range(3)]
    with gzip.open(path, "wt") as f:
        f.write("\n".join(lines) + "\n")
    recs = read_carmen(path)
    assert len(recs) == 3 and recs[0].range_max == pytest.approx(50.0)
    assert recs[0].valid().sum() == 170


def test_beam_geometry_counts():
    assert carmen_beam_geometry(361)[1] == pytest.approx(math.radians(0.5))
    a0, inc = carmen_beam_geometry(181)
    assert a0 + 180 * inc == pytest.approx(math.pi / 2)
    a0, inc = carmen_beam_geometry(100)
    assert a0 + 99 * inc == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("bad, message", [
    ("FLASER 180 " + " ".join(["1.0"] * 180) + " 0 0 0 0 0", "needs 191 fields, got 187"),
    ("FLASER 3 1.0 x 1.0 0 0 0 0 0 0 1.0 host 1.0", "FLASER range field 2 is not a number: 'x'"),
    ("FLASER 3 1.0 1.0 1.0 0 0 0 0 0 nan 1.0 host 1.0", "FLASER odometry field 3 is not finite"),
    ("FLASER three 1.0", "reading count is not an integer"),
])
def test_malformed_line_named(tmp_path, bad, message):
    lines = [flaser([1.0] * 3, ts=0.0), "ODOM 0 0 0 0 0 0 0 h 0", bad, flaser([1.0] * 3, ts=2.0)]
    with pytest.raises(LogError) as exc:
        read_carmen(write(tmp_path, lines))
    assert "line 3" in str(exc.value) and message in str(exc.value)


def test_no_scans_and_no_odometry(tmp_path):
    with pytest.raises(LogError, match="no FLASER lines"):
        read_carmen(write(tmp_path, ["ODOM 0 0 0 0 0 0 0 h 0", "PARAM a b h 0"]))
    with pytest.raises(LogError, match="no odometry"):
        read_carmen(write(tmp_path, [flaser([1.0] * 5, ts=float(k)) for k in range(4)], "b.log"))
    with pytest.raises(LogError, match="no such file"):
        read_carmen(tmp_path / "missing.log")


def test_ranges_are_float_arrays(tmp_path):
    recs = read_carmen(write(tmp_path, [flaser([1.5, 2.5], ts=0.0, odom=(0, 0, 0)),
                                        flaser([1.5, 2.5], ts=1.0, odom=(1, 0, 0))]))
    assert recs[0].ranges.dtype == np.float64 and recs[0].ranges.tolist() == [1.5, 2.5]
