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

So X is re-fitted with each run of consecutive views left out in turn (the delete-a-block
jackknife for dependent data: Künsch, Ann. Statist. 17, 1989; Shao & Tu, *The Jackknife and
Bootstrap*, 1995, §9.2), and with ``θ_b`` the b-th fit's offset from X (rotation about the camera
axes in degrees, translation along the gripper axes)::

    Σ_J = (B − 1) / B · Σ_b (θ_b − θ̄)(θ_b − θ̄)ᵀ

Σ_J has only B − 1 degrees of freedom, far too few for its shape, while the model's covariance
Σ_M has a well-determined shape from thousands of board points.  So the stated covariance keeps
Σ_M's shape and takes its size from the jackknife, separately for the rotation and the
translation block: ``k = max(1, tr(Σ_M⁻¹ Σ_J) / 3)`` (the mean variance ratio over the three
axes), and the stated covariance is Σ_M with its rotation block times ``k_rot``, its translation
block times ``k_trans`` and the cross block times ``√(k_rot k_trans)`` (still positive definite).
It is never smaller than the model's.  The jackknife is conservative for smooth estimators (the
Efron-Stein inequality), which is the right side to err on for an uncertainty.

Each refit starts at the full X and Z and holds the estimated noise sigmas, the robot rotation
error's shape and the intrinsics of the full solve (no variance component rounds), so it costs
one Levenberg-Marquardt run.  Blocks are runs of consecutive views in the input's order (the
order the robot visited them, for every importer here); where the order means nothing the
blocks are merely random groups, and the delete-a-group jackknife is still a variance estimate
for independent views.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..geometry import rotvec_from_R
from .bundle import BundleOptions, BundleResult, bundle_adjust

__all__ = ["JACKKNIFE_BLOCKS", "JACKKNIFE_MIN_VIEWS_PER_BLOCK", "JackknifeResult",
           "block_jackknife", "inflate"]

#: Number of blocks of consecutive views (fewer where the views are too few for blocks of
#: JACKKNIFE_MIN_VIEWS_PER_BLOCK).
JACKKNIFE_BLOCKS = 6
#: Views per block at the least; with fewer than 4 such blocks the jackknife is skipped.
JACKKNIFE_MIN_VIEWS_PER_BLOCK = 2
JACKKNIFE_MIN_BLOCKS = 4


@dataclass
class JackknifeResult:
    """What :func:`block_jackknife` found (or why it did not run)."""

    #: The blocks (views of the problem left out together), in order; empty when skipped.
    blocks: list = field(default_factory=list)
    #: (B, 6) each refit's offset from X: rotation about the camera x/y/z axes (degrees),
    #: translation along the gripper x/y/z axes (robot units).
    offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    #: (6, 6) the jackknife covariance Σ_J of (rotation [deg], translation [robot units]).
    covariance: Optional[np.ndarray] = None
    #: Variance factors applied to the model's covariance (>= 1): rotation, translation.
    k_rotation: float = 1.0
    k_translation: float = 1.0
    #: The jackknife's mean variance ratios before the floor at 1 (None when skipped).
    ratio_rotation: Optional[float] = None
    ratio_translation: Optional[float] = None
    #: Why the jackknife did not run (None when it ran).
    skipped: Optional[str] = None
    #: (B,) each refit's estimate of the board's scale (:mod:`bbhec.target.scale`; NaN where
    #: not observed).
    scales: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def scale_sigma(self) -> Optional[float]:
        """The jackknife's 1-sigma of the board scale estimate (None when skipped or not
        observed in every refit)."""
        s = np.asarray(self.scales, dtype=float)
        if s.size < 2 or not np.all(np.isfinite(s)):
            return None
        return float(math.sqrt((s.size - 1) / s.size * np.sum((s - s.mean()) ** 2)))

    def largest_shift(self) -> Optional[dict]:
        """The block whose leaving out moves X most (by the rotation angle, then the
        translation): ``{views, rotation_deg, translation}``; None when skipped."""
        if self.offsets.shape[0] == 0:
            return None
        rot = np.linalg.norm(self.offsets[:, :3], axis=1)
        tr = np.linalg.norm(self.offsets[:, 3:], axis=1)
        k = int(np.lexsort((tr, rot))[-1])
        return {"views": [int(v) for v in self.blocks[k]], "rotation_deg": float(rot[k]),
                "translation": float(tr[k])}

    def to_dict(self) -> dict:
        return {"method": "delete-a-block jackknife over runs of consecutive views, sigmas and "
                          "intrinsics held (module bbhec.target.jackknife)",
                "blocks": [[int(v) for v in b] for b in self.blocks],
                "offsets": self.offsets.tolist(),
                "covariance": None if self.covariance is None else self.covariance.tolist(),
                "k_rotation": self.k_rotation, "k_translation": self.k_translation,
                "ratio_rotation": self.ratio_rotation,
                "ratio_translation": self.ratio_translation,
                "largest_shift": self.largest_shift(),
                "scales": [float(v) for v in self.scales],
                "skipped": self.skipped}


