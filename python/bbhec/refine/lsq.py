"""Robust least-squares refinement of X started at the certified L∞ optimum (issue 9 item 3).

The L∞ optimum is decided by the worst correspondence; with many correspondences the
statistically efficient answer minimises a sum over all of them.  We minimise

    Σ_i ρ(r_i(p)² / s²) · s²          over p = (ω, δt),  R = R_L∞ exp([ω]×),  t = t_L∞ + δt

with ``r`` the smooth first-order angular error of :mod:`bbhec.refine.residuals` (equal to the
exact error of ALGORITHM.md §2 to ~1e-6 relative on the shared real sets), over the inliers
only, by scipy's trust-region reflective ``least_squares``.  ``ρ`` is a robust loss
(default ``"huber"`` after outlier removal, where the data are inliers; ``"cauchy"`` when no
threshold removed anything, so that gross errors still get little weight), and ``s`` is the
inlier scale ``1.4826 · median|r|`` at the start (a robust σ of the residuals), times
``loss_scale`` (default 2: the loss is quadratic within about 2σ).

The refined X can have a larger max error than the L∞ optimum (it minimises another cost):
both are reported, and the certified lower bound holds for every X.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from ..geometry import make_T
from .residuals import residuals_for

__all__ = ["Refinement", "refine", "LOSSES"]

#: Robust losses accepted (scipy.optimize.least_squares names).
LOSSES = ("linear", "huber", "soft_l1", "cauchy", "arctan")


@dataclass
class Refinement:
    """The outcome of :func:`refine`."""

    #: (4, 4) refined X.
    X: np.ndarray
    #: The loss used and its scale ``s`` (radians).
    loss: str
    f_scale_rad: float
    #: Robust σ of the residuals at the start and at the end (1.4826 · median |r|), radians.
    sigma_start_rad: float
    sigma_rad: float
    #: Robust cost ``½ Σ ρ`` at the start and at the end (radians², as scipy defines it).
    cost_start: float
    cost: float
    #: Function evaluations, scipy's status and message, wall time.
    evaluations: int
    status: int
    message: str
    wall_time_s: float
    #: Number of correspondences the refinement used.
    n_used: int
    #: Rotation (degrees) and translation (robot units) moved from the start.
    moved_rotation_deg: float
    moved_translation: float
    #: The second stage that modelled the robot's pose errors
    #: (:class:`bbhec.refine.posenoise.PoseNoiseRefinement`), when it ran; X is then its X.
    pose_noise: Any = None
    #: How ``refine_model="auto"`` chose the noise model
    #: (:class:`bbhec.refine.select.ModelChoice`), when it ran.
    model_choice: Any = None
    #: The second stage over tracks (:class:`bbhec.refine.tracks.TracksRefinement`), when it
    #: ran; X is then its X.
    tracks: Any = None
    #: The block jackknife that sized the stated 1-sigma of the tracks-view-noise X
    #: (:class:`bbhec.jackknife.JackknifeResult`, :mod:`bbhec.refine.jackknife`), when it ran.
    jackknife: Any = None
    #: Why the refined X was not reported (the solve then reports the certified L∞ optimum;
    #: :func:`implausible`), else None.
    rejected: Optional[str] = None

    def to_dict(self) -> dict[str, Any]:
        """The ``refined`` block of result.json (FORMAT.md)."""
        d = {
            "method": "robust least squares of the first-order angular error (scipy trf)"
                      + (f", then {self.pose_noise.to_dict()['model']}" if self.pose_noise else "")
                      + (f", then {self.tracks.to_dict()['model']}" if self.tracks else ""),
            "X": np.asarray(self.X, dtype=float).tolist(),
            "loss": self.loss,
            "f_scale_deg": float(np.degrees(self.f_scale_rad)),
            "sigma_start_deg": float(np.degrees(self.sigma_start_rad)),
            "sigma_deg": float(np.degrees(self.sigma_rad)),
            "cost_start": float(self.cost_start),
            "cost": float(self.cost),
            "iterations": int(self.evaluations),
            "status": int(self.status),
            "message": self.message,
            "correspondences": int(self.n_used),
            "moved_rotation_deg": float(self.moved_rotation_deg),
            "moved_translation": float(self.moved_translation),
            "wall_time_s": float(self.wall_time_s),
        }
        if self.rejected is not None:
            d["rejected"] = self.rejected
        if self.pose_noise is not None:
            d["pose_noise"] = self.pose_noise.to_dict()
        if self.jackknife is not None:
            d["jackknife"] = self.jackknife.to_dict()
        if self.model_choice is not None:
            d["model_choice"] = self.model_choice.to_dict()
        if self.tracks is not None:
            d["tracks"] = self.tracks.to_dict()
        return d


def implausible(X: np.ndarray, t_max: float, units: str = "") -> Optional[str]:
    """Why a refined X cannot be reported, or None: it is not finite, or its translation lies
    outside the box ``|t|∞ <= t_max`` that the certificate covers.  A refinement leaves the box
    only along directions that its inliers do not observe (the cost is flat there), so what it
    found is not an answer (seen on images paired with other images' poses: |t| = 9.7e9 m)."""
    X = np.asarray(X, float)
    if not np.all(np.isfinite(X)):
        return "its X is not finite"
    t = float(np.max(np.abs(X[:3, 3])))
    if math.isfinite(t_max) and t > t_max:
        u = f" {units}" if units else ""
        return (f"its translation |t|∞ = {t:.4g}{u} lies outside the certified box |t|∞ <= {t_max:.4g}{u}: the "
                "inliers do not observe the translation there")
    return None


def _robust_sigma(r: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(r))) if r.size else 0.0


