"""Refinement that models the robot's pose errors (errors in variables).

On real rigs the robot's reported poses, not the image points, are the main noise (issue 11
measured 1.7-5 px of board reprojection error from the poses where the corners are good to a
fraction of a pixel).  Every correspondence of a motion shares that motion's pose error, so a
plain least-squares fit over correspondences is pulled by whichever motions happen to have
large pose errors and much leverage.  Here each motion's gripper motion gets a correction

    R_B' = R_B exp([φ_k]×),   t_B' = t_B + β_k          (φ_k radians, β_k robot units)

with a Gaussian prior ``φ_k ~ N(0, σ_φ² I)``, ``β_k ~ N(0, σ_β² I)``, and we minimise

    Σ_i ρ(r_i(X, B'_k)² / σ_r²) + Σ_k (|φ_k|²/σ_φ² + |β_k|²/σ_β²)

over X and all corrections, with ``r`` the angular residual of :mod:`bbhec.refine.residuals`.
The images fix 5 of the 6 degrees of freedom of each camera motion, so without the prior X
would be unobservable; the prior decides how much of each motion's inconsistency is blamed on
the robot.  The three scales are estimated from the data by expectation-maximisation
(variance components): ``σ_r²`` from the weighted residuals, ``σ_φ²``, ``σ_β²`` from the
corrections plus their posterior variances, iterated to a fixed point.

The solver is Gauss–Newton with Levenberg damping on the normal equations, the per-motion
6×6 blocks eliminated by the Schur complement (the corrections of a motion touch only its own
residuals), so one step costs O(N) plus O(M) 6×6 solves.  The Jacobian of all corrections is
taken by 12 vectorised residual evaluations (each perturbs every motion's correction at once,
since a residual depends on its own motion only).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from ..geometry import R_from_rotvec, make_T
from .lm import levenberg_marquardt
from .lsq import _rho, _robust_sigma
from .uncertainty import _weights
from .residuals import Residuals, residuals_for

__all__ = ["PoseNoiseRefinement", "refine_pose_noise", "MIN_MOTIONS"]

#: The robot-noise models (this one, :mod:`.viewnoise`, :mod:`.tracksnoise`) need this many
#: motions to estimate the robot's noise scale.
MIN_MOTIONS = 4


@dataclass
class PoseNoiseRefinement:
    """The outcome of :func:`refine_pose_noise`."""

    X: np.ndarray
    #: Estimated noise: image residual σ_r (radians), robot rotation σ_φ (radians) and
    #: translation σ_β (robot units) per motion.
    sigma_r_rad: float
    sigma_rot_rad: float
    sigma_trans: float
    #: (M, 6) the corrections (φ, β) of every motion at the answer ((V, 6), one per view, for
    #: ``per == "view"``).
    corrections: np.ndarray
    iterations: int
    wall_time_s: float
    n_used: int
    #: What each correction belongs to: "motion" (this module) or "view"
    #: (:mod:`bbhec.refine.viewnoise`).
    per: str = "motion"
    #: (6, 6) covariance of X's (ω about the camera axes [rad], δt along the gripper axes),
    #: marginalised over the corrections (and the track points), where the model gives one
    #: (:mod:`bbhec.refine.tracksnoise`), else None.
    covariance_X: Optional[np.ndarray] = None
    #: Robot error groups ("rotation", "translation") the data do not resolve: their sigma is
    #: at its floor, so those parts of the poses are taken as exact
    #: (:func:`bbhec.refine.viewnoise.variance_components`).
    unresolved: tuple = ()

    def to_dict(self) -> dict[str, Any]:
        return {"model": f"robot pose errors per {self.per} (errors in variables)",
                "sigma_image_deg": math.degrees(self.sigma_r_rad),
                "sigma_robot_rotation_deg": math.degrees(self.sigma_rot_rad),
                "sigma_robot_translation": float(self.sigma_trans),
                "largest_correction_deg": float(np.degrees(np.max(np.linalg.norm(
                    self.corrections[:, :3], axis=1), initial=0.0))),
                "unresolved": list(self.unresolved),
                "iterations": int(self.iterations)}


def _inv_blocks(H: np.ndarray) -> np.ndarray:
    """Inverses of a stack of symmetric 6x6 blocks (pseudo-inverse where one is singular)."""
    try:
        return np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(H, hermitian=True)


class _Model:
    def __init__(self, res: Residuals):
        self.res = res
        self.M = res.R_B.shape[0]
        self.R_B0, self.t_B0 = res.R_B.copy(), res.t_B.copy()

    def residuals(self, px: np.ndarray, pb: np.ndarray) -> np.ndarray:
        res = self.res
        res.R_B = self.R_B0 @ np.stack([R_from_rotvec(v) for v in pb[:, :3]])
        res.t_B = self.t_B0 + pb[:, 3:]
        R, t = res.transform(px)
        return res.at(R, t)[0]

    def jacobians(self, px: np.ndarray, pb: np.ndarray, scale: float):
        N = self.res.rays_i.shape[0]
        Jx = np.empty((N, 6))
        Jb = np.empty((N, 6))
        for k in range(6):
            h = 1e-6 if k < 3 else 1e-6 * scale
            d = np.zeros(6)
            d[k] = h
            Jx[:, k] = (self.residuals(px + d, pb) - self.residuals(px - d, pb)) / (2 * h)
            D = np.zeros_like(pb)
            D[:, k] = h
            Jb[:, k] = (self.residuals(px, pb + D) - self.residuals(px, pb - D)) / (2 * h)
        return Jx, Jb


def refine_pose_noise(problem, X0: np.ndarray, mask: Optional[np.ndarray] = None, *,
                      loss: str = "huber", em_rounds: int = 6,
                      gn_iterations: int = 8) -> PoseNoiseRefinement:
    """Refine X from ``X0`` with per-motion robot pose corrections (see the module doc)."""

    start = time.perf_counter()
    sel = np.ones(problem.n_corr, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    res = residuals_for(problem, X0, sel)
    model = _Model(res)
    motion = res.motion
    M = model.M
    scale = res.scale
    px = np.zeros(6)
    pb = np.zeros((M, 6))
    r = model.residuals(px, pb)
    sig_r = max(_robust_sigma(r), 1e-12)
    # Start the robot noise at what would explain the residuals alone (it is re-estimated).
    sig_phi = max(sig_r, 1e-7)
    sig_b = max(1e-3 * scale, 1e-12)
    iters = 0
    present = np.bincount(motion, minlength=M) > 0
    for _ in range(em_rounds):
        lam = 1e-3
        f_scale = 2.0 * sig_r

        def cost(st):
            px_, pb_ = st
            rr = model.residuals(px_, pb_)
            z = (rr / f_scale) ** 2
            return float(np.sum(f_scale ** 2 * _rho(z, loss)) / sig_r ** 2
                         + np.sum(pb_[:, :3] ** 2) / sig_phi ** 2
                         + np.sum(pb_[:, 3:] ** 2) / sig_b ** 2)

        prior = np.array([1 / sig_phi ** 2] * 3 + [1 / sig_b ** 2] * 3)

        def linearise(st):
            px_, pb_ = st
            r = model.residuals(px_, pb_)
            w = _weights(r, loss, f_scale) / sig_r ** 2
            Jx, Jb = model.jacobians(px_, pb_, scale)
            Hxx = (Jx * w[:, None]).T @ Jx
            gx = Jx.T @ (w * r)
            Hxb = np.zeros((M, 6, 6))
            Hbb = np.zeros((M, 6, 6))
            gb = np.zeros((M, 6))
            np.add.at(Hxb, motion, np.einsum("ni,nj->nij", Jx * w[:, None], Jb))
            np.add.at(Hbb, motion, np.einsum("ni,nj->nij", Jb * w[:, None], Jb))
            np.add.at(gb, motion, Jb * (w * r)[:, None])
            Hbb += np.diag(prior)[None]
            gb += pb_ * prior[None]
            blocks["Hbb"] = Hbb

            def solve(lam):
                Hbb_inv = _inv_blocks(Hbb + lam * np.diag(prior)[None])
                S = Hxx + lam * np.diag(np.diag(Hxx) + 1e-300) - np.einsum(
                    "kij,kjl,kml->im", Hxb, Hbb_inv, Hxb)
                rhs = gx - np.einsum("kij,kjl,kl->i", Hxb, Hbb_inv, gb)
                try:
                    dx = -np.linalg.solve(S, rhs)
                except np.linalg.LinAlgError:
                    return None
                db = -np.einsum("kij,kj->ki", Hbb_inv, gb + np.einsum("kji,j->ki", Hxb, dx))
                db[~present] = 0.0
                return (px_ + dx, pb_ + db), bool(np.linalg.norm(dx[:3]) < 1e-12)
            return solve

        blocks: dict = {}
        out = levenberg_marquardt((px, pb), cost, linearise, max_iter=gn_iterations)
        (px, pb), iters = out.state, iters + out.iterations
        Hbb = blocks["Hbb"]
        # EM update of the three scales (posterior variances from the damped-free blocks).
        r = model.residuals(px, pb)
        w = _weights(r, loss, f_scale)
        new_r = math.sqrt(float(np.sum(w * r ** 2) / max(np.sum(w) - 6 - 5 * int(present.sum()), 1)))
        Hbb_inv = _inv_blocks(Hbb)
        post = np.einsum("kii->ki", Hbb_inv)[present]
        m = int(present.sum())
        new_phi = math.sqrt(float((np.sum(pb[present, :3] ** 2) + np.sum(post[:, :3])) / (3 * m)))
        new_b = math.sqrt(float((np.sum(pb[present, 3:] ** 2) + np.sum(post[:, 3:])) / (3 * m)))
        done = (abs(new_r / sig_r - 1) < 0.02 and abs(new_phi / sig_phi - 1) < 0.02
                and abs(new_b / sig_b - 1) < 0.02)
        sig_r, sig_phi, sig_b = max(new_r, 1e-12), max(new_phi, 1e-9), max(new_b, 1e-12 * scale)
        if done:
            break
    R, t = res.transform(px)
    return PoseNoiseRefinement(X=make_T(R, t), sigma_r_rad=sig_r, sigma_rot_rad=sig_phi,
                               sigma_trans=sig_b, corrections=pb, iterations=iters,
                               wall_time_s=time.perf_counter() - start, n_used=int(sel.sum()))
