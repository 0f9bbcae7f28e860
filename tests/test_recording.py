"""MCAP recordings (robot.recording.mcap_log): a simulated run recorded through ``forklift sim run
--record``, read back with the mcap library's own reader, and ``read_mcap`` for mapping.

The recorded trial is the rough-initial-pose scenario (an estimate 0.5 m / 0.3 rad off): it must
succeed by ground truth, which is also what the recording's truth channel shows.
"""

from __future__ import annotations

import base64
import io
import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from slam_support import alignment, ate

from robot.geometry import Pose2D
from robot.grid import OCCUPIED
from robot.mapfile import load_map
from robot.messages import LaserScan
from robot.recording import foxglove as fx
from robot.recording.mcap_log import (
    CHANNELS,
    DEFAULT_CHUNK_BYTES,
    McapRunWriter,
    _odom_at,
    read_mcap,
    recording_path,
)
from robot.runtime.interface import RobotState
from robot.scenario.cli import main_run
from robot.sim.world import World
from robot.slam.cli import main_build
from robot.slam.logs import LogError
from server.db import Store
from server.runs import RunRecorder, recording_of

SCENARIO = Path(__file__).resolve().parents[1] / "maps" / "scenarios" / "rough_initial_pose.yaml"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One trial of the scenario, recorded by the CLI into a directory."""
    out = tmp_path_factory.mktemp("rec")
    import contextlib

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main_run([str(SCENARIO), "--json", "--record", str(out / "runs")]) == 0
    result = json.loads(buf.getvalue().strip().splitlines()[-1])
    return result, out / "runs" / "rough_initial_pose_s0.mcap"


def messages(path: Path) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        for _schema, channel, msg in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append(json.loads(msg.data))
    return out


@pytest.mark.integration  # a closed-loop simulated trial
def test_a_rough_initial_estimate_is_refined_and_the_trial_succeeds(recorded):
    result, _ = recorded
    assert result["outcome"] == "succeeded", result["reason"]
    assert result["final_error_xy_m"] < 0.10


def test_the_recording_has_foxglove_channels_and_the_truth(recorded):
    _, path = recorded
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["run"]["scenario"] == "rough_initial_pose"
    counts = summary.statistics.channel_message_counts
    seen = {}
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id]
        assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
        seen[ch.topic] = (schema.name, counts[ch.id], json.loads(schema.data))
    assert {t: s[0] for t, s in seen.items()} == CHANNELS  # scans, odom, pose, tf, plan, truth
    msgs = messages(path)
    for topic, (_, n, schema) in seen.items():
        assert n == len(msgs[topic]) > 0
        jsonschema.validate(msgs[topic][-1], schema)  # what Foxglove expects of that schema
    assert len(msgs["/scan"]) > 20 * 25 * 0.6  # a 30 s run at 20 Hz cycles: nearly every one has a scan
    assert len(msgs["/sim/truth"]) == len(msgs["/pose"]) == len(msgs["/odom"])
    frames = {(t["parent_frame_id"], t["child_frame_id"]) for t in msgs["/tf"][-1]["transforms"]}
    assert frames == {("map", "odom"), ("odom", "base_link"), ("base_link", "laser")}  # REP-105
    # the estimate and the truth of the same instants agree at the end (the refined start held)
    est, tru = msgs["/pose"][-1]["pose"]["position"], msgs["/sim/truth"][-1]["pose"]["position"]
    assert math.hypot(est["x"] - tru["x"], est["y"] - tru["y"]) < 0.05
    first_est, first_tru = msgs["/pose"][5]["pose"]["position"], msgs["/sim/truth"][5]["pose"]["position"]
    assert math.hypot(first_est["x"] - first_tru["x"], first_est["y"] - first_tru["y"]) < 0.05
    grid = msgs["/map"][0]  # the map, for Foxglove's 3-D panel
    assert len(msgs["/map"]) == 1 and grid["fields"] == [{"name": "occupancy", "offset": 0, "type": 2}]
    from robot.mapfile import load_map

    truth_map = load_map(SCENARIO.parent.parent / "institute_floor.yaml").grid
    cells = np.frombuffer(base64.b64decode(grid["data"]), dtype=np.int8).reshape(-1, grid["column_count"])
    assert np.array_equal(cells, truth_map.data)
    scan = msgs["/scan"][-1]
    assert len(scan["ranges"]) == 541 and scan["frame_id"] == "laser"
    assert len(msgs["/plan"][0]["poses"]) > 10


def test_read_mcap_gives_every_scan_with_its_odometry(recorded):
    _, path = recorded
    msgs = messages(path)
    records = read_mcap(path)
    assert len(records) == len(msgs["/scan"])
    assert [r.timestamp for r in records] == sorted(r.timestamp for r in records)
    r = records[-1]
    assert np.allclose(r.ranges, msgs["/scan"][-1]["ranges"]) and r.range_max == 8.0
    assert r.laser_pose.x == pytest.approx(0.12) and r.angle_increment == pytest.approx(math.radians(0.5))
    end = msgs["/odom"][-1]["pose"]["position"]
    assert math.hypot(r.odom.x - end["x"], r.odom.y - end["y"]) < 0.05  # within a cycle of motion


def _truth_at_scans(msgs: dict[str, list[dict]], records) -> list[Pose2D]:
    """The recorded ground truth (``/sim/truth``) interpolated at each scan's stamp."""
    tt = np.array([m["timestamp"]["sec"] + m["timestamp"]["nsec"] * 1e-9 for m in msgs["/sim/truth"]])
    tp = np.array([fx.pose2d_from(m["pose"]).as_tuple() for m in msgs["/sim/truth"]])
    return [_odom_at(tt, tp, r.timestamp) for r in records]


