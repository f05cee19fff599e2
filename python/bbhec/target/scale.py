"""The board's scale, checked against the robot's translations.

A board's square size is typed in by its user, and it is often wrong: a printer that scaled the
page, millimetres for metres, the size of another board.  The board sets the metric scale of
every PnP pose; the robot's reported translations set it independently.  X's translation moves
with the scale by about the camera-board distance times its relative error (1 % at 0.6 m is
6 mm), and the bundle adjustment with robot noise (:mod:`bbhec.target.bundle`) absorbs a wrong
scale into the robot's translation errors without any sign in the reprojection.  Measured on
CS_synthetic_2 (rendered, exact robot) with its board points 2x too far apart: reprojection RMS
0.032 px as with the right board, X 2.8° and 5 units off, and no warning.

Let the board's true points be ``s`` times the given ones.  At the bundle adjustment's answer θ̂
(every unknown: X, Z, the robot-pose errors, K where free) for s = 1, one Gauss-Newton step of
the problem augmented by s, with θ profiled out by the Schur complement, gives (W the robust
IRLS weights of the normalised residuals f, J = ∂f/∂θ, J_s = ∂f/∂s by central differences)::

    H = JᵀWJ,   b = JᵀW J_s,   S = J_sᵀW J_s − bᵀ H⁻¹ b
    ŝ − 1 = −J_sᵀW f / S,      var(ŝ) = 1 / S,      ∂θ/∂s = −H⁻¹ b

(the score test of s = 1: the gradient in θ is 0 at θ̂, so only s's own gradient drives the
step).  The cost is nearly quadratic in s (profiled on koide_calib_a from 0.99 to 1.03: a
parabola), so one step is the estimate.  The model's var(ŝ) treats every view's robot error as
independent; the robot's errors are shared by neighbouring views, so the stated 1-sigma is the
larger of the model's and the delete-a-block jackknife's over the same runs of views as X's
(:mod:`bbhec.target.jackknife`).

Measured with the nominal boards: kuka_1 ŝ = 1.0014 (model 1-sigma 0.00045); koide_calib_a
ŝ = 1.017 (0.0055), where X's translation along the optical axis moves 4.5 mm per percent:
that 1.7 % is the 8 mm by which every scale-free answer on that set (the certified 2D-2D
optimum refined, natural features) differs from the board-based answers and X_reference.

What :func:`bbhec.target.solve_target` does with it (``board_scale``).  First, before the bundle
adjustment, :func:`linear_scale` from the PnP poses and the robot's translations.
``"fixed"``: the board as given, both estimates reported.  ``"auto"`` (default): the same,
unless the linear estimate says the given size is grossly wrong (off by more than
:data:`GROSS_REL` and by more than :data:`GROSS_Z` of its sigmas), where the estimate is used;
a warning where the bundle adjustment's ŝ is off by more than :data:`WARN_Z` stated sigmas and
:data:`WARN_REL`.  ``"free"``: always estimated.  Using it: the board points are multiplied by the
linear estimate, then by ŝ with the bundle adjustment run again from its answer, until the
step is below a tenth of its sigma (at most :data:`MAX_ROUNDS` rounds); X's covariance then
includes the scale's uncertainty, ``(∂X/∂s) var(ŝ) (∂X/∂s)ᵀ``.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

__all__ = ["MODES", "GROSS_REL", "GROSS_Z", "WARN_REL", "WARN_Z", "MAX_ROUNDS", "score_test",
           "linear_scale", "is_gross"]

#: ``board_scale`` modes (module doc).
MODES = ("auto", "fixed", "free")
#: "auto" uses the estimate where the linear estimate puts the given scale off by more than
#: this (relative) and by more than GROSS_Z of its sigmas: a wrong square size or unit, not a
#: printer's tolerance (those get the warning).
GROSS_REL = 0.05
GROSS_Z = 5.0
#: A warning where it is off by more than WARN_Z sigmas and WARN_REL (relative).
WARN_REL = 0.002
WARN_Z = 3.0
#: Most rounds of re-solving with the estimated scale.
MAX_ROUNDS = 6
#: Relative step of the central difference in s.
STEP = 1e-5


def score_test(model, p: np.ndarray, f: np.ndarray, w: np.ndarray, J,
               cov: np.ndarray) -> Optional[dict]:
    """The scale step of the module doc at the bundle adjustment's answer ``p`` of ``model``
    (a :class:`bbhec.target.bundle._Model`), with its normalised residuals ``f`` there, their
    robust weights ``w``, its Jacobian ``J`` (sparse) and ``cov`` = pinv(JᵀWJ).  Returns ``{estimate,
    sigma_model, statistic, X_per_unit}`` (``X_per_unit``: ∂X/∂s as rotation about the camera
    axes [rad] and translation along the gripper axes [robot units] per unit of s), or None
    where S is not positive (the scale is not observed)."""
    pts = model.pts
    try:
        model.pts = pts * (1.0 + STEP)
        fp = model.residuals(p)
        model.pts = pts * (1.0 - STEP)
        fm = model.residuals(p)
    finally:
        model.pts = pts
    Js = (fp - fm) / (2.0 * STEP)
    wJs = w * Js
    b = np.asarray(J.T @ wJs).ravel()
    S = float(Js @ wJs - b @ (cov @ b))
    if not (math.isfinite(S) and S > 0.0):
        return None
    g = float(wJs @ f)
    step = -g / S
    dtheta = -(cov @ b)
    return {"estimate": 1.0 + step, "sigma_model": 1.0 / math.sqrt(S),
            "statistic": step * math.sqrt(S), "X_per_unit": dtheta[:6].copy()}


def linear_scale(G: np.ndarray, C: np.ndarray, R_X: np.ndarray, R_Z: np.ndarray) -> dict:
    """The board's scale from the translations of ``G_v Z = X C_v``
    (:mod:`bbhec.target.relaxation`), rotations fixed: with the board's true points ``s`` times
    the given ones every PnP translation is ``s`` times too small, so
    ``R_G t_Z + t_G = s R_X t_C + t_X`` is linear in (t_Z, t_X, s); least squares over the
    views, with the rotations of the relaxation.  Needs no start, so it finds gross errors (a
    factor 2, 10 or 1000) where the bundle adjustment's local step cannot: on CS_synthetic_2
    with its board 2x, 1.1x and 0.001x the true size it gave 0.49997, 0.90903 and 999.93, where
    the bundle adjustment's step from the wrong board went to 1.254 for the first.  Returns ``{estimate, sigma, rms}`` (the residual RMS in
    robot units; sigma from it)."""
    V = G.shape[0]
    A = np.zeros((3 * V, 7))
    A[:, :3] = G[:, :3, :3].reshape(3 * V, 3)
    A[:, 3:6] = -np.tile(np.eye(3), (V, 1))
    A[:, 6] = -np.einsum("ij,vj->vi", R_X, C[:, :3, 3]).reshape(-1)
    y = -G[:, :3, 3].reshape(-1)
    sol, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = A @ sol - y
    dof = max(3 * V - 7, 1)
    rms = math.sqrt(float(r @ r) / dof)
    try:
        cov = np.linalg.inv(A.T @ A) * rms ** 2
        sigma = math.sqrt(max(float(cov[6, 6]), 0.0))
    except np.linalg.LinAlgError:
        sigma = float("inf")
    return {"estimate": float(sol[6]), "sigma": sigma, "rms": rms}


def is_gross(linear: dict) -> bool:
    """Whether a :func:`linear_scale` estimate puts the given board grossly off (module doc)."""
    s, sig = linear["estimate"], linear["sigma"]
    off = abs(s - 1.0)
    return bool(math.isfinite(s) and s > 0 and off > GROSS_REL and off > GROSS_Z * sig)
