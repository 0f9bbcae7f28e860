"""Unit tests of AMCL's parts: motion model, sampling, clusters, laser models, the filter's API.

Scans come from the simulator's own ray caster (robot.sim.sensors) on its built-in hall map, so
the laser models are checked against independent geometry, not against themselves.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot.geometry import Pose2D, wrap_angle
from robot.grid import OCCUPIED, OccupancyGrid
from robot.messages import Odometry
from robot.nav.amcl import Amcl, AmclConfig, tempered_weights
from robot.nav.amcl_motion import OdometryNoise, odometry_delta, sample_motion_model_odometry
from robot.nav.amcl_sampling import (
    best_cluster_estimate,
    bin_keys,
    cluster_labels,
    kld_particle_count,
    kld_required_count,
    low_variance_resample,
)
from robot.nav.amcl_sensor import BeamModel, LikelihoodFieldModel, select_beams
from robot.sim.sensors import SimLaser
from robot.sim.world import World, make_hall_grid

ZERO = OdometryNoise(0.0, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def hall() -> OccupancyGrid:
    return make_hall_grid()


@pytest.fixture(scope="module")
def laser(hall) -> SimLaser:
    return SimLaser(World(hall), rng=np.random.default_rng(3))


# --- motion model ------------------------------------------------------------------------
@pytest.mark.parametrize("cur", [Pose2D(0.5, 0.0, 0.0), Pose2D(-0.4, 0.0, 0.0), Pose2D(0.0, 0.0, 1.2),
                                 Pose2D(0.3, 0.2, 0.9), Pose2D(-0.3, 0.1, -0.4)],
                         ids=["forward", "reverse", "pivot", "arc", "reverse-arc"])
def test_noise_free_motion_is_the_odometry_delta(cur):
    prev = Pose2D(1.0, 2.0, 0.5)
    cur = prev.compose(cur)
    start = np.array([[0.0, 0.0, 0.0], [3.0, -1.0, 2.0], [-2.0, 4.0, -3.0]])
    out = sample_motion_model_odometry(start, prev, cur, ZERO, np.random.default_rng(0))
    rel = cur.relative_to(prev)
    for s, o in zip(start, out, strict=True):
        want = Pose2D(*s).compose(rel)
        assert o[0] == pytest.approx(want.x, abs=1e-9)
        assert o[1] == pytest.approx(want.y, abs=1e-9)
        assert wrap_angle(o[2] - want.yaw) == pytest.approx(0.0, abs=1e-9)


def test_pivot_about_base_link_has_no_chord_heading():
    d = odometry_delta(Pose2D(1.0, 1.0, 0.3), Pose2D(1.002, 1.001, 1.3))
    assert d.rot1 == 0.0 and d.rot2 == pytest.approx(1.0)


def test_translation_noise_follows_alpha3():
    noise = OdometryNoise(0.0, 0.0, 0.01, 0.0)
    out = sample_motion_model_odometry(np.zeros((20000, 3)), Pose2D(), Pose2D(1.0, 0.0, 0.0), noise,
                                       np.random.default_rng(1))
    assert out[:, 0].mean() == pytest.approx(1.0, abs=0.005)
    assert out[:, 0].std() == pytest.approx(0.1, rel=0.05)  # sqrt(alpha3) * 1 m
    assert np.abs(out[:, 1]).max() < 1e-12


def test_reversing_is_not_treated_as_a_half_turn():
    noise = OdometryNoise(0.05, 0.001, 0.005, 0.001)
    rng = np.random.default_rng(2)
    fwd = sample_motion_model_odometry(np.zeros((20000, 3)), Pose2D(), Pose2D(0.5, 0, 0), noise, rng)
    rev = sample_motion_model_odometry(np.zeros((20000, 3)), Pose2D(), Pose2D(-0.5, 0, 0), noise, rng)
    assert rev[:, 0].mean() == pytest.approx(-0.5, abs=0.005)
    assert rev[:, 2].std() == pytest.approx(fwd[:, 2].std(), rel=0.1)
    assert rev[:, 2].std() < 0.05  # a "pi" rotation's noise would be ~0.7 rad


def test_motion_model_rejects_bad_input():
    with pytest.raises(ValueError, match="alpha2"):
        OdometryNoise(0.1, -0.1, 0.1, 0.1)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        sample_motion_model_odometry(np.zeros((4, 2)), Pose2D(), Pose2D(), ZERO, np.random.default_rng())


# --- sampling ----------------------------------------------------------------------------
def test_low_variance_resampling_keeps_an_equal_weight_set():
    idx = low_variance_resample(np.full(100, 0.01), 100, np.random.default_rng(0))
    assert np.array_equal(np.sort(idx), np.arange(100))


def test_low_variance_resampling_counts_are_within_one_of_the_expectation():
    rng = np.random.default_rng(4)
    w = rng.random(50) ** 3
    n = 1000
    counts = np.bincount(low_variance_resample(w, n, rng), minlength=50)
    expected = n * w / w.sum()
    assert counts.sum() == n
    assert np.all(np.abs(counts - expected) < 1.0 + 1e-9)


def test_resampling_rejects_bad_weights():
    with pytest.raises(ValueError, match="positive finite sum"):
        low_variance_resample(np.zeros(5), 5, np.random.default_rng())
    with pytest.raises(ValueError, match="non-empty"):
        low_variance_resample(np.zeros(0), 5, np.random.default_rng())


def test_kld_count_grows_with_spread():
    k = np.array([1, 2, 5, 20, 100, 1000])
    req = kld_required_count(k, 0.05, 0.99)
    assert np.all(np.diff(req) > 0)
    rng = np.random.default_rng(5)
    tight = np.column_stack([rng.normal(1.0, 0.05, 5000), rng.normal(1.0, 0.05, 5000),
                             rng.normal(0, 0.02, 5000)])
    wide = np.column_stack([rng.uniform(0, 15, 5000), rng.uniform(0, 10, 5000), rng.uniform(-3, 3, 5000)])
    n_tight = kld_particle_count(bin_keys(tight, 0.5, math.radians(10)), 0.05, 0.99, 500, 5000)
    n_wide = kld_particle_count(bin_keys(wide, 0.5, math.radians(10)), 0.05, 0.99, 500, 5000)
    assert n_tight == 500
    assert n_wide > 2000
    assert n_wide <= 5000


def test_best_cluster_is_the_heavier_hypothesis_not_the_average():
    rng = np.random.default_rng(6)
    a = np.column_stack([rng.normal(2.0, 0.05, 300), rng.normal(1.0, 0.05, 300), rng.normal(0.3, 0.02, 300)])
    b = np.column_stack([rng.normal(8.0, 0.05, 300), rng.normal(5.0, 0.05, 300), rng.normal(-1.0, 0.02, 300)])
    poses = np.vstack([a, b])
    w = np.concatenate([np.full(300, 0.3), np.full(300, 0.7)])
    mean, cov, share = best_cluster_estimate(poses, w, 0.5, math.radians(10))
    assert mean[0] == pytest.approx(8.0, abs=0.02) and mean[1] == pytest.approx(5.0, abs=0.02)
    assert share == pytest.approx(0.7)
    assert np.sqrt(cov[0, 0]) == pytest.approx(0.05, rel=0.2)


def test_clusters_join_across_the_yaw_seam():
    rng = np.random.default_rng(7)
    yaw = wrap_angle_arr(np.pi + rng.normal(0.0, 0.05, 400))
    poses = np.column_stack([rng.normal(0.2, 0.02, 400), rng.normal(0.2, 0.02, 400), yaw])
    assert len(np.unique(cluster_labels(poses, 0.5, math.radians(10)))) == 1
    mean, _, share = best_cluster_estimate(poses, np.ones(400), 0.5, math.radians(10))
    assert share == 1.0
    assert abs(wrap_angle(mean[2] - math.pi)) < 0.02


def wrap_angle_arr(a: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(a), np.cos(a))


# --- laser models ------------------------------------------------------------------------
def _offsets(pose: Pose2D) -> np.ndarray:
    d = [(0, 0, 0), (0.1, 0, 0), (-0.1, 0, 0), (0, 0.1, 0), (0, -0.1, 0), (0, 0, 0.05), (0, 0, -0.05),
         (0.04, 0.04, 0.02)]
    return np.array([[pose.x + a, pose.y + b, pose.yaw + c] for a, b, c in d])


@pytest.mark.parametrize("pose", [Pose2D(0.0, 0.0, 0.0), Pose2D(6.0, 3.0, 2.0), Pose2D(12.0, -2.0, -2.4)])
def test_likelihood_field_prefers_the_true_pose(hall, laser, pose):
    model = LikelihoodFieldModel(hall)
    beams = select_beams(laser.scan(pose, 0.0), 60, valid_only=True)
    total = model.beam_log_likelihood(_offsets(pose), beams).sum(axis=1)
    assert np.argmax(total) == 0
    assert model.hit_fraction(_offsets(pose)[:1], beams)[0] > 0.8


def test_likelihood_field_is_unbiased_to_within_a_centimetre(hall, laser):
    """A half-cell bias (walls drawn at cell centres) would put the optimum 2.5 cm off."""
    model = LikelihoodFieldModel(hall)
    pose = Pose2D(3.0, 1.0, 0.3)
    beams = select_beams(laser.scan(pose, 0.0), 541, valid_only=True)
    g = np.linspace(-0.04, 0.04, 17)
    xx, yy = np.meshgrid(g, g)
    cand = np.column_stack([pose.x + xx.ravel(), pose.y + yy.ravel(), np.full(xx.size, pose.yaw)])
    best = cand[np.argmax(model.beam_log_likelihood(cand, beams).sum(axis=1))]
    assert math.hypot(best[0] - pose.x, best[1] - pose.y) <= 0.0101


def test_beam_model_expected_ranges_match_the_simulator(hall, laser):
    model = BeamModel(hall)
    pose = Pose2D(5.0, 2.0, 0.7)
    scan = laser.scan(pose, 0.0)
    beams = select_beams(scan, 90, valid_only=False)
    exp = model.expected_ranges(np.array([pose.as_tuple()]), beams)[0]
    truth = laser.true_ranges(pose)
    idx = np.searchsorted(laser.beam_angles, beams.angles - 1e-9)
    t = np.where(np.isfinite(truth[idx]), truth[idx], scan.range_max)
    assert np.median(np.abs(exp - t)) < 0.03
    assert np.mean(np.abs(exp - t) < 0.1) > 0.9
    total = model.beam_log_likelihood(_offsets(pose), beams).sum(axis=1)
    assert np.argmax(total) == 0


def test_models_refuse_a_map_without_walls():
    with pytest.raises(ValueError, match="no occupied cells"):
        LikelihoodFieldModel(OccupancyGrid.empty(2.0, 2.0, 0.05))


def test_beam_selection_uses_returns_only_for_the_likelihood_field(laser):
    scan = laser.scan(Pose2D(12.0, 2.0, 0.0), 0.0)
    scan.ranges[: len(scan.ranges) // 2] = scan.range_max  # half the beams see nothing
    n_valid = int(scan.valid_mask().sum())
    assert n_valid > 60
    b = select_beams(scan, 60, valid_only=True)
    assert len(b.angles) == 60 and b.valid.all()
    b_all = select_beams(scan, 60, valid_only=False)
    assert len(b_all.angles) == 60 and not b_all.valid.all()
    with pytest.raises(ValueError, match="max_beams"):
        select_beams(scan, 0, valid_only=True)


# --- the filter --------------------------------------------------------------------------
def test_config_is_validated():
    with pytest.raises(ValueError, match="min_particles"):
        AmclConfig(min_particles=600, max_particles=500)
    with pytest.raises(ValueError, match="laser_model"):
        AmclConfig(laser_model="sonar")
    with pytest.raises(ValueError, match="recovery_alpha_fast"):
        AmclConfig(recovery_alpha_slow=0.1, recovery_alpha_fast=0.05)


def _filter(hall, **cfg) -> Amcl:
    base = {"min_particles": 300, "max_particles": 1000}
    base.update(cfg)
    return Amcl(hall, config=AmclConfig(**base), seed=2)


def test_no_estimate_before_initialisation_or_without_scan(hall, laser):
    amcl = _filter(hall)
    odom = Odometry(0.0, Pose2D())
    assert amcl.update(odom, laser.scan(Pose2D(), 0.0), 0.0) is None
    amcl.set_initial_pose(Pose2D(), np.diag([0.01, 0.01, 0.01]))
    assert amcl.update(odom, None, 0.0) is None


def test_estimate_fields_and_map_to_odom(hall, laser):
    amcl = _filter(hall)
    truth = Pose2D(2.0, 1.0, 0.4)
    amcl.set_initial_pose(Pose2D(2.05, 0.97, 0.42), np.diag([0.01, 0.01, 0.005]))
    odom_pose = Pose2D(-3.0, 5.0, -1.0)  # odom frame is anywhere
    est = amcl.update(Odometry(0.0, odom_pose), laser.scan(truth, 0.0), 0.0)
    assert est is not None and est.filter_updated
    assert est.particles.shape == (est.n_particles, 3)
    assert 300 <= est.n_particles <= 1000
    assert est.covariance.shape == (3, 3) and np.all(np.linalg.eigvalsh(est.covariance) >= -1e-12)
    assert 0.0 <= est.score <= 1.0 and est.score > 0.7
    assert truth.distance_to(est.pose) < 0.05
    back = est.map_to_odom.compose(odom_pose)
    assert back.distance_to(est.pose) < 1e-9 and abs(wrap_angle(back.yaw - est.pose.yaw)) < 1e-9
    # Not moved enough: no filter step, the pose follows odometry through the same correction.
    nudge = odom_pose.compose(Pose2D(0.03, 0.0, 0.0))
    est2 = amcl.update(Odometry(0.1, nudge), laser.scan(truth.compose(Pose2D(0.03, 0, 0)), 0.1), 0.1)
    assert not est2.filter_updated
    assert est2.map_to_odom == est.map_to_odom
    assert est2.pose.distance_to(est.pose.compose(Pose2D(0.03, 0.0, 0.0))) < 1e-9
    # Moved enough: a filter step.
    far = odom_pose.compose(Pose2D(0.15, 0.0, 0.0))
    est3 = amcl.update(Odometry(0.2, far), laser.scan(truth.compose(Pose2D(0.15, 0, 0)), 0.2), 0.2)
    assert est3.filter_updated


def test_update_rejects_bad_input(hall, laser):
    amcl = _filter(hall)
    amcl.set_initial_pose(Pose2D(), np.diag([0.01, 0.01, 0.01]))
    amcl.update(Odometry(1.0, Pose2D()), laser.scan(Pose2D(), 1.0), 1.0)
    with pytest.raises(ValueError, match="older"):
        amcl.update(Odometry(0.5, Pose2D()), laser.scan(Pose2D(), 0.5), 1.0)
    with pytest.raises(ValueError, match="Odometry"):
        amcl.update(Pose2D(), None, 1.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="3x3"):
        amcl.set_initial_pose(Pose2D(), np.eye(2))
    with pytest.raises(ValueError, match="semi-definite"):
        amcl.set_initial_pose(Pose2D(), -np.eye(3))


def test_global_localization_spreads_over_free_space_only(hall):
    amcl = _filter(hall)
    amcl.global_localization()
    p = amcl.particles
    assert len(p) == 1000
    col, row = hall.world_to_cell(p[:, 0], p[:, 1])
    assert hall.in_bounds(col, row).all()
    assert (hall.data[row, col] == 0).all()
    assert p[:, 0].std() > 3.0 and p[:, 2].std() > 1.5


def test_rotated_map_origin_localizes_the_same(laser):
    """The same room in a map whose origin carries a yaw: the estimate is the same map-frame pose."""
    yaw = 0.5
    base = make_hall_grid()
    w, h = 26.0, 24.0  # covers the 20 m x 14 m hall at any yaw, centred on the hall's centre (6, 2)
    ox = 6.0 - (math.cos(yaw) * w / 2 - math.sin(yaw) * h / 2)
    oy = 2.0 - (math.sin(yaw) * w / 2 + math.cos(yaw) * h / 2)
    rot = OccupancyGrid.empty(w, h, 0.05, origin=Pose2D(ox, oy, yaw))
    # Copy the hall's walls into the rotated grid cell by cell (cell centres of the rotated grid).
    rr, cc = np.mgrid[0:rot.height, 0:rot.width]
    wx, wy = rot.cell_to_world(cc, rr)
    c, r = base.world_to_cell(wx, wy)
    ok = base.in_bounds(c, r)
    rot.data[ok] = base.data[r[ok], c[ok]]
    rot.data[~ok] = -1
    assert (rot.data == OCCUPIED).any()
    amcl = Amcl(rot, config=AmclConfig(min_particles=300, max_particles=800), seed=3)
    truth = Pose2D(6.0, 3.0, 2.0)
    amcl.set_initial_pose(Pose2D(6.1, 2.93, 2.03), np.diag([0.02, 0.02, 0.005]))
    est = None
    for i in range(4):
        est = amcl.update(Odometry(float(i), Pose2D(0.2 * (i % 2), 0.0, 0.0)),
                          laser.scan(truth.compose(Pose2D(0.2 * (i % 2), 0.0, 0.0)), float(i)), float(i))
    assert est is not None
    assert est.pose.distance_to(truth.compose(Pose2D(0.2 * (3 % 2), 0.0, 0.0))) < 0.05


def test_one_scan_cannot_collapse_the_set():
    """Likelihood tempering: the effective sample size stays at the target (5 % of 1000 particles)."""
    power = AmclConfig().likelihood_power
    rng = np.random.default_rng(8)
    prior = np.full(1000, math.log(1e-3))
    total = rng.normal(0.0, 1.0, 1000) * 200.0  # wildly different log-likelihoods
    w, used = tempered_weights(prior, total, power, target=50.0)
    assert 1.0 / np.sum(w**2) >= 50.0
    assert used < power
    assert w.sum() == pytest.approx(1.0)
    calm, used = tempered_weights(prior, rng.normal(0.0, 0.1, 1000), power, target=50.0)
    assert used == power  # tracking: untouched
    assert calm.sum() == pytest.approx(1.0)


def test_beams_on_an_unmapped_object_are_skipped_but_a_wrong_belief_is_not_shielded(hall, laser):
    truth = Pose2D(6.0, 3.0, 0.0)
    scan = laser.scan(truth, 0.0)
    a = scan.angles
    blocked = np.abs(a) < math.radians(25)  # a person 1.2 m ahead covers the central beams
    scan.ranges[blocked] = 1.2
    amcl = _filter(hall, min_particles=500, max_particles=500)
    amcl.set_initial_pose(truth, np.diag([0.01**2, 0.01**2, 0.005**2]))
    amcl._covariance = np.diag([0.01**2, 0.01**2, 0.005**2])
    beams = select_beams(scan, 60, valid_only=True)
    full = amcl.model.beam_log_likelihood(amcl.particles, beams)
    kept = amcl._skip_beams(full)
    n_blocked = int(np.sum(np.abs(beams.angles) < math.radians(25)))
    assert n_blocked >= 5
    assert kept.shape[1] == full.shape[1] - n_blocked  # exactly the blocked beams left out
    # A belief 3 m off disagrees with most beams: nothing is skipped, the evidence counts.
    amcl.set_initial_pose(Pose2D(9.0, 1.0, 1.0), np.diag([0.01**2, 0.01**2, 0.005**2]))
    amcl._covariance = np.diag([0.01**2, 0.01**2, 0.005**2])
    wrong = amcl.model.beam_log_likelihood(amcl.particles, beams)
    assert amcl._skip_beams(wrong).shape == wrong.shape


def test_ambiguous_estimate_reports_the_whole_cloud_covariance(hall):
    amcl = _filter(hall)
    rng = np.random.default_rng(9)
    a = np.column_stack([rng.normal(2.0, 0.03, 500), rng.normal(1.0, 0.03, 500), rng.normal(0.0, 0.01, 500)])
    b = np.column_stack([rng.normal(10.0, 0.03, 500), rng.normal(6.0, 0.03, 500), rng.normal(0.0, 0.01, 500)])
    amcl.particles = np.vstack([a, b])
    pose, cov = amcl._estimate(np.concatenate([np.full(500, 0.55), np.full(500, 0.45)]) / 500)
    assert pose.x == pytest.approx(2.0, abs=0.02)  # the heavier hypothesis ...
    assert math.sqrt(cov[0, 0]) > 3.0  # ... but nobody would call that localized
    pose, cov = amcl._estimate(np.concatenate([np.full(500, 0.99), np.full(500, 0.01)]) / 500)
    assert math.sqrt(cov[0, 0]) < 0.1
