"""A robust first X for the outlier rounds: per-motion essential matrices by RANSAC, a
least-median hand-eye rotation over the motions, then the translation by linear least squares.

Why: the rounds of :mod:`bbhec.robust` rank the kept correspondences by their error at a fit
and prove that the worst ones contain an outlier.  Their first fit is the global search's, over
everything; with gross outliers (random points) the L∞ optimum is set by the outliers and can
be anywhere (a ``bbhec synth`` set with 10 % outliers: the L∞ X 131° from the truth, 13° of
error), and a robust least-squares fit from it stays there.  Ranked from such a fit, a round
removes half the correspondences (each removed set is still proven to contain an outlier, so
nothing wrong is claimed), but the rounds can whittle a motion down to nothing before an X
fits the rest, and the problem is then reported as bad input.  A start that a minority of
outliers in each motion cannot move avoids this.

**Each motion** ``k`` (cameras i and j, rays ``a`` in camera i and ``b`` in camera j of one
scene point, ``P_i = R_A P_j + t_A``): ``aᵀ E b = 0`` with ``E = [t_A]× R_A``.  RANSAC over
eight-point samples (Hartley, "In defense of the eight-point algorithm", PAMI 1997; normalised
image coordinates, so no conditioning is needed) scored by the Sampson distance, the best
hypothesis re-fitted to its inliers, projected onto the essential manifold, and decomposed into
the (R, t) that puts most inliers in front of both cameras (Hartley & Zisserman, §9.6).  Only
rays in front of both cameras (z > 0) are used, so this serves perspective cameras; motions
with fewer than 8 such correspondences are left out.

**The rotation**: ``R_A = R_Xᵀ R_B R_X`` for every motion (ALGORITHM.md §1), fitted by least
median of squares over the motions (:func:`bbhec.match.checks.fit_handeye_rotation`: a minority
of wrong motions cannot move it).

**The translation**, for that R_X: each inlier ray pair gives ``u · t_A = 0`` with
``u = (R_A b) × a`` and ``t_A = R_Xᵀ ((R_B − I) t_X + t_B)``, a linear equation in ``t_X``
(rows scaled by ``1/|u|``), solved by least squares over the RANSAC inliers of the motions
that agree with R_X.

Written here in numpy rather than with OpenCV's ``findEssentialMat``: OpenCV is an optional
dependency (``bbhec[vision]``) and outlier removal is core; the batched eight-point RANSAC over
a few hundred correspondences per motion takes milliseconds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .geometry import make_T, sampson_distances

__all__ = ["RobustStart", "robust_start", "essential_ransac"]

#: RANSAC hypotheses per motion at the most.  With 40 % outliers in a motion an all-inlier sample of 8 has
#: probability 0.6⁸ = 1.7 %, so 2000 samples miss one with probability about 1e-15.
RANSAC_HYPOTHESES = 2000
#: Stop earlier once an all-inlier sample was drawn with this probability (at the best
#: hypothesis' inlier ratio).
RANSAC_CONFIDENCE = 1.0 - 1e-6
#: Hypotheses scored per batch (memory: batch x correspondences x 3 doubles).
RANSAC_BATCH = 250
#: Least number of inliers for a motion's essential matrix to count.
MIN_INLIERS = 8
#: Agreement tolerance of the least-median rotation fit (degrees): motions whose camera
#: rotation is farther from ``R_Xᵀ R_B R_X`` do not enter the translation.
ROTATION_TOL_DEG = 2.0


@dataclass
class RobustStart:
    """The robust start (module doc)."""

    #: (4, 4) the start X (gripper_from_camera eye-in-hand, base_from_camera eye-to-hand).
    X: np.ndarray
    #: Motions whose essential matrix was found and agrees with R_X.
    motions_used: np.ndarray
    #: (M,) RANSAC inlier count per motion (0 where left out).
    inliers_per_motion: np.ndarray
    extra: dict = field(default_factory=dict)


def _hom(r: np.ndarray) -> np.ndarray:
    return np.concatenate([r[:, :2] / r[:, 2:3], np.ones((len(r), 1))], axis=1)


def _project_essential(E: np.ndarray) -> np.ndarray:
    """Nearest essential matrices (singular values (1, 1, 0)) of (..., 3, 3) matrices."""
    U, _, Vt = np.linalg.svd(E)
    return U @ (np.array([1.0, 1.0, 0.0])[:, None] * Vt)


def _eight_point(h1: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """(..., 3, 3) least-squares E of ``h1ᵀ E h2 = 0`` from (..., n, 3) point sets (n >= 8)."""
    A = (h1[..., :, :, None] * h2[..., :, None, :]).reshape(*h1.shape[:-1], 9)
    return _project_essential(np.linalg.svd(A)[2][..., -1, :].reshape(*h1.shape[:-2], 3, 3))


def _decompose(E: np.ndarray, h1: np.ndarray, h2: np.ndarray):
    """(R, t) of ``E = [t]× R`` with the most points in front of both cameras."""
    U, _, Vt = np.linalg.svd(E)
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    best = None
    for R in (U @ W @ Vt, U @ W.T @ Vt):
        for t in (U[:, 2], -U[:, 2]):
            Rb = h2 @ R.T
            # λ_a a − λ_b R b = t, per point (least squares in the two depths).
            A = np.stack([h1, -Rb], axis=2)
            lam = np.einsum("nij,j->ni", np.linalg.pinv(A), t)
            front = int(np.sum((lam[:, 0] > 0) & (lam[:, 1] > 0)))
            if best is None or front > best[0]:
                best = (front, R, t)
    return best[1], best[2]


def essential_ransac(rays1: np.ndarray, rays2: np.ndarray, threshold: float,
                     rng: np.random.Generator):
    """RANSAC essential matrix of one motion (module doc).  ``threshold``: Sampson distance in
    normalised image units.  Returns ``(R_A, t_A, inliers)`` (t_A of unit length; inliers a
    bool mask over the given rays), or None when too few rays are in front or inliers found."""
    front = (rays1[:, 2] > 1e-9) & (rays2[:, 2] > 1e-9)
    idx = np.flatnonzero(front)
    if idx.size < MIN_INLIERS:
        return None
    h1, h2 = _hom(rays1[idx]), _hom(rays2[idx])
    n = idx.size
    best_count, best_E = -1, None
    done, needed = 0, RANSAC_HYPOTHESES
    while done < needed:
        H = min(RANSAC_BATCH, needed - done)
        samp = np.argsort(rng.random((H, n)), axis=1)[:, :8]
        E = _eight_point(h1[samp], h2[samp])
        counts = np.sum(sampson_distances(E, h1, h2) <= threshold, axis=1)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best_count, best_E = int(counts[k]), E[k]
            # The usual adaptive stop: enough samples that one of them was all inliers with
            # probability RANSAC_CONFIDENCE, at the inlier ratio found so far.
            p_good = (best_count / n) ** 8
            if p_good >= 1.0:
                needed = 0
            elif p_good > 0.0:
                needed = min(RANSAC_HYPOTHESES, int(math.ceil(
                    math.log(1.0 - RANSAC_CONFIDENCE) / math.log1p(-p_good))))
        done += H
    inl = sampson_distances(best_E[None], h1, h2)[0] <= threshold
    if inl.sum() >= MIN_INLIERS:  # re-fit to all inliers; keep it where it scores no worse
        E2 = _eight_point(h1[inl], h2[inl])
        inl2 = sampson_distances(E2[None], h1, h2)[0] <= threshold
        if inl2.sum() >= inl.sum():
            best_E, inl = E2, inl2
    if inl.sum() < MIN_INLIERS:
        return None
    R, t = _decompose(best_E, h1[inl], h2[inl])
    mask = np.zeros(len(rays1), dtype=bool)
    mask[idx[inl]] = True
    return R, t, mask


def robust_start(problem, threshold_rad: float, seed: int = 0) -> Optional[RobustStart]:
    """The robust start X of ``problem`` (module doc), or None where it cannot be formed (too
    few motions with an essential matrix, or no hand-eye rotation that most of them agree on).
    ``threshold_rad``: the inlier threshold; the RANSAC threshold is its tangent."""
    from .match.checks import fit_handeye_rotation

    rng = np.random.default_rng(seed)
    thr = math.tan(min(float(threshold_rad), math.radians(30.0)))
    M = problem.n_motions
    R_A, masks, used = [], [], []
    counts = np.zeros(M, dtype=np.int64)
    for k in range(M):
        idx = np.flatnonzero(problem.pair_index == k)
        got = essential_ransac(problem.rays1[idx], problem.rays2[idx], thr, rng)
        if got is None:
            continue
        R, _, inl = got
        R_A.append(R)
        masks.append(idx[inl])
        used.append(k)
        counts[k] = int(inl.sum())
    if len(used) < 2:
        return None
    used = np.asarray(used)
    R_B, t_B = problem.R_B, problem.t_B  # properties that invert every pose: once
    fit = fit_handeye_rotation(np.stack(R_A), R_B[used], ROTATION_TOL_DEG, min_pairs=2,
                               seed=seed)
    if fit.R_X is None:
        return None
    RX = fit.R_X
    rows, rhs = [], []
    agree = []
    for j, k in enumerate(used):
        if not fit.consistent[j]:
            continue
        agree.append(int(k))
        idx = masks[j]
        a, b = problem.rays1[idx], problem.rays2[idx]
        RA = RX.T @ R_B[k] @ RX
        u = np.cross(b @ RA.T, a)
        w = 1.0 / np.maximum(np.linalg.norm(u, axis=1), 1e-12)
        v = (u @ RX.T) * w[:, None]  # R_X u, scaled
        rows.append(v @ (R_B[k] - np.eye(3)))
        rhs.append(-v @ t_B[k])
    G, h = np.concatenate(rows), np.concatenate(rhs)
    t, _, rank, _ = np.linalg.lstsq(G, h, rcond=None)
    if rank < 3:
        t = np.zeros(3)
    return RobustStart(X=make_T(RX, t), motions_used=np.asarray(agree, dtype=np.int64),
                       inliers_per_motion=counts,
                       extra={"rotation_median_residual_deg": fit.extra.get("median_residual_deg"),
                              "translation_rank": int(rank)})
