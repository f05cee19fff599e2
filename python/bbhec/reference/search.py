"""The rotation-search reference: breadth-first branch and bound of ALGORITHM.md §4, in Python.

Deliberately plain and slow; written from the specification, sharing no code with the Rust
core.  The pieces:

* ``_Data``: the correspondences in the frames of §1 (``p = R x_i``, ``q = R_B R x_j``,
  ``tau = (R_B - I) t + t_B``), and the exact error ``E(R, t)`` of §2.
* ``_Data.feasible(R_c, alpha)``: is there ``t`` (``|t|_inf <= t_max``) with
  ``tau_k in K(p_k, alpha) + K(-q_k, alpha)`` for every correspondence k?  This is the cube test
  of §3 (``alpha = eps + sqrt(3) sigma`` at the cube centre) and, with ``alpha = eps``, the
  fixed-rotation test.  The exact convex set is tightened by cutting planes: the LP starts
  with the four lens rows of §3 of the correspondences violated at a hint ``t``; after each LP
  the witness is tested against every exact cone (closed-form support of the lens, §2), the
  maximiser ``n*`` of each violated one is added as a row (any lens point is a valid row), and
  the LP is solved again, until the witness satisfies every cone (feasible) or the LP, with a
  certificate, is infeasible.  Every row is valid, so "infeasible" is sound; "feasible" has a
  witness.
* ``optimal_t(R)``: for fixed R, bisection on eps of the fixed-rotation test gives the optimal
  translation; the exact E is evaluated at its witness (§4 candidates).
* ``solve_reference``: the branch and bound.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from .geometry import (Lens, exact_error, lens_normals, rotation_from_rotvec,
                       rotations_from_rotvecs)
from .lp import BoxLP, minimax_step

__all__ = ["ReferenceSolution", "solve_reference", "exact_errors", "lens_rows", "optimal_translation"]

SQRT3 = math.sqrt(3.0)


# --------------------------------------------------------------------------- input
def _as_problem_arrays(rays_i, rays_j, motion_index, R_B, t_B):
    xi = np.asarray(rays_i, dtype=float)
    xj = np.asarray(rays_j, dtype=float)
    mi = np.asarray(motion_index)
    R_B = np.asarray(R_B, dtype=float)
    t_B = np.asarray(t_B, dtype=float)
    if xi.ndim != 2 or xi.shape[1] != 3:
        raise ValueError(f"rays_i must have shape (N, 3), got {xi.shape}")
    if xj.shape != xi.shape:
        raise ValueError(f"rays_j must have shape {xi.shape}, got {xj.shape}")
    if mi.shape != (xi.shape[0],) or not np.issubdtype(mi.dtype, np.integer):
        raise ValueError(f"motion_index must be an integer array of shape ({xi.shape[0]},)")
    if R_B.ndim != 3 or R_B.shape[1:] != (3, 3):
        raise ValueError(f"R_B must have shape (M, 3, 3), got {R_B.shape}")
    if t_B.shape != (R_B.shape[0], 3):
        raise ValueError(f"t_B must have shape ({R_B.shape[0]}, 3), got {t_B.shape}")
    if xi.shape[0] == 0:
        raise ValueError("rays_i: no correspondences")
    if mi.min() < 0 or mi.max() >= R_B.shape[0]:
        raise ValueError("motion_index: index out of range")
    for name, a in (("rays_i", xi), ("rays_j", xj), ("R_B", R_B), ("t_B", t_B)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: non-finite values")
    ni = np.linalg.norm(xi, axis=1)
    nj = np.linalg.norm(xj, axis=1)
    if np.any(ni == 0) or np.any(nj == 0):
        raise ValueError("rays_i/rays_j: zero ray")
    return xi / ni[:, None], xj / nj[:, None], mi.astype(np.int64), R_B, t_B


def default_t_max(t_B: np.ndarray) -> float:
    """ALGORITHM.md §3: 10 x the largest robot translation of any motion."""
    m = float(np.max(np.linalg.norm(np.asarray(t_B, dtype=float), axis=1)))
    return 10.0 * m if m > 0 else 1.0


class _Data:
    """The correspondences, the exact error and the relaxation tests."""

    def __init__(self, xi, xj, mi, R_B, t_B, t_max, margin, cuts_per_round=10, max_rounds=200):
        self.xi, self.xj, self.mi = xi, xj, mi
        self.RBk = R_B[mi]                     # (N, 3, 3)
        self.tBk = t_B[mi]                     # (N, 3)
        self.Mk = self.RBk - np.eye(3)[None]   # tau = Mk t + tBk
        self.t_max = float(t_max)
        self.margin = float(margin)
        self.cuts_per_round = int(cuts_per_round)
        self.max_rounds = int(max_rounds)
        self.lp = BoxLP(self.t_max, self.margin)
        self.feas_calls = 0
        self.cut_rounds = 0
        self.unknown = 0

    # -- geometry
    def rays(self, R):
        """Unit rays ``p = R x_i``, ``q = R_B R x_j`` (normalised: a robot rotation R_B read from
        data is orthonormal only to ~1e-9, and the lens geometry of small-parallax
        correspondences is sensitive to |q| - 1 at that level)."""
        p = self.xi @ R.T
        q = np.einsum("nij,nj->ni", self.RBk, self.xj @ R.T)
        return p, q / np.linalg.norm(q, axis=1, keepdims=True)

    def tau(self, t):
        return np.einsum("nij,j->ni", self.Mk, t) + self.tBk

    def errors(self, R, t):
        p, q = self.rays(R)
        return exact_error(p, q, self.tau(np.asarray(t, dtype=float)))

    def E(self, R, t):
        return float(np.max(self.errors(R, t)))

    def rows(self, n, idx):
        """Rows ``A t <= b`` of ``n·tau <= 0`` for normals n (K,3) of correspondences idx (K,)."""
        A = np.einsum("kji,kj->ki", self.Mk[idx], n)
        b = -np.einsum("kj,kj->k", n, self.tBk[idx])
        return A, b

    # -- the relaxation test
    def feasible(self, R, alpha, t_hint=None, lens=None, support=None):
        """Is there t with tau_k in K(p_k, alpha) + K(-q_k, alpha) for all k?

        Returns ("feasible", t) | ("infeasible", None) | ("unknown", t or None).  ``lens``: the
        :class:`Lens` at (R, alpha) and ``support``: its (h, n) at the hint, when already
        computed.
        """
        self.feas_calls += 1
        t = np.zeros(3) if t_hint is None else np.clip(np.asarray(t_hint, float), -self.t_max, self.t_max)
        if lens is None:
            p, q = self.rays(R)
            lens = Lens(p, q, alpha)
        if lens.idx.size == 0:
            return "feasible", t
        h, n = lens.support(self.tau(t)) if support is None else support
        if np.max(h) <= self.margin:
            return "feasible", t
        lp = self.lp
        lp.reset()
        in_lp = np.zeros(len(h), dtype=bool)
        for _round in range(self.max_rounds):
            viol = np.nonzero(h > self.margin)[0]
            if viol.size == 0:
                return "feasible", t
            worst = viol[np.argsort(-h[viol])[: self.cuts_per_round]]
            # The deepest cut at the witness for each of the worst violated correspondences,
            # and the four lens rows of §3 of those entering the LP for the first time.
            new = worst[~in_lp[worst]]
            in_lp[new] = True
            nrm = [n[worst]]
            idx = [worst]
            if new.size:
                nrm.append(lens.normals4(new).reshape(-1, 3))
                idx.append(np.repeat(new, 4))
            A, b = self.rows(np.vstack(nrm), np.concatenate(idx))
            lp.add_rows(A, b)
            res = lp.solve()
            self.cut_rounds += 1
            if res.status == "infeasible":
                return "infeasible", None
            if res.status == "unknown":
                self.unknown += 1
                return "unknown", res.t
            t = res.t
            h, n = lens.support(self.tau(t))
        self.unknown += 1
        return "unknown", t

    @property
    def lps(self):
        return self.lp.solves


# --------------------------------------------------------------------------- fixed rotation
def _optimal_t(data: _Data, R, t_hint=None, target=None, rel=1e-4, abs_=1e-12, max_iter=60):
    """min_t E(R, t) by bisection on eps of the fixed-rotation test (§4).

    Returns (value, t, certified_lower) with ``value = E(R, t)`` achieved, or None when a
    ``target`` is given and the test at ``eps = target`` is not feasible (no t reaches it).
    """
    t0 = np.zeros(3) if t_hint is None else np.asarray(t_hint, float)
    best_t = t0
    best = data.E(R, t0)
    lo = 0.0
    cert_lo = 0.0
    if target is not None:
        if best < target:
            hi = best
        else:
            st, t = data.feasible(R, target, t0)
            if st != "feasible":
                return None
            e = data.E(R, t)
            if e < best:
                best, best_t = e, t
            hi = min(target, best)
    else:
        hi = best
    for _ in range(max_iter):
        if hi - lo <= max(abs_, rel * hi):
            break
        mid = 0.5 * (lo + hi)
        st, t = data.feasible(R, mid, best_t)
        if st == "feasible":
            e = data.E(R, t)
            if e < best:
                best, best_t = e, t
            hi = min(mid, best)
        else:
            lo = mid
            if st == "infeasible":
                cert_lo = mid
    if target is not None and best >= target:
        return None
    return best, best_t, cert_lo


def _polish_slp(data: _Data, R, t, step, min_step, max_iter=60):
    """Local descent of E(R, t) over (R, t) jointly: sequential linear programming with a
    trust region on ``max_k e_k`` (errors linearised by finite differences in a rotation
    increment ``R <- exp(w) R`` and a translation increment).  Returns (R, t, E, iterations).

    Only a speed lever (a good incumbent U prunes more); nothing certified depends on it.
    """
    scale = max(float(np.max(np.linalg.norm(data.tBk, axis=1))), 1e-12)
    R = np.asarray(R, float)
    t = np.asarray(t, float)
    e = data.errors(R, t)
    val = float(e.max())
    rad = np.array([step] * 3 + [step * scale] * 3)
    it = 0
    for it in range(1, max_iter + 1):
        if rad[0] < min_step or val <= 0.0:
            break
        # Only the correspondences that can become maximal within the trust region matter.
        # Forward differences, with a step well below the current error: near E = 0 the
        # errors behave like |residual| and a larger step would straddle the kink.
        fd = np.array([1.0] * 3 + [scale] * 3) * min(1e-7, 1e-3 * val)
        J = np.empty((e.size, 6))
        for k in range(6):
            d = np.zeros(6)
            d[k] = fd[k]
            J[:, k] = (data.errors(rotation_from_rotvec(d[:3]) @ R, t + d[3:]) - e) / fd[k]
        reach = np.abs(J) @ rad
        act = np.nonzero(e + reach >= val)[0]
        step_res = minimax_step(J[act] / (1.0 / rad), e[act], np.ones(6))
        if step_res is None:
            break
        x, z = step_res
        x = x * rad
        pred = val - z
        if pred <= 1e-15 * max(val, 1e-300):
            rad = rad * 0.25
            continue
        R1 = rotation_from_rotvec(x[:3]) @ R
        t1 = np.clip(t + x[3:], -data.t_max, data.t_max)
        e1 = data.errors(R1, t1)
        v1 = float(e1.max())
        ratio = (val - v1) / pred
        if v1 < val:
            R, t, e, val = R1, t1, e1, v1
        if ratio > 0.75:
            rad = rad * 2.0
        elif ratio < 0.25:
            rad = rad * 0.25
    return R, t, val, it


# --------------------------------------------------------------------------- result
@dataclass
class ReferenceSolution:
    """What :func:`solve_reference` returns (angles in radians)."""

    R: np.ndarray
    t: np.ndarray
    error: float          # U: the exact E(R, t) of §2 at the returned X
    lower_bound: float    # L: certified, no X with |t|_inf <= t_max has E < L
    gap: float
    tolerance: float      # the tol of the final pruning threshold U - tol
    status: str           # "optimal" | "time_limit" | "node_limit" | "resolution_limit"
    t_max: float
    errors: np.ndarray    # (N,) exact error per correspondence at (R, t)
    stats: dict = field(default_factory=dict)

    @property
    def X(self) -> np.ndarray:
        X = np.eye(4)
        X[:3, :3] = self.R
        X[:3, 3] = self.t
        return X


# --------------------------------------------------------------------------- public helpers
def exact_errors(rays_i, rays_j, motion_index, R_B, t_B, R, t) -> np.ndarray:
    """Exact per-correspondence error e (ALGORITHM.md §2) at X = (R, t), radians, (N,)."""
    xi, xj, mi, R_B, t_B = _as_problem_arrays(rays_i, rays_j, motion_index, R_B, t_B)
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float).reshape(3)
    p = xi @ R.T
    q = np.einsum("nij,nj->ni", R_B[mi], xj @ R.T)
    tau = np.einsum("nij,j->ni", R_B[mi] - np.eye(3)[None], t) + t_B[mi]
    return exact_error(p, q, tau)


def lens_rows(rays_i, rays_j, motion_index, R_B, t_B, R_center, alpha):
    """The four lens constraints of ALGORITHM.md §3, in the layout of ``_core.lens_rows``.

    Returns (A (K, 3), b (K,), corr (K,) int64): rows ``A[k] @ t <= b[k]`` meaning
    ``n·tau <= 0`` with ``A = (R_B - I)^T n``, ``b = -n·t_B``; four rows per correspondence with
    a non-empty lens (gamma > 2 alpha), in input order: corner +e3, corner -e3, in-plane point at
    pi/2 - alpha from -p towards q, in-plane point at pi/2 - alpha from q towards -p.
    """
    xi, xj, mi, R_B, t_B = _as_problem_arrays(rays_i, rays_j, motion_index, R_B, t_B)
    R = np.asarray(R_center, dtype=float)
    p = xi @ R.T
    q = np.einsum("nij,nj->ni", R_B[mi], xj @ R.T)
    normals, ne = lens_normals(p, q, float(alpha))
    idx = np.nonzero(ne)[0]
    n = normals[idx].reshape(-1, 3)
    corr = np.repeat(idx, 4).astype(np.int64)
    M = R_B[mi][corr] - np.eye(3)[None]
    A = np.einsum("kji,kj->ki", M, n)
    b = -np.einsum("kj,kj->k", n, t_B[mi][corr])
    return A, b, corr


def optimal_translation(rays_i, rays_j, motion_index, R_B, t_B, R, *, t_max=None,
                        lp_margin=1e-9, rel=1e-6):
    """For a fixed rotation R: the translation minimising E(R, t) (bisection on eps, §4).

    Returns (E, t): the exact E achieved at the returned t.
    """
    xi, xj, mi, R_B, t_B = _as_problem_arrays(rays_i, rays_j, motion_index, R_B, t_B)
    t_max = default_t_max(t_B) if t_max is None else float(t_max)
    scale = float(np.max(np.linalg.norm(t_B, axis=1))) or 1.0
    data = _Data(xi, xj, mi, R_B, t_B, t_max, lp_margin * scale)
    val, t, _ = _optimal_t(data, np.asarray(R, float), rel=rel)
    return val, t


# --------------------------------------------------------------------------- search
def solve_reference(
    rays_i, rays_j, motion_index, R_B, t_B, *,
    rel_tol: float = 1e-2,
    abs_tol: float = 1e-9,
    t_max: Optional[float] = None,
    prior_rotation: Optional[np.ndarray] = None,
    min_half_side: float = 1e-9,
    max_cubes: Optional[int] = 2_000_000,
    time_limit_s: Optional[float] = None,
    lp_margin: float = 1e-9,
    polish: bool = True,
    full_candidates_per_level: int = 2,
) -> ReferenceSolution:
    """Globally optimal L∞ hand-eye calibration by rotation search (ALGORITHM.md §4).

    Breadth-first over the angle-axis ball ``|r| <= pi``.  A cube of half-side sigma at centre
    ``r_c`` is discarded when the relaxation at ``alpha = eps + sqrt(3) sigma`` with
    ``eps = U - tol`` (``tol = max(abs_tol, rel_tol U)``, U the best exact E so far, always the
    newest) is infeasible; otherwise split into 8.  Candidates: the LP witness at every
    surviving centre (exact E there), and at the best few centres of each level the optimal t
    for that rotation (bisection); every improvement of U, and the prior, are polished locally
    (sequential LP on the exact errors, finite differences).  When no cube is left, ``L = U - tol`` is certified; cubes
    that reach ``min_half_side`` still feasible each lower L to the largest eps at which their
    own LP is (certifiably) infeasible.

    ``t_max``: bound on ``|t|_inf`` (default 10 x the largest |t_B|); the certificate holds for
    it.  ``lp_margin`` is relative to the largest |t_B|.  Returns a :class:`ReferenceSolution`.
    """
    t_start = time.perf_counter()
    xi, xj, mi, R_B, t_B = _as_problem_arrays(rays_i, rays_j, motion_index, R_B, t_B)
    if not (rel_tol >= 0 and abs_tol > 0):
        raise ValueError("need rel_tol >= 0 and abs_tol > 0")
    t_max = default_t_max(t_B) if t_max is None else float(t_max)
    if not t_max > 0:
        raise ValueError(f"t_max must be > 0, got {t_max}")
    scale = float(np.max(np.linalg.norm(t_B, axis=1))) or 1.0
    data = _Data(xi, xj, mi, R_B, t_B, t_max, lp_margin * scale)

    def tol_of(u):
        return max(abs_tol, rel_tol * u) if np.isfinite(u) else abs_tol

    stats = dict(cubes_visited=0, cubes_pruned=0, cubes_dropped_outside=0, lps=0, cut_rounds=0,
                 feasibility_tests=0, max_depth=0, min_size_cubes=0, ub_updates=0,
                 polish_iterations=0, full_candidates=0, unknown_lp=0, wall_time_s=0.0, levels=[])
    best = {"U": math.inf, "R": np.eye(3), "t": np.zeros(3)}

    def offer(R, val, t, polish_step=None):
        if val < best["U"]:
            best.update(U=val, R=R, t=t)
            stats["ub_updates"] += 1
            if polish and polish_step is not None:
                step = min(max(polish_step, 4 * tol_of(val)), 0.1)
                Rp, tp, vp, ev = _polish_slp(data, R, t, step, 1e-9 * step)
                stats["polish_iterations"] += ev
                if vp < best["U"]:
                    best.update(U=vp, R=Rp, t=tp)
                    stats["ub_updates"] += 1

    if prior_rotation is not None:
        R0 = np.asarray(prior_rotation, dtype=float)
        if R0.shape != (3, 3) or not np.all(np.isfinite(R0)):
            raise ValueError("prior_rotation must be a finite (3, 3) rotation")
        u, _, vt = np.linalg.svd(R0)
        R0 = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
        val, t0, _ = _optimal_t(data, R0)
        offer(R0, val, t0, polish_step=max(val, 1e-3))

    status = "optimal"
    # The frontier of one level: centres (C, 3) of cubes of half-side sig, and each cube's
    # parent's LP witness (C, 3) (tested against the child's cones before any LP is solved).
    centres = np.zeros((1, 3))
    hints = np.tile(best["t"], (1, 1))
    sig = math.pi
    min_size = []
    depth = 0
    stopped = None
    N = xi.shape[0]
    block = max(1, 200_000 // max(N, 1))
    offsets = np.array([[dx, dy, dz] for dx in (-1, 1) for dy in (-1, 1) for dz in (-1, 1)], float)
    while centres.shape[0]:
        if best["U"] - tol_of(best["U"]) <= 0.0:
            # E >= 0 everywhere, so L = 0 is certified as it stands: nothing to search for.
            centres = centres[:0]
            break
        stats["max_depth"] = depth
        # Drop cubes whose nearest point to the origin is farther than pi.
        nearest = np.clip(0.0, centres - sig, centres + sig)
        inside = np.linalg.norm(nearest, axis=1) <= math.pi
        stats["cubes_dropped_outside"] += int(np.count_nonzero(~inside))
        centres, hints = centres[inside], hints[inside]
        C = centres.shape[0]
        keep = np.zeros(C, dtype=bool)
        witness = hints.copy()
        cheap = np.full(C, math.inf)
        visited_level = 0
        for s0 in range(0, C, block):
            if time_limit_s is not None and time.perf_counter() - t_start > time_limit_s:
                stopped = "time_limit"
            if max_cubes is not None and stats["cubes_visited"] >= max_cubes:
                stopped = "node_limit"
            if stopped:
                # The unvisited cubes of this level stay open.
                keep[s0:] = True
                break
            s1 = min(C, s0 + block)
            if max_cubes is not None:
                s1 = min(s1, s0 + max(1, max_cubes - stats["cubes_visited"]))
            idx = np.arange(s0, s1)
            stats["cubes_visited"] += idx.size
            visited_level += idx.size
            Rcs = rotations_from_rotvecs(centres[idx])
            U = best["U"]
            alpha = (U - tol_of(U)) + SQRT3 * sig
            if not np.isfinite(alpha) or alpha >= 0.5 * math.pi:
                # Every lens is empty (gamma <= pi <= 2 alpha): nothing constrains t.
                keep[idx] = True
                continue
            # Batched test of the parents' witnesses against every child's exact cones.
            P = np.einsum("cij,nj->cni", Rcs, xi)
            Q = np.einsum("nij,cnj->cni", data.RBk, np.einsum("cij,nj->cni", Rcs, xj))
            Q /= np.linalg.norm(Q, axis=2, keepdims=True)
            T = np.einsum("nij,cj->cni", data.Mk, hints[idx]) + data.tBk[None]
            blens = Lens(P.reshape(-1, 3), Q.reshape(-1, 3), alpha)
            h, nn = blens.support(T.reshape(-1, 3))
            h = h.reshape(idx.size, N)
            nn = nn.reshape(idx.size, N, 3)
            ok = np.all(h <= data.margin, axis=1)
            keep[idx[ok]] = True
            for j in np.nonzero(~ok)[0]:
                k = idx[j]
                st, t = data.feasible(Rcs[j], alpha, hints[k], lens=blens.part(j * N, (j + 1) * N),
                                      support=(h[j], nn[j]))
                if st == "infeasible":
                    stats["cubes_pruned"] += 1
                    continue
                keep[k] = True
                if t is not None:
                    witness[k] = t
            # Cheap candidates: the exact E at each surviving centre's witness.
            sv = idx[keep[idx]]
            if sv.size:
                loc = sv - s0
                T2 = np.einsum("nij,cj->cni", data.Mk, witness[sv]) + data.tBk[None]
                e = exact_error(P[loc].reshape(-1, 3), Q[loc].reshape(-1, 3), T2.reshape(-1, 3))
                e = e.reshape(sv.size, N).max(axis=1)
                cheap[sv] = e
                j = int(np.argmin(e))
                offer(Rcs[loc[j]], float(e[j]), witness[sv[j]].copy(), polish_step=sig)
        stats["levels"].append(dict(depth=depth, half_side=float(sig), cubes=int(visited_level),
                                    survivors=int(np.count_nonzero(keep)),
                                    upper_bound=float(best["U"]),
                                    elapsed_s=time.perf_counter() - t_start))
        if stopped:
            open_c, open_h = centres[keep], witness[keep]
            break
        # Full candidates: the optimal t at the most promising centres of this level.
        order = np.argsort(cheap)
        for k in order[:full_candidates_per_level]:
            if not keep[k]:
                continue
            Rc = rotation_from_rotvec(centres[k])
            stats["full_candidates"] += 1
            U = best["U"]
            res = _optimal_t(data, Rc, t_hint=witness[k], target=U if np.isfinite(U) else None)
            if res is not None:
                offer(Rc, res[0], res[1], polish_step=min(sig, max(res[0], 1e-3)))
        centres, hints = centres[keep], witness[keep]
        if sig <= min_half_side:
            min_size = list(zip(centres, [sig] * len(centres), hints))
            break
        sig = 0.5 * sig
        centres = (centres[:, None, :] + sig * offsets[None]).reshape(-1, 3)
        hints = np.repeat(hints, 8, axis=0)
        depth += 1

    U = best["U"]
    tol = tol_of(U)
    L = U - tol

    def cube_bound(c, sig, t_hint, steps=40):
        """Largest eps at which the cube's LP (alpha = eps + sqrt(3) sigma) is certified
        infeasible (0 when it is feasible at eps = 0)."""
        Rc = rotation_from_rotvec(c)
        d = SQRT3 * sig
        st, _ = data.feasible(Rc, d, t_hint)
        if st != "infeasible":
            return 0.0
        lo, hi = 0.0, max(U - tol, 0.0)
        st, _ = data.feasible(Rc, hi + d, t_hint)
        if st == "infeasible":
            return hi
        for _ in range(steps):
            if hi - lo <= 1e-3 * tol:
                break
            mid = 0.5 * (lo + hi)
            st, _ = data.feasible(Rc, mid + d, t_hint)
            if st == "infeasible":
                lo = mid
            else:
                hi = mid
        return lo

    if stopped:
        status = stopped
        remaining = list(zip(open_c, [sig] * len(open_c), open_h))
        if len(remaining) > 200:
            L = 0.0  # too many open cubes to bound one by one: the trivial bound
        else:
            for c, sig, t_hint in remaining:
                L = min(L, cube_bound(c, sig, t_hint, steps=12))
    if min_size:
        stats["min_size_cubes"] = len(min_size)
        for c, sig, t_hint in min_size:
            L = min(L, cube_bound(c, sig, t_hint))
        if status == "optimal":
            status = "resolution_limit"
    L = max(L, 0.0)

    R, t = best["R"], best["t"]
    errs = data.errors(R, t)
    U = float(np.max(errs))
    stats["lps"] = data.lps
    stats["cut_rounds"] = data.cut_rounds
    stats["feasibility_tests"] = data.feas_calls
    stats["unknown_lp"] = data.unknown
    stats["wall_time_s"] = time.perf_counter() - t_start
    return ReferenceSolution(R=R, t=t, error=U, lower_bound=float(L), gap=float(U - L),
                             tolerance=float(tol), status=status, t_max=t_max, errors=errs,
                             stats=stats)
