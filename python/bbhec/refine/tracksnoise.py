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
unknowns); the Jacobian is exact (:meth:`_Model.jacobians`; a residual depends on X, its own
view's correction and its own point only, so each block is formed per observation; it replaced
central differences by column groups, 30 residual evaluations, which agree with it to 1e-9).
The variance components use the camera block of the inverse, which is the inverse of the
reduced system.
"""
from __future__ import annotations

import time
from typing import Optional

import numpy as np

from ..geometry import R_from_rotvecs, right_jacobians
from .lm import StateMemo, levenberg_marquardt
from .lsq import _rho
from .posenoise import PoseNoiseRefinement
from .tracks import X_step, _tangent_basis, _triangulate, build_tracks, track_residuals
from .uncertainty import _weights
from .viewnoise import REL_TOL, variance_components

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

    def jacobians(self, X0, px, d, pts):
        """The residuals' derivatives (module doc), exact: (2n, 6) by ``px`` (X's rotation
        vector about the camera axes, then its translation), (2n, 6) by the row's own view's
        correction (φ, β) and (2n, 3) by its own point; rows as :meth:`residuals` flattened.

        With the camera pose ``W_v E(δ_v) X = [R_c, c]``, ``p = R_cᵀ (P − c)`` and
        ``r = (e1, e2)ᵀ p/|p|``: ``dr = G dp`` with ``G = (e1, e2)ᵀ (I − p̂p̂ᵀ)/|p|``, and
        ``dp/dP = R_cᵀ``, ``dp/dτ = −R_Xᵀ``, ``dp/dω = [p]× J_r(ω)``, ``dp/dβ = −R_Xᵀ R_Eᵀ``,
        ``dp/dφ = R_Xᵀ [y]× J_r(φ)`` where ``y = R_Eᵀ (R_vᵀ (P − c_v) − β)`` and ``J_r`` is
        SO(3)'s right Jacobian (``exp(θ + dθ) ≈ exp(θ) exp(J_r(θ) dθ)``)."""
        tr = self.tr
        R_X = X0[:3, :3] @ R_from_rotvecs(px[None, :3])[0]
        t_X = X0[:3, 3] + px[3:6]
        R_E_views = R_from_rotvecs(d[:, :3])
        R_E = R_E_views[tr.view]                                            # (n, 3, 3)
        R_v, c_v = self.W[tr.view, :3, :3], self.W[tr.view, :3, 3]
        q = np.einsum("nji,nj->ni", R_v, pts[tr.track] - c_v)
        y = np.einsum("nji,nj->ni", R_E, q - d[tr.view, 3:])
        p = (y - t_X) @ R_X                                                 # R_Xᵀ (y − t_X)
        norm = np.sqrt(np.einsum("ni,ni->n", p, p))
        u = p / norm[:, None]
        Et = np.stack([self.e1, self.e2], axis=1)                          # (n, 2, 3)
        G = (Et - np.einsum("nki,ni->nk", Et, u)[:, :, None] * u[:, None, :]) / norm[:, None, None]
        GRt = G @ R_X.T                                                     # G R_Xᵀ
        # G R_cᵀ = G R_Xᵀ (R_v R_E)ᵀ, with R_v R_E formed per view; a row a of a matrix
        # times [v]× is a × v.
        J_p = np.einsum("nki,nji->nkj", GRt, (self.W[:, :3, :3] @ R_E_views)[tr.view])
        J_w = np.cross(G, p[:, None, :]) @ right_jacobians(px[None, :3])[0]
        J_phi = np.einsum("nki,nij->nkj", np.cross(GRt, y[:, None, :]),
                          right_jacobians(d[:, :3])[tr.view])
        J_beta = -np.einsum("nki,nji->nkj", GRt, R_E)                      # −G R_Xᵀ R_Eᵀ
        Jx = np.concatenate([J_w, -GRt], axis=2).reshape(-1, 6)
        Jd = np.concatenate([J_phi, J_beta], axis=2).reshape(-1, 6)
        return Jx, Jd, J_p.reshape(-1, 3)

    def residuals(self, X, d, pts):
        """(n, 2) tangent-plane residuals for corrections d (V, 6) and points (T, 3)."""
        tr = self.tr
        E = np.zeros((self.V, 4, 4))
        E[:, :3, :3] = R_from_rotvecs(d[:, :3])
        E[:, :3, 3] = d[:, 3:]
        E[:, 3, 3] = 1.0
        return track_residuals(tr, self.e1, self.e2, self.W @ E @ X[None], pts)


