"""Refinement over tracks with each view's robot-pose error (the tracks model of
:mod:`bbhec.refine.tracks` with the errors in variables of :mod:`bbhec.refine.viewnoise`).

Model, for every track τ (scene point P_τ in the world frame) and observation o = (view v, ray
u_o), with ``E(δ) = [exp([φ]×), β]`` the correction of view v's solver pose W_v::

    p_o = inv(W_v E(δ_v) X) P_τ,   r_o = (e1_o · p̂_o, e2_o · p̂_o)    (≈ angle to u_o, rad)
    δ_v = (φ_v, β_v) ~ N(0, diag(σ_φ² I, σ_β² I))

    minimise  Σ_o σ_r² ρ(|r_o|² / σ_r²)/σ_r² + Σ_v |φ_v|²/σ_φ² + |β_v|²/σ_β²
              over X, every δ_v and every P_τ

with ``ρ`` soft_l1 at 2 σ_r, and σ_r, σ_φ, σ_β estimated as variance components (Förstner;
each group's weighted squares over its redundancy, as in :mod:`.viewnoise`), iterated to a
fixed point.  This is the board bundle adjustment (:mod:`bbhec.target.bundle`) with unknown
points in place of a known board: the point depths must agree across every view that sees them
(what the pairwise models never ask) while a wrong robot pose is corrected under the prior
instead of bending X (what the tracks model alone cannot do).

Levenberg–Marquardt on the normal equations with the points eliminated (Schur complement: each
point's 3x3 block is inverted, the reduced system over X and the corrections is dense, 6 + 6V
unknowns); the Jacobian is a central difference by column groups (X's 6, every view's k-th
correction at once, every point's k-th coordinate at once: 30 residual evaluations), since a
residual depends on X, its own view's correction and its own point only.  The variance
components use the camera block of the inverse, which is the inverse of the reduced system.
"""
from __future__ import annotations

import time
from typing import Optional

import numpy as np

from ..geometry import R_from_rotvecs
from .lm import levenberg_marquardt
from .lsq import _rho
from .posenoise import PoseNoiseRefinement
from .tracks import X_step, _tangent_basis, _triangulate, build_tracks, track_residuals
from .uncertainty import _weights
from .viewnoise import variance_components

__all__ = ["refine_tracks_view_noise"]

#: Robust loss and its scale in σ_r.
LOSS = "soft_l1"
LOSS_SCALE = 2.0
#: Largest B = JcᵀWJp (entries, (6 + 6V) x 3T) that the Schur complement keeps dense, and the
#: least fill (its nonzeros over its size) to do so.
DENSE_B_MAX = 4_000_000
DENSE_B_MIN_FILL = 0.5


class _Model:
    def __init__(self, problem, mask):
        self.tr = build_tracks(problem, mask)
        self.W = np.asarray(problem.solver_poses, dtype=float)
        self.e1, self.e2 = _tangent_basis(self.tr.ray)
        self.V, self.T, self.n = self.W.shape[0], self.tr.n_tracks, self.tr.view.size

    def residuals(self, X, d, pts):
        """(n, 2) tangent-plane residuals for corrections d (V, 6) and points (T, 3)."""
        tr = self.tr
        E = np.zeros((self.V, 4, 4))
        E[:, :3, :3] = R_from_rotvecs(d[:, :3])
        E[:, :3, 3] = d[:, 3:]
        E[:, 3, 3] = 1.0
        return track_residuals(tr, self.e1, self.e2, self.W @ E @ X[None], pts)


