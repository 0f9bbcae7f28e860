"""Graph SLAM on a simulated drive: accuracy against the simulator's truth, loop closure,
robustness to a false closure, determinism, and ``forklift map build`` end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from slam_support import alignment, ate, carmen_lines, ring_world, simulate

from robot.geometry import Pose2D
from robot.grid import FREE, OCCUPIED
from robot.mapfile import load_map
from robot.slam.cli import main_build
from robot.slam.mapper import GraphSlam
from robot.slam.posegraph import Edge


@pytest.fixture(scope="module")
def drive():
    return simulate(seed=3)


@pytest.fixture(scope="module")
def mapped(drive):
    recs, _ = drive
    slam = GraphSlam()
    for r in recs:
        slam.add_scan(r)
    return slam, slam.finish()


def test_trajectory_matches_truth_and_loop_closed(drive, mapped):
    recs, truth = drive
    slam, poses = mapped
    odo = ate([r.odom for r in recs], truth)
    est = ate(poses, truth)
    assert odo > 0.5  # the drift is real: odometry alone is half a metre off or worse
    assert est < 0.08, f"SLAM ATE {est:.3f} m (odometry {odo:.3f} m)"
    # the loop was closed: the last part of the drive (past the start) is tied to the first
    n = len(recs)
    assert any(lc.i < 15 and lc.j > n - 30 for lc in slam.closures), slam.closures
    # and no closure is wrong: each agrees with the true relative pose
    for e in slam.graph.loop_edges:
        t = truth[e.j].relative_to(truth[e.i])
        assert math.hypot(t.x - e.rel.x, t.y - e.rel.y) < 0.2
        assert abs(math.remainder(t.yaw - e.rel.yaw, 2 * math.pi)) < math.radians(2.0)
    # the end of the drive is back where the truth is, within centimetres (map frame = start pose)
    assert poses[-1].distance_to(truth[-1]) < 0.15


def test_one_false_closure_cannot_bend_the_map(drive, mapped):
    recs, truth = drive
    _, good = mapped
    slam = GraphSlam()
    for r in recs[:60]:
        slam.add_scan(r)
    # a confident closure claiming scan 55 is 1.5 m beside scan 5 (it is ~20 m away)
    false = Edge(5, 55, Pose2D(1.5, 0.0, 0.3), 0.05, math.radians(1.0), loop=True, kind="loop")
    slam.graph.add_edge(false)
    for r in recs[60:]:
        slam.add_scan(r)
    poses = slam.finish()
    assert false not in slam.graph.edges  # the consistency check removed it
    assert ate(poses, truth) < 0.08
    assert max(p.distance_to(q) for p, q in zip(poses, good, strict=True)) < 0.1


def test_deterministic(drive):
    recs, _ = drive
    runs = []
    for _ in range(2):
        slam = GraphSlam()
        for r in recs[:50]:
            slam.add_scan(r)
        runs.append([(p.x, p.y, p.yaw) for p in slam.finish()])
    assert runs[0] == runs[1]


def test_map_build_cli_writes_a_loadable_map(tmp_path, drive, capsys):
    recs, truth = drive
    log = tmp_path / "drive.log"
    log.write_text("\n".join(carmen_lines(recs)) + "\n")
    out = tmp_path / "map"
    assert main_build([str(log), "--format", "carmen", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["scans"] == len(recs) and summary["loop_closures"] >= 1
    assert set(summary["ms_per_scan"]) == {"median", "max"} and summary["wall_s"] > 0
    assert summary["map_yaml"] == str(out / "map.yaml")
    rows = [ln.split() for ln in (out / "trajectory.tsv").read_text().splitlines() if not ln.startswith("#")]
    assert len(rows) == len(recs)
    assert [float(r[0]) for r in rows] == [r.timestamp for r in recs]
    est = [Pose2D(float(r[1]), float(r[2]), float(r[3])) for r in rows]
    assert ate(est, truth) < 0.08
    bundle = load_map(out / "map.yaml")
    grid = bundle.grid
    assert grid.resolution == pytest.approx(0.05)
    assert (grid.data == FREE).sum() > 10_000 and (grid.data == OCCUPIED).sum() > 1_000
    # occupied cells lie on the true walls (the map frame brought onto the world's as the
    # trajectory is aligned for the ATE)
    world = ring_world()
    rows_, cols_ = np.nonzero(grid.data == OCCUPIED)
    xy = alignment(est, truth)(np.column_stack(grid.cell_to_world(cols_, rows_)))
    near = [world.clearance_at(x, y) < 0.15 for x, y in xy[::5]]
    assert np.mean(near) > 0.9
    assert bundle.stations["start"].distance_to(truth[0]) < 0.05


def test_bad_log_leaves_nothing(tmp_path, drive, capsys):
    recs, _ = drive
    lines = carmen_lines(recs[:20])
    lines[16] = lines[16].rsplit(" ", 5)[0]  # a FLASER line cut short (line 17)
    log = tmp_path / "bad.log"
    log.write_text("\n".join(lines) + "\n")
    out = tmp_path / "map"
    assert main_build([str(log), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "line 17" in err and "fields" in err
    assert not out.exists() and list(tmp_path.iterdir()) == [log]


def test_failed_write_leaves_no_partial_map(tmp_path, drive, capsys):
    recs, _ = drive
    log = tmp_path / "ok.log"
    log.write_text("\n".join(carmen_lines(recs[:12])) + "\n")
    out = tmp_path / "taken"
    out.write_text("not a directory")
    assert main_build([str(log), "--out", str(out)]) == 2
    assert "not a directory" in capsys.readouterr().err
    assert out.read_text() == "not a directory"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ok.log", "taken"]  # no temp dir left


def test_mcap_without_reader_or_missing_file_is_a_clear_error(tmp_path, capsys):
    rc = main_build([str(tmp_path / "none.mcap"), "--out", str(tmp_path / "m")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "mcap" in err or "no such file" in err
    assert not (tmp_path / "m").exists()
