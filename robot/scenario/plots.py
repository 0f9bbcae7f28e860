"""Pictures of a trial, as the thesis' figures 6.10 to 6.12: map, true and estimated paths, plan, obstacles.

Drawn headless with matplotlib's Agg backend. Colours follow the thesis: ground truth red,
the robot's estimate blue; the global plans are dashed grey, the obstacles that are not on the
map orange. The box in the corner prints the 2x2 covariance of the estimate about the truth
(the thesis' eq. 6.1 to 6.3), in cm^2 and m^2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle as CirclePatch
from matplotlib.patches import Polygon as PolygonPatch

from robot.footprint import footprint_outline
from robot.geometry import Pose2D
from robot.grid import OccupancyGrid
from robot.mapfile import load_map
from robot.runtime.config import BoxObstacle, CircleObstacle
from robot.scenario.runner import TrialRecord


def _map_image(grid: OccupancyGrid) -> np.ndarray:
    img = np.full(grid.data.shape, 0.55)  # unknown: dark grey
    img[grid.data == 0] = 0.92  # free: light grey
    img[grid.data >= 65] = 0.0  # occupied: black
    return img


def _extent(grid: OccupancyGrid) -> list[float]:
    o = grid.origin
    w, h = grid.size_m
    return [o.x, o.x + w, o.y, o.y + h]


def _arrow(ax, pose: Pose2D, color: str, label: str | None = None) -> None:
    ax.plot(pose.x, pose.y, "o", color=color, markersize=7, fillstyle="none", label=label)
    ax.arrow(pose.x, pose.y, 0.35 * np.cos(pose.yaw), 0.35 * np.sin(pose.yaw), color=color,
             width=0.02, head_width=0.1, length_includes_head=True)


def plot_trial(record: TrialRecord, path: str | Path, grid: OccupancyGrid | None = None,
               margin_m: float = 1.5) -> Path:
    """Write one PNG for ``record`` to ``path``; returns the path."""
    grid = grid if grid is not None else load_map(record.scenario.map_path).grid
    r = record.result
    fig, ax = plt.subplots(figsize=(8, 6.5), dpi=110)
    ax.imshow(_map_image(grid), cmap="gray", vmin=0, vmax=1, origin="lower", extent=_extent(grid),
              interpolation="nearest")
    if grid.origin.yaw != 0.0:
        ax.text(0.01, 0.01, "map origin yaw not drawn", transform=ax.transAxes, fontsize=7)
    for ob in record.scenario.obstacles:
        if isinstance(ob, BoxObstacle):
            hl, hw = ob.length / 2, ob.width / 2
            poly = Pose2D(ob.x, ob.y, ob.yaw).transform_points(
                np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]]))
            ax.add_patch(PolygonPatch(poly, closed=True, color="tab:orange", alpha=0.8))
        elif isinstance(ob, CircleObstacle):
            ax.add_patch(CirclePatch((ob.x, ob.y), ob.radius, color="tab:orange", alpha=0.8))
    for i, plan in enumerate(record.plans):
        if len(plan):
            ax.plot(plan[:, 0], plan[:, 1], "--", color="0.35", lw=0.9,
                    label="global plan(s)" if i == 0 else None)
    if len(record.truth):
        ax.plot(record.truth[:, 0], record.truth[:, 1], "-", color="tab:red", lw=1.6, label="ground truth")
        ax.plot(record.estimate[:, 0], record.estimate[:, 1], "-", color="tab:blue", lw=1.0,
                label="estimate (AMCL)")
        end = Pose2D(*record.truth[-1])
        ax.add_patch(PolygonPatch(end.transform_points(footprint_outline()), closed=True, fill=False,
                                  color="tab:red", lw=0.8))
    _arrow(ax, record.start, "black", "start")
    for g in record.goals:
        _arrow(ax, g, "tab:green")
    ax.plot([], [], "o", color="tab:green", fillstyle="none", label="goal(s)")
    pts = np.vstack([record.truth[:, :2]] + [p[:, :2] for p in record.plans if len(p)]
                    + [np.array([[record.start.x, record.start.y]])]
                    + [np.array([[g.x, g.y] for g in record.goals])])
    lo, hi = pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{r.scenario}: {r.sensor}, {r.planner} + {r.controller}, seed {r.seed}: {r.outcome}",
                 fontsize=10)
    cov = np.asarray(r.error_covariance_m2, dtype=float)
    if np.all(np.isfinite(cov)):
        c2 = cov * 1e4
        ax.text(0.99, 0.99,
                "estimate vs truth covariance\n"
                f"[{c2[0, 0]:8.3f} {c2[0, 1]:8.3f}]\n[{c2[1, 0]:8.3f} {c2[1, 1]:8.3f}] cm$^2$\n"
                f"RMSE {r.localization_rmse_m * 100:.1f} cm, final error {r.final_error_xy_m * 100:.1f} cm",
                transform=ax.transAxes, ha="right", va="top", fontsize=7, family="monospace",
                bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "0.6"})
    ax.legend(loc="lower left", fontsize=7, framealpha=0.85)
    return save_figure(fig, path)


def save_figure(fig: Any, path: str | Path) -> Path:
    """Lay ``fig`` out, write it to ``path`` (creating its folder) and release it."""
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
