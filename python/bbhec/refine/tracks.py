"""Refinement over tracks: X and the scene points that several views see, by bundle adjustment
with the robot's poses (structure from motion with a known motion; Andreff, Horaud & Espiau,
"Robot hand-eye calibration using structure-from-motion", IJRR 20(3), 2001).

The pairwise refinements (:mod:`.lsq`, :mod:`.viewnoise`) score each correspondence of a motion
on its own by its epipolar angle.  When motions share views (a chain (0, 1), (1, 2), ...) the
same feature is often observed in both motions of a view: the same keypoint of view j in
motion (i, j) and in motion (j, k) (``bbhec match`` detects keypoints once per image; a board's
corners are the same detections in every pair).  Then those observations are one scene point,
and its depth must agree across every view that sees it, which the epipolar constraint of a
single pair does not ask.  Here the observations are linked into tracks and solved as::

    for each track τ, a point P_τ in the world frame (the base eye-in-hand, the gripper
    eye-to-hand), and each of its observations o = (view v, unit ray u_o):
        p_o = inv(W_v X) P_τ              (camera frame; W_v the solver pose of view v)
        r_o = (e1_o · p̂_o, e2_o · p̂_o)    (p̂ = p/|p|; e1, e2 ⊥ u_o: ≈ the angle to u_o, rad)

    minimise  Σ_o s² ρ(|r_o / s|²)  over X and every P_τ   (scipy least_squares, per component)

with ``s`` :data:`LOSS_SCALE` robust sigmas (1.4826 · median |r|) of the start and ``ρ`` the
``soft_l1`` loss (a wrong match that joined a track gets little weight).  The robot's poses are
taken as exact (their scale fixes the scene's); the points start at the midpoint triangulation
at X0.  Observations are linked when a view's rays are bitwise equal after rounding to 1e-12
(:func:`build_tracks`); correspondences outside ``mask`` link nothing.

With each view's robot-pose error added (:mod:`bbhec.refine.tracksnoise`,
``"tracks-view-noise"``) the model is the one ``refine_model="auto"`` tests where there are
tracks.  This one alone, measured, and why auto does not pick it (it must be asked for):

* held out (5-fold motion cross-validation, pooled RMS of the exact error, the same folds and
  L∞ starts) it is the best model on the real sets: koide_calib_a 0.246° (the per-view
  robot-noise model 0.297°, plain 0.369°, X_reference 0.254°; 99 tracks of 22 views), kuka_1
  0.0284° (0.0288°, 0.0327°, 0.0293°; 476 tracks of 30 views);
* but it takes the robot's poses as exact, and on a noisy robot it is not the more accurate
  X: X of two halves of koide_calib_a's motions differ 5.0° / 1.8° (two splits) with it
  against 0.35° / 0.53° with the per-view model; on synthetic chains (12 views of 48 points,
  0.3 px) with robot noise 0.05° / 0.5 mm it is 0.51° / 5.6 mm from the truth against the
  per-view model's 0.17° / 1.6 mm;
* with exact poses it is the more accurate: the same chains without robot noise 0.029° /
  0.34 mm against plain 0.049° / 0.51 mm; on the rendered CS_synthetic_1 0.0059° / 4.8 mm
  against plain 0.026° / 15 mm, but on CS_synthetic_2/3 no better than plain in rotation
  (0.0229° against 0.0227°, 0.0114° against 0.0093°; translation 3.0 / 1.1 mm against 2.8 /
  1.3 mm).

The Jacobian is scipy's finite difference over the sparsity pattern (each observation depends
on X and its own point): 1-5 s a fit on those sets.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from ..geometry import R_from_rotvecs, make_T
from .lsq import robust_cost

__all__ = ["Tracks", "TracksRefinement", "build_tracks", "refine_tracks", "has_tracks",
           "LOSS", "LOSS_SCALE", "MIN_LONG_FRACTION"]

#: Robust loss of the track refinement (scipy least_squares name) and its scale, in robust
#: sigmas of the starting residuals.
LOSS = "soft_l1"
LOSS_SCALE = 2.0
#: Tracks are worth a model of their own when at least this fraction of the observations are
#: in tracks of three or more views (pairs alone give none: the model is then a two-view
#: reprojection fit).  Natural features on koide_calib_a (bbhec match, 150 a pair): 26 %.
MIN_LONG_FRACTION = 0.1


@dataclass
class Tracks:
    """Observations linked into tracks (see the module doc)."""

    #: (n_obs,) view of each observation, its (n_obs, 3) unit ray, its track.
    view: np.ndarray
    ray: np.ndarray
    track: np.ndarray
    #: Number of tracks.
    n_tracks: int

    def by_view(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The observations sorted by view (stable): their order, the tracks in that order and
        the (V_max + 2,) start of each view's run (computed once)."""
        if getattr(self, "_by_view", None) is None:
            order = np.argsort(self.view, kind="stable")
            edges = np.searchsorted(self.view[order],
                                    np.arange(int(self.view.max(initial=-1)) + 2))
            self._by_view = (order, self.track[order], edges)
        return self._by_view

    @property
    def views_per_track(self) -> np.ndarray:
        return np.bincount(self.track, minlength=self.n_tracks)

    @property
    def long_fraction(self) -> float:
        """Fraction of the observations in tracks of three or more views."""
        n = self.views_per_track
        return float(np.sum(n[n >= 3]) / max(np.sum(n), 1))

    @property
    def mean_views(self) -> float:
        """Views per track, averaged over the observations (0 when there are none)."""
        n = self.views_per_track
        return float(np.sum(n * n) / max(np.sum(n), 1))


