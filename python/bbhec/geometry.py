"""Small rigid-motion helpers (numpy only): rotation forms, rigidity checks, inverses.

Conventions: rotation matrices act on column vectors; quaternions are ordered
**w, x, y, z** (scalar first) and canonicalised to ``w >= 0``; a rotation vector is
``angle * axis`` in radians (the angle-axis vector of ALGORITHM.md §3).
"""
from __future__ import annotations

from typing import Optional

import numpy as np

__all__ = [
    "R_from_rotvecs",
    "right_jacobians",
    "skews",
    "sampson_distances",
    "inv_T",
    "make_T",
    "rotation_angle",
    "transform_difference",
    "rotation_axis",
    "rotvec_from_R",
    "R_from_rotvec",
    "quat_wxyz_from_R",
    "R_from_quat_wxyz",
    "random_rotation",
    "rigid_fault",
    "rotation_fault",
    "axis_angle_between",
]

#: Default tolerance of :func:`rigid_fault`/:func:`rotation_fault` (max abs entry of
#: ``RᵀR − I``, ``|det R − 1|`` and of the last row's deviation from ``[0, 0, 0, 1]``).
RIGID_TOL = 1e-6


def inv_T(T: np.ndarray) -> np.ndarray:
    """Inverse of one (4,4) or a stack (..., 4, 4) of rigid transforms (exact for rigid T)."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The (4,4) transform with rotation ``R`` (3,3) and translation ``t`` (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle(s) in radians, in [0, π], of (3,3) or (...,3,3) rotations.

    Uses ``atan2(|skew part|, trace part)``, which is accurate at small and large angles.
    """
    R = np.asarray(R, dtype=float)
    w = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    s = 0.5 * np.linalg.norm(w, axis=-1)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    return np.arctan2(s, c)


def transform_difference(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(angle of the rotation between A and B in degrees, distance of their translations) of
    two (4, 4) transforms."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    return (float(np.degrees(rotation_angle(A[:3, :3].T @ B[:3, :3]))),
            float(np.linalg.norm(A[:3, 3] - B[:3, 3])))


def rotvec_from_R(R: np.ndarray) -> np.ndarray:
    """Rotation vector ``angle * axis`` (radians) of a (3,3) rotation matrix.

    Robust near 0 and near π (where the axis is read from the symmetric part).
    """
    R = np.asarray(R, dtype=float)
    angle = float(rotation_angle(R))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-6:
        # R ≈ I + [r]x: the skew part is 2 sin(angle) axis ≈ 2 r.
        return 0.5 * w
    if angle < np.pi - 1e-3:
        return angle * w / (2.0 * np.sin(angle))
    # Near π: R + I ≈ 2 a aᵀ (plus a small skew part that fixes the sign).
    # Symmetric part: cos(angle) I + (1 − cos(angle)) a aᵀ.
    S = 0.5 * (R + R.T)
    B = (S - np.cos(angle) * np.eye(3)) / (1.0 - np.cos(angle))  # = a aᵀ
    k = int(np.argmax(np.diag(B)))
    a = B[:, k] / np.sqrt(max(B[k, k], 1e-300))
    if np.dot(a, w) < 0:
        a = -a
    return angle * a / np.linalg.norm(a)


def rotation_axis(R: np.ndarray) -> Optional[np.ndarray]:
    """Unit rotation axis of a (3,3) rotation, or ``None`` for the identity (angle < 1e-12)."""
    r = rotvec_from_R(R)
    n = np.linalg.norm(r)
    if n < 1e-12:
        return None
    return r / n


def R_from_rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues' formula)."""
    r = np.asarray(r, dtype=float).reshape(3)
    theta = np.linalg.norm(r)
    K = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    a = np.sin(theta) / theta
    b = (1.0 - np.cos(theta)) / theta**2
    return np.eye(3) + a * K + b * K @ K