class _Normal:
    """The normal equations of one set of tracks (:func:`_solve`): each residual row touches X,
    its own view's correction and its own point only, so every block is a sum of per-row outer
    products over a view's rows or a point's rows, formed as products with their indicator
    matrices (built once here); the points are eliminated by their Schur complement."""

    def __init__(self, tr, V: int):
        from scipy import sparse

        T, n = tr.n_tracks, tr.view.size
        self.tr, self.V, self.T, self.n = tr, V, T, n
        n_cam = self.n_cam = 6 + 6 * V
        rows = np.arange(2 * n)
        # B = JcᵀWJp is dense where every view sees every point (a board seen whole), and then
        # kept dense while it is small (sparse products of that dense matrix were half of the
        # refinement's time on kuka_1); sparse where the tracks are short (natural features, or
        # a board's tracks cut by the held-out motions of a fold: 3.0 s sparse, 4.1 s dense).
        # B's nonzeros: X's 6 rows in every point's 3 columns, and each observation's view's 6.
        self.dense_B = (n_cam * 3 * T <= DENSE_B_MAX
                        and 18 * (T + n) >= DENSE_B_MIN_FILL * n_cam * 3 * T)
        self.by_view = sparse.csr_matrix((np.ones(2 * n), (np.repeat(tr.view, 2), rows)),
                                         shape=(V, 2 * n))
        self.by_track = sparse.csr_matrix((np.ones(2 * n), (np.repeat(tr.track, 2), rows)),
                                          shape=(T, 2 * n))
        # An observation is one view's sight of one point (else the sights of a point twice in
        # one view are summed into B).
        self.one_sight = np.unique(tr.view.astype(np.int64) * T + tr.track).size == n
        if not self.dense_B:
            # A sparse B's pattern, fixed: X's rows over every point, then each sight's view
            # rows at its point's columns, in the order of the values of `blocks`; with one
            # sight per view and point the CSR structure is formed once and each B only
            # permutes its values.
            self.b_rows = np.concatenate([
                np.repeat(np.arange(6), 3 * T),
                np.repeat(6 + 6 * tr.view[:, None] + np.arange(6)[None], 3)])
            self.b_cols = np.concatenate([
                np.tile(np.arange(3 * T), 6),
                np.tile(3 * tr.track[:, None] + np.arange(3)[None], 6).ravel()])
            if self.one_sight:
                self.pattern = sparse.csr_matrix(
                    (np.arange(1, self.b_rows.size + 1, dtype=float), (self.b_rows, self.b_cols)),
                    shape=(n_cam, 3 * T))
                self.pattern.sort_indices()
                self.b_perm = self.pattern.data.astype(np.int64) - 1

    @staticmethod
    def _outer_sums(G, P, Q):
        """``Σ_rows P_i Q_iᵀ`` grouped by the rows of the indicator matrix ``G``:
        (groups, P's width, Q's width)."""
        return (G @ (P[:, :, None] * Q[:, None, :]).reshape(P.shape[0], -1)).reshape(
            G.shape[0], P.shape[1], Q.shape[1])

    def blocks(self, Jx, Jd, Jp, w, r):
        """The normal equations' blocks at weights ``w``: A = JcᵀWJc over X and the
        corrections (dense, no prior), C (T, 3, 3) each point's JpᵀWJp, B = JcᵀWJp (dense or
        sparse, ``dense_B``), and the gradients JcᵀWr, (T, 3) JpᵀWr (Jc: X's 6 columns and
        each row's own view's 6; Jp: its own point's 3)."""
        from scipy import sparse

        tr, V, T, n, n_cam = self.tr, self.V, self.T, self.n, self.n_cam
        sums = self._outer_sums
        wJx, wJd, wJp = w[:, None] * Jx, w[:, None] * Jd, w[:, None] * Jp
        A = np.zeros((n_cam, n_cam))
        A[:6, :6] = Jx.T @ wJx
        A[:6, 6:] = sums(self.by_view, wJx, Jd).transpose(1, 0, 2).reshape(6, 6 * V)
        A[6:, :6] = A[:6, 6:].T
        views = np.arange(1, V + 1)
        A.reshape(1 + V, 6, 1 + V, 6)[views, :, views, :] = sums(self.by_view, wJd, Jd)
        C = sums(self.by_track, Jp, wJp)
        wr = w * r
        gc = np.concatenate([Jx.T @ wr, (self.by_view @ (Jd * wr[:, None])).ravel()])
        gp = self.by_track @ (wJp * r[:, None])
        BX = sums(self.by_track, wJx, Jp).transpose(1, 0, 2)                   # (6, T, 3)
        BD = (wJd[:, :, None] * Jp[:, None, :]).reshape(n, 2, 6, 3).sum(axis=1)  # per sight
        if not self.dense_B:
            values = np.concatenate([BX.ravel(), BD.ravel()])
            if self.one_sight:
                B = sparse.csr_matrix((values[self.b_perm], self.pattern.indices,
                                       self.pattern.indptr), shape=(n_cam, 3 * T))
            else:
                B = sparse.csr_matrix((values, (self.b_rows, self.b_cols)), shape=(n_cam, 3 * T))
            return A, C, B, gc, gp
        B = np.zeros((1 + V, 6, T, 3))
        B[0] = BX
        if self.one_sight:
            B[1 + tr.view, :, tr.track, :] = BD
        else:
            np.add.at(B, (1 + tr.view, slice(None), tr.track), BD)
        return A, C, B.reshape(n_cam, 3 * T), gc, gp

    def schur_product(self, B, Ci):
        """``(B · blockdiag(Ci), B · blockdiag(Ci) · Bᵀ)`` for the (T, 3, 3) inverse point
        blocks ``Ci``: the first in B's kind, the second a dense array."""
        from scipy import sparse

        T, n_cam = self.T, self.n_cam
        if self.dense_B:
            BCi = np.matmul(B.reshape(n_cam, T, 1, 3), Ci[None]).reshape(n_cam, 3 * T)
            return BCi, BCi @ B.T
        BCi = B @ sparse.bsr_matrix((Ci, np.arange(T), np.arange(T + 1)), shape=(3 * T, 3 * T))
        return BCi, (BCi @ B.T).toarray()


