"""Natural-feature correspondences: SIFT, Lowe's ratio test, mutual check, essential-matrix RANSAC.

Per pair (i, j):

1. SIFT keypoints/descriptors of both images (computed once per image);
2. 2-NN matching both ways; a match i->j is kept when it passes Lowe's ratio test
   (best / second-best distance < ``ratio``) and is mutual (the best match of the j keypoint is
   the same i keypoint);
3. keypoints are undistorted to normalised coordinates (the camera model of the input file);
4. ``cv2.findEssentialMat`` with RANSAC on the normalised points (identity camera matrix, so the
   threshold is ``ransac_px / focal``) drops gross mismatches, and ``cv2.recoverPose`` gives
   the relative rotation and keeps the inliers in front of both cameras;
5. of the inliers, the ``max_matches`` with the smallest Sampson distance to the recovered
   model are kept (files stay small; the L∞ solver's cost grows with N, and its objective is the
   *largest* error, so the most self-consistent matches are the ones worth keeping: on the
   rendered test scenes this lowers the 99th percentile of the epipolar error under the true X
   from ~1 px to ~0.3 px).

Convention check (covered by the tests): ``recoverPose(E, p1, p2)`` with ``p1`` from view i and
``p2`` from view j returns ``R, t`` with ``X_j = R X_i + t`` (camera-i coordinates to camera-j
coordinates), so FORMAT.md's ``R_cam_rel`` (camera-j directions to camera-i) is ``R.T``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..geometry import sampson_distances
from ._common import require_cv2

__all__ = ["Features", "detect_features", "match_descriptors", "essential_filter", "PairMatch"]


@dataclass
class Features:
    """Keypoints of one image: pixel positions (K, 2) and SIFT descriptors (K, 128) float32."""

    uv: np.ndarray
    desc: np.ndarray
    norm: Optional[np.ndarray] = None  # undistorted normalised coordinates (K, 2)


def detect_features(gray: np.ndarray, max_features: int = 4000, contrast: float = 0.02,
                    clahe: bool = True, mask: Optional[np.ndarray] = None) -> Features:
    """SIFT on one grayscale image (``max_features`` = 0 keeps all, else the strongest).

    ``clahe``: detect on a contrast-equalised copy (CLAHE), which finds more repeatable
    keypoints in dark or low-contrast images (measured on koide_calib_a: about 20 % more
    RANSAC inliers); ``contrast`` is SIFT's contrastThreshold (OpenCV's default is 0.04).
    Keypoint positions refer to the input image either way.
    """
    cv2 = require_cv2()
    if clahe:
        gray = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)).apply(gray)
    sift = cv2.SIFT_create(nfeatures=int(max_features), contrastThreshold=float(contrast))
    kps, desc = sift.detectAndCompute(gray, mask)
    if desc is None or len(kps) == 0:
        return Features(uv=np.zeros((0, 2)), desc=np.zeros((0, 128), np.float32))
    uv = np.array([kp.pt for kp in kps], dtype=np.float64)
    return Features(uv=uv, desc=np.asarray(desc, dtype=np.float32))


def match_descriptors(d1: np.ndarray, d2: np.ndarray, ratio: float = 0.8, block: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """Mutual 2-NN matches passing Lowe's ratio test (exact, L2).

    Returns ``(idx (K, 2) int64, ratio (K,))``: rows ``(a, b)`` index ``d1``/``d2``, sorted by
    increasing ratio (best first).  One matrix of squared distances (a BLAS product, in row
    blocks of ``block``) serves both directions: the 2 nearest in ``d2`` of every ``d1`` row and
    the nearest in ``d1`` of every ``d2`` row; this is several times faster than two
    ``BFMatcher.knnMatch`` calls.
    """
    d1 = np.asarray(d1, dtype=np.float32)
    d2 = np.asarray(d2, dtype=np.float32)
    n1, n2 = len(d1), len(d2)
    if n1 < 1 or n2 < 2:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    sq2 = np.einsum("ij,ij->i", d2, d2)
    best1 = np.empty(n1, np.int64)
    dist1 = np.empty(n1)
    dist2 = np.empty(n1)
    col_min = np.full(n2, np.inf, dtype=np.float32)
    for s in range(0, n1, block):
        a = d1[s : s + block]
        D = (np.einsum("ij,ij->i", a, a)[:, None] + sq2[None, :]) - 2.0 * (a @ d2.T)
        np.maximum(D, 0.0, out=D)
        r_idx = np.arange(len(a))
        m1 = D.argmin(axis=1)
        v1 = D[r_idx, m1]
        np.minimum(col_min, D.min(axis=0), out=col_min)
        D[r_idx, m1] = np.inf
        v2 = D.min(axis=1)
        best1[s : s + len(a)] = m1
        dist1[s : s + len(a)] = v1
        dist2[s : s + len(a)] = v2
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.sqrt(dist1) / np.sqrt(dist2)
    rows = np.arange(n1)
    # Mutual: the d1 row is also the nearest of its d2 match (its distance is the column minimum).
    ok = (dist2 > 0) & (r < ratio) & (dist1 <= col_min[best1])
    idx = np.stack([rows[ok], best1[ok]], axis=1).astype(np.int64)
    rat = r[ok]
    order = np.argsort(rat, kind="stable")
    return idx[order], rat[order]


@dataclass
class PairMatch:
    """Result of the geometric filter of one pair."""

    inliers: np.ndarray  # (K,) bool over the input matches: RANSAC inlier and in front of both cameras
    R: Optional[np.ndarray] = None  # recoverPose's R (camera-i -> camera-j)
    t: Optional[np.ndarray] = None  # its unit translation
    reason: str = ""  # why no model was found (empty when R is set)
    residual: Optional[np.ndarray] = None  # (K,) Sampson distance to the recovered model (normalised units)
    extra: dict = field(default_factory=dict)


def essential_filter(
    n1: np.ndarray,
    n2: np.ndarray,
    threshold_norm: float,
    prob: float = 0.9999,
    max_iters: int = 10000,
    seed: int = 0,
) -> PairMatch:
    """RANSAC essential matrix + cheirality on normalised points of views i (n1) and j (n2)."""
    cv2 = require_cv2()
    n = len(n1)
    none = np.zeros(n, bool)
    if n < 5:
        return PairMatch(inliers=none, reason=f"{n} matches (< 5 for an essential matrix)")
    p1 = np.ascontiguousarray(n1, dtype=np.float64).reshape(-1, 1, 2)
    p2 = np.ascontiguousarray(n2, dtype=np.float64).reshape(-1, 1, 2)
    I3 = np.eye(3)
    cv2.setRNGSeed(int(seed))
    # USAC_ACCURATE (graph-cut RANSAC with local optimisation, OpenCV >= 4.5) finds more inliers
    # than plain RANSAC and needs far fewer iterations at low inlier ratios; plain RANSAC otherwise.
    method = getattr(cv2, "USAC_ACCURATE", cv2.RANSAC)
    E, mask = cv2.findEssentialMat(p1, p2, I3, method=method, prob=prob, threshold=float(threshold_norm),
                                   maxIters=int(max_iters))
    if E is None or mask is None or E.shape[0] < 3:
        return PairMatch(inliers=none, reason="no essential matrix found")
    # Several solutions may be stacked (3k x 3); choose the one with the most cheiral inliers.
    best = None
    for s in range(E.shape[0] // 3):
        Es = E[3 * s : 3 * s + 3]
        m_in = mask.copy()
        # distanceThresh: recoverPose's default (50 baselines) would drop distant points, which
        # are valid correspondences (they constrain the rotation); keep them up to 1e4.
        cnt, R, t, m_out = cv2.recoverPose(Es, p1, p2, I3, 1e4, mask=m_in)[:4]
        if best is None or cnt > best[0]:
            best = (cnt, R, t, m_out)
    cnt, R, t, m_out = best
    inl = (m_out.reshape(-1) > 0) & (mask.reshape(-1) > 0)
    if int(inl.sum()) < 5:
        return PairMatch(inliers=inl, reason="fewer than 5 RANSAC inliers in front of both cameras")
    R = np.asarray(R, float)
    t = np.asarray(t, float).reshape(3)
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    return PairMatch(inliers=inl, R=R, t=t, residual=sampson(tx @ R, n1, n2),
                     extra={"ransac_inliers": int((mask.reshape(-1) > 0).sum())})


def sampson(E: np.ndarray, n1: np.ndarray, n2: np.ndarray) -> np.ndarray:
    """Sampson distance (first-order geometric error, normalised units) of ``x2ᵀ E x1 = 0``."""
    h1 = np.concatenate([n1, np.ones((len(n1), 1))], axis=1)
    h2 = np.concatenate([n2, np.ones((len(n2), 1))], axis=1)
    return sampson_distances(E, h2, h1)
