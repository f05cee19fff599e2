"""Refinement that models each robot pose's error (errors in variables, one error per view).

The robot reports one pose per view; a motion (i, j) is made of two of them, and consecutive
motions share a view, so their errors are not independent.  Here every view's solver pose gets
a correction, as in the board's bundle adjustment (:mod:`bbhec.target.bundle`) and in the pose
graphs of Koide & Menegatti (RA-L 2019)::

    P_v' = P_v E(δ_v),  E(φ, β) = [exp([φ]×), β],  δ_v ~ N(0, diag(σ_φ² I, σ_β² I))
    B_k' = inv(P_i') P_j' = E(δ_i)⁻¹ B_k E(δ_j)            for motion k = (i, j)

and we minimise ``Σ_n ρ(r_n(X, B')² / σ_r²) + Σ_v (|φ_v|²/σ_φ² + |β_v|²/σ_β²)`` over X and every
δ_v, with ``r`` the angular residual of :mod:`bbhec.refine.residuals`.  The three scales are
estimated from the data as variance components (Förstner): each group's squared, weighted
residuals (the corrections for ``σ_φ², σ_β²``, the angular residuals for ``σ_r²``) over its
redundancy (its number of rows less its share of the hat matrix's trace), iterated to a fixed
point (the fixed point of expectation-maximisation, reached in fewer rounds).

Levenberg–Marquardt on the normal equations in (X, δ): 6 + 6V unknowns (V views), a few
hundred at most, dense; the Jacobian is sparse (18 entries a row) and BLAS runs on one thread
(matrices this small only contend for cores).  The Jacobian of the corrections is taken by 24 vectorised residual
evaluations: a residual depends on the left (view i) and right (view j) correction of its own
motion only, so every motion's left (right) correction is perturbed at once.
"""
from __future__ import annotations

import math
import time
from typing import Optional

import numpy as np

from ..geometry import R_from_rotvecs, make_T
from .lm import StateMemo, levenberg_marquardt
from .lsq import _rho, _robust_sigma
from .posenoise import PoseNoiseRefinement
from .residuals import residuals_for
from .uncertainty import _weights

__all__ = ["refine_view_noise", "variance_components"]


class _Model:
    def __init__(self, res, pairs: np.ndarray):
        self.res = res
        self.pairs = pairs
        self.R_B0, self.t_B0 = res.R_B.copy(), res.t_B.copy()

    def _set_motions(self, dl: np.ndarray, dr: np.ndarray, Li: np.ndarray,
                     Rr: np.ndarray) -> None:
        """Every motion corrected: ``R_B' = Li R_B Rr``, ``t_B' = Li (R_B β_j + t_B − β_i)``
        with ``Li = exp(−φ_i)``, ``Rr = exp(φ_j)`` given (M, 3, 3) and the shifts of dl, dr."""
        res = self.res
        res.R_B = Li @ self.R_B0 @ Rr
        res.t_B = np.einsum("mij,mj->mi", Li, np.einsum("mij,mj->mi", self.R_B0, dr[:, 3:])
                            + self.t_B0 - dl[:, 3:])

    @staticmethod
    def _left(dl: np.ndarray) -> np.ndarray:
        return np.swapaxes(R_from_rotvecs(dl[:, :3]), 1, 2)              # exp(-φ_i)

    def residuals_lr(self, px: np.ndarray, dl: np.ndarray, dr: np.ndarray,
                     Li: Optional[np.ndarray] = None,
                     Rr: Optional[np.ndarray] = None) -> np.ndarray:
        """Residuals with per-motion left (view i) and right (view j) corrections (M, 6);
        ``Li = exp(−φ_i)``, ``Rr = exp(φ_j)`` computed from them unless given."""
        self._set_motions(dl, dr, self._left(dl) if Li is None else Li,
                          R_from_rotvecs(dr[:, :3]) if Rr is None else Rr)
        return self.res.at(*self.res.transform(px))[0]

    def residuals(self, px: np.ndarray, d: np.ndarray) -> np.ndarray:
        return self.residuals_lr(px, d[self.pairs[:, 0]], d[self.pairs[:, 1]])

    def jacobian(self, px: np.ndarray, d: np.ndarray, scale: float):
        """Sparse (N, 6 + 6V) ∂r/∂(x, δ): 6 dense columns, then each row's 6 + 6 columns of
        its motion's two views.  Central differences; the motions' rotations are computed once
        and again only for a rotation step of their own side."""
        from scipy import sparse

        res = self.res
        N, V = res.rays_i.shape[0], d.shape[0]
        dl, dr = d[self.pairs[:, 0]], d[self.pairs[:, 1]]
        Li, Rr = self._left(dl), R_from_rotvecs(dr[:, :3])
        vi = self.pairs[res.motion, 0]
        vj = self.pairs[res.motion, 1]
        Jx = np.empty((N, 6))
        Jl = np.empty((N, 6))
        Jr = np.empty((N, 6))

        self._set_motions(dl, dr, Li, Rr)
        for k in range(6):
            h = 1e-6 if k < 3 else 1e-6 * scale
            e = np.zeros(6)
            e[k] = h
            Jx[:, k] = (res.at(*res.transform(px + e))[0]
                        - res.at(*res.transform(px - e))[0]) / (2 * h)
        for k in range(6):
            h = 1e-6 if k < 3 else 1e-6 * scale
            D = np.zeros_like(dl)
            D[:, k] = h
            lp, lm = dl + D, dl - D
            Lp, Lm = (self._left(lp), self._left(lm)) if k < 3 else (Li, Li)
            Jl[:, k] = (self.residuals_lr(px, lp, dr, Lp, Rr)
                        - self.residuals_lr(px, lm, dr, Lm, Rr)) / (2 * h)
            rp, rm = dr + D, dr - D
            Rp, Rm = ((R_from_rotvecs(rp[:, :3]), R_from_rotvecs(rm[:, :3])) if k < 3
                      else (Rr, Rr))
            Jr[:, k] = (self.residuals_lr(px, dl, rp, Li, Rp)
                        - self.residuals_lr(px, dl, rm, Li, Rm)) / (2 * h)
        rows = np.repeat(np.arange(N), 18)
        cols = np.concatenate([np.tile(np.arange(6), (N, 1)),
                               6 + 6 * vi[:, None] + np.arange(6)[None],
                               6 + 6 * vj[:, None] + np.arange(6)[None]], axis=1).ravel()
        vals = np.concatenate([Jx, Jl, Jr], axis=1).ravel()
        return sparse.csr_matrix((vals, (rows, cols)), shape=(N, 6 + 6 * V))