def _offset(X: np.ndarray, X_ref: np.ndarray) -> np.ndarray:
    """(6,) X's rotation about X_ref's camera axes (degrees) and its translation minus X_ref's."""
    return np.concatenate([np.degrees(rotvec_from_R(X_ref[:3, :3].T @ X[:3, :3])),
                           X[:3, 3] - X_ref[:3, 3]])


def _blocks(views: np.ndarray, n_blocks: int) -> list:
    n = min(n_blocks, views.size // JACKKNIFE_MIN_VIEWS_PER_BLOCK)
    return [] if n < JACKKNIFE_MIN_BLOCKS else list(np.array_split(views, n))


def model_covariance_deg(ba: BundleResult) -> np.ndarray:
    """The bundle adjustment's covariance of X with its rotation in degrees (6, 6)."""
    C = np.array(ba.covariance_X, dtype=float, copy=True)
    C[:3, :] *= math.degrees(1.0)
    C[:, :3] *= math.degrees(1.0)
    return C


def inflate(C: np.ndarray, k_rotation: float, k_translation: float) -> np.ndarray:
    """C (6, 6; rotation block first) with its rotation block times ``k_rotation``, its
    translation block times ``k_translation`` and the cross blocks times their geometric mean."""
    out = np.array(C, dtype=float, copy=True)
    out[:3, :3] *= k_rotation
    out[3:, 3:] *= k_translation
    c = math.sqrt(k_rotation * k_translation)
    out[:3, 3:] *= c
    out[3:, :3] *= c
    return out


def _ratio(model: np.ndarray, jack: np.ndarray) -> float:
    try:
        return float(np.trace(np.linalg.solve(model, jack)) / 3.0)
    except np.linalg.LinAlgError:
        return float("nan")


def block_jackknife(problem, ba: BundleResult, loss: str = "soft_l1",
                    n_blocks: int = JACKKNIFE_BLOCKS,
                    workers: Optional[int] = None) -> JackknifeResult:
    """The delete-a-block jackknife of ``ba``'s X (module doc) on ``problem``'s board views.
    ``workers``: threads for the refits (None: one per core; 1: serial)."""
    views = np.asarray(ba.views, dtype=np.int64)
    blocks = _blocks(views, n_blocks)
    if not blocks:
        return JackknifeResult(skipped=(
            f"{views.size} views: too few for {JACKKNIFE_MIN_BLOCKS} blocks of "
            f"{JACKKNIFE_MIN_VIEWS_PER_BLOCK} (the stated 1-sigma is the model's)"))
    if ba.sigma_rotation_deg is None:
        return JackknifeResult(skipped="robot poses treated as exact (the stated 1-sigma is "
                                       "the model's)")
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
        return _offset(b.X, ba.X), (math.nan if b.scale is None else b.scale["estimate"])

    # The refits are independent and their numpy work releases the GIL: 2 threads took kuka_1's
    # six refits from 4.9 to 2.9 s (idle 2-core machine), with the same offsets bit for bit.
    n_workers = min(len(blocks), workers or os.cpu_count() or 1)
    if n_workers > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(n_workers) as pool:
            out = list(pool.map(refit, blocks))
    else:
        out = [refit(blk) for blk in blocks]
    th = np.array([o[0] for o in out])
    scales = np.array([o[1] for o in out])
    c = th - th.mean(axis=0)
    B = len(blocks)
    Cj = (B - 1) / B * (c.T @ c)
    Cm = model_covariance_deg(ba)
    rr, rt = _ratio(Cm[:3, :3], Cj[:3, :3]), _ratio(Cm[3:, 3:], Cj[3:, 3:])
    return JackknifeResult(
        blocks=blocks, offsets=th, covariance=Cj, scales=scales,
        k_rotation=max(1.0, rr) if math.isfinite(rr) else 1.0,
        k_translation=max(1.0, rt) if math.isfinite(rt) else 1.0,
        ratio_rotation=rr if math.isfinite(rr) else None,
        ratio_translation=rt if math.isfinite(rt) else None)
