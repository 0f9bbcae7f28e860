"""AMCL sample-set bookkeeping: resampling, KLD particle counts, free-space poses, clusters.

- Low-variance (systematic) resampling (Thrun et al., table 4.4): one random offset, then ``n``
  evenly spaced pointers into the cumulative weights. O(n log n), and it keeps a sample set with
  equal weights unchanged, unlike multinomial draws.
- KLD-sampling (Fox 2003): the number of particles needed so that, with probability 1 - delta,
  the KL divergence between the sample-based and the true posterior stays below ``epsilon``,
  given ``k`` occupied histogram bins (pose bins of ``bin_xy`` x ``bin_xy`` x ``bin_yaw``). A
  concentrated cloud (tracking) needs few particles, a spread-out one (global localization,
  recovery after a kidnap) many.
- Clusters: occupied histogram bins joined by 26-neighbourhood (yaw wraps around), as ROS AMCL's
  kd-tree clusters; the pose estimate is the weighted mean of the heaviest cluster, so two
  hypotheses in two rooms do not average into a pose in the wall between them.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import label
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from robot.geometry import wrap_angles

_KEY_OFFSET = 1 << 20


def low_variance_resample(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``n`` particles drawn by systematic resampling from normalised ``weights``."""
    w = np.asarray(weights, dtype=float)
    if w.ndim != 1 or len(w) == 0:
        raise ValueError("weights must be a non-empty 1-D array")
    if n < 1:
        raise ValueError(f"resample count must be >= 1, got {n}")
    total = w.sum()
    if not (math.isfinite(total) and total > 0) or (w < 0).any():
        raise ValueError("weights must be non-negative with a positive finite sum")
    cum = np.cumsum(w / total)
    positions = (rng.random() + np.arange(n)) / n
    return np.minimum(np.searchsorted(cum, positions, side="right"), len(w) - 1)


def kld_required_count(k: np.ndarray | int, epsilon: float, z: float) -> np.ndarray:
    """Fox's bound on the particle count for ``k`` occupied bins (Wilson-Hilferty approximation).

    ``z`` is the upper standard-normal quantile used as in ROS AMCL's ``pf_z`` (default 0.99).
    """
    k = np.asarray(k, dtype=float)
    km1 = np.maximum(k - 1.0, 1e-9)
    b = 2.0 / (9.0 * km1)
    n = km1 / (2.0 * epsilon) * (1.0 - b + np.sqrt(b) * z) ** 3
    return np.where(k <= 1, 1.0, np.ceil(n))


def bin_keys(poses: np.ndarray, bin_xy: float, bin_yaw: float) -> np.ndarray:
    """One int64 key per pose naming its (x, y, yaw) histogram bin."""
    ix = np.floor(poses[:, 0] / bin_xy).astype(np.int64) + _KEY_OFFSET
    iy = np.floor(poses[:, 1] / bin_xy).astype(np.int64) + _KEY_OFFSET
    ith = np.floor((wrap_angles(poses[:, 2]) + math.pi) / bin_yaw).astype(np.int64)
    return (ix << 42) | (iy << 21) | ith


def kld_particle_count(keys_in_draw_order: np.ndarray, epsilon: float, z: float,
                       n_min: int, n_max: int, table: np.ndarray | None = None) -> int:
    """Smallest prefix of the draws that satisfies the KLD bound, clipped to [n_min, n_max].

    ``keys_in_draw_order`` are the bin keys of i.i.d. draws from the posterior (as KLD-sampling
    adds particles one at a time until the count covers the bins seen so far). ``table``: the
    precomputed ``kld_required_count(arange(len(keys) + 1), epsilon, z)`` (saves the formula).
    """
    keys = np.asarray(keys_in_draw_order)
    m = len(keys)
    if m == 0:
        return n_min
    first = np.zeros(m, dtype=bool)
    first[np.unique(keys, return_index=True)[1]] = True
    k = np.cumsum(first)
    n = np.arange(1, m + 1)
    required = table[k] if table is not None and len(table) > m else kld_required_count(k, epsilon, z)
    ok = (n >= required) & (n >= n_min)
    count = int(np.argmax(ok)) + 1 if ok.any() else m
    return int(min(max(count, n_min), n_max))


