"""Adaptive Monte Carlo localization (Thrun et al., Probabilistic Robotics; ROS/Nav2 AMCL).

One ``Amcl`` object holds a particle set over (x, y, yaw) in the map frame. ``update`` is called
with the odometry pose at a scan's time and the scan; when base_link has moved more than
``update_min_d`` or turned more than ``update_min_a`` since the last filter update (or right after
an initial pose / global localization) it runs one filter step:

1. prediction: every particle moves by a noisy copy of the odometry delta (``amcl_motion``);
2. correction: a laser model (likelihood field by default, beam model optional) weighs each
   particle by its subsampled beams (``amcl_sensor``); weights are ``exp(power * sum log p)``;
3. estimate: weighted mean and covariance of the heaviest cluster (or of all particles);
4. augmented MCL: short- and long-term averages of the particles' mean beam fit (alpha_fast /
   alpha_slow); when the short-term one drops below the long-term one, that share of the new set
   is drawn uniformly over free space, so a kidnapped robot finds itself again;
5. KLD-sampling picks the new particle count between ``min_particles`` and ``max_particles``, and
   low-variance resampling draws the set (``amcl_sampling``).

Without a filter step a scan still yields an estimate (the last correction applied to the new
odometry pose), so the output runs at the laser rate. No threads, no clocks, no I/O: time comes in
with the messages and ``now``. Vectorised over particles and beams throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from robot.geometry import Pose2D, wrap_angle, wrap_angles
from robot.grid import OccupancyGrid
from robot.messages import LaserScan, Odometry
from robot.nav.amcl_motion import OdometryNoise, odometry_delta, sample_motion_model_odometry
from robot.nav.amcl_sampling import (
    best_cluster_estimate,
    bin_keys,
    kld_particle_count,
    low_variance_resample,
    sample_free_poses,
    weighted_mean_and_cov,
)
from robot.nav.amcl_sensor import BeamModel, LikelihoodFieldModel, select_beams
from robot.params import DEFAULT_PARAMS, RobotParams


@dataclass(frozen=True)
class AmclConfig:
    """Filter settings; names follow ROS/Nav2 AMCL where a counterpart exists."""

    min_particles: int = 500  # the thesis raised ROS' 100 to 500
    max_particles: int = 5000
    kld_err: float = 0.05  # epsilon of KLD-sampling (Nav2 pf_err)
    kld_z: float = 0.99  # upper standard-normal quantile (Nav2 pf_z)
    kld_bin_xy: float = 0.5  # histogram bin for KLD counting and clustering, as ROS' kd-tree
    kld_bin_yaw: float = math.radians(10.0)
    update_min_d: float = 0.10  # m; the thesis shortened ROS' 0.2 m "intervals of resolved motion"
    update_min_a: float = 0.10  # rad (ROS default pi/6); frequent updates keep heading error small
    resample_interval: int = 1
    motion_noise: OdometryNoise = field(default_factory=OdometryNoise)
    laser_model: str = "likelihood_field"  # or "beam"
    max_beams: int = 60
    z_hit: float = 0.95
    z_rand: float = 0.05
    sigma_hit: float = 0.08  # m
    likelihood_max_dist: float = 2.0  # m, cap of the distance field
    # Beam model only:
    z_short: float = 0.05
    z_max: float = 0.05
    lambda_short: float = 0.1
    # Weights are exp(likelihood_power * sum_beams log p): beams of one scan are not independent
    # (neighbouring beams see the same wall, the map has errors), so full power (1.0) would make the
    # filter overconfident and collapse the cloud; below 1 it tempers the product.
    likelihood_power: float = 0.5
    recovery_alpha_slow: float = 0.001  # 0 disables augmented MCL (ROS default); thesis enabled it
    recovery_alpha_fast: float = 0.1
    estimate_from: str = "best_cluster"  # or "weighted_mean"
    # Below this weight share of the best cluster the reported covariance is the whole cloud's.
    ambiguous_cluster_share: float = 0.9
    initial_covariance: tuple[float, float, float] = (0.25, 0.25, (math.pi / 12) ** 2)  # ROS defaults

    def __post_init__(self) -> None:
        if not (1 <= self.min_particles <= self.max_particles):
            raise ValueError(f"need 1 <= min_particles <= max_particles, got {self.min_particles}, "
                             f"{self.max_particles}")
        if not (0 < self.kld_err < 1 and self.kld_z > 0 and self.kld_bin_xy > 0 and self.kld_bin_yaw > 0):
            raise ValueError("kld_err must be in (0, 1); kld_z and the KLD bin sizes must be positive")
        if self.update_min_d < 0 or self.update_min_a < 0:
            raise ValueError("update_min_d and update_min_a must be >= 0")
        if self.resample_interval < 1:
            raise ValueError("resample_interval must be >= 1")
        if self.laser_model not in ("likelihood_field", "beam"):
            raise ValueError(f"laser_model must be 'likelihood_field' or 'beam', got {self.laser_model!r}")
        if self.estimate_from not in ("best_cluster", "weighted_mean"):
            raise ValueError("estimate_from must be 'best_cluster' or 'weighted_mean', "
                             f"got {self.estimate_from!r}")
        if self.max_beams < 1:
            raise ValueError("max_beams must be >= 1")
        if not (0 < self.likelihood_power <= 1.0):
            raise ValueError("likelihood_power must be in (0, 1]")
        if not (0 <= self.recovery_alpha_slow <= 1 and 0 <= self.recovery_alpha_fast <= 1):
            raise ValueError("recovery alphas must be in [0, 1]")
        if self.recovery_alpha_slow > 0 and not self.recovery_alpha_fast > self.recovery_alpha_slow:
            raise ValueError("recovery_alpha_fast must exceed recovery_alpha_slow")


@dataclass
class AmclEstimate:
    """The filter's output for one scan."""

    pose: Pose2D  # base_link in the map frame
    covariance: np.ndarray  # 3x3 over (x, y, yaw): the best cluster's, or the whole cloud's if ambiguous
    particles: np.ndarray  # (N, 3) current particle cloud (after resampling)
    weights: np.ndarray  # (N,) normalised weights of ``particles``
    score: float  # 0..1: mean fit of the beams at ``pose`` (1 = every beam on a mapped obstacle)
    map_to_odom: Pose2D  # correction: map_T_odom = map_T_base * inverse(odom_T_base)
    n_particles: int
    stamp: float
    filter_updated: bool  # False: no filter step this scan (not moved enough), pose carried by odometry
    random_fraction: float = 0.0  # share of the last resampled set drawn uniformly (augmented MCL)
    cluster_weight: float = 1.0  # weight share of the cluster the pose comes from