def _normal(J, w: np.ndarray) -> np.ndarray:
    """Dense JᵀWJ of a sparse J."""
    from scipy import sparse

    return np.asarray((J.T @ (sparse.diags(w) @ J)).todense())


#: A prior group whose redundancy falls below this (its rows check less than half a degree of
#: freedom) is not resolved by the data: its sigma goes to its floor at once (those parts of the
#: robot poses are taken as exact) instead of shrinking by a constant factor per round.
UNRESOLVED_REDUNDANCY = 0.5
#: The scales have settled when none changes by more than this (relative) in a round.
SETTLED = 0.02
#: A round's steps stop once one lowers the cost by less than this (relative; here and in
#: :mod:`bbhec.refine.tracksnoise`): the steps after it moved X by under 1e-8° on kuka_1, and
#: the last of them tried every damping in vain.
REL_TOL = 1e-10
#: The floor of the robot rotation sigma (radians; the translation's is 1e-12 x the scale).
SIGMA_ROT_FLOOR = 1e-9


def variance_components(r: np.ndarray, w: np.ndarray, post_var: np.ndarray, prior: np.ndarray,
                        n_par: int, d: np.ndarray, used: np.ndarray, sigmas: tuple,
                        scale: float) -> tuple[tuple, bool, tuple]:
    """One update of (σ_r, σ_φ, σ_β) (Förstner's variance components), whether it settled
    (every scale within 2 %, or at its floor) and which robot groups the data do not resolve
    (``"rotation"``, ``"translation"``).

    ``r``, ``w``: the image residuals and their robust weights ρ'; ``post_var``: the diagonal of
    H⁻¹ over the unknowns whose first 6 are X's and the next 6V the corrections (then any
    others); ``prior``: the prior's diagonal over the same first 6 + 6V (0 for X); ``n_par``:
    all unknowns; ``d`` (V, 6) the corrections, ``used`` the views that have any residual.
    Image: σ_r² ← Σ w r² / (Σ w − (n_par − tr(H⁻¹ P))).  Prior groups: σ² ← Σδ² / r_g with
    r_g = n_g − tr(H⁻¹ P_g) their redundancy (the same fixed point as EM's (Σδ² + tr H⁻¹_g) /
    n_g, reached in far fewer rounds when the true scale is small).

    Where the robot is exact (a synthetic set), that fixed point is σ = 0, and the update
    approaches it only geometrically while the group's redundancy r_g shrinks with it: on the
    README sample σ_β fell by about 0.6 per round, then σ_φ likewise, and 15 rounds ended
    mid-way (σ_φ 0.0003° reported) where 40 reached the floors.  A group with
    r_g < :data:`UNRESOLVED_REDUNDANCY` is therefore set to its floor at once (the data check
    less than half a degree of freedom of it, so they cannot tell its scale from 0), and counts
    as settled once a round has run with it there (the other scales move when it drops)."""
    sig_r, sig_phi, sig_b = sigmas
    V = d.shape[0]
    k = prior.size
    hat = n_par - float(np.sum(post_var[:k] * prior))      # tr(H⁻¹ JᵀWJ)
    new_r = math.sqrt(float(np.sum(w * r ** 2) / max(np.sum(w) - hat, 1.0)))
    post = post_var[6:6 + 6 * V].reshape(V, 6)[used]
    m = int(used.sum())
    floors = (SIGMA_ROT_FLOOR, 1e-12 * scale)
    new, settled, unresolved = [], [], []
    for name, cols, sig, floor in (("rotation", slice(0, 3), sig_phi, floors[0]),
                                   ("translation", slice(3, 6), sig_b, floors[1])):
        red = 3 * m - float(np.sum(post[:, cols])) / sig ** 2
        if red < UNRESOLVED_REDUNDANCY:
            new.append(floor)
            settled.append(sig <= 1.02 * floor)   # settled once a round ran at the floor
            unresolved.append(name)
            continue
        s = max(math.sqrt(float(np.sum(d[used, cols] ** 2)) / max(red, 1.0)), floor)
        new.append(s)
        settled.append(abs(s / sig - 1) < SETTLED)
    done = abs(new_r / sig_r - 1) < SETTLED and all(settled)
    return (max(new_r, 1e-12), new[0], new[1]), done, tuple(unresolved)


