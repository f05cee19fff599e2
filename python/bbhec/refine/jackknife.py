"""Block jackknife of the refined 2D-2D X over tracks: a 1-sigma that holds when the robot's
errors are shared by neighbouring views (issue 9 item 4, "say how uncertain it is").

The tracks-view-noise model (:mod:`bbhec.refine.tracksnoise`) states the covariance of X from
its own normal equations, which treat every view's robot-pose error as independent.  On
synthetic chains whose robot errors are independent that covariance is right (RMS of error
over sigma 0.55-1.1 per axis over 8 seeds of 18 views), but on real rigs two calibrations of
one rig differ by more than it allows.  Measured with ``z² = Σ_i d_i² / (σ_a,i² + σ_b,i²)``
over the three rotation (translation) axes of the difference ``d`` of two sets' X (3 on
average for true sigmas): natural features of koide_calib_a against koide3/st_handeye_graph's
calib_b (the same rig and camera, 22 and 19 views, ``bbhec match`` defaults) 14.6 in rotation
(3.6 sigma about the camera's y axis), 4.5 in translation; kuka_1 against RWHE-Calib's kuka_3
(board corners as 2D-2D) 3.0 and 5.1.

So X is re-fitted with each run of consecutive views left out in turn, with every motion that
uses one of them, and the stated covariance is the model's with its rotation and translation
blocks sized by the refits' scatter (:mod:`bbhec.jackknife`).  Each refit starts at the full
X and holds the full fit's noise sigmas (no variance component rounds; one Levenberg–Marquardt
run of :data:`REFIT_ITERATIONS`, which converges: 10 and 30 give the same factors on kuka_1
and kuka_3, 5 does not).  Measured with the held sigmas: the factors are 1.8 / 2.1 (rotation /
translation variance) on koide_calib_a's natural features, 3.5 / 6.1 on calib_b's, 2.2 / 4.5
on kuka_1, 2.0 / 3.4 on kuka_3, and the pairs' z² become 5.5 / 1.2 (koide) and 1.4 / 1.4
(kuka), at 1.2 s more on kuka_1 (2 threads; 9.3 s for the whole solve).
On the synthetic chains with independent robot errors the median factors are 1.5 / 2.0 and
the RMS of error over the stated sigma 0.4-0.85 per axis: conservative, as the jackknife is
for smooth estimators, the right side to err on for an uncertainty.  (Refits that re-estimate
the sigmas gave larger factors on the real sets, 2.6-5.1 in rotation, at twice the cost.)
"""
from __future__ import annotations

import numpy as np

from ..jackknife import (JACKKNIFE_BLOCKS, JackknifeResult, covariance_deg, offset_deg,
                         run_refits, summarize, too_few_views, view_blocks)
from .posenoise import MIN_MOTIONS, PoseNoiseRefinement

__all__ = ["tracks_jackknife", "METHOD", "REFIT_ITERATIONS"]

#: result.json ``refined.jackknife.method``.
METHOD = ("delete-a-block jackknife over runs of consecutive views (with every motion that uses "
          "one), the tracks-view-noise model refitted at the full fit's sigmas "
          "(module bbhec.refine.jackknife)")
#: Levenberg–Marquardt iterations of each refit (module doc).
REFIT_ITERATIONS = 10


def tracks_jackknife(problem, fit: PoseNoiseRefinement, mask: np.ndarray, *,
                     n_blocks: int = JACKKNIFE_BLOCKS, workers: int = 1) -> JackknifeResult:
    """The delete-a-block jackknife of the tracks-view-noise ``fit`` (made on the
    correspondences in ``mask``) over runs of the views its motions use (module doc).
    ``workers``: threads for the refits (the answer does not depend on it)."""
    from .tracksnoise import refine_tracks_view_noise

    mask = np.asarray(mask, dtype=bool)
    if fit.covariance_X is None:
        return JackknifeResult(method=METHOD, skipped="the model gave no covariance of X")
    pairs = np.asarray(problem.pairs, dtype=np.int64)
    motions = np.unique(problem.pair_index[mask])
    views = np.unique(pairs[motions])
    blocks = view_blocks(views, n_blocks)
    if not blocks:
        return JackknifeResult(method=METHOD, skipped=too_few_views(views.size))
    masks = []
    for blk in blocks:
        left = mask & ~np.isin(pairs, blk).any(axis=1)[problem.pair_index]
        n_left = np.unique(problem.pair_index[left]).size
        # Every refit keeps the robot-noise models' least motions, else no jackknife.
        if n_left < MIN_MOTIONS:
            return JackknifeResult(method=METHOD, skipped=(
                f"leaving out views {blk[0]}-{blk[-1]} leaves {n_left} motions (at least "
                f"{MIN_MOTIONS}; the stated 1-sigma is the model's)"))
        masks.append(left)
    sigmas = (fit.sigma_r_rad, max(fit.sigma_rot_rad, 1e-12), max(fit.sigma_trans, 1e-12))

    def refit(k: int) -> np.ndarray:
        r = refine_tracks_view_noise(problem, fit.X, masks[k], sigmas=sigmas,
                                     lm_iterations=REFIT_ITERATIONS)
        return offset_deg(r.X, fit.X)

    from threadpoolctl import threadpool_limits

    # BLAS on one thread for the whole section (each refit's own limit nests inside it, and
    # restores it in any order), as the model choice's folds.
    with threadpool_limits(limits=1, user_api="blas"):
        offsets = run_refits(refit, list(range(len(blocks))), workers)
    return summarize(blocks, np.array(offsets), covariance_deg(fit.covariance_X), method=METHOD)
