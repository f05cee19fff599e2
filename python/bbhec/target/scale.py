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
``"fixed"``: the board as given, both estimates reported.  ``"free"``: always estimated: the
board points are multiplied by the linear estimate, then by ŝ with the bundle adjustment run
again from its answer, until the step is below a tenth of its sigma (at most
:data:`MAX_ROUNDS` rounds).  ``"auto"`` (default): where the linear estimate says the given
size is grossly wrong (off by more than :data:`GROSS_REL` and by more than :data:`GROSS_Z` of
its sigmas: a wrong square size or unit), as "free"; otherwise the board's size is given a
prior: exactly as given with probability :data:`PRIOR_EXACT`, else N(1, :data:`PRIOR_REL`²) (a
printed board is good to about half a percent), and the board points are scaled by the
posterior mean (:func:`posterior`, with ŝ's model variance), re-solved the same way until it
moves by less than a tenth of ŝ's sigma.  Where the robot's translations show the board off
its size this is the robot's scale; where they barely see it, or see it at the given size, it
stays near the given one (an exact synthetic board of 15 noisy views, ŝ 1.6 sigmas off: a
quarter of the way; with the Gaussian part alone, 85 % of the way and X's translation 0.35 ->
1.9 mm from the truth).  X's covariance then
includes the scale's uncertainty, ``(∂X/∂s) var(s) (∂X/∂s)ᵀ``, var(s) the estimate's (free) or
the posterior's (auto); a line warns where ŝ is off by more than :data:`WARN_Z` stated sigmas and
:data:`WARN_REL`, and says what was done.

Why "auto" uses the robot's scale: X's translation is wanted in the robot's units, and the
robot's translations are what a board's size is checked against; a board kept at a size that
is a fraction of a percent off moves every X by millimetres, the same way in every calibration
with that board.  Measured on two KUKA sets of one rig and camera with different boards
(kuka_1, a 20 mm chessboard, ŝ = 1.0014 ± 0.0004, p_off 0.95; and RWHE-Calib's kuka_3, a 60 mm
ChArUco board, ŝ = 0.9975 ± 0.0006, p_off 0.998; its corners and intrinsics extracted here as
for the shared files): the two X's differed 0.077° / 6.1 mm with both boards as given, 0.054° /
2.8 mm with "auto" (0.054° / 2.7 mm both "free"), against OpenCV's most repeatable methods at
0.063° (Park) and 2.2 mm (Andreff) on the same PnP poses.  The cost: where the board is exact,
an estimate that is off by noise moves X (synthetic, 12 views, robot noise 1 mm / 0.1°, 8
seeds: translation RMS 0.74 mm as given, 1.08 mm "auto"); and within one set (motion folds of
kuka_1) the folds share the board's error, so there estimating it only adds its variance (fold
spread 1.8 -> 2.6 mm, "free").
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

__all__ = ["MODES", "GROSS_REL", "GROSS_Z", "WARN_REL", "WARN_Z", "MAX_ROUNDS", "PRIOR_REL",
           "PRIOR_EXACT", "score_test", "linear_scale", "is_gross", "posterior"]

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
#: "auto": the prior of a board's true size relative to its given one is a mixture: exactly
#: the given size with probability PRIOR_EXACT (most boards are right, to within what the
#: robot's translations resolve), else N(1, PRIOR_REL²) (a printed board is good to about half
#: a percent: a printer's scaling; the real sets' boards here are 0.14 %, 0.25 % and 1.6 % off
#: by the robot's translations).  With these, the posterior follows the robot once its
#: estimate is about 3 sigmas off the given size.
PRIOR_REL = 0.005
PRIOR_EXACT = 0.8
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


def posterior(estimate: float, sigma: float, prior: float = PRIOR_REL,
              exact: float = PRIOR_EXACT) -> tuple[float, float, float]:
    """``(mean, sigma, p_off)`` of the board's scale given the data's ``estimate`` ± ``sigma``
    under the prior of :data:`PRIOR_EXACT` / :data:`PRIOR_REL` (module doc): ``p_off`` is the
    posterior probability that the board is off its given size at all, and the mean is the
    given size plus ``p_off`` times the data's deviation shrunk by ``prior² / (prior² +
    sigma²)``.  Where the robot's translations measure the scale well and it is off (kuka_1:
    1.0014 ± 0.0004, p_off 0.97) the mean is the data's estimate; where they barely see it, or
    see it at the given size, it stays near the given size."""
    if not (math.isfinite(estimate) and math.isfinite(sigma) and sigma > 0.0):
        return 1.0, 0.0, 0.0
    e = estimate - 1.0
    w = prior ** 2 / (prior ** 2 + sigma ** 2)
    # Log-likelihoods of e under "exact" (N(0, σ²)) and "off" (N(0, σ² + prior²)).
    l_exact = -0.5 * (e / sigma) ** 2 - math.log(sigma)
    v_off = sigma ** 2 + prior ** 2
    l_off = -0.5 * e * e / v_off - 0.5 * math.log(v_off)
    if exact <= 0.0:
        p_off = 1.0
    elif exact >= 1.0:
        p_off = 0.0
    else:
        d = (math.log(exact) + l_exact) - (math.log(1.0 - exact) + l_off)
        p_off = 1.0 / (1.0 + math.exp(min(d, 700.0)))
    m_off, v_post = w * e, w * sigma ** 2
    mean = p_off * m_off
    var = p_off * (v_post + m_off ** 2) - mean ** 2
    return 1.0 + mean, math.sqrt(max(var, 0.0)), p_off


def is_gross(linear: dict) -> bool:
    """Whether a :func:`linear_scale` estimate puts the given board grossly off (module doc)."""
    s, sig = linear["estimate"], linear["sigma"]
    off = abs(s - 1.0)
    return bool(math.isfinite(s) and s > 0 and off > GROSS_REL and off > GROSS_Z * sig)