def refine_tracks_view_noise(problem, X0: np.ndarray, mask: Optional[np.ndarray] = None, *,
                             vce_rounds: int = 15, lm_iterations: int = 10,
                             sigmas: Optional[tuple] = None) -> PoseNoiseRefinement:
    """Refine X from ``X0`` over the tracks of the correspondences in ``mask`` with a pose
    correction per view (module doc); ``corrections`` are (V, 6), ``per`` is "view, over
    tracks".

    ``sigmas``: ``(σ_r [rad], σ_φ [rad], σ_β [robot units])`` held fixed (no variance
    components: one Levenberg–Marquardt run of ``lm_iterations``, and no covariance, which
    ``covariance_X`` then leaves None), e.g. an earlier fit's, for the refits of
    :mod:`bbhec.refine.jackknife`."""
    from threadpoolctl import threadpool_limits

    if sigmas is not None:
        sigmas = tuple(float(v) for v in sigmas)
        if len(sigmas) != 3 or not all(np.isfinite(v) and v > 0 for v in sigmas):
            raise ValueError(f"sigmas must be three positive numbers, got {sigmas!r}")
    with threadpool_limits(limits=1, user_api="blas"):
        return _solve(problem, np.asarray(X0, dtype=float), mask,
                      1 if sigmas is not None else vce_rounds, lm_iterations, sigmas)