class Amcl:
    """Adaptive Monte Carlo localization over an occupancy grid; see the module docstring."""

    def __init__(self, grid: OccupancyGrid, params: RobotParams = DEFAULT_PARAMS,
                 config: AmclConfig | None = None, seed: int = 0) -> None:
        self.grid = grid
        self.params = params
        self.config = config or AmclConfig()
        self.rng = np.random.default_rng(seed)
        c = self.config
        if c.laser_model == "likelihood_field":
            self.model: LikelihoodFieldModel | BeamModel = LikelihoodFieldModel(
                grid, c.z_hit, c.z_rand, c.sigma_hit, c.likelihood_max_dist)
        else:
            self.model = BeamModel(grid, c.z_hit, c.z_short, c.z_max, c.z_rand, c.sigma_hit, c.lambda_short)
        free = np.argwhere(grid.data == 0)  # (row, col) of known free cells
        fx, fy = grid.cell_to_world(free[:, 1], free[:, 0])
        self._free_xy = np.column_stack([fx, fy])
        self.particles = np.zeros((0, 3))
        self.weights = np.zeros(0)
        self._odom_at_update: Pose2D | None = None
        self._force_update = False
        self._w_slow = 0.0
        self._w_fast = 0.0
        self._updates = 0
        self._last_stamp = -math.inf
        self.map_to_odom = Pose2D()
        self.last_estimate: AmclEstimate | None = None
        self._covariance = np.diag(c.initial_covariance)
        self._score = 0.0
        self._random_fraction = 0.0
        self._cluster_weight = 1.0
        self._pose = Pose2D()

    # --- initialisation ------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        return len(self.particles) > 0

    def set_initial_pose(self, pose: Pose2D, covariance: np.ndarray | None = None) -> None:
        """Spread ``max_particles`` particles as a Gaussian around ``pose`` (map frame).

        ``covariance`` is 3x3 over (x, y, yaw) (ROS' /initialpose); default ``initial_covariance``.
        """
        cov = np.diag(self.config.initial_covariance) if covariance is None else np.asarray(covariance, float)
        if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
            raise ValueError(f"initial covariance must be a finite 3x3 matrix, got shape {cov.shape}")
        cov = 0.5 * (cov + cov.T)
        if np.linalg.eigvalsh(cov).min() < -1e-12:
            raise ValueError("initial covariance must be positive semi-definite")
        if not all(math.isfinite(v) for v in pose.as_tuple()):
            raise ValueError("initial pose must be finite")
        n = self.config.max_particles
        p = self.rng.multivariate_normal(np.array(pose.as_tuple()), cov, size=n, method="eigh")
        p[:, 2] = wrap_angles(p[:, 2])
        self._reset(p, Pose2D(pose.x, pose.y, wrap_angle(pose.yaw)), cov)

    def global_localization(self) -> None:
        """Forget the pose: ``max_particles`` particles uniform over the map's free space."""
        p = sample_free_poses(self._free_xy, self.grid.resolution, self.config.max_particles, self.rng)
        mean, cov = weighted_mean_and_cov(p, np.ones(len(p)))
        self._reset(p, Pose2D(*mean), cov)

    def _reset(self, particles: np.ndarray, pose: Pose2D, cov: np.ndarray) -> None:
        self.particles = particles
        self.weights = np.full(len(particles), 1.0 / len(particles))
        self._force_update = True
        self._w_slow = self._w_fast = 0.0
        self._pose, self._covariance = pose, cov
        self._score, self._random_fraction, self._cluster_weight = 0.0, 0.0, 1.0
        if self._odom_at_update is not None:
            self.map_to_odom = pose.compose(self._odom_at_update.inverse())
        self._odom_at_update = None  # the next scan's odometry becomes the reference

    # --- the filter ----------------------------------------------------------------------
    def update(self, odom: Odometry, scan: LaserScan | None, now: float) -> AmclEstimate | None:
        """Feed the odometry at the scan's time and the scan; see the module docstring.

        Returns None when there is nothing to estimate (no scan, or neither an initial pose nor
        global localization yet), else the estimate for this scan.
        """
        if not isinstance(odom, Odometry):
            raise ValueError(f"odom must be robot.messages.Odometry, got {type(odom).__name__}")
        if scan is not None and not isinstance(scan, LaserScan):
            raise ValueError(f"scan must be robot.messages.LaserScan or None, got {type(scan).__name__}")
        if not math.isfinite(now):
            raise ValueError("now must be finite")
        if not all(math.isfinite(v) for v in odom.pose.as_tuple()):
            raise ValueError("odometry pose must be finite")
        if scan is None or not self.initialized:
            return None
        stamp = float(scan.stamp)
        if stamp < self._last_stamp:
            raise ValueError(f"scan stamp {stamp} is older than the previous one ({self._last_stamp})")
        self._last_stamp = stamp
        cur = odom.pose
        updated = False
        if self._odom_at_update is None:
            self._odom_at_update = cur
        d = odometry_delta(self._odom_at_update, cur)
        moved = d.trans >= self.config.update_min_d or abs(wrap_angle(cur.yaw - self._odom_at_update.yaw)) \
            >= self.config.update_min_a
        if moved or self._force_update:
            self._filter_step(self._odom_at_update, cur, scan)
            self._odom_at_update = cur
            self._force_update = False
            updated = True
            self.map_to_odom = self._pose.compose(cur.inverse())
        pose = self.map_to_odom.compose(cur)
        est = AmclEstimate(
            pose=pose,
            covariance=self._covariance.copy(),
            particles=self.particles,
            weights=self.weights,
            score=self._score,
            map_to_odom=self.map_to_odom,
            n_particles=len(self.particles),
            stamp=stamp,
            filter_updated=updated,
            random_fraction=self._random_fraction,
            cluster_weight=self._cluster_weight,
        )
        self.last_estimate = est
        return est

    def _filter_step(self, prev: Pose2D, cur: Pose2D, scan: LaserScan) -> None:
        c = self.config
        # 1. prediction
        self.particles = sample_motion_model_odometry(self.particles, prev, cur, c.motion_noise, self.rng)
        # 2. correction
        beams = select_beams(scan, c.max_beams, valid_only=(c.laser_model == "likelihood_field"))
        if len(beams.angles) == 0 or (c.laser_model == "likelihood_field" and not beams.valid.any()):
            # Nothing to weigh with (e.g. everything out of range): prediction only.
            self._pose, self._covariance = self._estimate(self.weights)
            return
        loglik = self.model.beam_log_likelihood(self.particles, beams)  # (N, B)
        total = loglik.sum(axis=1)
        logw = np.log(np.maximum(self.weights, 1e-300)) + c.likelihood_power * total
        w = np.exp(logw - logw.max())
        w /= w.sum()
        # Mean beam fit per particle (geometric mean of p / p_best), the augmented-MCL signal.
        fit = float(np.mean(np.exp(loglik.mean(axis=1))))
        # 3. estimate
        self._pose, self._covariance = self._estimate(w)
        self._score = float(self.model.hit_fraction(np.array([self._pose.as_tuple()]), beams)[0])
        # 4. augmented MCL averages
        if c.recovery_alpha_slow > 0:
            if self._w_slow == 0.0:
                self._w_slow = self._w_fast = fit
            else:
                self._w_slow += c.recovery_alpha_slow * (fit - self._w_slow)
                self._w_fast += c.recovery_alpha_fast * (fit - self._w_fast)
        self._updates += 1
        # 5. resampling
        if self._updates % c.resample_interval == 0:
            self._resample(w)
        else:
            self.weights = w

    def _estimate(self, w: np.ndarray) -> tuple[Pose2D, np.ndarray]:
        c = self.config
        if c.estimate_from == "best_cluster":
            mean, cov, share = best_cluster_estimate(self.particles, w, c.kld_bin_xy, c.kld_bin_yaw)
            if share < c.ambiguous_cluster_share:
                # Several hypotheses: the pose is the heaviest one's, but the covariance is the whole
                # cloud's, so nobody mistakes a tight but uncertain cluster for a localized robot.
                cov = weighted_mean_and_cov(self.particles, w)[1]
        else:
            (mean, cov), share = weighted_mean_and_cov(self.particles, w), 1.0
        self._cluster_weight = share
        return Pose2D(float(mean[0]), float(mean[1]), wrap_angle(float(mean[2]))), cov

    def _resample(self, w: np.ndarray) -> None:
        c = self.config
        p_random = 0.0
        if c.recovery_alpha_slow > 0 and self._w_slow > 0:
            p_random = max(0.0, 1.0 - self._w_fast / self._w_slow)
        m = c.max_particles
        # KLD count from i.i.d. draws of the next set (random poses included, as ROS does).
        draws = self.particles[np.minimum(np.searchsorted(np.cumsum(w), self.rng.random(m) * w.sum()),
                                          len(w) - 1)]
        is_random = self.rng.random(m) < p_random
        n_rand_max = int(is_random.sum())
        if n_rand_max:
            draws[is_random] = sample_free_poses(self._free_xy, self.grid.resolution, n_rand_max, self.rng)
        n = kld_particle_count(bin_keys(draws, c.kld_bin_xy, c.kld_bin_yaw), c.kld_err, c.kld_z,
                               c.min_particles, c.max_particles)
        n_rand = int(is_random[:n].sum())
        parts = []
        if n - n_rand > 0:
            parts.append(self.particles[low_variance_resample(w, n - n_rand, self.rng)])
        if n_rand:
            parts.append(draws[:n][is_random[:n]])
        self.particles = np.vstack(parts)
        self.weights = np.full(n, 1.0 / n)
        self._random_fraction = n_rand / n