@dataclass
class TracksRefinement:
    """The outcome of :func:`refine_tracks`."""

    #: (4, 4) refined X.
    X: np.ndarray
    #: Tracks, observations, and views per track (median).
    n_tracks: int
    n_observations: int
    median_views: float
    #: Robust sigma of the residuals at the start and at the end (radians).
    sigma_start_rad: float
    sigma_rad: float
    #: scipy's cost at the start and the end, evaluations, wall time.
    cost_start: float
    cost: float
    evaluations: int
    wall_time_s: float
    #: Kept for the interface of the robot-noise models (bbhec.solution reads ``per``).
    per: str = "track"
    #: (6, 6) covariance of X (ω about the camera axes [rad], δt along the gripper axes) under
    #: this model, the points marginalised (:func:`covariance_over_points`); None when the
    #: fit did not move from its start.
    covariance_X: Optional[np.ndarray] = None

    def to_dict(self) -> dict[str, Any]:
        return {"model": "tracks (bundle adjustment of X and the scene points over every view "
                         "that sees them, robot poses exact)",
                "tracks": int(self.n_tracks), "observations": int(self.n_observations),
                "median_views_per_track": float(self.median_views), "loss": LOSS,
                "sigma_start_deg": math.degrees(self.sigma_start_rad),
                "sigma_deg": math.degrees(self.sigma_rad),
                "cost_start": float(self.cost_start), "cost": float(self.cost),
                "evaluations": int(self.evaluations), "wall_time_s": float(self.wall_time_s)}


def build_tracks(problem, mask: Optional[np.ndarray] = None) -> Tracks:
    """Link the observations of the correspondences in ``mask`` into tracks: an observation is
    (view, ray); a correspondence joins its two observations; equal rays of one view (rounded to
    1e-12) are one observation.  Union-find over the observations."""
    sel = (np.ones(problem.n_corr, dtype=bool) if mask is None
           else np.asarray(mask, dtype=bool))
    idx = np.flatnonzero(sel)
    pairs = np.asarray(problem.pairs, dtype=np.int64)[np.asarray(problem.pair_index)[idx]]
    views = np.concatenate([pairs[:, 0], pairs[:, 1]])
    rays = np.concatenate([np.asarray(problem.rays1)[idx], np.asarray(problem.rays2)[idx]])
    keys = np.column_stack([views.astype(float), np.round(rays, 12)])
    _, first, obs = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    obs = obs.reshape(-1)
    n = idx.size
    parent = np.arange(first.size)

    def find(a: int) -> int:
        root = a
        while parent[root] != root:
            root = parent[root]
        while parent[a] != root:
            parent[a], a = root, parent[a]
        return root

    for a, b in zip(obs[:n], obs[n:]):
        ra, rb = find(int(a)), find(int(b))
        if ra != rb:
            parent[ra] = rb
    roots = np.array([find(k) for k in range(first.size)], dtype=np.int64)
    _, track = np.unique(roots, return_inverse=True)
    ray = rays[first]
    ray = ray / np.linalg.norm(ray, axis=1, keepdims=True)
    return Tracks(view=views[first].astype(np.int64), ray=ray, track=track.reshape(-1),
                  n_tracks=int(track.max()) + 1 if track.size else 0)


