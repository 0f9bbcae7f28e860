"""The forklift's footprint: chassis plus two fork tines, as polygons in base_link.

Loaded (``params.payload_box_m`` set, see ``robot.payload``), the tines are replaced by one
rectangle holding the pack and the tines under it: every user of these functions (planners,
controllers, costmap, collision monitor, simulator) then works with the loaded footprint.
"""

from __future__ import annotations

import numpy as np

from robot.params import DEFAULT_PARAMS, RobotParams


def _rect(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def footprint_parts(params: RobotParams = DEFAULT_PARAMS) -> list[np.ndarray]:
    """The footprint as convex parts: [chassis, left tine, right tine], each (4, 2), CCW; loaded:
    [chassis, load box]."""
    cx0, cx1 = params.chassis_x_m
    cy0, cy1 = params.chassis_y_m
    parts = [_rect(cx0, cx1, cy0, cy1)]
    if params.payload_box_m is not None:
        return [*parts, _rect(*params.payload_box_m)]
    tx0, tx1 = params.tine_x_m
    half = params.tine_width_m / 2.0
    for yc in sorted(params.tine_centres_y_m, reverse=True):
        parts.append(_rect(tx0, tx1, yc - half, yc + half))
    return parts


def footprint_outline(params: RobotParams = DEFAULT_PARAMS) -> np.ndarray:
    """One simple polygon (CCW, (N, 2)) tracing chassis and both tines (loaded: chassis and load
    box), for drawing and ray tests."""
    cx0, cx1 = params.chassis_x_m
    cy0, cy1 = params.chassis_y_m
    if params.payload_box_m is not None:
        bx0, bx1, by0, by1 = params.payload_box_m
        if not (bx0 == cx1 and bx1 > bx0 and by0 < by1):
            raise ValueError(f"payload box {params.payload_box_m} must start at the chassis front x = {cx1}")
        return np.array([[cx0, cy0], [cx1, cy0], [cx1, by0], [bx1, by0], [bx1, by1], [cx1, by1],
                         [cx1, cy1], [cx0, cy1]], dtype=float)
    tx1 = params.tine_x_m[1]
    half = params.tine_width_m / 2.0
    yl, yr = max(params.tine_centres_y_m), min(params.tine_centres_y_m)
    return np.array(
        [
            [cx0, cy0], [cx1, cy0],
            [cx1, yr - half], [tx1, yr - half], [tx1, yr + half], [cx1, yr + half],
            [cx1, yl - half], [tx1, yl - half], [tx1, yl + half], [cx1, yl + half],
            [cx1, cy1], [cx0, cy1],
        ],
        dtype=float,
    )


def circumscribed_radius(params: RobotParams = DEFAULT_PARAMS) -> float:
    """Distance from base_link to the farthest footprint point (about 0.91 m)."""
    return float(max(np.hypot(p[:, 0], p[:, 1]).max() for p in footprint_parts(params)))


def sample_footprint_points(params: RobotParams = DEFAULT_PARAMS, spacing_m: float = 0.025) -> np.ndarray:
    """Points covering the full footprint area (not just its edges) at ``spacing_m``, (N, 2)."""
    pts = []
    for part in footprint_parts(params):
        x0, y0 = part.min(axis=0)
        x1, y1 = part.max(axis=0)
        nx = max(2, int(np.ceil((x1 - x0) / spacing_m)) + 1)
        ny = max(2, int(np.ceil((y1 - y0) / spacing_m)) + 1)
        gx, gy = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny))
        pts.append(np.column_stack([gx.ravel(), gy.ravel()]))
    return np.unique(np.round(np.vstack(pts), 9), axis=0)
