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
The residual itself is written without ``np.cross`` and row-wise ``einsum`` products, whose
per-call overhead dominated on hundreds of rows (``examples/bench_residuals.py`` times it
against that form in the same process).
On the shared real sets ``|r|`` matched the exact ``e`` to a median 1e-7 relative (2e-6 on
koide_calib_a), at the reference X.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import R_from_rotvec

__all__ = ["Residuals", "residuals_for"]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ``a × b`` of (N, 3) arrays (``np.cross`` costs several times more on small N)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ``a · b`` of (N, 3) arrays."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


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
        scale = float(np.max(np.linalg.norm(self.t_B, axis=1), initial=0.0))
        #: Length scale of the translation step of the numeric Jacobian (robot units).
        self.scale = scale if scale > 0 else 1.0

    def __setattr__(self, name, value) -> None:
        object.__setattr__(self, name, value)
        if name in ("R_B", "motion"):          # the refinements that move R_B assign it anew
            object.__setattr__(self, "_RB_c", None)

    @property
    def RB_c(self) -> np.ndarray:
        """(N, 3, 3) each row's ``R_B`` (gathered once per ``R_B``)."""
        if self._RB_c is None:
            object.__setattr__(self, "_RB_c", self.R_B[self.motion])
        return self._RB_c

    def transform(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(R, t)`` at parameters ``p = (ω, δt)``."""
        p = np.asarray(p, dtype=float)
        return self.R0 @ R_from_rotvec(p[:3]), self.t0 + p[3:6]

    def at(self, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(residuals r (N,), usable mask (N,)) at ``(R, t)``; unusable rows (zero baseline
        or rays along it) have ``r = 0``."""
        b = self.rays_i @ R.T
        c = np.einsum("nij,nj->ni", self.RB_c, self.rays_j @ R.T)
        tau_m = (self.R_B - np.eye(3)) @ t + self.t_B
        tau_len_m = np.sqrt(_dot(tau_m, tau_m))
        u = (tau_m / np.maximum(tau_len_m, 1e-300)[:, None])[self.motion]
        tau_len = tau_len_m[self.motion]
        f = _dot(u, _cross(b, c))
        gb = _cross(c, u)
        gb -= _dot(gb, b)[:, None] * b
        gc = _cross(u, b)
        gc -= _dot(gc, c)[:, None] * c
        den = np.sqrt(_dot(gb, gb)) + np.sqrt(_dot(gc, gc))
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