def _solve(problem, X0, mask, vce_rounds, lm_iterations, held=None) -> PoseNoiseRefinement:
    start = time.perf_counter()
    m = _Model(problem, mask)
    tr, V, T = m.tr, m.V, m.T
    scale = max(float(np.max(np.linalg.norm(problem.t_B, axis=1))), 1e-9)
    used = np.zeros(V, dtype=bool)
    used[tr.view] = True
    px = np.zeros(6)
    d = np.zeros((V, 6))
    pts = _triangulate(tr, m.W @ X0[None])
    r = m.residuals(X0, d, pts).reshape(-1)
    sig_r = max(1.4826 * float(np.median(np.abs(r))), 1e-12)
    sig_phi, sig_b = max(10 * sig_r, 1e-6), max(1e-2 * scale, 1e-12)
    if held is not None:
        sig_r, sig_phi, sig_b = held
    normal = _Normal(tr, V)
    n_cam = normal.n_cam
    iters = 0
    Sinv = np.full((n_cam, n_cam), np.nan)

    unresolved: tuple = ()
    jacobians = StateMemo(lambda st: m.jacobians(X0, *st))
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
            A, C, B, gc, gp = normal.blocks(*jacobians(st), w, r)
            A += np.diag(prior)
            gc += prior * np.concatenate([np.zeros(6), d_.ravel()])
            Dc = np.maximum(np.diag(A), 1e-300)
            Dp = np.maximum(np.einsum("tii->ti", C), 1e-300)

            def solve(lam):
                Cl = C + lam * np.einsum("ti,ij->tij", Dp, np.eye(3))
                try:
                    Ci = np.linalg.inv(Cl)
                    BCi, BCiBt = normal.schur_product(B, Ci)
                    S = A + lam * np.diag(Dc) - BCiBt
                    dc = np.linalg.solve(S, -(gc - BCi @ gp.reshape(-1)))
                except np.linalg.LinAlgError:
                    return None
                dp = -np.einsum("tij,tj->ti", Ci, gp + (B.T @ dc).reshape(T, 3))
                d_n = d_ + dc[6:].reshape(V, 6)
                d_n[~used] = 0.0
                return (px_ + dc[:6], d_n, pts_ + dp), bool(np.linalg.norm(dc[:3]) < 1e-12)
            return solve

        out = levenberg_marquardt((px, d, pts), cost, linearise, rel_tol=REL_TOL,
                                  max_iter=lm_iterations if rnd == 0 else 3)
        (px, d, pts), iters = out.state, iters + out.iterations
        if held is not None:
            break
        # Variance components (the camera block of H⁻¹ is the reduced system's inverse).
        r = m.residuals(X_step(X0, px), d, pts).reshape(-1)
        w0 = _weights(r, LOSS, f_scale)
        w = w0 / sig_r ** 2
        A, C, B, _, _ = normal.blocks(*jacobians((px, d, pts)), w, r)
        A += np.diag(prior)
        Ci = np.linalg.pinv(C, hermitian=True)
        S = A - normal.schur_product(B, Ci)[1]
        Sinv = np.linalg.pinv(S, hermitian=True)
        (sig_r, sig_phi, sig_b), done, unresolved = variance_components(
            r, w0, np.diag(Sinv), prior, n_cam + 3 * T, d, used, (sig_r, sig_phi, sig_b), scale)
        if done:
            break
    return PoseNoiseRefinement(X=X_step(X0, px), sigma_r_rad=sig_r, sigma_rot_rad=sig_phi,
                               sigma_trans=sig_b, corrections=d, iterations=iters,
                               wall_time_s=time.perf_counter() - start,
                               n_used=int(problem.n_corr if mask is None else np.sum(mask)),
                               per="view, over tracks",
                               covariance_X=None if held is not None else Sinv[:6, :6].copy(),
                               unresolved=unresolved)