def has_tracks(problem, mask: Optional[np.ndarray] = None) -> bool:
    """True when enough observations are in tracks longer than pairs
    (:data:`MIN_LONG_FRACTION`)."""
    return build_tracks(problem, mask).long_fraction >= MIN_LONG_FRACTION


def _tangent_basis(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.where(np.abs(u[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(u, e1)


def track_residuals(tr: Tracks, e1: np.ndarray, e2: np.ndarray, W_cam: np.ndarray,
                    pts: np.ndarray) -> np.ndarray:
    """(n_obs, 2) residuals of the module doc: each observation's direction to its track's
    point (``pts`` (T, 3), world frame) in the tangent basis ``e1``, ``e2`` of its ray, for the
    world-from-camera poses ``W_cam`` (V, 4, 4).

    Where most views see most points (a board: n_obs near V·T) every point is moved into every
    camera at once and the observations gathered from that (V, T, 3) array, 2.7x faster on
    kuka_1 than a rotation gathered per observation; elsewhere (natural features, tracks cut by
    a fold) each view's observations are moved by one product."""
    V, T = W_cam.shape[0], pts.shape[0]
    if V * T <= 2 * tr.view.size:
        # (V, T, 3): row t of view v is (P_t − c_v)ᵀ R_v = (R_vᵀ (P_t − c_v))ᵀ.
        pc = ((pts[None] - W_cam[:, None, :3, 3]) @ W_cam[:, :3, :3])[tr.view, tr.track]
    else:
        # Each view's observations by one matrix product (0.88 ms against 1.43 ms for a
        # rotation gathered per observation, a kuka_1 fold's 2,856 tracks).
        order, track, edges = tr.by_view()
        P = pts[track]
        pc = np.empty_like(P)
        for v in range(edges.size - 1):
            lo, hi = edges[v], edges[v + 1]
            if hi > lo:
                pc[order[lo:hi]] = (P[lo:hi] - W_cam[v, :3, 3]) @ W_cam[v, :3, :3]
    pc /= np.maximum(np.sqrt(pc[:, 0] ** 2 + pc[:, 1] ** 2 + pc[:, 2] ** 2), 1e-300)[:, None]
    out = np.empty((pc.shape[0], 2))
    out[:, 0] = e1[:, 0] * pc[:, 0] + e1[:, 1] * pc[:, 1] + e1[:, 2] * pc[:, 2]
    out[:, 1] = e2[:, 0] * pc[:, 0] + e2[:, 1] * pc[:, 1] + e2[:, 2] * pc[:, 2]
    return out


def X_step(X0: np.ndarray, p: np.ndarray) -> np.ndarray:
    """X0 moved by ``p[:3]`` (rotation vector about the camera axes, ``R0 exp([ω]×)``) and
    ``p[3:6]`` (added to the translation): the parametrisation of both tracks models."""
    return make_T(X0[:3, :3] @ R_from_rotvecs(p[None, :3])[0], X0[:3, 3] + p[3:6])


def _triangulate(tr: Tracks, W_cam: np.ndarray) -> np.ndarray:
    """Midpoint triangulation of every track: the point nearest (least squares) all its rays
    in the world frame (``W_cam``: (V, 4, 4) world-from-camera poses)."""
    c = W_cam[tr.view, :3, 3]
    d = np.einsum("nij,nj->ni", W_cam[tr.view, :3, :3], tr.ray)
    M = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    A = np.zeros((tr.n_tracks, 3, 3))
    b = np.zeros((tr.n_tracks, 3))
    np.add.at(A, tr.track, M)
    np.add.at(b, tr.track, np.einsum("nij,nj->ni", M, c))
    A += 1e-12 * np.eye(3)[None]
    return np.linalg.solve(A, b[:, :, None])[:, :, 0]


def refine_tracks(problem, X0: np.ndarray, mask: Optional[np.ndarray] = None, *,
                  max_evaluations: int = 100) -> TracksRefinement:
    """Refine X from ``X0`` by bundle adjustment over the tracks of the correspondences in
    ``mask`` (module doc)."""
    from scipy import sparse
    from scipy.optimize import least_squares

    start = time.perf_counter()
    tr = build_tracks(problem, mask)
    W = np.asarray(problem.solver_poses, dtype=float)
    X0 = np.asarray(X0, dtype=float)
    P0 = _triangulate(tr, W @ X0[None])
    e1, e2 = _tangent_basis(tr.ray)
    T, n_obs = tr.n_tracks, tr.view.size
    scale = max(float(np.max(np.linalg.norm(problem.t_B, axis=1))), 1e-9)

    def raw(p):
        return track_residuals(tr, e1, e2, W @ X_step(X0, p)[None], p[6:].reshape(T, 3)).reshape(-1)

    p0 = np.concatenate([np.zeros(6), P0.reshape(-1)])
    r0 = raw(p0)
    sigma0 = max(1.4826 * float(np.median(np.abs(r0))), 1e-12)
    rows = np.arange(2 * n_obs)
    cols = np.column_stack([np.tile(np.arange(6), (2 * n_obs, 1)),
                            6 + 3 * np.repeat(tr.track, 2)[:, None] + np.arange(3)[None]])
    S = sparse.csr_matrix((np.ones(cols.size, dtype=np.int8),
                           (np.repeat(rows, cols.shape[1]), cols.reshape(-1))),
                          shape=(2 * n_obs, 6 + 3 * T))
    x_scale = np.concatenate([np.ones(3), np.full(3 * T + 3, scale)])
    f_scale = LOSS_SCALE * sigma0
    out = least_squares(raw, p0, jac_sparsity=S, loss=LOSS, f_scale=f_scale, x_scale=x_scale,
                        method="trf", max_nfev=max_evaluations)
    p = out.x if np.all(np.isfinite(out.x)) else p0
    X = X_step(X0, p)
    r1 = raw(p)
    c0, c1 = robust_cost(r0, LOSS, f_scale), robust_cost(r1, LOSS, f_scale)
    moved = c1 <= c0
    if not moved:  # never worse than the start
        X, r1, c1 = make_T(X0[:3, :3], X0[:3, 3]), r0, c0
    sigma1 = 1.4826 * float(np.median(np.abs(r1)))
    cov = covariance_over_points(out.jac, T, sigma1) if moved else None
    return TracksRefinement(
        X=X, n_tracks=T, n_observations=n_obs,
        median_views=float(np.median(tr.views_per_track)) if T else 0.0,
        sigma_start_rad=sigma0, sigma_rad=sigma1,
        cost_start=c0, cost=c1, evaluations=int(out.nfev),
        wall_time_s=time.perf_counter() - start, covariance_X=cov)


def covariance_over_points(J, n_points: int, sigma: float) -> np.ndarray:
    """X's (6, 6) covariance ``σ² S⁻¹`` from a Jacobian over (X's 6, then 3 per point), with
    ``S = H_xx − H_xp H_pp⁻¹ H_px`` the Schur complement of the points in ``H = JᵀJ`` (each
    point's 3x3 block inverted on its own).  ``J``: scipy's loss-weighted Jacobian at the
    answer, so H is the Gauss–Newton Hessian of the robust cost; ``σ``: the residuals' robust
    sigma (radians).  A point seen along a single direction has a singular block: its
    pseudo-inverse is used."""
    from scipy import sparse

    J = sparse.csr_matrix(J)
    Jx = np.asarray(J[:, :6].todense())
    Jp = J[:, 6:].tocsc()
    Hxx = Jx.T @ Jx
    Hxp = np.asarray((Jp.T @ Jx).T)                       # (6, 3T)
    Hpp = (Jp.T @ Jp).tocsr()
    blocks = np.zeros((n_points, 3, 3))
    for k in range(3):
        for m in range(3):
            blocks[:, k, m] = np.asarray(Hpp[np.arange(n_points) * 3 + k,
                                             np.arange(n_points) * 3 + m]).reshape(-1)
    inv = np.linalg.pinv(blocks, hermitian=True)
    Hxp3 = Hxp.reshape(6, n_points, 3)
    S = Hxx - np.einsum("itk,tkl,jtl->ij", Hxp3, inv, Hxp3)
    return sigma ** 2 * np.linalg.pinv(0.5 * (S + S.T), hermitian=True)
