"""``lattice``: a hybrid-A* search over this forklift's own motion primitives.

Why: the robot is a tricycle with a steered and driven rear wheel that can also pivot about
base_link, with a long tail and two fork tines. A circle (navfn) either blocks a 90 cm door or
lets the footprint hit it; a car model (Reeds-Shepp, Nav2 Smac) ignores the pivot and the time the
wheel needs to swing (60 deg/s: 1.5 s from straight to pivot). This search uses the forklift's
primitives (robot.nav.planners.primitives), costs them in robot seconds including steering
swings and gear changes (analytic.CostModel), checks the real footprint over every swept pose
(robot.nav.collision, with half a cell of margin so the area between samples is covered), and
connects to the exact goal with Reeds-Shepp or pivot-straight-pivot expansions ranked by the same
cost (analytic). The result is smoothed (smoother) without leaving the feasible set.

Search: states are continuous (x, y) with headings ``start_yaw + m * 360/heading_bins``; the closed
set is per (``xy_bin_m`` cell, heading bin). Successors are costed and deduplicated first and
collision-checked only when they would enter the open list (end pose first, then bisection).
Heuristic (heuristics.py): the obstacle-aware 2-D driving distance of the chassis centre (Dijkstra
from the goal over cells where the chassis' inscribed disc fits, so gaps narrower than the
forklift are closed, with the same proximity cost as the search), combined with the heading
change as ``sqrt(d^2 + (l * dyaw)^2) / v`` (a lower bound on the rear wheel's rolling time) and,
far from the goal, the turn needed to line up with the way forwards or the reverse weight for
backing; weighted by ``heuristic_weight``. A Reeds-Shepp length is deliberately not the
non-holonomic term: with the pivot it is no lower bound (a pivot turns in place where Reeds-Shepp
needs a loop). The hot loop is numba; it returns to Python every ``chunk_expansions`` (to check
the time budget) and when a node is near enough to try an analytic expansion.

Pivot spots (issue 16): the forklift's strength is turning on the spot, but a pivot fits in a
tight place (a turning bay at the end of an aisle, a few cm larger than the 0.905 m sweep about
base_link) only within a few cm of one spot, and the lattice's 0.3 m steps rarely land there.
The options were a finer step everywhere (``step_m=0.15`` solves such a bay, but doubles the
depth of every search: 1.5-3x the expansions on most benchmark problems), a finer lattice near
obstacles (changes the closed set's resolution and the primitives per region: a second lattice to
keep consistent) or a multi-resolution search (a second search to run when the first fails: the
time of a failed search first). Chosen instead: an analytic *spot move*, a straight move of any length to the
spot. From a node whose widest pivot (90 deg) just collided and whose clearance does not prove a
full pivot free, the distance field is read (interpolated) along the heading, ahead and behind,
within ``pivot_spot_reach_m`` (two steps); a clearance peak inside that reach, higher than the node
by a cell and than the reach's end (a bay's centre, not the way into a wider space), above the
tines' reach (0.74 m) and narrower than a step (else the lattice lands in it by itself), located
to a fraction of a cell by a parabola, is the spot. The spot move's end only pivots, with the
ordinary pivot primitives and checks, and spot nodes have their own closed-set entries (flag bit
of the key) so a lattice node in the same cell and heading, whose position does not allow the
pivot, cannot shadow them. It costs one ray of about a dozen distance-field reads at nodes that
cannot turn, nothing elsewhere: on the benchmark problems expansions are unchanged except
institute corridor_north->lab_center (+3 %) and the test room's turning manoeuvre (-4 %, and a
cheaper path); ``pivot_spots=False`` turns it off. The spot is only searched along the heading:
the lateral placement comes from the lattice's arcs. With a conservative collision check (up to
about 5.7 cm of dilation plus the half-cell swept margin) a bay with 5 cm to spare refuses the
pivot on its exact centre line, and the spots that pass are a few cm beside it.

Checks: start, goal (and a docking approach's start) without margin; every swept motion with half
a cell of margin (so the area between samples is covered); the final goal pose is met exactly.

Thread use: ``plan`` may run in a worker thread (the kernels release the GIL); one planner object
should not run two plans at once.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numba import njit, types
from numba.typed import Dict

from robot.footprint import footprint_parts
from robot.geometry import Pose2D
from robot.nav.collision import FootprintChecker, pose_collides
from robot.nav.path import Path
from robot.nav.planners.analytic import (
    CostModel,
    pivot_straight_pivot,
    reeds_shepp_candidates,
    rows_to_segments,
    segments_free,
    segments_to_rows,
)
from robot.nav.planners.base import (
    GOAL_IN_COLLISION,
    NO_PATH,
    OK,
    START_IN_COLLISION,
    TIMEOUT,
    PlanningMap,
    PlanResult,
    check_request,
    default_clock,
    register,
)
from robot.nav.planners.heap import heap_pop, heap_push
from robot.nav.planners.heuristics import chassis_centre, obstacle_heuristic
from robot.nav.planners.primitives import PrimitiveSet, build_primitives
from robot.nav.planners.smoother import smooth_path
from robot.params import DEFAULT_PARAMS, RobotParams

ST_BUDGET, ST_ANALYTIC, ST_NO_PATH, ST_GROW = 0, 1, 2, 3


@dataclass(frozen=True)
class LatticeConfig:
    heading_bins: int = 72
    xy_bin_m: float = 0.1
    step_m: float = 0.3
    arc_bins: tuple[int, ...] = (1, 2, 4)  # 5, 10, 20 deg per step: radii 3.4, 1.7, 0.86 m
    pivot_bins: tuple[int, ...] = (1, 3, 9, 18)
    allow_reverse: bool = True
    heuristic_weight: float = 1.6
    align_beyond_m: float = 1.0  # heuristic: farther than this, add the turn to line up with the way
    proximity_weight: float = 0.3  # extra cost per second of driving near obstacles ...
    proximity_m: float = 0.5  # ... whose base_link clearance is below this
    rs_radius_m: float = 1.0  # Reeds-Shepp turning radius of analytic expansions (35 deg steering)
    analytic_radius_m: float = 6.0  # try analytic expansions from nodes this close to the goal ...
    rs_max_m: float = 6.0  # ... Reeds-Shepp words only from this close (pivot-straight-pivot always)
    analytic_interval_per_m: float = 8.0  # ... every 1 + 8 * distance expansions
    analytic_candidates: int = 4  # collision-check at most this many of the cheapest words per try
    approach_m: float = 0.8  # docking: straight final approach length
    approach_gear: int = 0  # docking: +1 drive in forks first, -1 reverse in, 0 whichever is free (+1 first)
    approach_speed_mps: float = 0.15
    smooth: bool = True
    chunk_expansions: int = 500  # the time budget is checked between chunks
    max_expansions: int = 2_000_000
    speed_mps: float = 0.5
    reverse_weight: float = 2.0  # reversing is blind (no sensors look backwards, thesis 6.2.1.4)
    gear_change_s: float = 4.0
    steering_weight: float = 1.0
    steering_flip_s: float = 0.3
    pivot_weight: float = 1.0
    pivot_spots: bool = True  # straight moves to the clearance peaks along the heading (see above)
    pivot_spot_reach_m: float = 0.6  # ... looked for this far ahead (and behind) of a node


@njit(cache=True, nogil=True)
def _search(prefix, dist, inv_res, cbins, csub, runs, offs, free_d, hit_d, outside, discs, disc_d,
            samples, order, n_samples, max_shift, dk, gear, phi, wheel_len,
            nbins, yaw0, xy_bin, nbx, nby, h2d, bear, inv_hres,
            gx, gy, gyaw, cp, sp,
            nx, ny, nm, nphi, ngear, ng, nparent, nprim, nn, nflag, nlen,
            hk, hi, hs, best, pending, last_try, exp_done, max_exp):
    """Resumable search loop; returns (status, node).

    ``nflag``: 0 a lattice node, 2 the end of a spot move (it only pivots), 1 a pivot from a spot.
    Keys of the closed set are ``cell_and_heading * 2 + (flag > 0)``, so spot nodes are kept apart
    from the lattice nodes of the same cell and heading, whose position inside the cell does not
    allow the pivot. Child index ``nprims`` / ``nprims + 1`` is the spot move forwards / in reverse
    (``nlen``: its signed length).
    """
    dth = 2.0 * math.pi / nbins
    v = cp[0]
    rev_w = cp[1]
    gear_pen = cp[2]
    rate = cp[3]
    steer_w = cp[4]
    flip_pen = cp[5]
    prox_w = cp[6]
    prox_d = cp[7]
    hw = cp[8]
    wb = cp[9]
    a_rad = cp[10]
    a_k = cp[11]
    piv_w = cp[12]
    align_d = cp[13]
    cc_x = cp[14]
    sp_on = sp[0] > 0.0
    sp_reach = sp[1]
    sp_ds = sp[2]
    sp_min = sp[3]
    sp_full = sp[4]
    sp_rev = sp[5] > 0.0
    sp_max = sp[6]
    nprims = samples.shape[0]
    max_piv = 0
    for p in range(nprims):
        if gear[p] == 0:
            max_piv = max(max_piv, abs(dk[p]))
    res = 1.0 / inv_res
    hh, hwid = dist.shape[0], dist.shape[1]
    h2h, h2w = h2d.shape[0], h2d.shape[1]
    stop = exp_done[0] + max_exp
    while True:
        if pending[0] >= 0:
            n = pending[0]
            pending[0] = -1
        else:
            if hs[0] == 0:
                return ST_NO_PATH, -1
            if exp_done[0] >= stop:
                return ST_BUDGET, -1
            if nn[0] + nprims + 2 >= nx.shape[0] or hs[0] + nprims + 2 >= hk.shape[0]:
                return ST_GROW, -1
            _, n = heap_pop(hk, hi, hs)
            key = ((((math.floor(ny[n] / xy_bin) * nbx) + math.floor(nx[n] / xy_bin)) * nbins + nm[n]) * 2
                   + min(nflag[n], 1))
            if best.get(key, 1e300) < 0.0:
                continue
            best[key] = -1.0  # closed
            d_goal = math.hypot(nx[n] - gx, ny[n] - gy)
            if d_goal < a_rad and exp_done[0] - last_try[0] >= 1 + int(a_k * d_goal):
                last_try[0] = exp_done[0]
                pending[0] = n
                return ST_ANALYTIC, n
        exp_done[0] += 1
        x0 = nx[n]
        y0 = ny[n]
        yaw = yaw0 + nm[n] * dth
        c = math.cos(yaw)
        s = math.sin(yaw)
        phi0 = nphi[n]
        gear0 = ngear[n]
        node_clr = 0.0
        ncol = math.floor(x0 * inv_res)
        nrow = math.floor(y0 * inv_res)
        if 0 <= nrow < hh and 0 <= ncol < hwid:
            node_clr = dist[nrow, ncol]
        spot_f = 0.0
        spot_r = 0.0
        piv_hit = False  # a widest pivot from this node collided
        for p in range(nprims + 2):
            if p == nprims and piv_hit and sp_on and nflag[n] == 0 and node_clr < sp_full:
                # pivot spots: the node cannot turn where it is; along the heading (ahead, and behind
                # when reversing is allowed) the clearance peak inside the reach (a bay's centre),
                # reached by one straight move of that length
                spot_f = _spot_along(dist, inv_res, x0, y0, c, s, sp_reach, sp_ds, sp_min, sp_max, node_clr,
                                     res)
                if sp_rev:
                    spot_r = -_spot_along(dist, inv_res, x0, y0, -c, -s, sp_reach, sp_ds, sp_min, sp_max,
                                          node_clr, res)
            if p < nprims:
                if nflag[n] == 2 and gear[p] != 0:
                    continue  # the end of a spot move only pivots (its moves would shift the lattice)
                last = n_samples[p] - 1
                ex = samples[p, last, 0]
                ey = samples[p, last, 1]
                dkp = dk[p]
                g = gear[p]
                wl = wheel_len[p]
                shift = max_shift[p]
            else:
                spl = spot_f if p == nprims else spot_r
                if spl == 0.0:
                    continue
                last = max(1, math.ceil(abs(spl) / res)) - 1  # samples one cell apart, end pose first
                ex = spl
                ey = 0.0
                dkp = 0
                g = 1 if spl > 0.0 else -1
                wl = abs(spl)
                shift = abs(spl)
            px = x0 + c * ex - s * ey
            py = y0 + s * ex + c * ey
            ix = math.floor(px / xy_bin)
            iy = math.floor(py / xy_bin)
            if ix < 0 or iy < 0 or ix >= nbx or iy >= nby:
                continue
            m2 = (nm[n] + dkp) % nbins
            # spot moves end on a spot (flag 2), pivots from there stay on it (flag 1), any other
            # move leaves it (flag 0)
            flag = 2 if p >= nprims else (1 if g == 0 and nflag[n] > 0 else 0)
            key2 = ((iy * nbx + ix) * nbins + m2) * 2 + min(flag, 1)
            old = best.get(key2, 1e300)
            if old < 0.0:
                continue  # closed
            if g == 0:
                ph = math.pi / 2 if phi0 >= 0.0 else -math.pi / 2
                move = piv_w * wl / v
            else:
                ph = phi[p] if p < nprims else 0.0
                move = wl / v
                if g < 0:
                    move *= rev_w
            cost = move + steer_w * abs(ph - phi0) / rate
            if g != 0 and ph * phi0 < 0.0:
                cost += flip_pen
            if g != 0 and gear0 != 0 and g != gear0:
                cost += gear_pen
            if prox_w > 0.0:
                col = math.floor(px * inv_res)
                row = math.floor(py * inv_res)
                if 0 <= row < hh and 0 <= col < hwid:
                    clr = dist[row, col]
                    if clr < prox_d:
                        cost += prox_w * (wl / v) * (1.0 - clr / prox_d)
            gn = ng[n] + cost
            if gn >= old:
                continue  # no better than what is already open there
            yaw2 = yaw0 + m2 * dth
            # chassis centre (heuristics.py); also its mirror ahead of base_link, taking the smaller,
            # so the heuristic does not favour facing away from the goal
            ox = math.cos(yaw2) * cc_x
            oy = math.sin(yaw2) * cc_x
            hr = math.floor((py + oy) * inv_hres)
            hc = math.floor((px + ox) * inv_hres)
            if hr < 0 or hc < 0 or hr >= h2h or hc >= h2w:
                continue
            d2 = h2d[hr, hc]
            if not math.isfinite(d2):
                continue
            hr2 = math.floor((py - oy) * inv_hres)
            hc2 = math.floor((px - ox) * inv_hres)
            if 0 <= hr2 < h2h and 0 <= hc2 < h2w and h2d[hr2, hc2] < d2:
                d2 = h2d[hr2, hc2]
                hr = hr2
                hc = hc2
            # only now the swept footprint check, end pose first then bisection order; skipped when
            # the node's clearance already puts every sample beyond the checker's free distance
            # (the distance field is 1-Lipschitz: a sample's cell is at most shift + sqrt(2) cells away)
            hit = False
            if node_clr > free_d + shift + 1.5 * res:
                last = -1
            for jj in range(last + 1):
                if p < nprims:
                    j = order[p, jj]
                    sx = samples[p, j, 0]
                    sy = samples[p, j, 1]
                    syaw = samples[p, j, 2]
                else:  # the spot move: end pose first, then from the node on
                    sx = ex if jj == 0 else ex * jj / (last + 1)
                    sy = 0.0
                    syaw = 0.0
                qx = x0 + c * sx - s * sy
                qy = y0 + s * sx + c * sy
                if pose_collides(prefix, dist, qx, qy, yaw + syaw,
                                 inv_res, cbins, csub, runs, offs, free_d, hit_d, outside, discs, disc_d):
                    hit = True
                    if g == 0 and abs(dkp) == max_piv:
                        piv_hit = True
                    break
            if hit:
                continue
            dy = abs((gyaw - yaw2 + math.pi) % (2.0 * math.pi) - math.pi)
            b = bear[hr, hc]
            if d2 > align_d and math.isfinite(b):
                # the rest of the way driven forwards (after lining up with it) or in reverse
                al = abs((b - yaw2 + math.pi) % (2.0 * math.pi) - math.pi)
                h_f = math.sqrt(d2 * d2 + (wb * max(dy, al)) ** 2)
                h_r = math.sqrt((rev_w * d2) ** 2 + (wb * max(dy, math.pi - al)) ** 2)
                hval = min(h_f, h_r) / v
            else:
                hval = math.sqrt(d2 * d2 + (wb * dy) ** 2) / v
            best[key2] = gn
            k = nn[0]
            nn[0] = k + 1
            nx[k] = px
            ny[k] = py
            nm[k] = m2
            nphi[k] = ph
            ngear[k] = g if g != 0 else gear0
            ng[k] = gn
            nparent[k] = n
            nprim[k] = p
            nflag[k] = flag
            nlen[k] = ex if p >= nprims else 0.0
            heap_push(hk, hi, hs, gn + hw * hval, k)
        _ = res


@njit(cache=True, nogil=True)
def _clearance_at(dist, inv_res, x, y):
    """The distance field bilinearly interpolated between cell centres (0 outside the grid)."""
    fx = x * inv_res - 0.5
    fy = y * inv_res - 0.5
    c0 = math.floor(fx)
    r0 = math.floor(fy)
    h, w = dist.shape[0], dist.shape[1]
    if c0 < 0 or r0 < 0 or c0 + 1 >= w or r0 + 1 >= h:
        return 0.0
    tx = fx - c0
    ty = fy - r0
    top = dist[r0, c0] * (1.0 - tx) + dist[r0, c0 + 1] * tx
    bot = dist[r0 + 1, c0] * (1.0 - tx) + dist[r0 + 1, c0 + 1] * tx
    return top * (1.0 - ty) + bot * ty


@njit(cache=True, nogil=True)
def _spot_along(dist, inv_res, x0, y0, c, s, reach, ds, min_clr, max_clr, node_clr, rise):
    """Distance along (c, s) to the clearance peak within ``reach``, or 0 when there is none.

    A peak: ``rise`` higher than the node and higher than the end of the reach (so it is a bay's
    centre, not the way into a wider space), with at least ``min_clr`` and below ``max_clr`` (above
    it the place is roomy enough for the lattice's own steps to land in); located to a fraction of a cell by a
    parabola through the best sample and its neighbours."""
    n = int(reach / ds)
    best = -1.0
    kb = 0
    prev = node_clr
    f_prev = 0.0
    f_next = 0.0
    last = 0.0
    for k in range(1, n + 1):
        f = _clearance_at(dist, inv_res, x0 + c * k * ds, y0 + s * k * ds)
        if f > best:
            best = f
            kb = k
            f_prev = prev
            f_next = -1.0
        elif k == kb + 1:
            f_next = f
        if f <= 0.0:
            break  # into a wall: nothing beyond is reachable straight on
        prev = f
        last = f
    if kb == 0 or kb == n or f_next < 0.0:
        return 0.0  # no interior peak
    if best < min_clr or best >= max_clr or best < node_clr + rise or best <= last + 1e-3:
        return 0.0
    den = f_prev - 2.0 * best + f_next
    off = 0.5 * (f_prev - f_next) / den if den < -1e-12 else 0.0
    return (kb + max(-0.5, min(0.5, off))) * ds


class _Prepared:
    """Per-map data reused across plans on the same map content."""

    def __init__(self, pmap: PlanningMap, params: RobotParams, cfg: LatticeConfig,
                 previous: _Prepared | None = None) -> None:
        self.pmap = pmap
        res = pmap.resolution
        # swept checks: primitives move footprint points at most one cell between samples, so half a
        # cell of margin covers the area between samples; poses themselves (start, goal) are
        # checked without margin.
        same_geometry = (previous is not None and previous.pmap.lethal.shape == pmap.lethal.shape
                         and previous.pmap.resolution == res and previous.pmap.origin == pmap.origin)
        if same_geometry:  # a costmap update: recompute the distance field only around the change
            self.strict = previous.strict.updated(pmap.lethal)
        else:
            self.strict = FootprintChecker(pmap.lethal, res, Pose2D(), params)
        self.checker = self.strict.with_margin(0.5 * res)
        self.prims: PrimitiveSet = build_primitives(params, res, cfg.heading_bins, cfg.step_m, cfg.arc_bins,
                                                    cfg.pivot_bins, cfg.allow_reverse)
        h, w = pmap.lethal.shape
        # pivot spots: looked for only from nodes where the distance field does not already prove a
        # full pivot free, and only with room at least the tines' reach (the smallest radius a
        # useful pivot sweeps: the chassis tail swings wider still)
        self.spot_full_m = self.checker.circumscribed_m + math.sqrt(2.0) * res + self.checker.margin_m
        self.spot_min_m = max(float(np.hypot(part[:, 0], part[:, 1]).max())
                              for part in footprint_parts(params)[1:])
        self.nbx = math.ceil(w * res / cfg.xy_bin_m) + 1
        self.nby = math.ceil(h * res / cfg.xy_bin_m) + 1
        self.heur_cache: dict[tuple, tuple[np.ndarray, np.ndarray, float]] = {}


_WARM = False


def _warm_up(params: RobotParams) -> None:
    """Compile the numba kernels once per process on a tiny map (a search that must expand)."""
    global _WARM
    if _WARM:
        return
    _WARM = True
    lethal = np.zeros((80, 80), dtype=bool)
    lethal[:, 40] = True
    lethal[70:, 40] = False
    pl = LatticePlanner(params, smooth=False, analytic_radius_m=0.5)
    pl.plan(Pose2D(1.0, 1.0, 0.0), Pose2D(3.0, 1.0, 0.0), PlanningMap(lethal, 0.05), time_budget_s=60.0)


@register("lattice")
class LatticePlanner:
    name = "lattice"

    def __init__(self, params: RobotParams = DEFAULT_PARAMS, **config: Any) -> None:
        known = {f.name for f in fields(LatticeConfig)}
        bad = set(config) - known
        if bad:
            raise ValueError(f"unknown lattice option(s) {sorted(bad)}; known: {sorted(known)}")
        for k in ("arc_bins", "pivot_bins"):
            if k in config:
                config[k] = tuple(config[k])
        self.params = params
        self.config = replace(LatticeConfig(), **config)
        cfg = self.config
        if cfg.heading_bins < 8 or cfg.xy_bin_m <= 0 or cfg.step_m <= 0 or cfg.heuristic_weight < 1.0:
            raise ValueError("lattice config: heading_bins >= 8, xy_bin_m > 0, step_m > 0, "
                             "heuristic_weight >= 1 required")
        if cfg.step_m < cfg.xy_bin_m * math.sqrt(2):
            raise ValueError("step_m must be at least the xy bin diagonal so every step leaves its cell")
        if cfg.approach_gear not in (1, -1, 0):
            raise ValueError("approach_gear must be +1, -1 or 0 (either)")
        self.cost = CostModel(cfg.speed_mps, cfg.reverse_weight, cfg.gear_change_s,
                              params.steering_rate_rad_s, cfg.steering_weight, cfg.steering_flip_s,
                              cfg.pivot_weight, params.wheelbase_m)
        self._prep: _Prepared | None = None
        self._prep_key: tuple | None = None

    # ------------------------------------------------------------------------------------------
    def prepare(self, world: Any) -> _Prepared:
        """Per-map preprocessing (footprint checker, distance field); cached by map content."""
        _warm_up(self.params)
        pmap = PlanningMap.from_any(world)
        key = pmap.fingerprint()
        if self._prep is None or key != self._prep_key:
            self._prep = _Prepared(pmap, self.params, self.config, previous=self._prep)
            self._prep_key = key
        return self._prep

    def plan(self, start: Pose2D, goal: Pose2D, world: Any, *, time_budget_s: float = 1.0,
             docking: bool = False, start_steering_rad: float = 0.0,
             clock: Callable[[], float] | None = None) -> PlanResult:
        check_request(start, goal, time_budget_s)
        clock = clock or default_clock()
        _warm_up(self.params)  # one-time JIT compile (cached on disk), not charged to the budget
        t0 = clock()
        prep = self.prepare(world)
        cfg = self.config
        o = prep.pmap.origin
        stats: dict[str, float] = {"expansions": 0.0, "analytic_tries": 0.0, "prepare_s": clock() - t0}

        def to_grid(p: Pose2D) -> tuple[float, float, float]:
            q = p.relative_to(o)
            return (q.x, q.y, q.yaw)

        def done(path: Path | None, reason: str) -> PlanResult:
            stats["time_s"] = clock() - t0
            if path is not None:
                path.plan_time_s = stats["time_s"]
            return PlanResult(path, reason, stats)

        ch = prep.strict
        s = to_grid(start)
        g_final = to_grid(goal)
        if ch.collides(*s):
            return done(None, START_IN_COLLISION)
        if ch.collides(*g_final):
            return done(None, GOAL_IN_COLLISION)
        approach_rows = None
        g = g_final
        if docking:
            gears = (cfg.approach_gear,) if cfg.approach_gear else (1, -1)
            for dirn in gears:
                g = (g_final[0] - dirn * cfg.approach_m * math.cos(g_final[2]),
                     g_final[1] - dirn * cfg.approach_m * math.sin(g_final[2]), g_final[2])
                rows_a = segments_to_rows(g, [(dirn, dirn * cfg.approach_m, 0.0)], prep.pmap.resolution,
                                          self.params)
                rows_a[-1, :3] = g_final
                if not (ch.collides(*g) or prep.checker.any_collision(rows_a[1:-1])):
                    approach_rows = rows_a
                    break
            if approach_rows is None:
                res = done(None, NO_PATH)
                res.detail = f"no collision-free straight final approach of {cfg.approach_m} m to the goal"
                return res

        rows = self._search(prep, s, g, float(start_steering_rad), t0, clock, time_budget_s, stats)
        if isinstance(rows, str):
            return done(None, rows)
        if cfg.smooth:
            rows = smooth_path(rows, prep.checker, self.cost, self.params, cfg.rs_radius_m,
                               prep.pmap.resolution, float(start_steering_rad))
        info: dict[str, float] = {}
        if approach_rows is not None:
            info["approach_start_index"] = float(len(rows) - 1)
            info["approach_speed_mps"] = cfg.approach_speed_mps
            rows = np.vstack([rows, approach_rows[1:]])
        rows[-1, :3] = g_final
        # back to the map frame
        c, sn = math.cos(o.yaw), math.sin(o.yaw)
        out = rows.copy()
        out[:, 0] = o.x + c * rows[:, 0] - sn * rows[:, 1]
        out[:, 1] = o.y + sn * rows[:, 0] + c * rows[:, 1]
        out[:, 2] = (rows[:, 2] + o.yaw + math.pi) % (2 * math.pi) - math.pi
        out[-1, 2] = goal.yaw
        out[0, :3] = start.as_tuple()
        segs = rows_to_segments(rows)
        cost, _, _ = self.cost.sequence_cost(segs, float(start_steering_rad), 0, self.params)
        info["cost_s"] = cost
        stats["cost_s"] = cost
        return done(Path(out, planner=self.name, info=info), OK)

    # ------------------------------------------------------------------------------------------
    def _search(self, prep: _Prepared, s: tuple[float, float, float], g: tuple[float, float, float],
                phi0: float, t0: float, clock: Callable[[], float], budget: float,
                stats: dict[str, float]) -> np.ndarray | str:
        cfg = self.config
        pr = prep.prims
        ch = prep.checker
        res = prep.pmap.resolution
        # quick: the goal straight from the start
        first = self._analytic(prep, s, g, phi0, 0)
        if first is not None:
            stats["analytic_tries"] += 1
            return first
        cc_x, _ = chassis_centre(self.params)
        gc = (g[0] + cc_x * math.cos(g[2]), g[1] + cc_x * math.sin(g[2]))
        h2d, bear, inv_hres = self._heuristic(prep, gc)
        hr = math.floor((s[1] + cc_x * math.sin(s[2])) * inv_hres)
        hc = math.floor((s[0] + cc_x * math.cos(s[2])) * inv_hres)
        if not (0 <= hr < h2d.shape[0] and 0 <= hc < h2d.shape[1]) or not math.isfinite(h2d[hr, hc]):
            return NO_PATH
        cap = 1 << 14
        nx, ny = np.empty(cap), np.empty(cap)
        nm = np.empty(cap, np.int64)
        nphi, ng = np.empty(cap), np.empty(cap)
        ngear, nparent, nprim = np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap, np.int64)
        nflag, nlen = np.zeros(cap, np.int64), np.zeros(cap)
        hk, hi = np.empty(cap), np.empty(cap, np.int64)
        hs = np.zeros(1, np.int64)
        nn = np.ones(1, np.int64)
        nx[0], ny[0], nm[0], nphi[0] = s[0], s[1], 0, phi0
        ngear[0], ng[0], nparent[0], nprim[0] = 0, 0.0, -1, -1
        nflag[0], nlen[0] = 0, 0.0
        best = Dict.empty(key_type=types.int64, value_type=types.float64)
        xb = cfg.xy_bin_m
        key0 = ((math.floor(s[1] / xb) * prep.nbx) + math.floor(s[0] / xb)) * cfg.heading_bins * 2
        best[key0] = 0.0
        heap_push(hk, hi, hs, 0.0, 0)
        pending = np.full(1, -1, np.int64)
        last_try = np.full(1, -(10**9), np.int64)
        exp_done = np.zeros(1, np.int64)
        cp = np.array([cfg.speed_mps, cfg.reverse_weight, cfg.gear_change_s, self.params.steering_rate_rad_s,
                       cfg.steering_weight, cfg.steering_flip_s, cfg.proximity_weight, cfg.proximity_m,
                       cfg.heuristic_weight, self.params.wheelbase_m, cfg.analytic_radius_m,
                       cfg.analytic_interval_per_m, cfg.pivot_weight, cfg.align_beyond_m, cc_x])
        sp = np.array([float(cfg.pivot_spots), cfg.pivot_spot_reach_m, 0.5 * res, prep.spot_min_m,
                       prep.spot_full_m, float(cfg.allow_reverse), prep.spot_full_m + 0.5 * cfg.step_m])
        ka = ch.kernel_args
        while True:
            st, node = _search(*ka, pr.samples, pr.order, pr.n_samples, pr.max_shift, pr.dk, pr.gear, pr.phi,
                               pr.wheel_length,
                               cfg.heading_bins, s[2], cfg.xy_bin_m, prep.nbx, prep.nby, h2d, bear, inv_hres,
                               g[0], g[1], g[2], cp, sp, nx, ny, nm, nphi, ngear, ng, nparent, nprim, nn,
                               nflag, nlen, hk, hi, hs, best, pending, last_try, exp_done,
                               cfg.chunk_expansions)
            stats["expansions"] = float(exp_done[0])
            stats["nodes"] = float(nn[0])
            self.last_nodes = (nx, ny, nn[0])  # for inspection and plotting
            self.last_flags = nflag[: nn[0]]
            if st == ST_NO_PATH:
                return NO_PATH
            if st == ST_GROW:
                arrs = (nx, ny, nm, nphi, ngear, ng, nparent, nprim, nflag, nlen)
                nx, ny, nm, nphi, ngear, ng, nparent, nprim, nflag, nlen = (
                    np.concatenate([a, np.empty_like(a)]) for a in arrs)
                if hs[0] + pr.samples.shape[0] + 2 >= len(hk):
                    hk, hi = np.concatenate([hk, np.empty_like(hk)]), np.concatenate([hi, np.empty_like(hi)])
                continue
            if clock() - t0 > budget or exp_done[0] >= cfg.max_expansions:
                return TIMEOUT
            if st == ST_ANALYTIC:
                stats["analytic_tries"] += 1
                yaw = s[2] + nm[node] * 2 * math.pi / cfg.heading_bins
                tail = self._analytic(prep, (nx[node], ny[node], yaw), g, nphi[node], int(ngear[node]))
                if tail is not None:
                    head = self._reconstruct(prep, node, s, nx, ny, nm, nparent, nprim, nlen)
                    return np.vstack([head, tail[1:]])
        _ = res

    def _reconstruct(self, prep: _Prepared, node: int, s, nx, ny, nm, nparent, nprim, nlen) -> np.ndarray:
        pr = prep.prims
        chain = []
        n = node
        while n > 0:
            chain.append(n)
            n = int(nparent[n])
        chain.reverse()
        dth = 2 * math.pi / self.config.heading_bins
        rows = [np.array([[s[0], s[1], s[2], 0.0]])]
        for k in chain:
            par = int(nparent[k])
            p = int(nprim[k])
            yaw = s[2] + nm[par] * dth
            c, sn = math.cos(yaw), math.sin(yaw)
            if p < len(pr.gear):
                smp = pr.samples[p, : pr.n_samples[p]]
                gear = float(pr.gear[p])
            else:  # a spot move: straight, samples one cell apart as the search checked them
                n = max(1, math.ceil(abs(nlen[k]) / prep.pmap.resolution))
                smp = np.column_stack([np.linspace(nlen[k] / n, nlen[k], n), np.zeros(n), np.zeros(n)])
                gear = math.copysign(1.0, nlen[k])
            px = nx[par] + c * smp[:, 0] - sn * smp[:, 1]
            py = ny[par] + sn * smp[:, 0] + c * smp[:, 1]
            rows.append(np.column_stack([px, py, yaw + smp[:, 2], np.full(len(smp), gear)]))
        out = np.vstack(rows)
        if len(out) > 1:
            out[0, 3] = out[1, 3]
        out[:, 2] = (out[:, 2] + math.pi) % (2 * math.pi) - math.pi
        return out

    def _heuristic(self, prep: _Prepared, g: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, float]:
        key = (round(g[0] / self.config.xy_bin_m), round(g[1] / self.config.xy_bin_m))
        val = prep.heur_cache.get(key)
        if val is None:
            cfg = self.config
            val = obstacle_heuristic(prep.checker, g[0], g[1], cfg.xy_bin_m, cfg.proximity_weight,
                                     cfg.proximity_m)
            if len(prep.heur_cache) > 8:
                prep.heur_cache.clear()
            prep.heur_cache[key] = val
        return val

    def _analytic(self, prep: _Prepared, p0: tuple[float, float, float], g: tuple[float, float, float],
                  phi0: float, gear0: int) -> np.ndarray | None:
        """Cheapest collision-free Reeds-Shepp or pivot-straight-pivot connection, as rows, or None."""
        cands = pivot_straight_pivot(p0, g)
        if math.hypot(g[0] - p0[0], g[1] - p0[1]) <= self.config.rs_max_m:
            cands += reeds_shepp_candidates(p0, g, self.config.rs_radius_m)
        if not self.config.allow_reverse:
            cands = [c for c in cands if all(sg[0] >= 0 for sg in c)]
        scored = sorted((self.cost.sequence_cost(c, phi0, gear0, self.params)[0], i)
                        for i, c in enumerate(cands))
        for _, i in scored[: self.config.analytic_candidates]:
            segs = cands[i]
            if not segs:
                return np.array([[*p0, 0.0], [*g, 0.0]])
            if not segments_free(p0, segs, prep.checker, skip_last=True):
                continue
            rows = segments_to_rows(p0, segs, prep.pmap.resolution, self.params)
            end_err = math.hypot(rows[-1, 0] - g[0], rows[-1, 1] - g[1])
            if end_err > 0.02:
                continue  # numerically bad word
            rows[-1, :3] = g
            if not prep.checker.any_collision(rows[:-1]):  # the goal itself passed the strict check
                return rows
        return None