def sample_free_poses(free_xy: np.ndarray, cell_size: float, n: int,
                      rng: np.random.Generator) -> np.ndarray:
    """``n`` poses uniform over the given free cell centres (jittered within the cell), any yaw."""
    if len(free_xy) == 0:
        raise ValueError("the map has no free cells to place particles in")
    pick = rng.integers(0, len(free_xy), size=n)
    out = np.empty((n, 3))
    out[:, :2] = free_xy[pick] + (rng.random((n, 2)) - 0.5) * cell_size
    out[:, 2] = rng.uniform(-math.pi, math.pi, size=n)
    return out


def weighted_mean_and_cov(poses: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean pose (circular mean for yaw) and 3x3 covariance (yaw residuals wrapped)."""
    w = np.asarray(weights, dtype=float)
    w = w / w.sum()
    mx, my = float(w @ poses[:, 0]), float(w @ poses[:, 1])
    myaw = math.atan2(float(w @ np.sin(poses[:, 2])), float(w @ np.cos(poses[:, 2])))
    r = np.column_stack([poses[:, 0] - mx, poses[:, 1] - my, wrap_angles(poses[:, 2] - myaw)])
    cov = (r * w[:, None]).T @ r
    return np.array([mx, my, myaw]), 0.5 * (cov + cov.T)


def cluster_labels(poses: np.ndarray, bin_xy: float, bin_yaw: float,
                   max_cells: int = 4_000_000) -> np.ndarray:
    """Cluster index per pose: connected occupied (x, y, yaw) bins; -1 for all if too spread out."""
    ix = np.floor(poses[:, 0] / bin_xy).astype(np.int64)
    iy = np.floor(poses[:, 1] / bin_xy).astype(np.int64)
    nth = max(1, round(2 * math.pi / bin_yaw))
    ith = np.minimum(np.floor((wrap_angles(poses[:, 2]) + math.pi) / (2 * math.pi) * nth).astype(np.int64),
                     nth - 1)
    ix -= ix.min()
    iy -= iy.min()
    shape = (int(ix.max()) + 1, int(iy.max()) + 1, nth)
    if shape[0] * shape[1] * shape[2] > max_cells:
        return np.full(len(poses), -1, dtype=np.int64)
    occ = np.zeros(shape, dtype=bool)
    occ[ix, iy, ith] = True
    lab, nlab = label(occ, structure=np.ones((3, 3, 3), dtype=bool))
    if nlab > 1 and nth > 2:
        # Yaw wraps: merge labels that touch across the -pi / +pi seam (26-neighbourhood there too).
        a, b = lab[:, :, 0], lab[:, :, -1]
        pairs_a, pairs_b = [], []
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                sa = a[max(0, dx):shape[0] + min(0, dx), max(0, dy):shape[1] + min(0, dy)]
                sb = b[max(0, -dx):shape[0] + min(0, -dx), max(0, -dy):shape[1] + min(0, -dy)]
                m = (sa > 0) & (sb > 0)
                pairs_a.append(sa[m])
                pairs_b.append(sb[m])
        pa, pb = np.concatenate(pairs_a), np.concatenate(pairs_b)
        if len(pa):
            g = coo_matrix((np.ones(len(pa)), (pa, pb)), shape=(nlab + 1, nlab + 1))
            _, roots = connected_components(g, directed=False)
            lab = np.where(lab > 0, roots[lab] + 1, 0)
    return lab[ix, iy, ith].astype(np.int64) - 1


def best_cluster_estimate(poses: np.ndarray, weights: np.ndarray, bin_xy: float,
                          bin_yaw: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Mean and covariance of the heaviest cluster, and that cluster's share of the total weight."""
    w = np.asarray(weights, dtype=float)
    labels = cluster_labels(poses, bin_xy, bin_yaw)
    if labels[0] < 0:
        mean, cov = weighted_mean_and_cov(poses, w)
        return mean, cov, 1.0
    sums = np.bincount(labels, weights=w)
    best = int(np.argmax(sums))
    m = labels == best
    mean, cov = weighted_mean_and_cov(poses[m], w[m])
    return mean, cov, float(sums[best] / w.sum())
