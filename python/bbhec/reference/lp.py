"""The reference's LP (HiGHS through highspy): is there ``t`` with ``A t <= b + margin`` in a box?

Solved as ``min_{t, s} s`` subject to ``A t - s <= b``, ``|t|_inf <= t_max`` (the same
formulation as ``_core.lp_feasible``).  HiGHS is a floating-point solver, so its verdict is
not trusted blindly (ALGORITHM.md §6: a wrong "infeasible" breaks the guarantee):

* "infeasible" is declared only with a certificate checked here in numpy: the row duals ``y``
  (``y >= 0``, ``sum y = 1``) give, by weak duality, the lower bound
  ``s* >= min_{|t|_inf <= t_max} y·(A t - b) = -y·b - t_max |A^T y|_1``, which must exceed the
  margin;
* "feasible" comes with the witness ``t`` (its residual ``max(A t - b)`` is recomputed here).

Anything in between (HiGHS failed, or its duals do not certify) is reported as ``unknown``,
which callers treat as "cannot prune".
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Optional

import numpy as np

import highspy

__all__ = ["LPResult", "BoxLP", "dual_bound"]

_INF = highspy.kHighsInf
_banner_done = False


def _new_highs() -> "highspy.Highs":
    """A silent HiGHS instance (HiGHS prints a banner on stdout at its first construction;
    it is swallowed here so that ``bbhec bench --json`` stays machine-readable)."""
    global _banner_done
    if _banner_done:
        h = highspy.Highs()
    else:
        sys.stdout.flush()
        saved = os.dup(1)
        try:
            with open(os.devnull, "w") as null:
                os.dup2(null.fileno(), 1)
                h = highspy.Highs()
        finally:
            os.dup2(saved, 1)
            os.close(saved)
        _banner_done = True
    h.setOptionValue("output_flag", False)
    h.setOptionValue("primal_feasibility_tolerance", 1e-10)
    h.setOptionValue("dual_feasibility_tolerance", 1e-10)
    h.setOptionValue("presolve", "off")
    h.setOptionValue("threads", 1)
    return h


def dual_bound(A: np.ndarray, b: np.ndarray, y: np.ndarray, t_max: float) -> float:
    """Weak-duality lower bound on ``min_{|t|<=t_max} max_k (A_k t - b_k)`` from weights ``y``."""
    y = np.maximum(np.asarray(y, dtype=float), 0.0)
    s = float(y.sum())
    if not s > 0:
        return -np.inf
    y = y / s
    return float(-(y @ b) - t_max * np.abs(A.T @ y).sum())


@dataclass
class LPResult:
    """One LP answer.  ``status``: "feasible" | "infeasible" | "unknown"."""

    status: str
    t: Optional[np.ndarray]      # witness (also for "unknown" when HiGHS gave one)
    residual: float              # HiGHS's s* (nan when it failed)
    bound: float                 # certified lower bound on s* (-inf when none)
    certificate: np.ndarray      # rows with positive dual weight (for "infeasible")


class BoxLP:
    """A growing set of rows ``A t <= b`` over the box ``|t|_inf <= t_max`` (3 unknowns).

    Rows can be added between solves (cutting planes); HiGHS then re-solves from its last basis.
    """

    def __init__(self, t_max: float, margin: float):
        self.t_max = float(t_max)
        self.margin = float(margin)
        self.h = _new_highs()
        self.A = np.zeros((0, 3))
        self.b = np.zeros(0)
        self.solves = 0
        self._model_passed = False

    def reset(self) -> None:
        self.A = np.zeros((0, 3))
        self.b = np.zeros(0)
        self._model_passed = False

    def add_rows(self, A: np.ndarray, b: np.ndarray) -> None:
        A = np.asarray(A, dtype=float).reshape(-1, 3)
        b = np.asarray(b, dtype=float).reshape(-1)
        if A.shape[0] == 0:
            return
        if self._model_passed:
            K = A.shape[0]
            vals = np.hstack([A, -np.ones((K, 1))]).ravel()
            starts = np.arange(0, 4 * K, 4, dtype=np.int32)
            index = np.tile(np.arange(4, dtype=np.int32), K)
            self.h.addRows(K, np.full(K, -_INF), b, vals.size, starts, index, vals)
        self.A = np.vstack([self.A, A])
        self.b = np.concatenate([self.b, b])

    def _pass_model(self) -> None:
        K = self.A.shape[0]
        lp = highspy.HighsLp()
        lp.num_col_ = 4
        lp.num_row_ = K
        lp.col_cost_ = np.array([0.0, 0.0, 0.0, 1.0])
        lp.col_lower_ = np.array([-self.t_max] * 3 + [-_INF])
        lp.col_upper_ = np.array([self.t_max] * 3 + [_INF])
        lp.row_lower_ = np.full(K, -_INF)
        lp.row_upper_ = self.b.copy()
        lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
        lp.a_matrix_.num_col_ = 4
        lp.a_matrix_.num_row_ = K
        lp.a_matrix_.start_ = np.arange(0, 4 * K + 1, 4, dtype=np.int32)
        lp.a_matrix_.index_ = np.tile(np.arange(4, dtype=np.int32), K)
        lp.a_matrix_.value_ = np.hstack([self.A, -np.ones((K, 1))]).ravel()
        self.h.clearModel()
        self.h.passModel(lp)
        self._model_passed = True

    def solve(self) -> LPResult:
        """Solve over the current rows (at least one row is required)."""
        if self.A.shape[0] == 0:
            return LPResult("feasible", np.zeros(3), -np.inf, -np.inf, np.zeros(0, np.int64))
        if not self._model_passed:
            self._pass_model()
        self.h.run()
        self.solves += 1
        status = self.h.getModelStatus()
        if status != highspy.HighsModelStatus.kOptimal:
            # Rebuild once from scratch (a warm start can stall on a degenerate basis).
            self._pass_model()
            self.h.run()
            self.solves += 1
            status = self.h.getModelStatus()
            if status != highspy.HighsModelStatus.kOptimal:
                return LPResult("unknown", None, np.nan, -np.inf, np.zeros(0, np.int64))
        sol = self.h.getSolution()
        x = np.array(sol.col_value, dtype=float)
        t = np.clip(x[:3], -self.t_max, self.t_max)
        s_star = float(x[3])
        resid = float(np.max(self.A @ t - self.b))
        if resid <= self.margin:
            return LPResult("feasible", t, s_star, -np.inf, np.zeros(0, np.int64))
        y = -np.array(sol.row_dual, dtype=float)  # HiGHS: duals of <= rows are <= 0 (minimise)
        bound = dual_bound(self.A, self.b, y, self.t_max)
        if bound > self.margin:
            cert = np.nonzero(y > 1e-12 * max(float(np.max(y)), _TINY_Y))[0].astype(np.int64)
            return LPResult("infeasible", t, s_star, bound, cert)
        return LPResult("unknown", t, s_star, bound, np.zeros(0, np.int64))


_TINY_Y = 1e-300


def minimax_step(J: np.ndarray, e: np.ndarray, radius: np.ndarray) -> Optional[tuple[np.ndarray, float]]:
    """``min_{x, z} z`` s.t. ``e + J x <= z``, ``|x_i| <= radius_i``: one step of sequential
    linear programming on a max of functions (the incumbent polish).  Returns ``(x, z)`` or
    None when HiGHS fails."""
    K, d = J.shape
    h = _new_highs()
    lp = highspy.HighsLp()
    lp.num_col_ = d + 1
    lp.num_row_ = K
    lp.col_cost_ = np.concatenate([np.zeros(d), [1.0]])
    lp.col_lower_ = np.concatenate([-radius, [-_INF]])
    lp.col_upper_ = np.concatenate([radius, [_INF]])
    lp.row_lower_ = np.full(K, -_INF)
    lp.row_upper_ = -np.asarray(e, dtype=float)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.num_col_ = d + 1
    lp.a_matrix_.num_row_ = K
    lp.a_matrix_.start_ = np.arange(0, (d + 1) * K + 1, d + 1, dtype=np.int32)
    lp.a_matrix_.index_ = np.tile(np.arange(d + 1, dtype=np.int32), K)
    lp.a_matrix_.value_ = np.hstack([J, -np.ones((K, 1))]).ravel()
    h.passModel(lp)
    h.run()
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        return None
    x = np.array(h.getSolution().col_value, dtype=float)
    return np.clip(x[:d], -radius, radius), float(x[d])
