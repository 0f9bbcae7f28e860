"""The one judgement of "is the robot localized?", shared by the navigator, the state and the console.

The stack calls ``judge_localization`` once per AMCL estimate; the navigator drives only while the
result is ``localized`` (it stops, and aborts after a while, when it is ``lost``), and the same
result goes into ``RobotState`` (``localized``, ``localization_level``, ``localization_reason``)
for the console's chip. Nobody else applies a threshold of their own.

Two things must hold for a localized robot:

* the heaviest particle cluster is tight and carries most of the weight (the whole cloud's spread
  is the wrong measure while tracking: augmented MCL keeps injecting a few random particles that
  widen the cloud, not the robot's uncertainty; a global localization or a kidnap leaves no such
  cluster);
* the scan matches the map at the estimate (``AmclEstimate.score``, the beams' fit). A confident
  but wrong prior from the operator keeps a tight cluster for as long as the robot stands still,
  so tightness alone read "localized" 16 m off at a score of 0.12.

Levels: ``localized`` (both hold, the scan matches well), ``uncertain`` (both hold but the match is
only partial: unmapped objects in view, or a look-alike place; the navigator still drives, the
operator should look at the scan on the map; also a pose set but not yet checked by any scan) and
``lost`` (the navigator stops).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

LOCALIZED_MAX_STD_M = 0.5  # the heaviest cluster's position spread (sqrt of var x + var y)
LOCALIZED_MIN_CLUSTER_WEIGHT = 0.5  # ... and its weight share
# Below this fit the scan does not match the map at the estimate: lost. Tracking in simulation
# scores 0.93-0.99 on a clean map and never below 0.70 with unmapped boxes along the lap; a pose
# 16 m off scored 0.12-0.23, a look-alike place 0.44-0.74.
LOST_BELOW_SCORE = 0.4
CONFIDENT_MIN_SCORE = 0.75  # at or above: a good match (green); between the two: uncertain (amber)

LEVELS = ("localized", "uncertain", "lost")


@dataclass(frozen=True)
class LocalizationJudgement:
    """Level (one of ``LEVELS``) and why, in words an operator can act on."""

    level: str
    reason: str

    @property
    def localized(self) -> bool:
        """May the robot drive on this pose? (``uncertain`` may, with a warning; ``lost`` may not.)"""
        return self.level != "lost"


NO_POSE = LocalizationJudgement("lost", "no pose: set the initial pose")
GLOBAL_SEARCH = LocalizationJudgement("lost", "global localization: searching the whole map")
# A pose given by the operator before any scan judged it: their word, not a match.
POSE_UNCHECKED = LocalizationJudgement("uncertain", "pose set; no scan has checked it yet")


def judge_localization(est: Any) -> LocalizationJudgement:
    """Judge one AMCL estimate (``robot.nav.amcl.AmclEstimate``); see the module docstring.

    Reads ``cluster_covariance`` (falls back to ``covariance``), ``cluster_weight``, ``score``,
    ``scored`` (False: no scan has been weighed since the pose was set; the score means nothing)
    and ``jump_pending`` (non-empty: the filter's pose jumped without matching motion and is being
    re-checked; lost, so the navigator stops, until confirmed or rejected).
    """
    jump = getattr(est, "jump_pending", "")
    if jump:  # the filter's pose jumped; the robot stands until the scans confirm or reject it
        return LocalizationJudgement("lost", jump)
    cov = est.cluster_covariance if getattr(est, "cluster_covariance", None) is not None else est.covariance
    spread = math.sqrt(max(float(cov[0, 0] + cov[1, 1]), 0.0))
    share = float(getattr(est, "cluster_weight", 1.0))
    if not spread < LOCALIZED_MAX_STD_M:
        return LocalizationJudgement("lost", f"particles spread over {spread:.1f} m")
    if share < LOCALIZED_MIN_CLUSTER_WEIGHT:
        return LocalizationJudgement("lost", f"several places fit: the best holds {share:.0%} of the weight")
    if not getattr(est, "scored", True):
        return POSE_UNCHECKED
    score = float(est.score)
    if score < LOST_BELOW_SCORE:
        return LocalizationJudgement("lost", f"the scan does not match the map here ({score:.0%} fit)")
    if score < CONFIDENT_MIN_SCORE:
        return LocalizationJudgement("uncertain", f"the scan matches the map only partly ({score:.0%} fit)")
    return LocalizationJudgement("localized", f"the scan matches the map ({score:.0%} fit)")