def refine_view_noise(problem, X0: np.ndarray, mask: Optional[np.ndarray] = None, *,
                      loss: str = "huber", em_rounds: int = 15,
                      lm_iterations: int = 10) -> PoseNoiseRefinement:
    """Refine X from ``X0`` with a pose correction per view (see the module doc); the result's
    ``corrections`` are (V, 6), one row per view, and ``per`` is "view"."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _refine_view_noise(problem, X0, mask, loss, em_rounds, lm_iterations)


def _refine_view_noise(problem, X0, mask, loss, em_rounds, lm_iterations) -> PoseNoiseRefinement:
    start = time.perf_counter()
    sel = np.ones(problem.n_corr, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    res = residuals_for(problem, X0, sel)
    pairs = np.asarray(problem.pairs, dtype=np.int64)
    V = int(problem.n_views)
    model = _Model(res, pairs)
    scale = res.scale
    used = np.zeros(V, dtype=bool)
    used[pairs[np.unique(res.motion)].ravel()] = True
    n_par = 6 + 6 * V
    px = np.zeros(6)
    d = np.zeros((V, 6))
    r = model.residuals(px, d)
    sig_r = max(_robust_sigma(r), 1e-12)
    # Loose starting priors (a tight prior leaves nothing to re-estimate it from).
    sig_phi = max(10 * sig_r, 1e-6)
    sig_b = max(1e-2 * scale, 1e-12)
    iters = 0
    unresolved: tuple = ()
    H = np.eye(n_par)
    jacobian = StateMemo(lambda st: model.jacobian(*st, scale))
    for rnd in range(em_rounds):
        f_scale = 2.0 * sig_r
        prior = np.concatenate([np.zeros(6), np.tile([1 / sig_phi ** 2] * 3 + [1 / sig_b ** 2] * 3, V)])

        def cost(st):
            px_, d_ = st
            rr = model.residuals(px_, d_)
            z = (rr / f_scale) ** 2
            return float(np.sum(f_scale ** 2 * _rho(z, loss)) / sig_r ** 2
                         + np.sum(d_[:, :3] ** 2) / sig_phi ** 2
                         + np.sum(d_[:, 3:] ** 2) / sig_b ** 2)

        def linearise(st):
            px_, d_ = st
            r = model.residuals(px_, d_)
            w = _weights(r, loss, f_scale) / sig_r ** 2
            J = jacobian(st)
            H = _normal(J, w) + np.diag(prior)
            g = J.T @ (w * r) + prior * np.concatenate([px_ * 0, d_.ravel()])
            Dg = np.maximum(np.diag(H), 1e-300)

            def solve(lam):
                try:
                    step = -np.linalg.solve(H + lam * np.diag(Dg), g)
                except np.linalg.LinAlgError:
                    return None
                d_new = d_ + step[6:].reshape(V, 6)
                d_new[~used] = 0.0
                return (px_ + step[:6], d_new), bool(np.linalg.norm(step[:3]) < 1e-12)
            return solve

        # Warm-started after the first round: a few steps follow the new scales.
        out = levenberg_marquardt((px, d), cost, linearise, rel_tol=REL_TOL,
                                  max_iter=lm_iterations if rnd == 0 else 3)
        (px, d), iters = out.state, iters + out.iterations
        # Re-estimate the three scales (image residuals, then the two prior groups below).
        r = model.residuals(px, d)
        w = _weights(r, loss, f_scale)
        J = jacobian((px, d))
        H = _normal(J, w / sig_r ** 2) + np.diag(prior)
        Hinv = np.linalg.pinv(H, hermitian=True)
        (sig_r, sig_phi, sig_b), done, unresolved = variance_components(
            r, w, np.diag(Hinv), prior, n_par, d, used, (sig_r, sig_phi, sig_b), scale)
        if done:
            break
    R, t = res.transform(px)
    return PoseNoiseRefinement(X=make_T(R, t), sigma_r_rad=sig_r, sigma_rot_rad=sig_phi,
                               sigma_trans=sig_b, corrections=d, iterations=iters,
                               wall_time_s=time.perf_counter() - start, n_used=int(sel.sum()),
                               per="view", unresolved=unresolved)
