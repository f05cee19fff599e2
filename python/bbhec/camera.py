"""Pinhole camera with OpenCV's distortion model, and its exact inverse (numpy only).

Model (OpenCV ``projectPoints``, coefficients ``k1 k2 p1 p2 [k3 [k4 k5 k6]]``): for a
normalised, undistorted image point ``(x, y)`` with ``r² = x² + y²``::

    g  = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)
    x' = x g + 2 p1 x y + p2 (r² + 2 x²)
    y' = y g + p1 (r² + 2 y²) + 2 p2 x y
    (u, v, 1)ᵀ = K (x', y', 1)ᵀ

:func:`undistort_points` inverts it: OpenCV's fixed-point iteration (the one of
``cv2.undistortPoints``, so the same root is selected) followed by Newton steps with the
analytic Jacobian until the distorted point reproduces the input to ~1e-15.  This equals
``cv2.undistortPoints`` run to convergence (its default stops after 5 iterations, which is
not converged for strong distortion).  One difference: OpenCV ignores the skew ``K[0, 1]``;
here K is inverted exactly, skew included (cameras with skew are rare; with zero skew the
results agree).
"""
from __future__ import annotations

from typing import Optional

import numpy as np

__all__ = ["DIST_LENGTHS", "distort_points", "undistort_points", "pixels_to_normalised", "normalised_to_pixels"]

#: Accepted lengths of the distortion vector: k1 k2 p1 p2 / + k3 / + k4 k5 k6.
DIST_LENGTHS = (4, 5, 8)


def _coeffs(dist: Optional[np.ndarray]) -> np.ndarray:
    k = np.zeros(8)
    if dist is not None:
        d = np.asarray(dist, dtype=float).reshape(-1)
        if d.size not in DIST_LENGTHS:
            raise ValueError(f"distortion vector must have {DIST_LENGTHS} entries, got {d.size}")
        k[: d.size] = d
    return k


def _distort(x: np.ndarray, y: np.ndarray, k: np.ndarray, jacobian: bool = False):
    k1, k2, p1, p2, k3, k4, k5, k6 = k
    r2 = x * x + y * y
    a = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    b = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
    g = a / b
    xd = x * g + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * g + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    if not jacobian:
        return xd, yd
    da = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    db = k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2)
    dg = (da * b - a * db) / (b * b)  # d g / d r²
    j11 = g + 2.0 * x * x * dg + 2.0 * p1 * y + 6.0 * p2 * x
    j12 = 2.0 * x * y * dg + 2.0 * p1 * x + 2.0 * p2 * y
    j21 = 2.0 * x * y * dg + 2.0 * p1 * x + 2.0 * p2 * y
    j22 = g + 2.0 * y * y * dg + 6.0 * p1 * y + 2.0 * p2 * x
    return xd, yd, (j11, j12, j21, j22)


def distort_points(xy: np.ndarray, dist: Optional[np.ndarray]) -> np.ndarray:
    """Apply the distortion model to (N, 2) normalised undistorted points."""
    xy = np.asarray(xy, dtype=float)
    xd, yd = _distort(xy[:, 0], xy[:, 1], _coeffs(dist))
    return np.stack([xd, yd], axis=1)


def normalised_to_pixels(xy: np.ndarray, K: np.ndarray, dist: Optional[np.ndarray] = None) -> np.ndarray:
    """Project (N, 2) normalised undistorted points to (N, 2) pixels: distort, then apply K."""
    xd = distort_points(xy, dist)
    h = np.column_stack([xd, np.ones(len(xd))]) @ np.asarray(K, dtype=float).T
    return h[:, :2] / h[:, 2:3]


def pixels_to_normalised(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Apply K⁻¹ to (N, 2) pixels: normalised but still distorted coordinates (N, 2)."""
    uv = np.asarray(uv, dtype=float)
    h = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(np.asarray(K, dtype=float)).T
    return h[:, :2] / h[:, 2:3]


def undistort_points(
    uv: np.ndarray,
    K: np.ndarray,
    dist: Optional[np.ndarray] = None,
    *,
    max_newton: int = 50,
    tol: float = 1e-15,
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) -> undistorted normalised coordinates (N, 2) (like cv2.undistortPoints).

    Returns ``(xy, residual)`` where ``residual[i]`` is the max-norm distance between the
    re-distorted ``xy[i]`` and the distorted normalised input (≈1e-16 when converged); the
    caller decides what residual is acceptable.
    """
    x0y0 = pixels_to_normalised(uv, K)
    k = _coeffs(dist)
    x0 = x0y0[:, 0].copy()
    y0 = x0y0[:, 1].copy()
    if not np.any(k):
        return x0y0, np.zeros(len(x0))
    k1, k2, p1, p2, k3, k4, k5, k6 = k
    x = x0.copy()
    y = y0.copy()
    # OpenCV's fixed-point iteration (cvUndistortPointsInternal), 5 rounds as its default.
    for _ in range(5):
        r2 = x * x + y * y
        icdist = (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))) / (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3)))
        bad = icdist < 0
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        xn = (x0 - dx) * icdist
        yn = (y0 - dy) * icdist
        # OpenCV falls back to the distorted input where the model turns negative.
        x = np.where(bad, x0, xn)
        y = np.where(bad, y0, yn)
    # Newton on distort(x, y) = (x0, y0), per point (2x2 systems).
    scale = np.maximum(1.0, np.abs(x0y0).max(axis=1))
    for _ in range(max_newton):
        xd, yd, (j11, j12, j21, j22) = _distort(x, y, k, jacobian=True)
        rx = xd - x0
        ry = yd - y0
        res = np.maximum(np.abs(rx), np.abs(ry))
        if np.all(res <= tol * scale):
            break
        det = j11 * j22 - j12 * j21
        ok = np.abs(det) > 1e-300
        sdet = np.where(ok, det, 1.0)
        stepx = np.where(ok, (j22 * rx - j12 * ry) / sdet, 0.0)
        stepy = np.where(ok, (-j21 * rx + j11 * ry) / sdet, 0.0)
        x = x - stepx
        y = y - stepy
    xd, yd = _distort(x, y, k)
    res = np.maximum(np.abs(xd - x0), np.abs(yd - y0))
    res = np.where(np.isfinite(res), res, np.inf)
    return np.stack([x, y], axis=1), res