def refine_tracks_view_noise(problem, X0: np.ndarray, mask: Optional[np.ndarray] = None, *,
                             vce_rounds: int = 15, lm_iterations: int = 10
                             ) -> PoseNoiseRefinement:
    """Refine X from ``X0`` over the tracks of the correspondences in ``mask`` with a pose
    correction per view (module doc); ``corrections`` are (V, 6), ``per`` is "view, over
    tracks"."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _solve(problem, np.asarray(X0, dtype=float), mask, vce_rounds, lm_iterations)


def _solve(problem, X0, mask, vce_rounds, lm_iterations) -> PoseNoiseRefinement:
    from scipy import sparse

    start = time.perf_counter()
    m = _Model(problem, mask)
    tr, V, T, n = m.tr, m.V, m.T, m.n
    scale = max(float(np.max(np.linalg.norm(problem.t_B, axis=1))), 1e-9)
    used = np.zeros(V, dtype=bool)
    used[tr.view] = True
    px = np.zeros(6)
    d = np.zeros((V, 6))
    pts = _triangulate(tr, m.W @ X0[None])
    r = m.residuals(X0, d, pts).reshape(-1)
    sig_r = max(1.4826 * float(np.median(np.abs(r))), 1e-12)
    sig_phi, sig_b = max(10 * sig_r, 1e-6), max(1e-2 * scale, 1e-12)
    n_cam = 6 + 6 * V
    rows = np.arange(2 * n)
    view_rows = np.repeat(tr.view, 2)
    track_rows = np.repeat(tr.track, 2)
    iters = 0
    Sinv = np.full((n_cam, n_cam), np.nan)

    def jacobians(px_, d_, pts_):
        """Dense (2n, 6) for X, (2n, 6) for the row's own view, (2n, 3) for its own point."""
        Jx, Jd, Jp = np.empty((2 * n, 6)), np.empty((2 * n, 6)), np.empty((2 * n, 3))
        X = X_step(X0, px_)
        for k in range(6):
            h = 1e-6 if k < 3 else 1e-6 * scale
            e = np.zeros(6)
            e[k] = h
            Jx[:, k] = (m.residuals(X_step(X0, px_ + e), d_, pts_)
                        - m.residuals(X_step(X0, px_ - e), d_, pts_)).reshape(-1) / (2 * h)
            D = np.zeros_like(d_)
            D[:, k] = h
            Jd[:, k] = (m.residuals(X, d_ + D, pts_)
                        - m.residuals(X, d_ - D, pts_)).reshape(-1) / (2 * h)
        for k in range(3):
            h = 1e-6 * scale
            Pp = np.zeros_like(pts_)
            Pp[:, k] = h
            Jp[:, k] = (m.residuals(X, d_, pts_ + Pp)
                        - m.residuals(X, d_, pts_ - Pp)).reshape(-1) / (2 * h)
        return Jx, Jd, Jp

    cam_cols = np.concatenate([np.tile(np.arange(6), (2 * n, 1)),
                               6 + 6 * view_rows[:, None] + np.arange(6)[None]], axis=1).ravel()
    pt_cols = (3 * track_rows[:, None] + np.arange(3)[None]).ravel()

    # B = JcᵀWJp is dense where every view sees every point (a board seen whole), and then kept
    # dense while it is small (sparse products of that dense matrix were half of the
    # refinement's time on kuka_1); sparse where the tracks are short (natural features, or
    # a board's tracks cut by the held-out motions of a fold: 3.0 s sparse, 4.1 s dense).
    # B's nonzeros: X's 6 rows in every point's 3 columns, and each observation's view's 6.
    dense_B = (n_cam * 3 * T <= DENSE_B_MAX
               and 18 * (T + n) >= DENSE_B_MIN_FILL * n_cam * 3 * T)

    def schur_product(B, Ci):
        """``(B · blockdiag(Ci), B · blockdiag(Ci) · Bᵀ)`` for the (T, 3, 3) inverse point
        blocks ``Ci``: the first in B's kind, the second a dense array."""
        if dense_B:
            BCi = np.matmul(B.reshape(n_cam, T, 1, 3), Ci[None]).reshape(n_cam, 3 * T)
            return BCi, BCi @ B.T
        BCi = B @ sparse.bsr_matrix((Ci, np.arange(T), np.arange(T + 1)), shape=(3 * T, 3 * T))
        return BCi, (BCi @ B.T).toarray()

    def blocks(Jx, Jd, Jp, w, r):
        """The normal equations' blocks at weights ``w``: A = JcᵀWJc over X and the
        corrections (dense, no prior), C (T, 3, 3) each point's JpᵀWJp, B = JcᵀWJp (dense or
        sparse, ``dense_B``), and the gradients JcᵀWr, (T, 3) JpᵀWr."""
        Jc = sparse.csr_matrix((np.concatenate([Jx, Jd], axis=1).ravel(),
                                (np.repeat(rows, 12), cam_cols)), shape=(2 * n, n_cam))
        Jps = sparse.csr_matrix((Jp.ravel(), (np.repeat(rows, 3), pt_cols)),
                                shape=(2 * n, 3 * T))
        WJc = (sparse.diags(w) @ Jc).tocsr()
        A = np.asarray((Jc.T @ WJc).todense())
        wJp = w[:, None] * Jp
        C = np.zeros((T, 3, 3))
        np.add.at(C, track_rows, Jp[:, :, None] * wJp[:, None, :])
        gp = np.zeros((T, 3))
        np.add.at(gp, track_rows, wJp * r[:, None])
        B = WJc.T @ Jps
        return A, C, (B.toarray() if dense_B else B.tocsr()), Jc.T @ (w * r), gp

    unresolved: tuple = ()
    for rnd in range(vce_rounds):
        f_scale = LOSS_SCALE * sig_r
        prior_d = np.tile([1 / sig_phi ** 2] * 3 + [1 / sig_b ** 2] * 3, V)
        prior = np.concatenate([np.zeros(6), prior_d])

        def cost(st):
            px_, d_, pts_ = st
            rr = m.residuals(X_step(X0, px_), d_, pts_).reshape(-1)
            return float(np.sum(f_scale ** 2 * _rho((rr / f_scale) ** 2, LOSS)) / sig_r ** 2
                         + np.sum(d_[:, :3] ** 2) / sig_phi ** 2
                         + np.sum(d_[:, 3:] ** 2) / sig_b ** 2)

        def linearise(st):
            px_, d_, pts_ = st
            r = m.residuals(X_step(X0, px_), d_, pts_).reshape(-1)
            w = _weights(r, LOSS, f_scale) / sig_r ** 2
            A, C, B, gc, gp = blocks(*jacobians(px_, d_, pts_), w, r)
            A += np.diag(prior)
            gc += prior * np.concatenate([np.zeros(6), d_.ravel()])
            Dc = np.maximum(np.diag(A), 1e-300)
            Dp = np.maximum(np.einsum("tii->ti", C), 1e-300)

            def solve(lam):
                Cl = C + lam * np.einsum("ti,ij->tij", Dp, np.eye(3))
                try:
                    Ci = np.linalg.inv(Cl)
                    BCi, BCiBt = schur_product(B, Ci)
                    S = A + lam * np.diag(Dc) - BCiBt
                    dc = np.linalg.solve(S, -(gc - BCi @ gp.reshape(-1)))
                except np.linalg.LinAlgError:
                    return None
                dp = -np.einsum("tij,tj->ti", Ci, gp + (B.T @ dc).reshape(T, 3))
                d_n = d_ + dc[6:].reshape(V, 6)
                d_n[~used] = 0.0
                return (px_ + dc[:6], d_n, pts_ + dp), bool(np.linalg.norm(dc[:3]) < 1e-12)
            return solve

        out = levenberg_marquardt((px, d, pts), cost, linearise,
                                  max_iter=lm_iterations if rnd == 0 else 3)
        (px, d, pts), iters = out.state, iters + out.iterations
        # Variance components (the camera block of H⁻¹ is the reduced system's inverse).
        r = m.residuals(X_step(X0, px), d, pts).reshape(-1)
        w0 = _weights(r, LOSS, f_scale)
        w = w0 / sig_r ** 2
        A, C, B, _, _ = blocks(*jacobians(px, d, pts), w, r)
        A += np.diag(prior)
        Ci = np.linalg.pinv(C, hermitian=True)
        S = A - schur_product(B, Ci)[1]
        Sinv = np.linalg.pinv(S, hermitian=True)
        (sig_r, sig_phi, sig_b), done, unresolved = variance_components(
            r, w0, np.diag(Sinv), prior, n_cam + 3 * T, d, used, (sig_r, sig_phi, sig_b), scale)
        if done:
            break
    return PoseNoiseRefinement(X=X_step(X0, px), sigma_r_rad=sig_r, sigma_rot_rad=sig_phi,
                               sigma_trans=sig_b, corrections=d, iterations=iters,
                               wall_time_s=time.perf_counter() - start,
                               n_used=int(problem.n_corr if mask is None else np.sum(mask)),
                               per="view, over tracks", covariance_X=Sinv[:6, :6].copy(),
                               unresolved=unresolved)
