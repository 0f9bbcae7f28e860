"""Adaptive Monte Carlo localization (Thrun et al., Probabilistic Robotics; ROS/Nav2 AMCL).

One ``Amcl`` object holds a particle set over (x, y, yaw) in the map frame. ``update`` is called
with the odometry pose at a scan's time and the scan; when base_link has moved more than
``update_min_d`` or turned more than ``update_min_a`` since the last filter update (or right after
an initial pose / global localization) it runs one filter step:

1. prediction: every particle moves by a noisy copy of the odometry delta (``amcl_motion``);
2. correction: a laser model (likelihood field by default, beam model optional) weighs each
   particle by its subsampled beams (``amcl_sensor``); weights are ``exp(power * sum log p)``.
   Two guards keep one scan from doing too much: beams that the (concentrated) belief as a whole
   cannot explain are skipped (unmapped objects, as Nav2's beam skipping), and the power is
   lowered for that update if it would leave fewer than ``min_effective_fraction`` effective
   particles (likelihood tempering: no collapse onto the first look-alike). Before both, beams
   that read much shorter than the map predicts at the estimate (ray cast; something unmapped is
   in the way), or end on cells the costmap marks as unmapped obstacles, are left out: the beam
   model's short-reading term, applied at the estimate whatever share of the scan they are;
3. estimate: weighted mean and covariance of the heaviest cluster (or of all particles);
4. augmented MCL: short- and long-term averages of the mean beam fit (alpha_fast / alpha_slow);
   when the short-term one drops below the long-term one, that share of the new set is injected:
   drawn from the scan's likelihood over random free-space poses and poses around the belief
   (Mixture-MCL's sensor proposal; uniform with ``recovery_from_scan=False``), entering with a
   small prior weight, so a kidnapped robot finds itself again within seconds while an unmapped
   box does not make the filter jump to a look-alike place;
5. KLD-sampling picks the new particle count between ``min_particles`` and ``max_particles``, and
   low-variance resampling draws the set (``amcl_sampling``).

``global_localization`` spreads the particles over the free space; with ``global_from_scan`` the
next scan redraws them from its likelihood over a grid of candidate poses (0.25 m, 10 deg).

Jump check: a filter step that moves the estimate more than ``jump_max_m`` / ``jump_max_yaw_rad``
against the odometry, out of a pose that still explains the scan, is held back (``jump_pending``)
until the next scans confirm or reject it (see ``AmclConfig``).

Without a filter step a scan still yields an estimate (the last correction applied to the new
odometry pose), so the output runs at the laser rate; so does the score (the scan's fit to the map
at the estimate, averaged over the last few scans), which ``robot.nav.localization`` judges. No
threads, no clocks, no I/O: time comes in with the messages and ``now``. Vectorised over particles
and beams throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import binary_dilation, distance_transform_edt

from robot.geometry import Pose2D, wrap_angle, wrap_angles
from robot.grid import OccupancyGrid
from robot.messages import LaserScan, Odometry
from robot.nav.amcl_motion import OdometryNoise, odometry_delta, sample_motion_model_odometry
from robot.nav.amcl_sampling import (
    best_cluster_estimate,
    bin_keys,
    kld_particle_count,
    kld_required_count,
    low_variance_resample,
    sample_free_poses,
    weighted_mean_and_cov,
)
from robot.nav.amcl_sensor import BeamModel, Beams, LikelihoodFieldModel, RangeTracer, select_beams
from robot.nav.localization import LOST_BELOW_SCORE
from robot.params import DEFAULT_PARAMS, RobotParams


def _dilate_disk(mask: np.ndarray, k: int) -> np.ndarray:
    """``mask`` grown by a disk of ``k`` cells. Only the marks' bounding box grown by ``k`` can
    change, so only that window is dilated (the same result; the whole grid cost 1.5 ms a scan)."""
    out = np.zeros_like(mask, dtype=bool)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return out
    r0, r1 = max(rows[0] - k, 0), min(rows[-1] + k + 1, mask.shape[0])
    c0, c1 = max(cols[0] - k, 0), min(cols[-1] + k + 1, mask.shape[1])
    yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
    out[r0:r1, c0:c1] = binary_dilation(mask[r0:r1, c0:c1], structure=(xx * xx + yy * yy) <= k * k)
    return out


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
    # ... and lowered for one update when it would leave fewer effective particles than this share.
    min_effective_fraction: float = 0.02
    # Beam skipping (Nav2 do_beamskip): beams most particles cannot explain are left out.
    beam_skip: bool = True
    beam_skip_distance: float = 0.3  # m from the nearest mapped obstacle
    beam_skip_threshold: float = 0.3  # skip a beam explained for less than this weight share
    # Skip nothing if more than this share would be skipped (Nav2: 0.9). Half: a wrong belief that
    # still explains half the beams must not be shielded from the evidence against it.
    beam_skip_error_threshold: float = 0.5
    beam_skip_max_std_m: float = 0.15  # ... and only while the belief is concentrated
    # Unexpected obstacles (the beam model's short readings, Thrun et al. 6.3): while the belief is
    # concentrated, a beam that ends more than short_reading_margin_m before the map's wall along it
    # (ray cast at the predicted estimate) may have hit something the map does not have. It is left
    # out of the weights and of augmented MCL's fit, whatever share of the scan it is: a narrow view
    # (the depth camera) filled by a box must not push the pose onto a place where the box looks
    # like a wall. A beam reading *longer* than the map allows is never left out: no unmapped object
    # explains it, so it stays the evidence against a wrong pose.
    short_reading_skip: bool = True
    short_reading_margin_m: float = 0.3
    # ... unless more than this share of the beams reads *longer* than the map allows at the
    # estimate: then the belief is what is wrong, and every beam counts again.
    short_reading_max_long_share: float = 0.3
    # Only for sensors with a view narrower than this (the depth camera's 58 deg): a wide scan (the
    # laser's 270 deg) sees enough mapped walls around a box for the consensus beam skipping below,
    # and short readings everywhere are then what a kidnap into a smaller room looks like.
    short_reading_max_fov_rad: float = math.radians(180.0)
    # Beams ending this close to a cell the costmap marks as an unmapped obstacle (``unmapped``
    # argument of ``update``) are left out the same way, and out of the score.
    unmapped_mark_radius_m: float = 0.1
    # Jump check: a filter step that moves the pose by more than this against odometry's motion,
    # out of a pose that still explains the scan (no beam reads through a mapped wall), is not
    # trusted: the pose is held (odometry carries it) and the estimate says ``jump_pending``
    # (judged lost: the robot stops) until jump_confirm_scans scans in a row confirm the new pose
    # (the held one stopped explaining the scan) or reject it (the held one explains the scan; the
    # particles are put back around it). 0 disables.
    jump_max_m: float = 0.2
    jump_max_yaw_rad: float = math.radians(10.0)
    jump_confirm_scans: int = 5
    jump_timeout_s: float = 2.0  # undecided this long: the pose that explains more of the scan wins
    # A pose "explains" a scan when at most this share of its beams reads longer than the map allows.
    jump_max_long_share: float = 0.15
    # Global localization: draw the set from the first scan's likelihood over a candidate grid.
    global_from_scan: bool = True
    global_grid_step_m: float = 0.25
    global_yaw_step_rad: float = math.radians(10.0)
    global_min_clearance_m: float = 0.1  # base_link is this far from any wall (chassis front face)
    global_max_beams: int = 30  # beams for the candidate grid (cost: candidates x beams lookups)
    recovery_alpha_slow: float = 0.001  # 0 disables augmented MCL (ROS default); thesis enabled it
    recovery_alpha_fast: float = 0.1
    recovery_from_scan: bool = True  # injected poses drawn from the scan's likelihood (Mixture-MCL)
    recovery_candidates: int = 3000
    recovery_prior_weight: float = 1e-3  # weight of a scan-drawn pose relative to a resampled one
    estimate_from: str = "best_cluster"  # or "weighted_mean"
    # Below this weight share of the best cluster the reported covariance is the whole cloud's.
    ambiguous_cluster_share: float = 0.9
    # Weight of the newest scan in the reported score (an exponential average over scans): one
    # scan blocked by a passer-by does not read as lost; a scan that never matches does within a few.
    score_smoothing: float = 0.3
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
        if not (0 <= self.min_effective_fraction < 1.0):
            raise ValueError("min_effective_fraction must be in [0, 1)")
        if not (0 <= self.recovery_alpha_slow <= 1 and 0 <= self.recovery_alpha_fast <= 1):
            raise ValueError("recovery alphas must be in [0, 1]")
        if self.recovery_alpha_slow > 0 and not self.recovery_alpha_fast > self.recovery_alpha_slow:
            raise ValueError("recovery_alpha_fast must exceed recovery_alpha_slow")
        if not (0 < self.score_smoothing <= 1.0):
            raise ValueError("score_smoothing must be in (0, 1]")
        if not (self.short_reading_margin_m > 0 and self.unmapped_mark_radius_m >= 0
                and 0 <= self.short_reading_max_long_share <= 1):
            raise ValueError("short readings: need short_reading_margin_m > 0, unmapped_mark_radius_m >= 0, "
                             "short_reading_max_long_share in [0, 1]")
        if not (self.jump_max_m >= 0 and self.jump_max_yaw_rad >= 0 and self.jump_confirm_scans >= 1
                and self.jump_timeout_s > 0 and 0 <= self.jump_max_long_share < 1):
            raise ValueError("jump check: need jump_max_m, jump_max_yaw_rad >= 0, jump_confirm_scans >= 1, "
                             "jump_timeout_s > 0, jump_max_long_share in [0, 1)")


@dataclass
class AmclEstimate:
    """The filter's output for one scan."""

    pose: Pose2D  # base_link in the map frame
    covariance: np.ndarray  # 3x3 over (x, y, yaw): the best cluster's, or the whole cloud's if ambiguous
    particles: np.ndarray  # (N, 3) current particle cloud (after resampling)
    weights: np.ndarray  # (N,) normalised weights of ``particles``
    score: float  # 0..1: beams' fit at ``pose`` (1 = all on a mapped obstacle), see score_smoothing
    map_to_odom: Pose2D  # correction: map_T_odom = map_T_base * inverse(odom_T_base)
    n_particles: int
    stamp: float
    filter_updated: bool  # False: no filter step this scan (not moved enough), pose carried by odometry
    random_fraction: float = 0.0  # share of the last resampled set drawn uniformly (augmented MCL)
    cluster_weight: float = 1.0  # weight share of the cluster the pose comes from
    cluster_covariance: np.ndarray | None = None  # 3x3 of the heaviest cluster alone (never the cloud's)
    scored: bool = True  # False: no scan with returns since the pose was set (``score`` means nothing)
    # Non-empty while a jump of the filter's pose is being re-checked (see AmclConfig.jump_max_m):
    # ``pose`` is then the held one, carried by odometry; the text says how far the filter jumped.
    jump_pending: str = ""
    unexpected_beams: int = 0  # beams of the last filter step left out as unmapped obstacles


