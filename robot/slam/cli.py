"""``forklift map build LOG --format carmen|mcap --out DIR [--json]``: a map from a recorded drive.

Writes ``DIR/map.yaml`` + ``DIR/map.pgm`` (ROS map_server, trinary), ``DIR/map.stations.yaml``
(``start`` = where the drive began) and ``DIR/trajectory.tsv`` (one line per scan in the log's
order: ``timestamp x y theta``, base_link in the map frame). All files are written to a temporary
directory first and moved into place only when every one is complete, so an error never leaves a
partial map that looks finished. Bad input exits with status 2 and a message naming the line.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from robot.geometry import Pose2D
from robot.mapfile import MapBundle, MapFileError, save_map
from robot.slam.logs import LogError, ScanRecord, read_carmen
from robot.slam.mapper import GraphSlam, SlamConfig
from robot.slam.occupancy import build_grid
from robot.slam.occupancy import warm_up as warm_up_grid
from robot.slam.scanmatch import warm_up

OUTPUT_FILES = ("map.pgm", "map.stations.yaml", "trajectory.tsv", "map.yaml")  # map.yaml last


def read_log(path: str | Path, fmt: str) -> list[ScanRecord]:
    """The scans of a log in the given format (``carmen`` or ``mcap``)."""
    if fmt == "carmen":
        return read_carmen(path)
    if fmt == "mcap":
        try:
            from robot.recording.mcap_log import read_mcap  # lazily: optional until merged
        except ImportError as exc:
            raise LogError(f"mcap format not available in this build ({exc})") from exc
        return read_mcap(path)
    raise LogError(f"unknown log format {fmt!r}: use carmen or mcap")


def guess_format(path: str) -> str:
    return "mcap" if path.lower().endswith(".mcap") else "carmen"


def trajectory_text(records: list[ScanRecord], poses: list[Pose2D]) -> str:
    lines = ["# timestamp x y theta  (base_link in the map frame, one line per scan in log order)"]
    for r, p in zip(records, poses, strict=True):
        lines.append(f"{r.timestamp:.6f} {p.x:.6f} {p.y:.6f} {p.yaw:.6f}")
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, records: list[ScanRecord], poses: list[Pose2D], resolution: float,
                  name: str) -> None:
    """Write the map and trajectory into ``out`` all-or-nothing (temp dir, then move into place)."""
    grid = build_grid(records, poses, resolution=resolution)
    bundle = MapBundle(grid, stations={"start": poses[0]}, name=name)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    tmp.chmod(0o755)  # mkdtemp makes it private; the map is an ordinary output
    try:
        save_map(bundle, tmp / "map.yaml")
        (tmp / "trajectory.tsv").write_text(trajectory_text(records, poses), encoding="utf-8")
        if not out.exists():
            os.replace(tmp, out)
            return
        if not out.is_dir():
            raise MapFileError(f"--out {out} exists and is not a directory")
        for f in OUTPUT_FILES:  # map.yaml last: the map's entry point appears only when all is there
            os.replace(tmp / f, out / f)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def build(log: str, fmt: str, out: Path, resolution: float = 0.05) -> dict:
    """Run SLAM on a log and write the outputs; the summary the CLI prints with --json."""
    t0 = time.perf_counter()
    records = read_log(log, fmt)
    slam = GraphSlam(SlamConfig(resolution=resolution))
    warm_up()  # kernels loaded before the per-scan clock starts (wall_s includes it)
    warm_up_grid()
    per_scan = []
    for rec in records:
        t = time.perf_counter()
        slam.add_scan(rec)
        per_scan.append(time.perf_counter() - t)
    poses = slam.finish()
    write_outputs(out, records, poses, resolution, Path(log).name.split(".")[0] or "map")
    ms = np.array(per_scan) * 1000.0
    return {
        "scans": len(records),
        "loop_closures": len(slam.closures),
        "rejected_loop_closures": len(slam.rejected),
        "wall_s": round(time.perf_counter() - t0, 3),
        "ms_per_scan": {"median": round(float(np.median(ms)), 3), "max": round(float(ms.max()), 3)},
        "map_yaml": str(out / "map.yaml"),
        "trajectory": str(out / "trajectory.tsv"),
    }


def main_build(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="forklift map build", description="Build a map (ROS PGM+YAML) and "
                                 "the trajectory from a laser log by graph SLAM.")
    ap.add_argument("log", help="the log file (CARMEN .log/.log.gz or MCAP .mcap)")
    ap.add_argument("--format", choices=("carmen", "mcap"), default=None,
                    help="log format (default: mcap for *.mcap, else carmen)")
    ap.add_argument("--out", required=True, type=Path, help="output directory")
    ap.add_argument("--resolution", type=float, default=0.05, help="map cell size, m (default 0.05)")
    ap.add_argument("--json", action="store_true", help="print one JSON object with the figures")
    a = ap.parse_args(argv)
    if not 0.01 <= a.resolution <= 0.5:
        print(f"forklift map build: error: --resolution must be within 0.01..0.5 m, got {a.resolution}",
              file=sys.stderr)
        return 2
    try:
        summary = build(a.log, a.format or guess_format(a.log), a.out, a.resolution)
    except (LogError, MapFileError) as exc:
        print(f"forklift map build: error: {exc}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(summary))
    else:
        print(f"{summary['scans']} scans, {summary['loop_closures']} loop closures, "
              f"{summary['wall_s']:.1f} s; map {summary['map_yaml']}, trajectory {summary['trajectory']}")
    return 0