def R_from_rotvecs(w: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) of a stack (n, 3) of rotation vectors (Rodrigues, with the
    series near 0), vectorised: ``R = (1 − bθ²) I + a [w]× + b w wᵀ`` (``[w]×² = w wᵀ − θ² I``),
    written entry by entry, which costs half as much as the matrix products on a few vectors
    and a quarter on thousands."""
    w = np.asarray(w, dtype=float).reshape(-1, 3)
    th2 = w[:, 0] ** 2 + w[:, 1] ** 2 + w[:, 2] ** 2
    th = np.sqrt(th2)
    small = th < 1e-8
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / ths ** 2)
    R = (b[:, None, None] * w[:, :, None]) * w[:, None, :]
    d = 1.0 - b * th2
    aw = a[:, None] * w
    for i in range(3):
        R[:, i, i] += d
    R[:, 0, 1] -= aw[:, 2]
    R[:, 1, 0] += aw[:, 2]
    R[:, 0, 2] += aw[:, 1]
    R[:, 2, 0] -= aw[:, 1]
    R[:, 1, 2] -= aw[:, 0]
    R[:, 2, 1] += aw[:, 0]
    return R


def skews(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[v]×`` (..., 3, 3) of a stack (..., 3) of vectors."""
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return K


def right_jacobians(w: np.ndarray) -> np.ndarray:
    """SO(3)'s right Jacobians (n, 3, 3) of a stack (n, 3) of rotation vectors, the ``J_r`` of
    ``exp([w + dw]×) ≈ exp([w]×) exp([J_r dw]×)`` (``R_from_rotvecs``' exponential):
    ``I − (1 − cos θ)/θ² [w]× + (θ − sin θ)/θ³ [w]×²``, the series near 0."""
    th2 = np.einsum("ni,ni->n", w, w)
    th = np.sqrt(th2)
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / ths ** 2)
    b = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - np.sin(ths)) / ths ** 3)
    K = skews(w)
    return np.eye(3)[None] - a[:, None, None] * K + b[:, None, None] * (K @ K)


def quat_wxyz_from_R(R: np.ndarray) -> np.ndarray:
    """Unit quaternion **(w, x, y, z)** of a (3,3) rotation, canonicalised to ``w >= 0``."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    return q


def R_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion ordered (w, x, y, z) (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation drawn uniformly (Haar measure) from SO(3)."""
    q = rng.normal(size=4)
    return R_from_quat_wxyz(q)


def rotation_fault(R: np.ndarray, tol: float = RIGID_TOL) -> Optional[str]:
    """``None`` if (3,3) ``R`` is a rotation within ``tol``, else a short description."""
    R = np.asarray(R, dtype=float)
    orth = float(np.abs(R.T @ R - np.eye(3)).max())
    if orth > tol:
        return f"rotation part is not orthonormal (max |RᵀR − I| = {orth:.3g} > {tol:g})"
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > tol:
        return f"rotation part has determinant {det:.6g}, not +1 (a reflection)" if det < 0 else (
            f"rotation part has determinant {det:.9g}, not 1 within {tol:g}"
        )
    return None


def rigid_fault(T: np.ndarray, tol: float = RIGID_TOL) -> Optional[str]:
    """``None`` if (4,4) ``T`` is a rigid transform within ``tol``, else a short description."""
    T = np.asarray(T, dtype=float)
    last = T[3]
    dev = float(np.abs(last - np.array([0.0, 0.0, 0.0, 1.0])).max())
    if dev > tol:
        return f"last row is {np.array2string(last, precision=6, separator=', ')}, not [0, 0, 0, 1]"
    return rotation_fault(T[:3, :3], tol)


def axis_angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Angle in radians, in [0, π/2], between two rotation axes (sign-invariant lines)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c = abs(float(np.dot(a, b)) / (np.linalg.norm(a) * np.linalg.norm(b)))
    s = float(np.linalg.norm(np.cross(a, b))) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.arctan2(s, c))


def sampson_distances(E: np.ndarray, h1: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """Sampson distances (first-order geometric error, normalised image units) of
    ``h1ᵀ E h2 = 0`` for (..., 3, 3) matrices E and (n, 3) homogeneous normalised points
    (third coordinate 1): shape (..., n)."""
    E = np.asarray(E, dtype=float)
    Eb = np.einsum("...ij,nj->...ni", E, h2)
    Ea = np.einsum("...ji,nj->...ni", E, h1)
    num = np.einsum("ni,...ni->...n", h1, Eb)
    den = Eb[..., 0] ** 2 + Eb[..., 1] ** 2 + Ea[..., 0] ** 2 + Ea[..., 1] ** 2
    return np.abs(num) / np.sqrt(np.maximum(den, 1e-300))