def test_map_build_of_a_sim_run_recording_follows_the_truth(recorded, tmp_path, capsys):
    """``forklift map build run.mcap`` on a 25 Hz ``sim run`` recording: the trajectory follows the
    recorded truth and the occupied cells lie on the scenario map's walls (a matcher fed every scan,
    centimetres apart, drifted in heading and drew a doubled, rotated map)."""
    _, path = recorded
    msgs = messages(path)
    records = read_mcap(path)
    truth = _truth_at_scans(msgs, records)
    out = tmp_path / "map"
    assert main_build([str(path), "--format", "mcap", "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["scans"] == len(records)
    rows = [ln.split() for ln in (out / "trajectory.tsv").read_text().splitlines() if not ln.startswith("#")]
    est = [Pose2D(float(r[1]), float(r[2]), float(r[3])) for r in rows]
    assert len(est) == len(records)
    assert ate(est, truth) < 0.02  # 0.6 cm; every scan matched: 7 cm
    # the heading stays true: the turn from the first scan to every later one, as the truth's
    turn = [math.remainder((e.yaw - est[0].yaw) - (t.yaw - truth[0].yaw), math.tau)
            for e, t in zip(est, truth, strict=True)]
    assert max(abs(d) for d in turn) < math.radians(1.5)  # 0.3 deg; every scan matched: 7.7 deg
    grid = load_map(out / "map.yaml").grid
    world = World(load_map(SCENARIO.parent / "../institute_floor.yaml").grid)
    rows_, cols_ = np.nonzero(grid.data == OCCUPIED)
    xy = alignment(est, truth)(np.column_stack(grid.cell_to_world(cols_, rows_)))
    assert len(xy) > 200
    assert np.mean([world.clearance_at(x, y) < 0.1 for x, y in xy]) > 0.95


def _write(path: Path, n_scans: int = 5, odom: bool = True) -> list[tuple[LaserScan, Pose2D]]:
    w = McapRunWriter(path)
    rows = []
    for k in range(n_scans):
        t = 0.1 * k
        ranges = np.linspace(1.0, 3.0, 11) + 0.01 * k
        ranges[3] = np.inf  # no return
        scan = LaserScan(t, -0.5, 0.1, ranges, 0.2, 8.0, Pose2D(0.3, 0.0, 0.0))
        w.scan(scan)
        o = Pose2D(0.2 * k, 0.05 * k, 0.1 * k)
        if odom:
            w.state(t, Pose2D(1.0 + o.x, o.y, o.yaw), o, None)
        rows.append((scan, o))
    w.close()
    return rows


def test_read_mcap_round_trip(tmp_path):
    rows = _write(tmp_path / "r.mcap")
    recs = read_mcap(tmp_path / "r.mcap")
    assert len(recs) == len(rows)
    for rec, (scan, o) in zip(recs, rows, strict=True):
        assert rec.timestamp == pytest.approx(scan.stamp)
        assert rec.angle_min == pytest.approx(-0.5) and rec.angle_increment == pytest.approx(0.1)
        assert not rec.valid()[3] and rec.valid().sum() == 10  # the no-return stays one
        assert np.allclose(rec.ranges[rec.valid()], scan.ranges[np.isfinite(scan.ranges)], atol=1e-4)
        assert rec.odom.distance_to(o) < 1e-9 and abs(rec.odom.yaw - o.yaw) < 1e-9
        assert rec.laser_pose.x == pytest.approx(0.3)


def test_read_mcap_refuses_broken_recordings_naming_the_problem(tmp_path):
    good = tmp_path / "good.mcap"
    _write(good, n_scans=400)
    data = good.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogError, match="cut off"):
        read_mcap(cut)
    no_odom = tmp_path / "no_odom.mcap"
    _write(no_odom, odom=False)
    with pytest.raises(LogError, match=r"no channel /odom .*has: /scan"):
        read_mcap(no_odom)
    empty = tmp_path / "empty.mcap"  # both channels there, but no scan on /scan
    with open(empty, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("foxglove.LaserScan", "jsonschema", b"{}")
        w.register_channel("/scan", "json", sid)
        oid = w.register_schema("foxglove.PoseInFrame", "jsonschema", b"{}")
        ch = w.register_channel("/odom", "json", oid)
        pose = {"pose": {"position": {"x": 0, "y": 0}, "orientation": {"w": 1}}}
        w.add_message(ch, 0, json.dumps(pose).encode(), 0)
        w.finish()
    with pytest.raises(LogError, match="/scan has no messages"):
        read_mcap(empty)
    not_mcap = tmp_path / "x.mcap"
    not_mcap.write_bytes(b"FLASER 3 1 2 3\n")
    with pytest.raises(LogError, match="not an MCAP file"):
        read_mcap(not_mcap)


def test_record_targets(tmp_path):
    assert recording_path(tmp_path / "a.mcap", "x_s0", multiple=False) == tmp_path / "a.mcap"
    assert recording_path(tmp_path / "a.mcap", "x_s1", multiple=True) == tmp_path / "a_x_s1.mcap"
    assert recording_path(tmp_path / "dir", "x_s0", multiple=False) == tmp_path / "dir" / "x_s0.mcap"
    (tmp_path / "file.txt").write_text("")
    with pytest.raises(ValueError, match="not a directory"):
        recording_path(tmp_path / "file.txt", "x", multiple=False)


def _state(t: float, k: int) -> RobotState:
    rng = np.random.default_rng(k)
    scan = LaserScan(t, -2.356, 0.00873, rng.uniform(0.3, 7.9, 541), 0.2, 8.0, Pose2D(0.12, 0.0, 0.0))
    p = Pose2D(0.01 * k, 0.0, 0.0)
    return RobotState(stamp=t, pose=p, covariance=np.eye(3) * 1e-4, localized=True, localization_score=0.9,
                      v=0.2, w=0.0, steering_rad=0.0, lift_height_m=0.0, drives_ok=True, homed=True,
                      estop=False, nav_state="following", sim_truth=p, odom_pose=p, scans=[scan])


def test_the_server_recorder_limits_a_run_and_all_recordings(tmp_path):
    """A run's file stops (finished, readable) at recording_max_bytes with an event; past the total
    limit the oldest recordings go; a run being recorded is not served."""
    store = Store(tmp_path / "runs.sqlite")
    rec = RunRecorder(store, recordings_dir=tmp_path / "rec", recording_max_bytes=300_000,
                      recordings_max_total_bytes=900_000)
    ids = []
    for run in range(3):
        run_id = rec.open(None, None, _state(0.0, 0))
        ids.append(run_id)
        for k in range(1, 400):  # about 1.2 MB of scans, JSON, before compression
            rec.sample(_state(0.05 * k, k))
            if run == 0 and k == 5:
                with pytest.raises(RuntimeError, match="still being recorded"):
                    recording_of(rec, run_id)
        rec.close("succeeded", "", _state(20.0, 400))
    files = sorted((tmp_path / "rec").glob("run-*.mcap"))
    assert [f.name for f in files] == [f"run-{i}.mcap" for i in ids[1:]]  # the oldest was deleted
    assert recording_of(rec, ids[0]) is None and recording_of(rec, ids[2]) == files[-1]
    assert all(f.stat().st_size < 300_000 + 2 * DEFAULT_CHUNK_BYTES for f in files)
    scans = read_mcap(files[-1])  # finished at the limit: a complete, readable file
    assert 20 < len(scans) < 399
    events = store.query("select kind, message from run_events where run_id = ?", [ids[2]])
    assert any(e["kind"] == "recording" and "size limit" in e["message"] for e in events)
    store.close()