def _rho(z: np.ndarray, loss: str) -> np.ndarray:
    """scipy's ρ(z) for z = (r/s)²."""
    if loss == "linear":
        return z
    if loss == "huber":
        return np.where(z <= 1, z, 2 * np.sqrt(z) - 1)
    if loss == "soft_l1":
        return 2 * (np.sqrt(1 + z) - 1)
    if loss == "cauchy":
        return np.log1p(z)
    if loss == "arctan":
        return np.arctan(z)
    raise ValueError(f"unknown loss {loss!r}; expected one of {', '.join(LOSSES)}")


def robust_cost(r: np.ndarray, loss: str, f_scale: float) -> float:
    """``½ Σ s² ρ((r/s)²)`` (scipy's cost)."""
    return float(0.5 * f_scale ** 2 * np.sum(_rho((r / f_scale) ** 2, loss)))


def refine(problem, X0: np.ndarray, mask: Optional[np.ndarray] = None, *, loss: str = "huber",
           loss_scale: float = 2.0, max_evaluations: int = 200) -> Refinement:
    """Refine X from ``X0`` by robust least squares over the correspondences in ``mask``."""
    from scipy.optimize import least_squares

    if loss not in LOSSES:
        raise ValueError(f"unknown loss {loss!r}; expected one of {', '.join(LOSSES)}")
    start = time.perf_counter()
    res = residuals_for(problem, X0, mask)
    r0, ok = res.at(res.R0, res.t0)
    sigma0 = _robust_sigma(r0[ok])
    f_scale = max(loss_scale * sigma0, 1e-12)
    cost0 = robust_cost(r0, loss, f_scale)
    x_scale = np.array([1.0, 1.0, 1.0, res.scale, res.scale, res.scale])
    out = least_squares(res, np.zeros(6), jac=lambda p: res.jacobian(p), loss=loss,
                        f_scale=f_scale, x_scale=x_scale, method="trf", max_nfev=max_evaluations,
                        xtol=1e-12, ftol=1e-12, gtol=1e-12)
    p = out.x
    cost = robust_cost(res(p), loss, f_scale)
    if not np.all(np.isfinite(p)) or cost > cost0:
        p = np.zeros(6)  # never worse than the start
        cost = cost0
    R, t = res.transform(p)
    r1, ok1 = res.at(R, t)
    return Refinement(
        X=make_T(R, t), loss=loss, f_scale_rad=f_scale, sigma_start_rad=sigma0,
        sigma_rad=_robust_sigma(r1[ok1]), cost_start=cost0, cost=cost,
        evaluations=int(out.nfev), status=int(out.status), message=str(out.message),
        wall_time_s=time.perf_counter() - start, n_used=int(ok.sum()),
        moved_rotation_deg=float(np.degrees(np.linalg.norm(p[:3]))),
        moved_translation=float(np.linalg.norm(p[3:])),
    )
