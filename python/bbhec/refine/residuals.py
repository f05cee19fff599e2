"""The smooth angular residual that the refinement minimises, and its Jacobian.

For a correspondence with rays ``x_i``, ``x_j`` (camera frames) of a motion ``(R_B, t_B)`` and
a hand-eye transform ``X = (R, t)`` (gripper_from_camera), ALGORITHM.md §1 puts everything in
the gripper-i frame::

    b = R x_i,   c = R_B R x_j,   tau = (R_B − I) t + t_B,   û = tau / |tau|.

The two rays and the baseline are coplanar exactly when ``f = û · (b × c) = 0``.  Turning ``b``
by a small angle ``δ`` changes ``f`` by at most ``δ |P_b(c × û)|`` (the component of
``∇_b f = c × û`` perpendicular to ``b``), and turning ``c`` by ``δ`` changes it by at most
``δ |P_c(û × b)|``.  The smallest ``δ`` by which *both* rays must turn to make them coplanar
with the baseline is therefore, to first order,

    r = f / (|P_b(c × û)| + |P_c(û × b)|)      (radians, signed)

which is the first-order form of the exact error ``e`` of ALGORITHM.md §2 (the L∞ angular
reprojection error with the point eliminated) wherever the rays are not parallel to the
baseline (``γ > 2e``); it ignores cheirality, which the certified L∞ start already satisfies.
Unlike ``e`` it is smooth and signed, so Gauss–Newton / robust least squares apply.  The test
``tests/test_refine.py`` checks ``|r| ≈ e`` against the core's exact errors.

A motion whose baseline vanishes (``tau = 0``: the camera only rotated about its own centre)
gives ``r = 0`` (no information), as ``e = 0`` does.

The unknowns are ``ω`` (rotation about the **camera** axes, ``R = R0 exp([ω]×)``, radians) and
``δt`` (translation in the gripper frame, robot units): ``p = (ω, δt)``.  The Jacobian is
taken by central differences, vectorised over all correspondences (12 residual evaluations;
measured 41 ms for kuka_1's 13,804 correspondences, a few ms for hundreds), which keeps the
code to one residual function; ``tests/test_refine.py`` checks it against a finer difference.
On the shared real sets ``|r|`` matched the exact ``e`` to a median 1e-7 relative (2e-6 on
koide_calib_a), at the reference X.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import R_from_rotvec

__all__ = ["Residuals", "residuals_for"]


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1)
    return v / np.maximum(n, 1e-300)[..., None], n


@dataclass
class Residuals:
    """The residual ``r`` of every correspondence of one problem as a function of ``p``.

    ``rays_i``/``rays_j``: (N, 3) unit rays; ``motion``: (N,) motion of each;
    ``R_B``/``t_B``: (M, 3, 3)/(M, 3) gripper motions (already inverted for eye-to-hand);
    ``R0``/``t0``: the linearisation point (``p = 0``).
    """

    rays_i: np.ndarray
    rays_j: np.ndarray
    motion: np.ndarray
    R_B: np.ndarray
    t_B: np.ndarray
    R0: np.ndarray
    t0: np.ndarray

    def __post_init__(self) -> None:
        self.RB_c = self.R_B[self.motion]                       # (N, 3, 3)
        scale = float(np.max(np.linalg.norm(self.t_B, axis=1), initial=0.0))
        #: Length scale of the translation step of the numeric Jacobian (robot units).
        self.scale = scale if scale > 0 else 1.0

    def transform(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(R, t)`` at parameters ``p = (ω, δt)``."""
        p = np.asarray(p, dtype=float)
        return self.R0 @ R_from_rotvec(p[:3]), self.t0 + p[3:6]

    def at(self, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(residuals r (N,), usable mask (N,)) at ``(R, t)``; unusable rows (zero baseline
        or rays along it) have ``r = 0``."""
        b = self.rays_i @ R.T
        c = np.einsum("nij,nj->ni", self.RB_c, self.rays_j @ R.T)
        tau_m = np.einsum("mij,j->mi", self.R_B - np.eye(3), t) + self.t_B
        u, tau_len = _unit(tau_m[self.motion])
        f = np.einsum("ni,ni->n", u, np.cross(b, c))
        gb = np.cross(c, u)
        gb -= np.einsum("ni,ni->n", gb, b)[:, None] * b
        gc = np.cross(u, b)
        gc -= np.einsum("ni,ni->n", gc, c)[:, None] * c
        den = np.linalg.norm(gb, axis=1) + np.linalg.norm(gc, axis=1)
        ok = (tau_len > 1e-12 * self.scale) & (den > 1e-9)
        r = np.where(ok, f / np.where(ok, den, 1.0), 0.0)
        return r, ok

    def __call__(self, p: np.ndarray) -> np.ndarray:
        return self.at(*self.transform(p))[0]

    def jacobian(self, p: np.ndarray) -> np.ndarray:
        """(N, 6) ``∂r/∂p`` by central differences (steps 1e-6 rad and 1e-6 × scale)."""
        p = np.asarray(p, dtype=float)
        J = np.empty((self.rays_i.shape[0], 6))
        for k in range(6):
            h = 1e-6 if k < 3 else 1e-6 * self.scale
            d = np.zeros(6)
            d[k] = h
            J[:, k] = (self(p + d) - self(p - d)) / (2.0 * h)
        return J


def residuals_for(problem, X: np.ndarray, mask=None) -> Residuals:
    """The residuals of ``problem``'s correspondences in ``mask`` (default all) linearised at
    the (4, 4) ``X``."""
    sel = np.ones(problem.n_corr, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    return Residuals(problem.rays1[sel], problem.rays2[sel], problem.pair_index[sel],
                     problem.R_B, problem.t_B, np.asarray(X[:3, :3], float),
                     np.asarray(X[:3, 3], float))
