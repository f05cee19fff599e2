"""Block jackknife of the target-based X: a 1-sigma that holds when the robot's errors are
shared by neighbouring views.

The bundle adjustment's covariance ``(JᵀWJ)⁻¹`` (:mod:`bbhec.target.bundle`) treats every
view's robot-pose error as independent of the others.  A real robot's error depends on its
configuration, so views taken near each other share much of it (on kuka_1 the estimated robot
rotation errors correlate +0.39 between views less than 0.3 m apart, and a linear function of
the gripper position explains 66 % of their variance), and X then moves between two
calibrations of one rig by more than that covariance says.  Measured on two halves of one set
(the mean over the halves of ``z² = dᵀ (Σ_a + Σ_b)⁻¹ d`` of their X difference ``d``, 3 for a
true covariance): kuka_1 9.1 (rotation) and 4.9 (translation), koide_calib_a up to 12.6 in
translation.

So X is re-fitted with each run of consecutive views left out in turn, and the stated
covariance keeps the model's shape with its rotation and translation blocks sized by the
refits' scatter (:mod:`bbhec.jackknife`, which the 2D-2D refinement over tracks shares).

Each refit starts at the full X and Z and holds the estimated noise sigmas, the robot rotation
error's shape and the intrinsics of the full solve (no variance component rounds), so it costs
one Levenberg-Marquardt run.  Blocks are runs of consecutive views in the input's order (the
order the robot visited them, for every importer here); where the order means nothing the
blocks are merely random groups, and the delete-a-group jackknife is still a variance estimate
for independent views.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from ..jackknife import (JACKKNIFE_BLOCKS, JACKKNIFE_MIN_VIEWS_PER_BLOCK, JackknifeResult,
                         covariance_deg, inflate, offset_deg, run_refits, summarize,
                         too_few_views, view_blocks)
from .bundle import BundleOptions, BundleResult, bundle_adjust

__all__ = ["JACKKNIFE_BLOCKS", "JACKKNIFE_MIN_VIEWS_PER_BLOCK", "JackknifeResult",
           "block_jackknife", "inflate", "model_covariance_deg"]

#: result.json ``board.jackknife.method``.
METHOD = ("delete-a-block jackknife over runs of consecutive views, sigmas and intrinsics held "
          "(module bbhec.target.jackknife)")


def model_covariance_deg(ba: BundleResult) -> np.ndarray:
    """The bundle adjustment's covariance of X with its rotation in degrees (6, 6)."""
    return covariance_deg(ba.covariance_X)


def block_jackknife(problem, ba: BundleResult, loss: str = "soft_l1",
                    n_blocks: int = JACKKNIFE_BLOCKS,
                    workers: Optional[int] = None) -> JackknifeResult:
    """The delete-a-block jackknife of ``ba``'s X (module doc) on ``problem``'s board views.
    ``workers``: threads for the refits (None: one per core; 1: serial)."""
    views = np.asarray(ba.views, dtype=np.int64)
    blocks = view_blocks(views, n_blocks)
    if not blocks:
        return JackknifeResult(method=METHOD, skipped=too_few_views(views.size))
    if ba.sigma_rotation_deg is None:
        return JackknifeResult(method=METHOD, skipped="robot poses treated as exact (the "
                                                      "stated 1-sigma is the model's)")
    q = problem
    if ba.K is not None and problem.K is not None and not np.array_equal(ba.K, problem.K):
        from dataclasses import replace

        q = replace(problem, K=np.asarray(ba.K, dtype=float))
    # 8 iterations from the full answer: the offsets agree with 50 to 1e-5° on kuka_1.
    held = BundleOptions(intrinsics="fixed", vce_rounds=0, max_iterations=8, loss=loss,
                         sigma_px=ba.sigma_px,
                         sigma_rotation_rad=math.radians(max(ba.sigma_rotation_deg, 1e-12)),
                         sigma_translation=max(ba.sigma_translation or 0.0, 1e-12),
                         rotation_shape=ba.rotation_shape)

    def refit(blk: np.ndarray) -> tuple[np.ndarray, float]:
        b = bundle_adjust(q, ba.X, ba.Z, np.setdiff1d(views, blk), held)
        return offset_deg(b.X, ba.X), (math.nan if b.scale is None else b.scale["estimate"])

    # 2 threads took kuka_1's six refits from 4.9 to 2.9 s (idle 2-core machine), with the
    # same offsets bit for bit.
    out = run_refits(refit, blocks, workers)
    return summarize(blocks, np.array([o[0] for o in out]), model_covariance_deg(ba),
                     method=METHOD, scales=np.array([o[1] for o in out]))
