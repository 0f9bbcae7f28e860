"""The pose graph: one node per scan, odometry/matching edges and loop closures, solved by gtsam.

Why gtsam: it is the maintained reference implementation of factor-graph SLAM (Dellaert); its
Levenberg-Marquardt on SE(2) with sparse Cholesky solves a graph of thousands of poses in
milliseconds, and its robust noise models (Cauchy here) keep one wrong loop closure from pulling
the whole map: a closure that disagrees with the rest by many sigmas gets almost no weight. On top
of the kernel, ``prune`` removes closures whose residual stays large after optimisation (a
consistency check), so the final solve is an ordinary least squares on edges that agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np

from robot.geometry import Pose2D, wrap_angle


@dataclass(frozen=True)
class Edge:
    """``j``'s pose seen from ``i``'s: ``pose_j = pose_i ⊕ rel``, with standard deviations."""

    i: int
    j: int
    rel: Pose2D
    sigma_xy: float
    sigma_th: float
    loop: bool = False
    info: np.ndarray | None = None  # 3x3 information in j's frame; replaces the sigmas when given
    kind: str = "seq"  # seq | odom | loop | refine

    def noise(self):
        if self.info is not None:
            return gtsam.noiseModel.Gaussian.Information(self.info)
        return gtsam.noiseModel.Diagonal.Sigmas(np.array([self.sigma_xy, self.sigma_xy, self.sigma_th]))


def _p(p: Pose2D) -> gtsam.Pose2:
    return gtsam.Pose2(p.x, p.y, p.yaw)


class PoseGraph:
    """Nodes (initial guesses), edges, and a batch optimisation that keeps the node order."""

    def __init__(self, loop_kernel: float = 1.0) -> None:
        self.poses: list[Pose2D] = []
        self.edges: list[Edge] = []
        self.loop_kernel = loop_kernel

    def add_node(self, pose: Pose2D) -> int:
        self.poses.append(pose)
        return len(self.poses) - 1

    def add_edge(self, edge: Edge) -> None:
        self.edges.append(edge)

    @property
    def loop_edges(self) -> list[Edge]:
        return [e for e in self.edges if e.loop]

    def _graph(self, robust: bool) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        g.add(gtsam.PriorFactorPose2(0, _p(self.poses[0]),
                                     gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1e-3, 1e-4]))))
        for e in self.edges:
            noise = e.noise()
            if e.loop and robust:
                noise = gtsam.noiseModel.Robust.Create(
                    gtsam.noiseModel.mEstimator.Cauchy.Create(self.loop_kernel), noise)
            g.add(gtsam.BetweenFactorPose2(e.i, e.j, _p(e.rel), noise))
        return g

    def optimize(self, robust: bool = True, iterations: int = 100) -> None:
        """Levenberg-Marquardt from the current poses; the poses are replaced by the solution."""
        if len(self.poses) < 2:
            return
        init = gtsam.Values()
        for k, p in enumerate(self.poses):
            init.insert(k, _p(p))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(iterations)
        params.setRelativeErrorTol(1e-9)
        params.setAbsoluteErrorTol(1e-9)
        result = gtsam.LevenbergMarquardtOptimizer(self._graph(robust), init, params).optimize()
        solved = (result.atPose2(k) for k in range(len(self.poses)))
        self.poses = [Pose2D(q.x(), q.y(), q.theta()) for q in solved]

    def residual(self, e: Edge) -> tuple[float, float]:
        """Translation (m) and rotation (rad) disagreement of an edge with the current poses."""
        rel = self.poses[e.j].relative_to(self.poses[e.i])
        d = Pose2D(rel.x - e.rel.x, rel.y - e.rel.y, wrap_angle(rel.yaw - e.rel.yaw))
        return math.hypot(d.x, d.y), abs(d.yaw)

    def prune(self, max_xy: float, max_th: float) -> list[Edge]:
        """Remove loop closures disagreeing with the optimised graph by more than the limits."""
        bad = []
        for e in self.loop_edges:
            dxy, dth = self.residual(e)
            if dxy > max_xy or dth > max_th:
                bad.append(e)
        if bad:
            drop = {id(e) for e in bad}
            self.edges = [e for e in self.edges if id(e) not in drop]
        return bad
