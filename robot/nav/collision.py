"""Collision checks of the forklift's real footprint (chassis and both fork tines) on a lethal grid.

Why this design: planners call the check millions of times, at any heading, and a false "free"
means a crash, so the test must be fast and never miss an overlap over the footprint's full area;
and a refused free pose can mean no plan through a 90 cm door or a turning bay, so near walls the
answer is exact.

How it works
- The footprint's three convex parts are rasterised once per heading bin (``heading_bins``, 360
  by default, 1 deg) and per sub-cell position of base_link (``subcell`` x ``subcell``, 2x2 by
  default) into cell-offset masks, stored as row runs ``(d_row, d_col0, d_col1)``.
- A mask cell is set when *any* footprint point could touch that cell for *any* heading inside the
  bin and *any* base_link position inside the sub-cell: the union over ``yaw_samples`` headings
  per bin, each part enlarged by the largest displacement a footprint point has between two of
  them, tested (separating axes) against the cell grown by one sub-cell. So the check never
  reports a real overlap as free (no false negatives at the grid resolution), and it
  over-approximates the footprint by at most ``FootprintMasks.dilation_m``: half a cell diagonal
  (``subcell=2``) plus at most one bin of rotation at the tips (0.91 m * 1 deg = 1.6 cm) and about
  4 mm of sample enlargement, plus ``margin_m`` (planners add half a cell to cover the motion
  between two sampled poses of a swept primitive). At 5 cm cells that is about 5.7 cm worst case.
- A lethal cell is the full square of the cell. Cells outside the map count as lethal unless
  ``outside_is_lethal=False``.
- Each run is tested in O(1) with per-row prefix sums of the lethal grid, and a distance field
  gives two early outs: clearance beyond the circumscribed radius (plus slack) is free, a lethal
  cell centre inside the inscribed disc (within half a cell diagonal of base_link's cell centre)
  is a sure hit.
- Exact decision (default): the masks only pre-select. Every lethal cell in a mask run that has
  any is tested by separating axes (the part's edge normals and the cell's two axes) against each
  convex part grown by ``margin_m`` on every side (the same growth the masks use, so the margin
  keeps its meaning for swept motion); the map's outside counts only if a part's vertex leaves
  the map. Contact within 1 nm counts as a hit. So a pose is refused exactly when the grown
  footprint touches a lethal cell. ``exact=False`` keeps the masks' conservative answer.
The kernels are numba-compiled and callable from other numba code (the lattice planner's search
loop uses ``pose_collides`` directly through ``FootprintChecker.kernel_args``).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit
from scipy import ndimage

from robot.footprint import circumscribed_radius, footprint_outline, footprint_parts
from robot.geometry import Pose2D
from robot.grid import OccupancyGrid
from robot.params import DEFAULT_PARAMS, RobotParams

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class FootprintMasks:
    """Precomputed footprint masks: runs[offsets[i]:offsets[i+1]] for mask index i.

    Mask index is ``(bin * subcell + sub_y) * subcell + sub_x``; bin k covers headings (in the
    grid frame) within half a bin of ``k * 2 pi / heading_bins``.
    """

    heading_bins: int
    subcell: int
    resolution: float
    dilation_m: float  # worst-case over-approximation of the footprint, metres
    runs: np.ndarray  # (M, 3) int32: d_row, d_col0, d_col1 (inclusive)
    offsets: np.ndarray  # (heading_bins * subcell**2 + 1,) int64
    cells_per_mask: np.ndarray  # (heading_bins * subcell**2,) int64, for reporting
    outer_cells: float  # largest centre distance (in cells) of any mask cell from the base cell
    inner_cells: float  # smallest centre distance (in cells) of a cell missing from some mask


def inscribed_radius(params: RobotParams = DEFAULT_PARAMS) -> float:
    """Radius of the largest disc about base_link inside the footprint (0 if base_link is outside).

    For the forklift this is 0.10 m: the chassis' front edge between the tines.
    """
    outline = footprint_outline(params)
    a = outline
    b = np.roll(outline, -1, axis=0)
    ab = b - a
    t = np.clip(-(a * ab).sum(axis=1) / (ab * ab).sum(axis=1), 0.0, 1.0)
    closest = a + ab * t[:, None]
    d = float(np.hypot(closest[:, 0], closest[:, 1]).min())
    from robot.grid import points_in_polygon

    inside = bool(points_in_polygon(np.zeros((1, 2)), outline)[0])
    return d if inside else 0.0


def covering_discs(params: RobotParams = DEFAULT_PARAMS, n: int = 4) -> tuple[np.ndarray, float]:
    """``n`` equal discs along the body axis covering the footprint's bounding box.

    Returns (centres (n, 2), radius)."""
    pts = np.vstack(footprint_parts(params))
    x0, y0 = pts.min(axis=0)
    x1, y1 = pts.max(axis=0)
    seg = (x1 - x0) / n
    xs = x0 + seg * (np.arange(n) + 0.5)
    centres = np.column_stack([xs, np.full(n, (y0 + y1) / 2)])
    return np.ascontiguousarray(centres), float(math.hypot(seg / 2, (y1 - y0) / 2))


def _parts_as_boxes(params: RobotParams) -> list[tuple[float, float, float, float]]:
    """Each convex footprint part as (centre x, centre y, half length, half width), all axis-aligned."""
    out = []
    for p in footprint_parts(params):
        x0, y0 = p.min(axis=0)
        x1, y1 = p.max(axis=0)
        out.append(((x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2, (y1 - y0) / 2))
    return out


def _footprint_key(params: RobotParams) -> tuple:
    return (params.chassis_x_m, params.chassis_y_m, params.tine_x_m, params.tine_width_m,
            params.tine_centres_y_m, params.payload_box_m)


def build_masks(params: RobotParams = DEFAULT_PARAMS, resolution: float = 0.05, heading_bins: int = 360,
                subcell: int = 2, margin_m: float = 0.0, yaw_samples: int = 2) -> FootprintMasks:
    """Rasterise the footprint conservatively for every heading bin and sub-cell position (cached)."""
    return _build_masks(_footprint_key(params), float(resolution), int(heading_bins), int(subcell),
                        float(margin_m), int(yaw_samples))


@lru_cache(maxsize=32)
def _build_masks(key: tuple, resolution: float, heading_bins: int, subcell: int, margin_m: float,
                 yaw_samples: int) -> FootprintMasks:
    cx, cy, tx, tw, tc, pb = key
    params = RobotParams(chassis_x_m=cx, chassis_y_m=cy, tine_x_m=tx, tine_width_m=tw, tine_centres_y_m=tc,
                         payload_box_m=pb)
    if resolution <= 0:
        raise ValueError(f"resolution must be positive, got {resolution}")
    if heading_bins < 8:
        raise ValueError(f"heading_bins must be at least 8, got {heading_bins}")
    if subcell < 1 or yaw_samples < 1:
        raise ValueError("subcell and yaw_samples must be at least 1")
    if margin_m < 0:
        raise ValueError(f"margin_m must be >= 0, got {margin_m}")
    rc = circumscribed_radius(params)
    bin_w = TWO_PI / heading_bins
    # largest displacement of a footprint point between a heading and its nearest sample heading
    rot_slack = 2.0 * rc * math.sin(bin_w / (4.0 * yaw_samples))
    dil = rot_slack + margin_m
    res = resolution
    n = math.ceil((rc + dil) / res) + 2
    d = np.arange(-n, n + 1)
    dc, dr = np.meshgrid(d, d)  # [row, col] layout: dr varies along axis 0
    boxes = _parts_as_boxes(params)
    h = (0.5 + 0.5 / subcell) * res  # half side of a cell grown by one sub-cell
    centre_dist = np.hypot(dc, dr)
    g = dc.shape[0]
    box_arr = np.asarray(boxes, dtype=float) + np.array([0.0, 0.0, dil, dil])
    masks = _raster_masks(heading_bins, subcell, yaw_samples, n, res, h, box_arr)
    flat = masks.reshape(-1, g, g)  # mask index = (k * subcell + sy) * subcell + sx
    counts = flat.sum(axis=(1, 2))
    outer = float(max(centre_dist[m].max() for m in flat))
    inner = float(min(centre_dist[~m].min() for m in flat))
    # row runs, vectorised: rising and falling edges along each row, in (mask, row, col) order
    padded = np.zeros((flat.shape[0], g, g + 2), dtype=np.int8)
    padded[:, :, 1:-1] = flat
    diff = np.diff(padded, axis=2)
    mi, ri, c0 = np.nonzero(diff == 1)
    _, _, c1 = np.nonzero(diff == -1)
    runs = np.column_stack([ri - n, c0 - n, c1 - 1 - n]).astype(np.int32)
    per_mask = np.bincount(mi, minlength=flat.shape[0])
    offsets = np.concatenate([[0], np.cumsum(per_mask)]).astype(np.int64)
    return FootprintMasks(
        heading_bins=heading_bins, subcell=subcell, resolution=res,
        dilation_m=math.sqrt(2.0) * res / subcell + 2.0 * rc * math.sin(bin_w / 2) + dil,
        runs=np.ascontiguousarray(runs), offsets=offsets, cells_per_mask=counts.astype(np.int64),
        outer_cells=outer, inner_cells=inner,
    )


@njit(cache=True, nogil=True)
def _raster_masks(bins, subcell, yaw_samples, n, res, h, boxes):
    """masks[k, sub, row, col]: separating-axis overlap of the cell (grown by a sub-cell) with any
    part (centre x, centre y, half length, half width; already dilated) at any sample heading."""
    g = 2 * n + 1
    masks = np.zeros((bins, subcell * subcell, g, g), dtype=np.bool_)
    bin_w = 2.0 * math.pi / bins
    for k in range(bins):
        for j in range(yaw_samples):
            psi = k * bin_w - bin_w / 2 + (j + 0.5) * bin_w / yaw_samples
            c = math.cos(psi)
            s = math.sin(psi)
            ac = abs(c)
            as_ = abs(s)
            for p in range(boxes.shape[0]):
                bx, by, a2, b2 = boxes[p, 0], boxes[p, 1], boxes[p, 2], boxes[p, 3]
                cx = c * bx - s * by
                cy = s * bx + c * by
                lim_x = h + a2 * ac + b2 * as_
                lim_y = h + a2 * as_ + b2 * ac
                lim_u = a2 + h * (ac + as_)
                lim_v = b2 + h * (as_ + ac)
                for sy in range(subcell):
                    for sx in range(subcell):
                        sub = sy * subcell + sx
                        offx = -(2 * sx + 1) * res / (2 * subcell) + 0.5 * res
                        offy = -(2 * sy + 1) * res / (2 * subcell) + 0.5 * res
                        for r in range(g):
                            ey = (r - n) * res + offy - cy
                            if abs(ey) > lim_y:
                                continue
                            for q in range(g):
                                ex = (q - n) * res + offx - cx
                                if abs(ex) > lim_x:
                                    continue
                                if abs(ex * c + ey * s) <= lim_u and abs(-ex * s + ey * c) <= lim_v:
                                    masks[k, sub, r, q] = True
    return masks


def pack_geometry(discs: np.ndarray, parts: list[np.ndarray] | None) -> np.ndarray:
    """The covering discs and (for the exact decision) the convex parts, packed in one float array.

    Why packed: the kernel's argument list is shared by the planners' numba loops, which pass it
    through unchanged; packing keeps it stable. Layout, (K, 2): row 0 = (n_discs, n_parts); then
    the n_discs disc centres; then per part a header (n_vertices, 0), its vertices (CCW), its edge
    outward unit normals and, per edge, the (min, max) of the part's projection on that normal.
    ``parts=None`` packs no parts: the masks alone decide (the conservative checker)."""
    rows = [np.array([[len(discs), 0 if parts is None else len(parts)]], dtype=float), discs]
    for v in parts or []:
        e = np.roll(v, -1, axis=0) - v
        nrm = np.column_stack([e[:, 1], -e[:, 0]]) / np.hypot(e[:, 0], e[:, 1])[:, None]
        proj = v @ nrm.T  # [vertex, edge]
        rows += [np.array([[len(v), 0.0]]), v, nrm, np.column_stack([proj.min(axis=0), proj.max(axis=0)])]
    return np.ascontiguousarray(np.vstack(rows), dtype=float)


def grow_parts(parts: list[np.ndarray], margin_m: float) -> list[np.ndarray]:
    """Each convex CCW part with every edge moved ``margin_m`` outwards (mitred corners): for the
    rectangular parts the rectangle grown by ``margin_m`` on every side, as the masks grow them."""
    if margin_m == 0:
        return [np.asarray(v, dtype=float) for v in parts]
    out = []
    for v in parts:
        v = np.asarray(v, dtype=float)
        e = np.roll(v, -1, axis=0) - v
        nrm = np.column_stack([e[:, 1], -e[:, 0]]) / np.hypot(e[:, 0], e[:, 1])[:, None]
        prev = np.roll(nrm, 1, axis=0)  # normal of the edge ending at each vertex
        bis = prev + nrm
        out.append(v + margin_m * bis / (1.0 + (prev * nrm).sum(axis=1))[:, None])
    return out


_EPS = 1e-9  # metres: a gap this small still counts as contact (the exact test errs towards "hit")


@njit(cache=True, nogil=True)
def _cell_touches_parts(geom, first, n_parts, ex, ey, c, s, half):
    """Separating-axis test of one lethal cell (centre (ex, ey) relative to base_link in the grid
    frame, half side ``half``) against the convex parts at heading (c, s): True on any overlap."""
    u = c * ex + s * ey  # the cell centre in base_link
    v = -s * ex + c * ey
    i = first
    for _ in range(n_parts):
        nv = int(geom[i, 0])
        vi = i + 1
        ni = vi + nv
        pi = ni + nv
        i = pi + nv
        sep = False
        for j in range(nv):  # the part's own edge normals, projections precomputed
            nx = geom[ni + j, 0]
            ny = geom[ni + j, 1]
            hr = half * (abs(c * nx - s * ny) + abs(s * nx + c * ny))
            q = u * nx + v * ny
            if q - hr > geom[pi + j, 1] + _EPS or q + hr < geom[pi + j, 0] - _EPS:
                sep = True
                break
        if sep:
            continue
        lox = 1e300
        hix = -1e300
        loy = 1e300
        hiy = -1e300
        for j in range(nv):  # the cell's axes: the part's extent in the grid frame
            px = c * geom[vi + j, 0] - s * geom[vi + j, 1]
            py = s * geom[vi + j, 0] + c * geom[vi + j, 1]
            lox = min(lox, px)
            hix = max(hix, px)
            loy = min(loy, py)
            hiy = max(hiy, py)
        if (ex - half > hix + _EPS or ex + half < lox - _EPS
                or ey - half > hiy + _EPS or ey + half < loy - _EPS):
            continue
        return True
    return False


@njit(cache=True, nogil=True)
def _parts_leave_map(geom, first, n_parts, gx, gy, c, s, width_m, height_m):
    """True when a vertex of a convex part lies outside the map rectangle (or on its edge)."""
    i = first
    for _ in range(n_parts):
        nv = int(geom[i, 0])
        for j in range(nv):
            px = gx + c * geom[i + 1 + j, 0] - s * geom[i + 1 + j, 1]
            py = gy + s * geom[i + 1 + j, 0] + c * geom[i + 1 + j, 1]
            if px < _EPS or py < _EPS or px > width_m - _EPS or py > height_m - _EPS:
                return True
        i += 1 + 3 * nv
    return False


@njit(cache=True, nogil=True)
def pose_collides(prefix, dist, gx, gy, gyaw, inv_res, bins, subcell, runs, offsets,
                  free_d, hit_d, outside_lethal, geom, disc_free_d):
    """True when the footprint at grid-frame pose (gx, gy, gyaw) touches a lethal cell.

    With parts packed in ``geom`` (``pack_geometry``) the answer is exact for the parts as packed:
    the masks only select the lethal cells that may touch, and each is decided by separating axes.
    Without parts, any lethal cell in the conservative mask counts as a hit."""
    h = dist.shape[0]
    w = dist.shape[1]
    fx = gx * inv_res
    fy = gy * inv_res
    col = math.floor(fx)
    row = math.floor(fy)
    inside = 0 <= col < w and 0 <= row < h
    if inside:
        d = dist[row, col]
        if d > free_d:
            return False
        if d < hit_d:
            return True
    elif outside_lethal:
        return True
    # covering discs: all clear by more than the masks' worst-case reach -> the masks are clear too
    cy = math.cos(gyaw)
    sy_ = math.sin(gyaw)
    n_discs = int(geom[0, 0])
    n_parts = int(geom[0, 1])
    clear = True
    for i in range(1, n_discs + 1):
        dcol = math.floor((gx + cy * geom[i, 0] - sy_ * geom[i, 1]) * inv_res)
        drow = math.floor((gy + sy_ * geom[i, 0] + cy * geom[i, 1]) * inv_res)
        if not (0 <= dcol < w and 0 <= drow < h) or dist[drow, dcol] <= disc_free_d:
            clear = False
            break
    if clear:
        return False
    first = n_discs + 1
    res = 1.0 / inv_res
    half = 0.5 * res
    leaves = -1  # exact "a part leaves the map", computed when first needed
    k = math.floor(gyaw * bins / (2.0 * math.pi) + 0.5) % bins
    sx = min(int((fx - col) * subcell), subcell - 1)
    sy = min(int((fy - row) * subcell), subcell - 1)
    idx = (k * subcell + sy) * subcell + sx
    for i in range(offsets[idx], offsets[idx + 1]):
        r = row + runs[i, 0]
        c0 = col + runs[i, 1]
        c1 = col + runs[i, 2]
        if r < 0 or r >= h or c0 < 0 or c1 >= w:
            if outside_lethal:
                if n_parts == 0:
                    return True
                if leaves < 0:
                    out = _parts_leave_map(geom, first, n_parts, gx, gy, cy, sy_, w * res, h * res)
                    leaves = 1 if out else 0
                if leaves == 1:
                    return True
            if r < 0 or r >= h:
                continue
            c0 = max(c0, 0)
            c1 = min(c1, w - 1)
        if c0 > c1:
            continue
        if prefix[r, c1 + 1] - prefix[r, c0] > 0:
            if n_parts == 0:
                return True
            ey = (r + 0.5) * res - gy
            for cc in range(c0, c1 + 1):
                if prefix[r, cc + 1] != prefix[r, cc] and _cell_touches_parts(
                        geom, first, n_parts, (cc + 0.5) * res - gx, ey, cy, sy_, half):
                    return True
    return False


@njit(cache=True, nogil=True)
def _collides_many(prefix, dist, poses, ox, oy, oyaw, inv_res, bins, subcell, runs, offsets,
                   free_d, hit_d, outside_lethal, geom, disc_free_d, stop_at_first):
    n = poses.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    c = math.cos(oyaw)
    s = math.sin(oyaw)
    for i in range(n):
        dx = poses[i, 0] - ox
        dy = poses[i, 1] - oy
        gx = c * dx + s * dy
        gy = -s * dx + c * dy
        if pose_collides(prefix, dist, gx, gy, poses[i, 2] - oyaw, inv_res, bins, subcell, runs, offsets,
                         free_d, hit_d, outside_lethal, geom, disc_free_d):
            out[i] = True
            if stop_at_first:
                return out
    return out


def distance_field(lethal: np.ndarray, resolution: float, outside_is_lethal: bool = True) -> np.ndarray:
    """Metres from each cell centre to the nearest lethal cell centre (map border lethal if asked)."""
    if outside_is_lethal:
        padded = np.zeros((lethal.shape[0] + 2, lethal.shape[1] + 2), dtype=bool)
        padded[1:-1, 1:-1] = ~lethal
        d = ndimage.distance_transform_edt(padded)[1:-1, 1:-1]
    elif lethal.any():
        d = ndimage.distance_transform_edt(~lethal)
    else:
        return np.full(lethal.shape, np.inf)
    return np.ascontiguousarray(d * resolution)


def update_distance_field(old_lethal: np.ndarray, old_dist: np.ndarray, new_lethal: np.ndarray,
                          resolution: float, outside_is_lethal: bool = True,
                          exact_m: float = 2.0) -> np.ndarray:
    """The distance field of ``new_lethal`` from that of ``old_lethal``, recomputed in a window.

    Exact wherever the true distance is at most ``exact_m`` (the window reaches ``2 * exact_m``
    beyond the changed cells and only its inner part is kept); elsewhere a value may stay the old
    one, which is then still above ``exact_m``. Every consumer (checker early outs, heuristic
    passability, proximity cost) uses thresholds below 1.5 m, so ``exact_m`` = 2 m keeps them all
    exact. Falls back to the full transform when the change is large."""
    changed = old_lethal != new_lethal
    if not changed.any():
        return old_dist
    rows = np.flatnonzero(changed.any(axis=1))
    cols = np.flatnonzero(changed.any(axis=0))
    m = math.ceil(exact_m / resolution)
    h, w = new_lethal.shape
    r0, r1 = max(rows[0] - 2 * m, 0), min(rows[-1] + 2 * m + 1, h)
    c0, c1 = max(cols[0] - 2 * m, 0), min(cols[-1] + 2 * m + 1, w)
    if (r1 - r0) * (c1 - c0) > 0.5 * h * w:
        return distance_field(new_lethal, resolution, outside_is_lethal)
    win = new_lethal[r0:r1, c0:c1]
    # the map border counts as lethal where the window touches it
    pad_top, pad_bot = int(r0 == 0 and outside_is_lethal), int(r1 == h and outside_is_lethal)
    pad_l, pad_r = int(c0 == 0 and outside_is_lethal), int(c1 == w and outside_is_lethal)
    free = np.zeros((win.shape[0] + pad_top + pad_bot, win.shape[1] + pad_l + pad_r), dtype=bool)
    free[pad_top: pad_top + win.shape[0], pad_l: pad_l + win.shape[1]] = ~win
    if free.all():
        d = np.full(win.shape, np.inf)
    else:
        d = ndimage.distance_transform_edt(free)[pad_top: pad_top + win.shape[0], pad_l: pad_l + win.shape[1]]
    out = old_dist.copy()
    # keep the inner part: m cells in from every window edge that is not the map's edge
    ir0, ir1 = (0 if r0 == 0 else m), win.shape[0] - (0 if r1 == h else m)
    ic0, ic1 = (0 if c0 == 0 else m), win.shape[1] - (0 if c1 == w else m)
    out[r0 + ir0: r0 + ir1, c0 + ic0: c0 + ic1] = d[ir0:ir1, ic0:ic1] * resolution
    return out


def lethal_from_grid(grid: OccupancyGrid, threshold: int = 65, unknown_is_lethal: bool = True) -> np.ndarray:
    """Lethal cells of an occupancy grid: occupied at ``threshold`` or above, and (by default) unknown."""
    return grid.occupied_mask(threshold, unknown_is_occupied=unknown_is_lethal)


class FootprintChecker:
    """Fast collision test of the forklift's real footprint (grown by ``margin_m``) against a
    lethal grid: exact by default, the conservative masks alone with ``exact=False``.

    ``lethal[row, col]`` is True for cells the robot must not touch; ``origin`` is the map pose of
    cell (0, 0)'s outer corner, as in ``robot.grid.OccupancyGrid``. Poses are map-frame (x, y, yaw).
    """

    def __init__(self, lethal: np.ndarray, resolution: float, origin: Pose2D | None = None,
                 params: RobotParams = DEFAULT_PARAMS, heading_bins: int = 360, subcell: int = 2,
                 margin_m: float = 0.0, outside_is_lethal: bool = True, exact: bool = True) -> None:
        lethal = np.asarray(lethal)
        if lethal.ndim != 2 or lethal.size == 0:
            raise ValueError(f"lethal must be a non-empty 2-D array, got shape {lethal.shape}")
        if lethal.dtype != np.bool_:
            raise ValueError(f"lethal must be a bool array, got dtype {lethal.dtype}")
        if not (resolution > 0 and math.isfinite(resolution)):
            raise ValueError(f"resolution must be positive, got {resolution}")
        self.lethal = lethal
        self.resolution = float(resolution)
        self.origin = origin or Pose2D()
        self.params = params
        self.outside_is_lethal = bool(outside_is_lethal)
        self.exact = bool(exact)
        self.masks = build_masks(params, self.resolution, heading_bins, subcell, float(margin_m))
        self.margin_m = float(margin_m)
        self.circumscribed_m = circumscribed_radius(params)
        self.inscribed_m = inscribed_radius(params)
        row_sums = np.zeros((lethal.shape[0], lethal.shape[1] + 1), dtype=np.int32)
        np.cumsum(lethal, axis=1, dtype=np.int32, out=row_sums[:, 1:])
        self.prefix = row_sums
        self.clearance = self._distance_field(lethal)
        self._heading_bins, self._subcell = heading_bins, subcell
        self._thresholds()

    def _thresholds(self) -> None:
        res = self.resolution
        # Early outs that agree exactly with the masks (distances are between cell centres): beyond
        # the farthest mask cell nothing can be hit; a lethal cell nearer than the nearest cell
        # missing from any mask is in every mask.
        self._free_d = self.masks.outer_cells * res * (1.0 + 1e-9)
        self._hit_d = self.masks.inner_cells * res * (1.0 - 1e-9)
        if self.exact:
            # a sure hit only when a lethal cell centre is inside the inscribed disc (grown by the
            # margin): base_link is within half a cell diagonal of its cell's centre
            self._hit_d = max(0.0, self.inscribed_m + self.margin_m - math.sqrt(0.5) * res) * (1.0 - 1e-9)
        # Covering discs along the body (they cover the footprint's bounding box): when every disc
        # centre is farther from lethal cells than radius + the masks' worst-case over-approximation
        # + the cell quantisation, no mask cell can be lethal, so the full test would say free.
        self.discs, radius = covering_discs(self.params)
        self._disc_free_d = radius + self.masks.dilation_m + math.sqrt(2.0) * res + 1e-9
        # the exact decision: the convex parts grown by the margin, as the masks grow them
        parts = grow_parts(footprint_parts(self.params), self.margin_m) if self.exact else None
        self._geom = pack_geometry(self.discs, parts)

    def with_margin(self, margin_m: float) -> FootprintChecker:
        """The same map with another margin, sharing the prefix sums and the distance field."""
        other = copy.copy(self)
        other.margin_m = float(margin_m)
        other.masks = build_masks(self.params, self.resolution, self._heading_bins, self._subcell,
                                  float(margin_m))
        other._thresholds()
        return other

    def _distance_field(self, lethal: np.ndarray) -> np.ndarray:
        return distance_field(lethal, self.resolution, self.outside_is_lethal)

    def updated(self, lethal: np.ndarray, exact_m: float = 2.0) -> FootprintChecker:
        """A checker for a changed lethal grid of the same geometry, recomputing the distance field
        only around the changed cells (``update_distance_field``); masks are shared."""
        lethal = np.asarray(lethal)
        if lethal.shape != self.lethal.shape or lethal.dtype != np.bool_:
            raise ValueError(f"updated() needs a bool grid of shape {self.lethal.shape}")
        other = copy.copy(self)
        other.lethal = lethal
        other.prefix = np.zeros_like(self.prefix)
        np.cumsum(lethal, axis=1, dtype=np.int32, out=other.prefix[:, 1:])
        other.clearance = update_distance_field(self.lethal, self.clearance, lethal, self.resolution,
                                                self.outside_is_lethal, exact_m)
        return other

    # --- construction helpers ---------------------------------------------------------------
    @classmethod
    def from_grid(cls, grid: OccupancyGrid, params: RobotParams = DEFAULT_PARAMS, threshold: int = 65,
                  unknown_is_lethal: bool = True, **kw) -> FootprintChecker:
        return cls(lethal_from_grid(grid, threshold, unknown_is_lethal), grid.resolution, grid.origin,
                   params, **kw)

    @classmethod
    def from_costmap(cls, costmap, params: RobotParams = DEFAULT_PARAMS, **kw) -> FootprintChecker:
        """From any object with ``lethal_mask()``, ``resolution`` and ``origin`` (robot.nav.costmap)."""
        return cls(np.asarray(costmap.lethal_mask(), dtype=bool), costmap.resolution, costmap.origin,
                   params, **kw)

    # --- queries -----------------------------------------------------------------------------
    @property
    def kernel_args(self) -> tuple:
        """Arguments after (gx, gy, gyaw) for ``pose_collides``, with prefix and dist first."""
        m = self.masks
        return (self.prefix, self.clearance, 1.0 / self.resolution, m.heading_bins, m.subcell, m.runs,
                m.offsets, self._free_d, self._hit_d, self.outside_is_lethal, self._geom, self._disc_free_d)

    def collides(self, x: float, y: float, yaw: float) -> bool:
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            raise ValueError(f"pose is not finite: {(x, y, yaw)}")
        gx, gy, gyaw = self.to_grid_frame(float(x), float(y), float(yaw))
        ka = self.kernel_args
        return bool(pose_collides(ka[0], ka[1], gx, gy, gyaw, *ka[2:]))

    def collides_many(self, poses: np.ndarray) -> np.ndarray:
        """(N,) bool for (N, 3+) map-frame poses (extra columns, e.g. a path's direction, are ignored)."""
        p = self._poses(poses)
        return self._run(p, False)

    def any_collision(self, poses: np.ndarray) -> bool:
        """True as soon as one pose collides (for swept checks of a primitive or a path)."""
        p = self._poses(poses)
        return bool(len(p) and self._run(p, True).any())

    def _poses(self, poses: np.ndarray) -> np.ndarray:
        p = np.asarray(poses, dtype=float)
        if p.ndim != 2 or p.shape[1] < 3:
            raise ValueError(f"poses must be (N, 3) or wider, got shape {p.shape}")
        if not np.isfinite(p[:, :3]).all():
            raise ValueError("poses contain non-finite values")
        return np.ascontiguousarray(p[:, :3])

    def _run(self, p: np.ndarray, stop: bool) -> np.ndarray:
        m = self.masks
        o = self.origin
        return _collides_many(self.prefix, self.clearance, p, o.x, o.y, o.yaw, 1.0 / self.resolution,
                              m.heading_bins, m.subcell, m.runs, m.offsets, self._free_d, self._hit_d,
                              self.outside_is_lethal, self._geom, self._disc_free_d, stop)

    def clearance_at(self, x: float, y: float) -> float:
        """Metres from the point to the nearest lethal cell centre (0 outside the map if lethal)."""
        col, row = OccupancyGrid(np.zeros((1, 1)), self.resolution, self.origin).world_to_cell(x, y)
        h, w = self.lethal.shape
        if not (0 <= col < w and 0 <= row < h):
            return 0.0 if self.outside_is_lethal else math.inf
        return float(self.clearance[row, col])

    def to_grid_frame(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        o = self.origin
        c, s = math.cos(o.yaw), math.sin(o.yaw)
        dx, dy = x - o.x, y - o.y
        return c * dx + s * dy, -s * dx + c * dy, yaw - o.yaw