@dataclass
class _Jump:
    """A jump of the filter's pose under re-check: the pose held meanwhile and the votes so far."""

    held_map_to_odom: Pose2D
    distance_m: float
    yaw_rad: float
    since: float
    confirm: int = 0
    reject: int = 0


TEMPERING_LADDER = (0.7, 0.5, 0.35, 0.25, 0.17, 0.12, 0.08, 0.05, 0.03, 0.02, 0.01)


def tempered_weights(log_prior: np.ndarray, total: np.ndarray, power: float,
                     target: float) -> tuple[np.ndarray, float]:
    """Posterior weights ``prior * exp(p * total)`` (normalised) and the power ``p`` used.

    A single scan must not wipe out all but a handful of particles (the sample set would collapse
    onto whichever hypothesis happened to fit best first: fatal for global localization and kidnap
    recovery). ``p`` is ``power`` when the effective sample size ``1 / sum(w^2)`` stays at ``target``
    or more (the usual case while tracking: one evaluation); otherwise the largest of
    ``power * TEMPERING_LADDER`` that keeps it there (likelihood tempering), the smallest if none does.
    """
    full = log_prior + power * total
    w = np.exp(full - full.max())
    w /= w.sum()
    if 1.0 / float(w @ w) >= target:
        return w, power
    lams = power * np.array(TEMPERING_LADDER)
    logw = log_prior[None, :] + lams[:, None] * total[None, :]
    logw -= logw.max(axis=1, keepdims=True)
    w = np.exp(logw)
    w /= w.sum(axis=1, keepdims=True)
    neff = 1.0 / np.sum(w * w, axis=1)
    ok = np.flatnonzero(neff >= target)
    i = int(ok[0]) if len(ok) else len(lams) - 1
    return w[i], float(lams[i])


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
            self._tracer = RangeTracer(self.model.frame)
        else:
            self.model = BeamModel(grid, c.z_hit, c.z_short, c.z_max, c.z_rand, c.sigma_hit, c.lambda_short)
            self._tracer = self.model.tracer
        self._unmapped: np.ndarray | None = None  # costmap's unmapped-obstacle cells, dilated
        self._unmapped_src: np.ndarray | None = None
        self._jump: _Jump | None = None
        self._unexpected = 0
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
        self._scored = False
        self._scan_fit: float | None = None  # this scan's fit at the pose, if the filter step computed it
        self._random_fraction = 0.0
        self._cluster_weight = 1.0
        self._cluster_covariance = np.zeros((3, 3))
        self._pose = Pose2D()
        self._likelihood_power_used = self.config.likelihood_power
        self._global_pending = False
        self._candidates: np.ndarray | None = None
        self._kld_table = kld_required_count(np.arange(c.max_particles + 1), c.kld_err, c.kld_z)
        # log(p / p_best) of an end point exactly beam_skip_distance from the nearest obstacle.
        zr = c.z_rand / self.params.laser_range_m[1]
        self._skip_log_threshold = math.log(
            (c.z_hit * math.exp(-c.beam_skip_distance**2 / (2 * c.sigma_hit**2)) + zr) / (c.z_hit + zr))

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
        """Forget the pose: ``max_particles`` particles uniform over the map's free space.

        With ``global_from_scan`` (default) the next scan then redraws the set from the scan's
        likelihood over a grid of candidate poses (Mixture-MCL's sensor-based proposal, Thrun et
        al. 8.3.7): uniform particles are too sparse (5000 over 120 m^2 and all headings leave ~1
        per 0.5 m x 10 deg bin) to catch the true pose reliably from a single scan.
        """
        p = sample_free_poses(self._free_xy, self.grid.resolution, self.config.max_particles, self.rng)
        mean, cov = weighted_mean_and_cov(p, np.ones(len(p)))
        self._reset(p, Pose2D(*mean), cov)
        self._global_pending = self.config.global_from_scan

    def _candidate_poses(self) -> np.ndarray:
        """Grid of poses over the free space for the scan-based proposal (built once)."""
        if self._candidates is None:
            c = self.config
            stride = max(1, round(c.global_grid_step_m / self.grid.resolution))
            free = (self.grid.data == 0) & (distance_transform_edt(self.grid.data < 65) * self.grid.resolution
                                            > c.global_min_clearance_m)
            rows, cols = np.nonzero(free[::stride, ::stride])
            x, y = self.grid.cell_to_world(cols * stride, rows * stride)
            n_yaw = max(1, round(2 * math.pi / c.global_yaw_step_rad))
            yaws = -math.pi + (np.arange(n_yaw) + 0.5) * (2 * math.pi / n_yaw)
            self._candidates = np.column_stack([np.repeat(x, n_yaw), np.repeat(y, n_yaw),
                                                np.tile(yaws, len(x))])
        return self._candidates

    def _draw_from_scan(self, beams: Beams) -> None:
        """Replace the set by ``max_particles`` draws from the scan likelihood over the candidates."""
        c = self.config
        cand = self._candidate_poses()
        if len(beams.angles) > c.global_max_beams:
            keep = np.round(np.linspace(0, len(beams.angles) - 1, c.global_max_beams)).astype(np.int64)
            beams = Beams(beams.sensor_pose, beams.angles[keep], beams.ranges[keep], beams.valid[keep],
                          beams.range_max)
        total = np.empty(len(cand))
        chunk = max(1, 200_000 // max(1, len(beams.angles)))
        for i in range(0, len(cand), chunk):
            total[i:i + chunk] = self.model.beam_log_likelihood(cand[i:i + chunk], beams).sum(axis=1)
        n = c.max_particles
        w = self._tempered_weights(np.zeros(len(cand)), total, target=c.min_effective_fraction * n)
        pick = self.rng.choice(len(cand), size=n, p=w)
        step_xy = max(c.global_grid_step_m, self.grid.resolution)
        jitter = np.column_stack([(self.rng.random((n, 2)) - 0.5) * step_xy,
                                  (self.rng.random(n) - 0.5) * c.global_yaw_step_rad])
        p = cand[pick] + jitter
        p[:, 2] = wrap_angles(p[:, 2])
        self.particles = p
        self.weights = np.full(n, 1.0 / n)

    def _reset(self, particles: np.ndarray, pose: Pose2D, cov: np.ndarray) -> None:
        self.particles = particles
        self.weights = np.full(len(particles), 1.0 / len(particles))
        self._force_update = True
        self._global_pending = False
        self._w_slow = self._w_fast = 0.0
        self._pose, self._covariance, self._cluster_covariance = pose, cov, cov
        self._score, self._random_fraction, self._cluster_weight = 0.0, 0.0, 1.0
        self._scored = False
        self._jump = None
        if self._odom_at_update is not None:
            self.map_to_odom = pose.compose(self._odom_at_update.inverse())
        self._odom_at_update = None  # the next scan's odometry becomes the reference

    # --- the filter ----------------------------------------------------------------------
    def update(self, odom: Odometry, scan: LaserScan | None, now: float,
               unmapped: np.ndarray | None = None) -> AmclEstimate | None:
        """Feed the odometry at the scan's time and the scan; see the module docstring.

        ``unmapped``: optional bool (H, W) over the map's grid, the cells the costmap marks as
        obstacles the map does not have; beams ending on them do not count against a pose.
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
        self._set_unmapped(unmapped)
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
            tracking = self._tracking()
            before = self.map_to_odom
            self._filter_step(self._odom_at_update, cur, scan)
            self._odom_at_update = cur
            self._force_update = False
            updated = True
            self.map_to_odom = self._pose.compose(cur.inverse())
            if self._jump is None and tracking:
                self._check_jump(before, cur, scan, stamp)
        if self._jump is not None:
            self._recheck_jump(cur, scan, stamp)
        pose = self.map_to_odom.compose(cur)
        self._update_score(pose, scan)
        est = AmclEstimate(
            pose=pose,
            covariance=self._covariance.copy(),
            particles=self.particles.copy(),
            weights=self.weights.copy(),
            score=self._score,
            scored=self._scored,
            map_to_odom=self.map_to_odom,
            n_particles=len(self.particles),
            stamp=stamp,
            filter_updated=updated,
            random_fraction=self._random_fraction,
            cluster_weight=self._cluster_weight,
            cluster_covariance=self._cluster_covariance.copy(),
            jump_pending=self._jump_text(),
            unexpected_beams=self._unexpected,
        )
        self.last_estimate = est
        return est

    # --- unexpected obstacles and the jump check -------------------------------------------
    def _set_unmapped(self, unmapped: np.ndarray | None) -> None:
        """Keep the costmap's unmapped-obstacle cells, grown by ``unmapped_mark_radius_m``."""
        if unmapped is None:
            self._unmapped = self._unmapped_src = None
            return
        m = np.asarray(unmapped, dtype=bool)
        if m.shape != self.grid.data.shape:
            raise ValueError(f"unmapped mask has shape {m.shape}, the map {self.grid.data.shape}")
        if self._unmapped_src is not None and np.array_equal(m, self._unmapped_src):
            return
        self._unmapped_src = m.copy()
        k = math.ceil(self.config.unmapped_mark_radius_m / self.grid.resolution - 1e-9)
        self._unmapped = _dilate_disk(m, k) if (k > 0 and m.any()) else m.copy()

    def _on_unmapped(self, pose: Pose2D, beams: Beams) -> np.ndarray:
        """Per beam with a return: does it end on a (grown) unmapped-obstacle cell at ``pose``?"""
        assert self._unmapped is not None
        ep = pose.transform_points(beams.endpoints_base)
        col, row = self.grid.world_to_cell(ep[:, 0], ep[:, 1])
        h, w = self._unmapped.shape
        inb = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        on = np.zeros(len(ep), dtype=bool)
        on[inb] = self._unmapped[row[inb], col[inb]]
        return on

    def _fit_at(self, pose: Pose2D, beams: Beams) -> float:
        """The scan's fit at ``pose`` (the score's input), beams on unmapped-obstacle cells left out:
        the costmap has seen what they hit. Short readings not (yet) in the costmap still count
        against the fit: a partial match (uncertain) is what an operator should be shown, and a
        wrong pose mostly reads short too."""
        if self._unmapped is not None and beams.valid.any():
            on = self._on_unmapped(pose, beams)
            if on.any() and not on.all():
                valid = beams.valid.copy()
                valid[np.flatnonzero(valid)[on]] = False
                beams = Beams(beams.sensor_pose, beams.angles, beams.ranges, valid, beams.range_max)
        return float(self.model.hit_fraction(np.array([pose.as_tuple()]), beams)[0])

    def _tracking(self) -> bool:
        """Is the belief one concentrated, checked pose (not converging, not searching)?"""
        c = self.config
        cov = self._cluster_covariance
        return (self._scored and not self._global_pending and self._cluster_weight >= 0.5
                and math.sqrt(max(cov[0, 0] + cov[1, 1], 0.0)) <= c.beam_skip_max_std_m)

    def _classify(self, pose: Pose2D, beams: Beams) -> tuple[np.ndarray, np.ndarray]:
        """Per beam with a return at ``pose``: (unexpected, long). Unexpected: it ends well before
        the map's wall along it, or on an unmapped-obstacle cell; long: well beyond the wall."""
        c = self.config
        r = beams.ranges[beams.valid]
        exp = self._tracer.expected_ranges(np.array([pose.as_tuple()]), beams)[0][beams.valid]
        short = r < exp - c.short_reading_margin_m
        long_ = (r > exp + c.short_reading_margin_m) & (exp < beams.range_max - 1e-6)
        if self._unmapped is not None:
            on = self._on_unmapped(pose, beams)
            short |= on
            long_ &= ~on
        return short, long_

    def _long_share(self, pose: Pose2D, beams: Beams) -> float:
        if not beams.valid.any():
            return 0.0
        return float(self._classify(pose, beams)[1].mean())

    def _check_jump(self, before: Pose2D, cur: Pose2D, scan: LaserScan, stamp: float) -> None:
        """After a filter step: did the pose jump against odometry out of a pose that still fits?"""
        c = self.config
        held = before.compose(cur)
        d = held.distance_to(self._pose)
        dyaw = abs(wrap_angle(held.yaw - self._pose.yaw))
        if not (c.jump_max_m > 0 and (d > c.jump_max_m or dyaw > c.jump_max_yaw_rad)):
            return
        if self._score < LOST_BELOW_SCORE:
            return  # the held pose had stopped matching: a jump out of it is a recovery
        beams = select_beams(scan, c.max_beams, valid_only=True)
        if self._long_share(held, beams) > c.jump_max_long_share:
            return  # the scan reads through the held pose's walls: it is the pose that is wrong
        self._jump = _Jump(before, d, dyaw, stamp)
        self.map_to_odom = before

    def _recheck_jump(self, cur: Pose2D, scan: LaserScan, stamp: float) -> None:
        """Vote on the pending jump with this scan: held pose explains it (reject) or not (confirm)."""
        c = self.config
        j = self._jump
        assert j is not None
        held = j.held_map_to_odom.compose(cur)
        beams = select_beams(scan, c.max_beams, valid_only=True)
        long_held = self._long_share(held, beams)
        long_new = self._long_share(self._pose, beams)
        if long_held <= c.jump_max_long_share:
            j.reject, j.confirm = j.reject + 1, 0
        elif long_new < long_held:
            j.confirm, j.reject = j.confirm + 1, 0
        timed_out = stamp - j.since > c.jump_timeout_s
        if j.confirm >= c.jump_confirm_scans or (timed_out and long_new < long_held):
            self._jump = None  # confirmed: the filter's pose stands
            self.map_to_odom = self._pose.compose(cur.inverse())
        elif j.reject >= c.jump_confirm_scans or timed_out:
            self._jump = None  # rejected: back to the held pose, the particles around it
            self._reseed(held)
            self.map_to_odom = held.compose(cur.inverse())
        else:
            self.map_to_odom = j.held_map_to_odom

    def _reseed(self, pose: Pose2D) -> None:
        """Put the particle set back around ``pose`` (a rejected jump), tracking as before."""
        cov = np.diag([0.03**2, 0.03**2, math.radians(1.5) ** 2])
        n = max(self.config.min_particles, min(len(self.particles), self.config.max_particles))
        p = self.rng.multivariate_normal(np.array(pose.as_tuple()), cov, size=n, method="eigh")
        p[:, 2] = wrap_angles(p[:, 2])
        self.particles = p
        self.weights = np.full(n, 1.0 / n)
        self._pose, self._covariance, self._cluster_covariance = pose, cov, cov
        self._cluster_weight = 1.0
        self._w_fast = self._w_slow  # no injection on the strength of the rejected evidence

    def _jump_text(self) -> str:
        j = self._jump
        if j is None:
            return ""
        return (f"the estimate jumped {j.distance_m:.2f} m / {math.degrees(j.yaw_rad):.0f} deg without "
                f"matching motion: holding the pose, re-checking")

    def _update_score(self, pose: Pose2D, scan: LaserScan) -> None:
        """Blend this scan's fit at ``pose`` into the score (every scan, filter step or not).

        Standing still there are no filter steps, yet the scan may stop matching (or match again
        once a passer-by has gone): the score follows the scan, not the last filter step.
        """
        fit, self._scan_fit = self._scan_fit, None
        if fit is None:
            beams = select_beams(scan, self.config.max_beams,
                                 valid_only=(self.config.laser_model == "likelihood_field"))
            if not beams.valid.any():
                return  # nothing in range: no evidence either way
            fit = self._fit_at(pose, beams)
        a = self.config.score_smoothing
        self._score = fit if not self._scored else self._score + a * (fit - self._score)
        self._scored = True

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
        if self._global_pending:
            # Global localization: this scan's evidence goes into the proposal, not into weights.
            self._global_pending = False
            self._draw_from_scan(beams)
            self._pose, self._covariance = self._estimate(self.weights)
            self._scan_fit = self._fit_at(self._pose, beams)
            return
        loglik_all = self.model.beam_log_likelihood(self.particles, beams)  # (N, B)
        if abs(scan.angle_increment) * (len(scan.ranges) - 1) < c.short_reading_max_fov_rad:
            loglik_all = self._drop_unexpected(loglik_all, beams, prev, cur)
        else:
            self._unexpected = 0
        if loglik_all.shape[1] == 0:
            # Every return is explained by something the map does not have: prediction only.
            self._pose, self._covariance = self._estimate(self.weights)
            return
        loglik = self._skip_beams(loglik_all)
        total = loglik.sum(axis=1)
        w = self._tempered_weights(np.log(np.maximum(self.weights, 1e-300)), total)
        # The augmented-MCL signal: each particle's beam fit (mean p / p_best over all beams, skipped
        # ones included, or skipping would hide a kidnap: the share of beams the map explains),
        # averaged with the posterior weights. Thrun's plain average over particles would count the
        # injected random particles themselves: their poor fit keeps w_fast low and so keeps
        # injecting, long after the filter found the robot again.
        fit = float(w @ np.exp(loglik_all).mean(axis=1))
        # 3. estimate
        self._pose, self._covariance = self._estimate(w)
        self._scan_fit = self._fit_at(self._pose, beams)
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
            self._resample(w, beams)
        else:
            self.weights = w

    def _drop_unexpected(self, loglik: np.ndarray, beams: Beams, prev: Pose2D, cur: Pose2D) -> np.ndarray:
        """Leave out the beams that hit unexpected (unmapped) obstacles at the predicted estimate
        (see ``AmclConfig.short_reading_skip``); columns of ``loglik`` follow the model's beams."""
        c = self.config
        self._unexpected = 0
        if not (c.short_reading_skip and self._tracking()) or not beams.valid.any():
            return loglik
        predicted = self.map_to_odom.compose(cur)  # the last correction applied to the new odometry
        short, long_ = self._classify(predicted, beams)
        if not short.any() or long_.mean() > c.short_reading_max_long_share:
            return loglik
        self._unexpected = int(short.sum())
        if loglik.shape[1] == int(beams.valid.sum()):  # likelihood field: columns are the returns
            return loglik[:, ~short]
        keep = np.ones(loglik.shape[1], dtype=bool)
        keep[np.flatnonzero(beams.valid)[short]] = False
        return loglik[:, keep]

    def _skip_beams(self, loglik: np.ndarray) -> np.ndarray:
        """Drop beams the current belief as a whole cannot explain (Nav2's ``do_beamskip``).

        A beam whose end point lies more than ``beam_skip_distance`` from any mapped obstacle for
        most of the (weighted) particles most likely hit something not on the map: a person, a
        van, a parked pallet. Scored, it would punish the right pose as much as a wrong one and
        invite look-alike places to win. If many beams disagree (a kidnap, a wrong belief), or the
        belief is still spread out (after an initial pose), none is skipped: then the disagreement
        is the evidence.
        """
        c = self.config
        if not c.beam_skip or loglik.shape[1] == 0:
            return loglik
        if math.sqrt(max(self._covariance[0, 0] + self._covariance[1, 1], 0.0)) > c.beam_skip_max_std_m:
            return loglik  # a spread-out belief: disagreement is expected, and it is the evidence
        consistent = loglik >= self._skip_log_threshold
        share = self.weights @ consistent  # (B,) weighted share of particles the beam agrees with
        skip = share < c.beam_skip_threshold
        if skip.mean() > c.beam_skip_error_threshold or skip.all():
            return loglik
        return loglik[:, ~skip]

    def _tempered_weights(self, log_prior: np.ndarray, total: np.ndarray,
                          target: float | None = None) -> np.ndarray:
        """``tempered_weights`` with the configured power, by default keeping an effective sample size
        of ``min_effective_fraction`` of the set."""
        c = self.config
        target = max(c.min_effective_fraction * len(total) if target is None else target, 1.0)
        w, self._likelihood_power_used = tempered_weights(log_prior, total, c.likelihood_power, target)
        return w

    def _estimate(self, w: np.ndarray) -> tuple[Pose2D, np.ndarray]:
        c = self.config
        if c.estimate_from == "best_cluster":
            mean, cov, share = best_cluster_estimate(self.particles, w, c.kld_bin_xy, c.kld_bin_yaw)
            self._cluster_covariance = cov
            if share < c.ambiguous_cluster_share:
                # Several hypotheses: the pose is the heaviest one's, but the covariance is the whole
                # cloud's, so nobody mistakes a tight but uncertain cluster for a localized robot.
                cov = weighted_mean_and_cov(self.particles, w)[1]
        else:
            (mean, cov), share = weighted_mean_and_cov(self.particles, w), 1.0
            self._cluster_covariance = cov
        self._cluster_weight = share
        return Pose2D(float(mean[0]), float(mean[1]), wrap_angle(float(mean[2]))), cov

    def _recovery_poses(self, n: int, beams: Beams, w_post: np.ndarray | None = None) -> np.ndarray:
        """``n`` poses for augmented MCL's injection.

        Uniform over free space (Thrun's augmented MCL), or with ``recovery_from_scan`` drawn from
        this scan's likelihood over ``recovery_candidates`` uniform candidates plus half as many
        around the current belief (the sensor-based proposal of Mixture-MCL): far likelier to land
        near a kidnapped robot's true pose, at the cost of one extra likelihood evaluation while
        recovering.
        """
        c = self.config
        if not c.recovery_from_scan:
            return sample_free_poses(self._free_xy, self.grid.resolution, n, self.rng)
        cand = sample_free_poses(self._free_xy, self.grid.resolution, c.recovery_candidates, self.rng)
        if w_post is not None:
            # Half as many again around the current belief, spread wider than the motion noise: a
            # cloud that found the right place but sits 20 cm / a few degrees off (its diffusion is
            # only the odometry noise) is pulled in within a few updates instead of many.
            m = c.recovery_candidates // 2
            near = self.particles[self.rng.choice(len(w_post), size=m, p=w_post)]
            near = near + self.rng.standard_normal((m, 3)) * np.array([0.3, 0.3, 0.15])
            near[:, 2] = wrap_angles(near[:, 2])
            cand = np.vstack([cand, near])
        total = self.model.beam_log_likelihood(cand, beams).sum(axis=1)
        w = self._tempered_weights(np.zeros(len(cand)), total, target=min(n, len(cand)) * 0.5)
        return cand[self.rng.choice(len(cand), size=n, p=w)]

    def _resample(self, w: np.ndarray, beams: Beams) -> None:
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
            draws[is_random] = self._recovery_poses(n_rand_max, beams, w)
        n = kld_particle_count(bin_keys(draws, c.kld_bin_xy, c.kld_bin_yaw), c.kld_err, c.kld_z,
                               c.min_particles, c.max_particles, self._kld_table)
        n_rand = int(is_random[:n].sum())
        parts = []
        if n - n_rand > 0:
            parts.append(self.particles[low_variance_resample(w, n - n_rand, self.rng)])
        if n_rand:
            parts.append(draws[:n][is_random[:n]])
        self.particles = np.vstack(parts)
        weights = np.ones(n)
        if n_rand and n_rand < n and c.recovery_from_scan:
            # Scan-drawn poses fit *this* scan by construction; alone that would let any look-alike
            # place win whenever the fit dips (unmapped objects, people). Entering with a small prior
            # weight, they take over only if the current belief is clearly wrong (a kidnap: its
            # likelihood ratio per scan is e^40 and more) or stay better over several scans.
            weights[n - n_rand:] = c.recovery_prior_weight
        self.weights = weights / weights.sum()
        self._random_fraction = n_rand / n
