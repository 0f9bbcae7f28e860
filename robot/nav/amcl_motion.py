"""AMCL prediction step: the odometry motion model (Thrun et al., Probabilistic Robotics, table 5.6).

The relative motion between two odometry poses is split into a first rotation, a translation and
a second rotation; each particle moves by a noisy copy of that split. The noise variances grow
with the motion itself through four coefficients (alpha1..alpha4, as in ROS/Nav2 AMCL):

- alpha1: rotation noise from rotation,   alpha2: rotation noise from translation,
- alpha3: translation noise from translation, alpha4: translation noise from rotation.

Why the split suits the forklift: base_link is the midpoint of the fixed front axle, the one point
that moves like a differential-drive robot. Pivoting about it is a pure rotation (translation ~ 0),
and an arc between two updates is a rotation / straight chord / rotation triple. Reverse driving is
common (the forklift backs out of bays), so, as in ROS, the rotation noise is measured from the
nearer of "ahead" and "behind": reversing does not look like a half-turn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.geometry import Pose2D, wrap_angle, wrap_angles

# Below this translation the heading of the chord is meaningless (a pivot): rot1 is set to 0.
_MIN_TRANS_FOR_HEADING_M = 0.01


@dataclass(frozen=True)
class OdometryNoise:
    """Variance coefficients of the odometry motion model (dimensionless, see module doc).

    Defaults fitted to the forklift's odometry (rear wheel speed and steering angle, base_link
    the midpoint of the front axle); the reasons, per coefficient:

    - alpha1 = 0.04 (heading std 20 % of a rotation): the yaw rate comes from -s*sin(phi)/l, so a
      wheel speed error (wheel radius, the thesis' 0.060 vs 0.0625 m = 4 %) and front-roll scrub
      during pivots and tight arcs both scale the measured rotation; scrub is the larger one.
    - alpha2 = 0.002 (heading std 0.045 rad per metre, in one step): a steering zero offset from
      homing (150 increments ~ 0.013 rad) bends a straight line by offset / l ~ 0.018 rad per
      metre; 2.5x that as margin for floor unevenness and steering lag.
    - alpha3 = 0.005 (distance std 7 % of the distance): wheel radius error and slip of the single
      driven wheel under load.
    - alpha4 = 0.002 (distance std 4.5 cm per radian): a pivot about base_link moves base_link a
      little because the front rolls scrub sideways instead of turning in place.

    These are deliberately larger than the simulator's noise: a particle filter that underestimates
    its motion noise loses track, one that overestimates it only gets a slightly wider cloud.
    """

    alpha1: float = 0.04
    alpha2: float = 0.002
    alpha3: float = 0.005
    alpha4: float = 0.002

    def __post_init__(self) -> None:
        for name in ("alpha1", "alpha2", "alpha3", "alpha4"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val >= 0.0):
                raise ValueError(f"odometry noise {name} must be finite and >= 0, got {val!r}")


@dataclass(frozen=True)
class OdometryDelta:
    """The decomposed motion between two odometry poses."""

    rot1: float
    trans: float
    rot2: float

    @property
    def total_rotation(self) -> float:
        return abs(wrap_angle(self.rot1 + self.rot2))


def odometry_delta(prev: Pose2D, cur: Pose2D) -> OdometryDelta:
    """Split the motion prev -> cur (both in the odom frame) into rot1, trans, rot2."""
    dx, dy = cur.x - prev.x, cur.y - prev.y
    trans = math.hypot(dx, dy)
    rot1 = 0.0 if trans < _MIN_TRANS_FOR_HEADING_M else wrap_angle(math.atan2(dy, dx) - prev.yaw)
    rot2 = wrap_angle(cur.yaw - prev.yaw - rot1)
    return OdometryDelta(rot1, trans, rot2)


def _direction_free(angle: float) -> float:
    """Magnitude of a rotation, ignoring a half-turn (driving backwards is not turning)."""
    a = abs(wrap_angle(angle))
    return min(a, math.pi - a)


def sample_motion_model_odometry(particles: np.ndarray, prev: Pose2D, cur: Pose2D,
                                 noise: OdometryNoise, rng: np.random.Generator) -> np.ndarray:
    """Move every particle ((N, 3) x, y, yaw) by a noisy copy of the odometry motion prev -> cur.

    Returns a new (N, 3) array; the input is not modified. Vectorised over particles.
    """
    p = np.asarray(particles, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"particles must be an (N, 3) array, got shape {p.shape}")
    d = odometry_delta(prev, cur)
    n = p.shape[0]
    r1n, r2n = _direction_free(d.rot1), _direction_free(d.rot2)
    sd_rot1 = math.sqrt(noise.alpha1 * r1n**2 + noise.alpha2 * d.trans**2)
    sd_trans = math.sqrt(noise.alpha3 * d.trans**2 + noise.alpha4 * (r1n**2 + r2n**2))
    sd_rot2 = math.sqrt(noise.alpha1 * r2n**2 + noise.alpha2 * d.trans**2)
    eps = rng.standard_normal((3, n))
    rot1 = d.rot1 - sd_rot1 * eps[0]
    trans = d.trans - sd_trans * eps[1]
    rot2 = d.rot2 - sd_rot2 * eps[2]
    heading = p[:, 2] + rot1
    out = np.empty_like(p)
    out[:, 0] = p[:, 0] + trans * np.cos(heading)
    out[:, 1] = p[:, 1] + trans * np.sin(heading)
    out[:, 2] = wrap_angles(heading + rot2)
    return out
