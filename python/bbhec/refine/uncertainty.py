"""How sure the answer is: 1-sigma of X, its weakest direction, and the next motion that would
shrink it most (issue 9 item 4).

**Covariance.**  Linearise the residuals ``r`` of :mod:`bbhec.refine.residuals` at the reported
X in ``p = (ω, δt)`` (``ω`` about the camera axes, radians; ``δt`` in the gripper frame, robot
units): ``J`` (n × 6).  With the robust loss's weights ``w`` (IRLS weights at the answer) and
``H = Jᵀ W J``:

* Gauss–Newton: ``C_gn = σ̂² H⁻¹``, ``σ̂² = Σ w r² / (n − 6)``.  It assumes independent errors.
* Per-motion cluster ("sandwich") covariance: ``C_cl = H⁻¹ (Σ_k g_k g_kᵀ) H⁻¹ · M/(M − 1)``
  with ``g_k = Σ_{i∈k} w_i r_i J_i``.  All correspondences of a motion share that motion's robot
  pose error, so their residuals are correlated; ``C_cl`` allows any correlation within a
  motion.  With few motions it is itself noisy (rank ≤ M − 1).

The reported 1-sigma per axis is the larger of the two (conservative).  A direction in which
``H`` is (numerically) singular is reported as unobservable (sigma ``inf``).

**Weakest direction.**  The eigenvector of the largest eigenvalue of the rotation block
(about the camera axes) and of the translation block (gripper frame); the weakest overall is
the one that is larger relative to its warning level: :data:`ROTATION_WARN_DEG`, and
:data:`TRANSLATION_WARN_REL` × the largest robot translation of any motion.

**Next motion.**  For candidate relative camera motions (rotations of 15°, 30° or 45° about 13
axis directions in the camera frame, about the scene centre, at the median triangulated depth,
so the scene stays in view), rays are synthesised from the observed rays of the inliers (the
same field of view), their Jacobian ``J_c`` taken at X, and the covariance recomputed as
``(H/σ̂² + J_cᵀJ_c/σ̂²)⁻¹`` (the Gauss–Newton form: a new motion adds information).  The candidate
that shrinks the weakest direction's sigma most is suggested.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from ..geometry import R_from_rotvec
from .residuals import Residuals, residuals_for

__all__ = ["Uncertainty", "uncertainty", "from_covariance", "ROTATION_WARN_DEG", "TRANSLATION_WARN_REL"]

#: A rotation 1-sigma above this (degrees) is reported as poorly observed.
ROTATION_WARN_DEG = 0.05
#: A translation 1-sigma above this fraction of the largest robot translation is poorly observed.
TRANSLATION_WARN_REL = 0.005
#: Candidate rotation angles of the next motion, degrees.
NEXT_ANGLES_DEG = (15.0, 30.0, 45.0)


def _candidate_axes() -> np.ndarray:
    """13 directions, one per ± pair: the 3 axes, 6 face diagonals, 4 space diagonals."""
    out = []
    for v in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -1, 0], [1, 0, 1], [1, 0, -1],
              [0, 1, 1], [0, 1, -1], [1, 1, 1], [1, 1, -1], [1, -1, 1], [-1, 1, 1]):
        v = np.asarray(v, float)
        out.append(v / np.linalg.norm(v))
    return np.array(out)


@dataclass
class Uncertainty:
    """1-sigma of the reported X and where it is weakest."""

    #: (3,) rotation 1-sigma about the camera's x, y, z axes, degrees.
    rotation_deg: np.ndarray
    #: (3,) translation 1-sigma along the gripper's x, y, z axes (T_gripper_cam's frame;
    #: base frame for eye-to-hand), robot units.
    translation: np.ndarray
    #: (6, 6) covariance of (ω [rad], δt [robot units]) (the larger of the two estimates per
    #: entry of the diagonal; off-diagonal from the Gauss–Newton form scaled to it).
    covariance: np.ndarray
    #: Weakest rotation direction: unit axis in the camera frame and its 1-sigma in degrees.
    weakest_rotation_axis: np.ndarray
    weakest_rotation_deg: float
    #: Weakest translation direction: unit vector in the gripper frame and its 1-sigma.
    weakest_translation_axis: np.ndarray
    weakest_translation: float
    #: "rotation" or "translation": the weaker of the two relative to its warning level.
    weakest: str
    #: Warnings: poorly observed or unobservable directions (empty when all is well).
    warnings: list = field(default_factory=list)
    #: The suggested next motion (see the module doc), or None.
    next_motion: Optional[dict] = None
    #: Residual scale σ̂ (radians), correspondences and motions used.
    sigma_rad: float = float("nan")
    n_used: int = 0
    n_motions: int = 0
    units: Optional[str] = None
    #: How the covariance was estimated (written to result.json).
    method: str = "1-sigma: larger of Gauss-Newton and per-motion cluster covariance"

    def to_dict(self) -> dict[str, Any]:
        """The ``uncertainty`` block of result.json (FORMAT.md)."""
        return {
            "rotation_deg": self.rotation_deg.tolist(),
            "rotation_frame": "camera axes (x, y, z)",
            "translation": self.translation.tolist(),
            "translation_frame": "gripper axes (x, y, z) of X's translation",
            "weakest": self.weakest,
            "weakest_rotation": {"axis_camera": self.weakest_rotation_axis.tolist(),
                                 "sigma_deg": self.weakest_rotation_deg},
            "weakest_translation": {"axis": self.weakest_translation_axis.tolist(),
                                    "sigma": self.weakest_translation},
            "warnings": list(self.warnings),
            "next_motion": self.next_motion,
            "residual_sigma_deg": math.degrees(self.sigma_rad),
            "method": self.method,
            "correspondences": int(self.n_used),
            "motions": int(self.n_motions),
        }

    def summary_lines(self) -> list[str]:
        u = self.units or "robot units"
        r, t = self.rotation_deg, self.translation
        lines = [f"  1-sigma rotation about camera x/y/z: {r[0]:.3g}°, {r[1]:.3g}°, {r[2]:.3g}°; "
                 f"translation x/y/z: {t[0]:.3g}, {t[1]:.3g}, {t[2]:.3g} {u}"]
        a = self.weakest_rotation_axis if self.weakest == "rotation" else self.weakest_translation_axis
        s = (f"{self.weakest_rotation_deg:.3g}°" if self.weakest == "rotation"
             else f"{self.weakest_translation:.3g} {u}")
        frame = "camera" if self.weakest == "rotation" else "gripper"
        lines.append(f"  weakest direction: {self.weakest} along ({a[0]:+.2f}, {a[1]:+.2f}, "
                     f"{a[2]:+.2f}) ({frame} frame), 1-sigma {s}")
        if self.next_motion is not None:
            n = self.next_motion
            ax = n["axis_camera"]
            lines.append(f"  next motion that shrinks it most: rotate the camera {n['angle_deg']:.0f}° "
                         f"about its axis ({ax[0]:+.2f}, {ax[1]:+.2f}, {ax[2]:+.2f}) around the "
                         f"scene {n['scene_depth']:.3g} {u} ahead -> 1-sigma {n['sigma_before']:.3g} "
                         f"-> {n['sigma_after']:.3g}")
        for w in self.warnings:
            lines.append(f"  warning: {w}")
        return lines


def _weights(r: np.ndarray, loss: str, f_scale: float) -> np.ndarray:
    """IRLS weights ρ'(z) at z = (r/s)² of scipy's losses."""
    z = (r / f_scale) ** 2
    if loss == "linear":
        return np.ones_like(z)
    if loss == "huber":
        return np.where(z <= 1, 1.0, 1.0 / np.sqrt(np.maximum(z, 1e-300)))
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1 + z)
    if loss == "cauchy":
        return 1.0 / (1 + z)
    if loss == "arctan":
        return 1.0 / (1 + z ** 2)
    raise ValueError(loss)


def _scene(res: Residuals, X: np.ndarray) -> tuple[float, np.ndarray]:
    """Median depth of the triangulated inliers in camera i (robot units) and their rays."""
    R, t = X[:3, :3], X[:3, 3]
    b = res.rays_i @ R.T
    c = np.einsum("nij,nj->ni", res.RB_c, res.rays_j @ R.T)
    tau = (np.einsum("mij,j->mi", res.R_B - np.eye(3), t) + res.t_B)[res.motion]
    # Midpoint triangulation: lam b − mu c ≈ tau.
    bb, cc, bc = 1.0, 1.0, np.einsum("ni,ni->n", b, c)
    bt, ct = np.einsum("ni,ni->n", b, tau), np.einsum("ni,ni->n", c, tau)
    den = bb * cc - bc ** 2
    ok = den > 1e-6
    lam = np.where(ok, (bt * cc - ct * bc) / np.where(ok, den, 1.0), np.nan)
    good = ok & (lam > 0) & np.isfinite(lam)
    depth = float(np.median(lam[good])) if good.any() else float("nan")
    return depth, res.rays_i[good] if good.any() else res.rays_i


def _next_motion(res: Residuals, X: np.ndarray, info: np.ndarray, sigma: float, kind: str,
                 warn_t: float) -> Optional[dict]:
    depth, rays = _scene(res, X)
    if not (math.isfinite(depth) and depth > 0) or rays.shape[0] == 0:
        return None
    rng = np.random.default_rng(0)
    if rays.shape[0] > 200:
        rays = rays[rng.choice(rays.shape[0], 200, replace=False)]
    cos_fov = float(np.min(rays[:, 2]))
    P = rays * depth                                      # scene points in camera i
    centre = np.array([0.0, 0.0, depth])
    R, t = X[:3, :3], X[:3, 3]
    Xinv_R, Xinv_t = R.T, -R.T @ t

    def weakest_sigma(cov: np.ndarray) -> float:
        blk = cov[:3, :3] if kind == "rotation" else cov[3:, 3:]
        ev = float(np.max(np.linalg.eigvalsh(0.5 * (blk + blk.T))))
        s = math.sqrt(max(ev, 0.0))
        return math.degrees(s) if kind == "rotation" else s

    try:
        base_cov = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return None
    before = weakest_sigma(base_cov)
    best = None
    for axis in _candidate_axes():
        for ang in NEXT_ANGLES_DEG:
            RA = R_from_rotvec(math.radians(ang) * axis)     # camera j -> camera i
            tA = centre - RA @ centre                         # rotation about the scene centre
            Pj = (P - tA) @ RA                                # RA^T (P - tA)
            n = np.linalg.norm(Pj, axis=1)
            keep = (Pj[:, 2] > 0) & (Pj[:, 2] / np.maximum(n, 1e-300) >= cos_fov)
            if keep.sum() < 10:
                continue
            # Gripper motion B = X A X^-1 (gripper j -> gripper i).
            RBc = R @ RA @ Xinv_R
            tBc = R @ (RA @ Xinv_t + tA) + t
            cand = Residuals(rays[keep], Pj[keep] / n[keep, None], np.zeros(int(keep.sum()), np.int64),
                             RBc[None], tBc[None], R, t)
            Jc = cand.jacobian(np.zeros(6))
            try:
                cov = np.linalg.inv(info + Jc.T @ Jc / sigma ** 2)
            except np.linalg.LinAlgError:
                continue
            after = weakest_sigma(cov)
            if best is None or after < best["sigma_after"] - 1e-15:
                best = {"axis_camera": axis.tolist(), "angle_deg": ang,
                        "axis_gripper": (R @ axis).tolist(), "scene_depth": depth,
                        "sigma_before": before, "sigma_after": after, "direction": kind}
    return best


#: result.json ``uncertainty.method`` when a refinement model's own covariance is reported.
MODEL_COVARIANCE_METHOD = ("1-sigma: the refinement model's covariance of X, marginalised over "
                           "its other unknowns, at its estimated noise levels")


def uncertainty(problem, X: np.ndarray, mask: Optional[np.ndarray] = None, *, loss: str = "linear",
                f_scale: float = 1.0, suggest: bool = True,
                covariance: Optional[np.ndarray] = None,
                method: Optional[str] = None) -> Uncertainty:
    """1-sigma of X from the residuals of the correspondences in ``mask`` (see the module doc).

    ``covariance``: a (6, 6) covariance of X (ω about the camera axes [rad], δt along the
    gripper axes) from the refinement model that gave X (the tracks model with per-view robot
    errors, :mod:`bbhec.refine.tracksnoise`); it is then reported instead of the pairwise one,
    and the next motion is scored as the information it adds to it.  Measured on synthetic
    chains with robot noise: that covariance's RMS of error over sigma is 0.6-1.1 per axis,
    the pairwise one's at the same X 0.1-0.2 (five to ten times too large).  ``method``: how
    that covariance was found (result.json ``uncertainty.method``; default
    :data:`MODEL_COVARIANCE_METHOD`)."""
    res = residuals_for(problem, X, mask)
    r, ok = res.at(res.R0, res.t0)
    J = res.jacobian(np.zeros(6))[ok]
    r = r[ok]
    motion = res.motion[ok]
    w = _weights(r, loss, f_scale)
    n = r.size
    H = (J * w[:, None]).T @ J
    sigma2 = float(np.sum(w * r ** 2) / max(n - 6, 1))
    sigma = math.sqrt(max(sigma2, 1e-300))
    scale = res.scale
    warnings: list[str] = []
    # Scale the translation columns so that H's conditioning compares like with like.
    D = np.diag([1.0, 1.0, 1.0, scale, scale, scale])
    Hs = D @ H @ D
    ev, V = np.linalg.eigh(0.5 * (Hs + Hs.T))
    singular = ev <= max(ev.max(), 1e-300) * 1e-12
    if singular.any():
        for k in np.flatnonzero(singular):
            v = V[:, k]
            part = "rotation" if np.linalg.norm(v[:3]) >= np.linalg.norm(v[3:]) else "translation"
            d = v[:3] if part == "rotation" else v[3:]
            d = d / max(float(np.linalg.norm(d)), 1e-300)
            warnings.append(f"the {part} is unobservable along ({d[0]:+.2f}, {d[1]:+.2f}, "
                            f"{d[2]:+.2f}) from these motions: add motions that rotate about "
                            "other axes and translate the gripper")
        inv_s = np.where(singular, 0.0, 1.0 / np.where(singular, 1.0, ev))
        Hinv = D @ (V * inv_s) @ V.T @ D
    else:
        Hinv = D @ (V / ev) @ V.T @ D
    C_gn = sigma2 * Hinv
    motions = np.unique(motion)
    M = motions.size
    meat = np.zeros((6, 6))
    for k in motions:
        g = (J[motion == k] * (w[motion == k] * r[motion == k])[:, None]).sum(axis=0)
        meat += np.outer(g, g)
    C_cl = Hinv @ meat @ Hinv * (M / max(M - 1, 1))
    var = np.maximum(np.diag(C_gn), np.diag(C_cl))
    ratio = np.sqrt(var / np.maximum(np.diag(C_gn), 1e-300))
    C = C_gn * np.outer(ratio, ratio)
    if singular.any():
        for k in np.flatnonzero(singular):
            big = np.abs(V[:, k]) > 0.1
            var = np.where(big, np.inf, var)
    info = H / sigma2
    if covariance is not None and not singular.any():
        C = np.asarray(covariance, dtype=float)
        var = np.diag(C).copy()
        try:
            info = np.linalg.inv(C)
        except np.linalg.LinAlgError:
            info = H / sigma2
    u = from_covariance(C, var, scale=scale, units=problem.units, warnings=warnings,
                        method=(method or MODEL_COVARIANCE_METHOD) if covariance is not None
                        and not singular.any() else None)
    wr, wt, kind = u.weakest_rotation_deg, u.weakest_translation, u.weakest
    warn_t = TRANSLATION_WARN_REL * scale
    nxt = None
    if suggest and not singular.any():
        nxt = _next_motion(res, X, info, sigma, kind, warn_t)
        if nxt is not None:
            # The candidate's gain is computed in the Gauss–Newton form; apply its ratio to the
            # reported (conservative) sigma of the weakest direction.
            reported = wr if kind == "rotation" else wt
            gain = nxt["sigma_after"] / max(nxt["sigma_before"], 1e-300)
            nxt["sigma_before"], nxt["sigma_after"] = reported, reported * gain
    u.next_motion, u.sigma_rad, u.n_used, u.n_motions = nxt, sigma, n, M
    return u


def from_covariance(C: np.ndarray, var: Optional[np.ndarray] = None, *, scale: float,
                    units: Optional[str], warnings: Optional[list] = None,
                    method: Optional[str] = None) -> Uncertainty:
    """An :class:`Uncertainty` from a 6×6 covariance of (ω about the camera axes [rad], δt
    along the gripper axes): per-axis 1-sigma (from ``var`` when given, else C's diagonal; inf
    marks an unobservable axis), the weakest directions, and the poorly-observed warnings
    (``scale``: the largest robot translation, for the translation's warning level)."""
    C = np.asarray(C, dtype=float)
    var = np.diag(C).copy() if var is None else np.asarray(var, dtype=float)
    warnings = list(warnings or [])
    rot = np.degrees(np.sqrt(np.maximum(var[:3], 0.0)))
    tr = np.sqrt(np.maximum(var[3:], 0.0))
    ev_r, V_r = np.linalg.eigh(0.5 * (C[:3, :3] + C[:3, :3].T))
    ev_t, V_t = np.linalg.eigh(0.5 * (C[3:, 3:] + C[3:, 3:].T))
    wr_axis, wr = V_r[:, -1], math.degrees(math.sqrt(max(ev_r[-1], 0.0)))
    wt_axis, wt = V_t[:, -1], math.sqrt(max(ev_t[-1], 0.0))
    if not np.all(np.isfinite(rot)):
        wr = float("inf")
    if not np.all(np.isfinite(tr)):
        wt = float("inf")
    warn_t = TRANSLATION_WARN_REL * scale
    kind = "rotation" if wr / ROTATION_WARN_DEG >= wt / max(warn_t, 1e-300) else "translation"
    u = units or "robot units"
    if math.isfinite(wr) and wr > ROTATION_WARN_DEG:
        warnings.append(f"rotation poorly observed: 1-sigma {wr:.3g}° about camera axis "
                        f"({wr_axis[0]:+.2f}, {wr_axis[1]:+.2f}, {wr_axis[2]:+.2f}) "
                        f"(warning level {ROTATION_WARN_DEG:g}°)")
    if math.isfinite(wt) and wt > warn_t:
        warnings.append(f"translation poorly observed: 1-sigma {wt:.3g} {u} along "
                        f"({wt_axis[0]:+.2f}, {wt_axis[1]:+.2f}, {wt_axis[2]:+.2f}) (warning level "
                        f"{warn_t:.3g} {u} = {TRANSLATION_WARN_REL:g} x the largest robot "
                        "translation)")
    out = Uncertainty(rotation_deg=rot, translation=tr, covariance=C,
                      weakest_rotation_axis=wr_axis, weakest_rotation_deg=wr,
                      weakest_translation_axis=wt_axis, weakest_translation=wt, weakest=kind,
                      warnings=warnings, units=units)
    if method is not None:
        out.method = method
    return out
