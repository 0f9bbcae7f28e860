"""Graph SLAM for a 2-D laser: scan-to-submap matching, loop closures, pose-graph optimisation.

``GraphSlam`` takes scans one at a time (``add_scan``, so the same object serves offline logs and
live mapping) and keeps one pose-graph node per scan:

* Motion filter: a scan becomes a node only once the odometry has moved ``min_travel`` or turned
  ``min_turn`` since the last node (as Cartographer's motion filter and GMapping's linear/angular
  update). A 25 Hz recording has dozens of scans per metre; matching each against a submap of
  scans a few centimetres apart chains dozens of small matching errors per metre into a heading
  drift (a doubled, rotated map), where one match per ``min_travel`` has a real baseline. The
  scans in between keep their odometry relative to the nodes around them (``finish``).
* Front end: the node's scan, less the points none of the submap's scans could have seen (outside
  their field of view or behind what their beams hit), is matched (correlative,
  ``scanmatch.match``) against the submap of the last ``local_scans`` scans at their current
  estimates, in a window around the odometry prediction that grows with the motion since the
  previous scan. The match gives the edge from
  the previous node; a scan that matches nothing falls back to odometry with a wide sigma.
* Loop closures: nodes far back along the path (``loop_min_path_m``) but near in the current
  estimate (a radius that grows with the distance driven since the last closure) are grouped in
  runs of consecutive nodes; the scan is matched against each run's submap in a wide window. A
  closure is accepted only with a high score and an unambiguous peak (the best clearly different
  pose scores lower by a margin), then the graph is solved with a Cauchy kernel on closures and
  any closure left with a large residual is removed (consistency check) before solving again.
* ``finish`` solves the graph once more and returns the trajectory.

Pure: no clocks, no IO; a scan's time comes in the record. Deterministic: same scans, same result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.geometry import Pose2D, wrap_angle
from robot.slam.logs import ScanRecord
from robot.slam.odomcal import OdomCalibration
from robot.slam.posegraph import Edge, PoseGraph
from robot.slam.scanmatch import LikelihoodField, match, refine_pose, voxel_filter


@dataclass(frozen=True)
class SlamConfig:
    """Tuning, in SI units (radians); the defaults fit indoor SICK-type logs at ~1 scan a metre."""

    resolution: float = 0.05  # likelihood field cell, m
    min_travel: float = 0.2  # a scan becomes a node after this much odometry motion, m, ...
    min_turn: float = math.radians(10.0)  # ... or this much turn since the last node
    overlap_only: bool = True  # front end: match only the scan points the submap could have seen,
    overlap_margin: float = 0.2  # up to this far behind what a submap scan's beam hit, m
    sigma: float = 0.07  # likelihood field spread, m
    match_range: float = 30.0  # beams beyond this are not used for matching, m
    scan_voxel: float = 0.10  # one point per cell of a scan being matched, m
    map_voxel: float = 0.05  # one point per cell of a submap, m
    local_scans: int = 10  # scans in the front end's submap
    seq_xy: float = 0.25  # front-end window half-width, m, plus seq_xy_per_m of the motion
    seq_xy_per_m: float = 0.15
    seq_th: float = math.radians(5.0)  # front-end window half-width, plus seq_th_per_rad of the turn
    seq_th_per_rad: float = 0.25
    seq_min_score: float = 0.35  # below: the scan matched nothing, use odometry
    seq_sigma_xy: float = 0.02
    seq_sigma_th: float = math.radians(0.5)
    odo_sigma_xy: float = 0.10  # odometry fallback edge, plus 10 % of the motion
    odo_sigma_th: float = math.radians(5.0)
    # calibrated odometry (``calibrate_odom``) as a prior of a front-end match: what is left of
    # its error once the scale and heading biases are taken out, plus per metre / radian
    prior_sigma_xy: float = 0.01
    prior_sigma_xy_per_m: float = 0.02
    prior_sigma_th: float = math.radians(0.3)
    prior_sigma_th_per_rad: float = 0.1
    prior_sigma_th_per_m: float = math.radians(0.2)
    loop_min_path: float = 10.0  # a loop candidate lies at least this far back along the path, m
    loop_radius: float = 2.0  # loop search radius, m, plus loop_radius_per_m since the last closure
    loop_radius_per_m: float = 0.05
    loop_radius_max: float = 8.0
    loop_th: float = math.radians(6.0)  # loop window half-width in angle, plus per metre driven
    loop_th_per_m: float = math.radians(0.1)
    loop_th_max: float = math.radians(30.0)
    loop_run_pad: int = 4  # nodes added on each side of a candidate run for its submap
    loop_max_runs: int = 3  # runs tried per scan (nearest first; a side loop is a third run)
    loop_min_score: float = 0.55
    loop_margin: float = 0.15  # the best clearly different pose must score this much lower
    loop_sigma_xy: float = 0.05
    loop_sigma_th: float = math.radians(1.0)
    loop_kernel: float = 1.0  # Cauchy kernel width, in sigmas
    prune_xy: float = 0.30  # a closure still this far off after optimisation is removed, m
    prune_th: float = math.radians(3.0)
    solve_every: int = 5  # closures in one area are solved together at most this many scans later
    # final passes matching every scan against all overlapping scans; off: on ACES and CSAIL it
    # made the ATE worse (it mostly confirms the current estimate)
    refine_passes: int = 0
    refine_radius: float = 6.0  # scans within this distance (and refine_min_path away) form the map, m
    refine_min_path: float = 3.0
    refine_max_scans: int = 30
    refine_xy: float = 0.15  # window half-widths of a refinement match
    refine_th: float = math.radians(1.5)
    refine_min_score: float = 0.5
    refine_sigma_xy: float = 0.03
    refine_sigma_th: float = math.radians(0.5)
    info_scale: float = 1.0  # weight of a match's Gauss-Newton information (J^T J)
    info_max_xy: float = 0.01  # a match never claims better than this, m
    info_max_th: float = math.radians(0.1)
    use_info: bool = True
    calibrate_odom: bool = True  # learn the odometry's scale and heading biases from matches
    calib_prior_weight: float = 5.0  # the no-error prior, in well-matched 1 m steps


@dataclass(frozen=True)
class LoopClosure:
    i: int  # older node
    j: int  # newer node (the scan that closed the loop)
    score: float


@dataclass
class _Node:
    stamp: float
    odom: Pose2D
    points: np.ndarray  # submap points (base_link), map_voxel filtered
    scan: np.ndarray  # matching points (base_link), scan_voxel filtered
    path: float  # distance driven from the first scan (odometry), m
    record: ScanRecord  # the scan itself (its beams tell what it could see)


def _match_info(c: SlamConfig, info: np.ndarray, extra: np.ndarray | None = None) -> np.ndarray | None:
    """The edge information of a match: its J^T J scaled, capped at the configured precision, plus
    ``extra`` (the odometry's information for a front-end edge, so a corridor's unobservable axis
    is held by odometry instead of by nothing)."""
    if not c.use_info:
        return None
    m = c.info_scale * info
    cap = np.array([1 / c.info_max_xy**2, 1 / c.info_max_xy**2, 1 / c.info_max_th**2])
    w, v = np.linalg.eigh(0.5 * (m + m.T))
    d = np.sqrt(cap)
    # cap in the scaled space so x/y (m) and yaw (rad) compare fairly
    ms = m / np.outer(d, d)
    w, v = np.linalg.eigh(0.5 * (ms + ms.T))
    ms = (v * np.clip(w, 0.0, 1.0)) @ v.T
    m = ms * np.outer(d, d)
    if extra is not None:
        m = m + extra
    return m + 1e-6 * np.eye(3)


def _in_frame(info: np.ndarray, turn: float) -> np.ndarray:
    """A pose's 3x3 information (its own frame) expressed in the frame ``turn`` behind it."""
    c, s = math.cos(turn), math.sin(turn)
    r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return r @ info @ r.T


