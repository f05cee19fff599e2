"""The delete-a-block jackknife that sizes a stated 1-sigma of X where the robot's errors are
shared by neighbouring views (used by the target-based solve, :mod:`bbhec.target.jackknife`,
and by the 2D-2D refinement over tracks, :mod:`bbhec.refine.jackknife`).

A model's covariance of X (``(JᵀWJ)⁻¹`` at its estimated noise) treats every view's robot-pose
error as independent of the others.  A real robot's error depends on its configuration, so
views taken near each other share much of it, and X moves between two calibrations of one rig
by more than that covariance says.  So X is re-fitted with each run of consecutive views left
out in turn (Künsch, Ann. Statist. 17, 1989; Shao & Tu, *The Jackknife and Bootstrap*, 1995,
§9.2), and with ``θ_b`` the b-th refit's offset from X (rotation about the camera axes in
degrees, translation along the gripper axes)::

    Σ_J = (B − 1) / B · Σ_b (θ_b − θ̄)(θ_b − θ̄)ᵀ

Σ_J has only B − 1 degrees of freedom, far too few for its shape, while the model's covariance
Σ_M has a well-determined one.  So the stated covariance keeps Σ_M's shape and takes its size
from the jackknife, separately for the rotation and the translation block: ``k = max(1,
tr(Σ_M⁻¹ Σ_J) / 3)`` (the mean variance ratio over the three axes); the stated covariance is
Σ_M with its rotation block times ``k_rot``, its translation block times ``k_trans`` and the
cross block times ``√(k_rot k_trans)`` (still positive definite), never smaller than the
model's.  The jackknife is conservative for smooth estimators (the Efron-Stein inequality),
the right side to err on for an uncertainty.  A refit that drifts the same way in every block
(e.g. nearer its model's fixed point) does not count: the offsets are centred on their mean.

Blocks are runs of consecutive views in the input's order (the order the robot visited them,
for every importer here); where the order means nothing they are merely random groups, and the
delete-a-group jackknife is still a variance estimate for independent views.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

from .geometry import rotvec_from_R

__all__ = ["JACKKNIFE_BLOCKS", "JACKKNIFE_MIN_VIEWS_PER_BLOCK", "JACKKNIFE_MIN_BLOCKS",
           "JackknifeResult", "view_blocks", "offset_deg", "inflate", "covariance_deg",
           "summarize", "run_refits", "too_few_views"]

#: Number of blocks of consecutive views (fewer where the views are too few for blocks of
#: JACKKNIFE_MIN_VIEWS_PER_BLOCK).
JACKKNIFE_BLOCKS = 6
#: Views per block at the least; with fewer than JACKKNIFE_MIN_BLOCKS such blocks the
#: jackknife is skipped.
JACKKNIFE_MIN_VIEWS_PER_BLOCK = 2
JACKKNIFE_MIN_BLOCKS = 4


@dataclass
class JackknifeResult:
    """What a block jackknife found (or why it did not run)."""

    #: How the refits were made (result.json ``jackknife.method``).
    method: str = "delete-a-block jackknife over runs of consecutive views"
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
    #: (B,) each refit's estimate of the board's scale (target-based refits only,
    #: :mod:`bbhec.target.scale`; NaN where not observed; empty otherwise).
    scales: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def scale_sigma(self) -> Optional[float]:
        """The jackknife's 1-sigma of the board scale estimate (None when skipped, not a
        target-based jackknife, or not observed in every refit)."""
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

    def describe(self, base: str) -> str:
        """``base`` (how the model's covariance was found) and what the jackknife did to it
        (result.json ``uncertainty.method``)."""
        if self.skipped is not None:
            return f"{base} (block jackknife skipped: {self.skipped})"
        return (f"{base}; rotation variance x {self.k_rotation:.3g} and translation variance x "
                f"{self.k_translation:.3g} from a block jackknife over {len(self.blocks)} runs "
                "of consecutive views (never below the model's)")

    def to_dict(self) -> dict:
        return {"method": self.method,
                "blocks": [[int(v) for v in b] for b in self.blocks],
                "offsets": self.offsets.tolist(),
                "covariance": None if self.covariance is None else self.covariance.tolist(),
                "k_rotation": self.k_rotation, "k_translation": self.k_translation,
                "ratio_rotation": self.ratio_rotation,
                "ratio_translation": self.ratio_translation,
                "largest_shift": self.largest_shift(),
                "scales": [float(v) for v in self.scales],
                "skipped": self.skipped}


def view_blocks(views: Sequence[int], n_blocks: int) -> list:
    """``views`` (in input order) split into at most ``n_blocks`` runs of at least
    :data:`JACKKNIFE_MIN_VIEWS_PER_BLOCK`; [] where that leaves fewer than
    :data:`JACKKNIFE_MIN_BLOCKS`."""
    views = np.asarray(views, dtype=np.int64)
    n = min(n_blocks, views.size // JACKKNIFE_MIN_VIEWS_PER_BLOCK)
    return [] if n < JACKKNIFE_MIN_BLOCKS else list(np.array_split(views, n))


def too_few_views(n_views: int) -> str:
    """The reason a jackknife over ``n_views`` views is skipped."""
    return (f"{n_views} views: too few for {JACKKNIFE_MIN_BLOCKS} blocks of "
            f"{JACKKNIFE_MIN_VIEWS_PER_BLOCK} (the stated 1-sigma is the model's)")


def offset_deg(X: np.ndarray, X_ref: np.ndarray) -> np.ndarray:
    """(6,) X's rotation about X_ref's camera axes (degrees) and its translation minus X_ref's."""
    return np.concatenate([np.degrees(rotvec_from_R(X_ref[:3, :3].T @ X[:3, :3])),
                           X[:3, 3] - X_ref[:3, 3]])


def covariance_deg(C_rad: np.ndarray) -> np.ndarray:
    """A (6, 6) covariance of (ω [rad], δt) with its rotation in degrees."""
    C = np.array(C_rad, dtype=float, copy=True)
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


def summarize(blocks: list, offsets: np.ndarray, model_deg: np.ndarray, *, method: str,
              scales: Optional[np.ndarray] = None) -> JackknifeResult:
    """The jackknife of the refits' ``offsets`` ((B, 6), :func:`offset_deg`) against the
    model's covariance ``model_deg`` (:func:`covariance_deg`) (module doc)."""
    th = np.asarray(offsets, dtype=float)
    if not np.all(np.isfinite(th)):
        bad = [int(b[0]) for b, o in zip(blocks, th) if not np.all(np.isfinite(o))]
        return JackknifeResult(method=method, skipped=(
            f"the refits without the views from {bad} gave no finite X (the stated 1-sigma is "
            "the model's)"))
    c = th - th.mean(axis=0)
    B = len(blocks)
    Cj = (B - 1) / B * (c.T @ c)
    Cm = np.asarray(model_deg, dtype=float)
    rr, rt = _ratio(Cm[:3, :3], Cj[:3, :3]), _ratio(Cm[3:, 3:], Cj[3:, 3:])
    return JackknifeResult(
        method=method, blocks=blocks, offsets=th, covariance=Cj,
        scales=np.zeros(0) if scales is None else np.asarray(scales, dtype=float),
        k_rotation=max(1.0, rr) if math.isfinite(rr) else 1.0,
        k_translation=max(1.0, rt) if math.isfinite(rt) else 1.0,
        ratio_rotation=rr if math.isfinite(rr) else None,
        ratio_translation=rt if math.isfinite(rt) else None)


def run_refits(refit: Callable, blocks: list, workers: Optional[int] = None) -> list:
    """``[refit(block) for block in blocks]``, on ``workers`` threads (None: one per core; 1:
    serially).  The refits are independent and their numpy work releases the GIL; each
    depends on its block alone, so the results are the same bit for bit either way."""
    n_workers = min(len(blocks), workers or os.cpu_count() or 1)
    if n_workers > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(n_workers) as pool:
            return list(pool.map(refit, blocks))
    return [refit(blk) for blk in blocks]