class GraphSlam:
    """Incremental graph SLAM; ``poses`` is the current estimate of every scan's base_link pose."""

    def __init__(self, config: SlamConfig | None = None) -> None:
        self.config = config or SlamConfig()
        self.graph = PoseGraph(self.config.loop_kernel)
        self.nodes: list[_Node] = []
        self.closures: list[LoopClosure] = []
        self.rejected: list[LoopClosure] = []
        self._last_closure_path = 0.0
        self._xy_cache: np.ndarray | None = None
        self._xy_version = -1
        self._solves = 0
        self._pending_since: int | None = None  # first node with a closure not yet solved
        self._scan_node: list[int] = []  # per scan: the node at or before it
        self._scan_odom: list[Pose2D] = []  # per scan: its odometry
        self._node_scan: list[int] = []  # per node: its scan's index
        self._path = 0.0  # odometry path driven up to the last scan, m
        self.calibration = OdomCalibration(prior_weight=self.config.calib_prior_weight)

    @property
    def poses(self) -> list[Pose2D]:
        return self.graph.poses

    def _world_points(self, idx: range | list[int]) -> np.ndarray:
        parts = [self.graph.poses[k].transform_points(self.nodes[k].points) for k in idx]
        return np.concatenate(parts) if parts else np.zeros((0, 2))

    def _field(self, idx, scan: np.ndarray, centre: Pose2D, window: float) -> LikelihoodField | None:
        """The submap of nodes ``idx`` over the area ``scan`` can reach from ``centre`` +- window."""
        pts = self._world_points(idx)
        if len(pts) < 10 or len(scan) == 0:
            return None
        c = self.config
        # the scan, turned any way and shifted within the window, stays in this disc's box;
        # the submap's own extent clips it further
        reach = float(np.sqrt((scan**2).sum(axis=1)).max()) + window + 2 * c.sigma
        bounds = (centre.x - reach, centre.y - reach, centre.x + reach, centre.y + reach)
        lo = np.maximum(pts.min(axis=0) - 2 * c.sigma, bounds[:2])
        hi = np.minimum(pts.max(axis=0) + 2 * c.sigma, bounds[2:])
        if np.any(hi <= lo):
            return None
        return LikelihoodField(pts, c.resolution, c.sigma, bounds=(lo[0], lo[1], hi[0], hi[1]))

    def add_scan(self, rec: ScanRecord) -> int:
        """Add one scan; returns the index of its node, or of the node before it when the robot
        has not moved enough since that node for the scan to become one (motion filter)."""
        c = self.config
        if self._scan_odom:
            step = rec.odom.relative_to(self._scan_odom[-1])
            self._path += math.hypot(step.x, step.y)
        self._scan_odom.append(rec.odom)
        if self.nodes:
            moved = rec.odom.relative_to(self.nodes[-1].odom)
            if math.hypot(moved.x, moved.y) < c.min_travel and abs(moved.yaw) < c.min_turn:
                self._scan_node.append(len(self.nodes) - 1)
                return len(self.nodes) - 1
        self._scan_node.append(len(self.nodes))
        self._node_scan.append(len(self._scan_odom) - 1)
        pts = rec.points_base(c.match_range)
        node = _Node(rec.timestamp, rec.odom, voxel_filter(pts, c.map_voxel), voxel_filter(pts, c.scan_voxel),
                     self._path, rec)
        if not self.nodes:
            self.nodes.append(node)
            self.graph.add_node(rec.odom)
            return 0
        prev = len(self.nodes) - 1
        raw = rec.odom.relative_to(self.nodes[prev].odom)
        delta = self._odom_step(raw)
        dist = math.hypot(delta.x, delta.y)
        prior = self.graph.poses[prev].compose(delta)
        self.nodes.append(node)
        k = self.graph.add_node(prior)
        # front end: scan to the submap of the last scans
        win_xy = c.seq_xy + c.seq_xy_per_m * dist
        win_th = c.seq_th + c.seq_th_per_rad * abs(delta.yaw)
        lf = self._field(range(max(0, prev - c.local_scans + 1), prev + 1), node.scan, prior, win_xy)
        sxy, sth = c.odo_sigma_xy + 0.1 * dist, c.odo_sigma_th + 0.1 * abs(delta.yaw)
        pxy = c.prior_sigma_xy + c.prior_sigma_xy_per_m * dist
        pth = c.prior_sigma_th + c.prior_sigma_th_per_rad * abs(delta.yaw) + c.prior_sigma_th_per_m * dist
        odo = np.diag([1 / pxy**2, 1 / pxy**2, 1 / pth**2])
        res = None
        local = range(max(0, prev - c.local_scans + 1), prev + 1)
        scan = self._seen_by(local, node.scan, prior) if c.overlap_only else node.scan
        if lf is not None and len(scan):
            res = match(lf, scan, prior, win_xy, win_th, prior_info=odo if c.use_info else None)
        if res is not None and res.score >= c.seq_min_score:
            self.graph.poses[k] = res.pose
            rel = res.pose.relative_to(self.graph.poses[prev])
            info = _match_info(c, res.information) if c.use_info else None
            self.graph.add_edge(Edge(prev, k, rel, c.seq_sigma_xy, c.seq_sigma_th, info=info))
            if c.calibrate_odom:
                # the scan's own answer (the prior pulled res.pose towards the current calibration)
                own = refine_pose(lf, scan, res.pose)
                self.calibration.observe(raw, own.relative_to(self.graph.poses[prev]),
                                         _in_frame(res.information - odo, rel.yaw))
        else:
            self.graph.add_edge(Edge(prev, k, delta, sxy, sth, kind="odom"))
        self._close_loops(k)
        return k

    def _odom_step(self, raw: Pose2D) -> Pose2D:
        """An odometry step (earlier pose's frame) corrected by the calibration learnt so far."""
        return self.calibration.correct(raw) if self.config.calibrate_odom else raw

    def _seen_by(self, idx, scan: np.ndarray, pose: Pose2D) -> np.ndarray:
        """The points of ``scan`` (base_link, placed at ``pose``) that at least one node of ``idx``
        could have seen: inside its field of view and not behind what its beam there hit.

        Why: a point in a place the submap never saw has nothing to match, yet the likelihood
        field's tails pull it towards the nearest mapped wall; points newly seen at the edge of
        the view then drag every match back towards the submap's own pose (less motion than
        there was), which over a drive adds up to a heading drift."""
        world = pose.transform_points(scan)
        seen = np.zeros(len(scan), dtype=bool)
        for m in idx:
            rec = self.nodes[m].record
            lp = self.graph.poses[m].compose(rec.laser_pose)
            d = world - (lp.x, lp.y)
            rho = np.hypot(d[:, 0], d[:, 1])
            bearing = np.arctan2(d[:, 1], d[:, 0]) - lp.yaw
            bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
            beam = np.rint((bearing - rec.angle_min) / rec.angle_increment).astype(np.int64)
            inside = (beam >= 0) & (beam < len(rec.ranges))
            r = rec.ranges[np.clip(beam, 0, len(rec.ranges) - 1)]
            hit = np.isfinite(r) & (r > 0.0) & (r < rec.range_max)
            reach = np.where(hit, r, min(rec.range_max, self.config.match_range))
            seen |= inside & (rho <= reach + self.config.overlap_margin)
        if np.count_nonzero(seen) < max(20, len(scan) // 4):
            return scan
        return scan[seen]

    def _xy(self, k: int) -> np.ndarray:
        """Positions of nodes 0..k-1 (cached between solves: a 5,000-scan log stays linear)."""
        if self._xy_cache is None or self._xy_version != self._solves:
            self._xy_cache = np.array([(p.x, p.y) for p in self.graph.poses[:k]], dtype=float).reshape(-1, 2)
            self._xy_version = self._solves
        n = len(self._xy_cache)
        if n < k:
            extra = np.array([(p.x, p.y) for p in self.graph.poses[n:k]], dtype=float)
            self._xy_cache = np.concatenate([self._xy_cache, extra])
        return self._xy_cache[:k]

    def _candidate_runs(self, k: int, radius: float) -> list[list[int]]:
        c = self.config
        here = self.graph.poses[k]
        path_k = self.nodes[k].path
        xy = self._xy(k)
        paths = np.fromiter((n.path for n in self.nodes[:k]), dtype=float, count=k)
        ok = (path_k - paths >= c.loop_min_path) & (np.hypot(xy[:, 0] - here.x, xy[:, 1] - here.y) <= radius)
        near = [int(m) for m in np.flatnonzero(ok)]
        runs: list[list[int]] = []
        for m in near:
            if runs and m == runs[-1][-1] + 1:
                runs[-1].append(m)
            else:
                runs.append([m])
        runs.sort(key=lambda r: (min(here.distance_to(self.graph.poses[m]) for m in r), r[0]))
        return runs[:c.loop_max_runs]

    def _close_loops(self, k: int) -> None:
        c = self.config
        node = self.nodes[k]
        if len(node.scan) < 20:
            return
        since = node.path - self._last_closure_path
        radius = min(c.loop_radius + c.loop_radius_per_m * since, c.loop_radius_max)
        win_th = min(c.loop_th + c.loop_th_per_m * since, c.loop_th_max)
        here = self.graph.poses[k]
        added = False
        for run in self._candidate_runs(k, radius):
            lo = max(0, run[0] - c.loop_run_pad)
            hi = min(k - 1, run[-1] + c.loop_run_pad)
            idx = [m for m in range(lo, hi + 1) if node.path - self.nodes[m].path >= c.loop_min_path]
            lf = self._field(idx, node.scan, here, radius)
            if lf is None:
                continue
            res = match(lf, node.scan, here, radius, win_th)
            if res.score < c.loop_min_score or res.ambiguity > res.score - c.loop_margin:
                continue
            anchor = min(run, key=lambda m: (res.pose.distance_to(self.graph.poses[m]), m))
            rel = res.pose.relative_to(self.graph.poses[anchor])
            self.graph.add_edge(Edge(anchor, k, rel, c.loop_sigma_xy, c.loop_sigma_th, loop=True,
                                     info=_match_info(c, res.information), kind="loop"))
            self.closures.append(LoopClosure(anchor, k, res.score))
            added = True
        if added:
            # the first closure after a long drive corrects a lot: solve at once; later ones in
            # the same area are batched (a solve costs O(nodes), a 5,000-scan log has thousands)
            long_open = node.path - self._last_closure_path > c.loop_min_path
            if self._pending_since is None:
                self._pending_since = k
            if long_open or k - self._pending_since >= self._solve_every():
                self._solve()
            self._last_closure_path = node.path
        elif self._pending_since is not None and k - self._pending_since >= self._solve_every():
            self._solve()

    def _solve_every(self) -> int:
        """Scans between batched solves: ``solve_every``, or 1 % of the graph on long logs (a
        batch solve costs O(nodes), so this keeps a 5,000-scan log's solving near linear)."""
        return max(self.config.solve_every, len(self.nodes) // 100)

    def _solve(self) -> None:
        c = self.config
        self._pending_since = None
        self._solves += 1
        self.graph.optimize(robust=True)
        bad = self.graph.prune(c.prune_xy, c.prune_th)
        if bad:
            keep = {(e.i, e.j) for e in self.graph.loop_edges}
            self.rejected += [lc for lc in self.closures if (lc.i, lc.j) not in keep]
            self.closures = [lc for lc in self.closures if (lc.i, lc.j) in keep]
            self.graph.optimize(robust=True)

    def finish(self) -> list[Pose2D]:
        """Refine and solve the whole graph; the final trajectory, one pose per scan in order
        (``scan_poses``).

        Refinement (as Cartographer's final optimisation): every scan is matched in a small
        window against the submap of all scans around it that lie further along the path, the
        constraints replace those of the previous pass, and the graph is solved again.
        """
        if self.closures:
            self._solve()
        for _ in range(self.config.refine_passes):
            edges = [self._refine_edge(k) for k in range(len(self.nodes))]
            self.graph.edges = [e for e in self.graph.edges if e.kind != "refine"]
            for e in edges:
                if e is not None:
                    self.graph.add_edge(e)
            self._solve()
        return self.scan_poses()

    def scan_poses(self) -> list[Pose2D]:
        """Every scan's pose, in order: a node's own estimate; a scan between two nodes its
        odometry relative to each of them, blended by its place between them (the last nodes'
        scans follow the last node)."""
        poses = self.graph.poses
        out = []
        for s, (a, odo) in enumerate(zip(self._scan_node, self._scan_odom, strict=True)):
            sa = self._node_scan[a]
            pa = poses[a].compose(self._odom_step(odo.relative_to(self.nodes[a].odom)))
            if s == sa or a + 1 >= len(self.nodes):
                out.append(poses[a] if s == sa else pa)
                continue
            sb = self._node_scan[a + 1]
            pb = poses[a + 1].compose(self._odom_step(odo.relative_to(self.nodes[a + 1].odom)))
            f = (s - sa) / (sb - sa)
            out.append(Pose2D(pa.x + f * (pb.x - pa.x), pa.y + f * (pb.y - pa.y),
                              wrap_angle(pa.yaw + f * wrap_angle(pb.yaw - pa.yaw))))
        return out

    def _refine_edge(self, k: int) -> Edge | None:
        c = self.config
        here = self.graph.poses[k]
        path_k = self.nodes[k].path
        near = [m for m in range(len(self.nodes)) if abs(path_k - self.nodes[m].path) >= c.refine_min_path
                and here.distance_to(self.graph.poses[m]) <= c.refine_radius]
        if not near or len(self.nodes[k].scan) < 20:
            return None
        near.sort(key=lambda m: (here.distance_to(self.graph.poses[m]), m))
        near = sorted(near[:c.refine_max_scans])
        lf = self._field(near, self.nodes[k].scan, here, c.refine_xy)
        if lf is None:
            return None
        res = match(lf, self.nodes[k].scan, here, c.refine_xy, c.refine_th)
        if res.score < c.refine_min_score:
            return None
        anchor = min(near, key=lambda m: (res.pose.distance_to(self.graph.poses[m]), m))
        rel = res.pose.relative_to(self.graph.poses[anchor])
        return Edge(anchor, k, rel, c.refine_sigma_xy, c.refine_sigma_th, loop=True,
                    info=_match_info(c, res.information), kind="refine")
