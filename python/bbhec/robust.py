"""Outlier removal with a guarantee, by the global search itself (issue 9 item 1).

Given an angular threshold ``ε``, a correspondence is an *inlier* of the true hand-eye transform
``X°`` (with ``|t°|_∞ ≤ t_max``) when its exact error (ALGORITHM.md §2) is below ``ε``, and an
outlier otherwise.  The rounds remove correspondences until the rest fit within ``ε``; every set
removed is *proven* to contain at least one outlier.

**The guarantee** (Sim & Hartley, CVPR 2006, argue it for quasiconvex problems; here the global
search plays the part that convexity plays there).  Run the search on a set ``S`` in decision
mode (``target_error = ε``, rust/search/bnb.rs): every cube of the rotation ball is discarded by an LP
infeasibility certificate at a threshold of at most ``ε``, each valid for every ``t`` in the box.
When the frontier empties without an ``X`` of ``E_S ≤ ε`` (status ``target_unreachable``), no
``X`` with ``|t|_∞ ≤ t_max`` has ``max_{i∈S} e_i(X) < ε``.  If every member of ``S`` were an
inlier, ``X°`` would have ``max_{i∈S} e_i(X°) < ε``: a contradiction.  So ``S`` contains an
outlier.  In the quasiconvex case the support set of the L∞ minimiser is such an ``S`` (a local
certificate is global there); for the rotation search the support of the L∞ optimum proves
nothing by itself (another rotation may fit it better), so each ``S`` is proven by a search of
its own.  It is kept small (a few to a few dozen correspondences) so that the proof is quick.

**The rounds.**  1. Fit the kept set: a decision search at ``ε`` (seeded from the previous
round's rotation: the warm start; the previous lower bound is not reused, since it bounds a
larger set), then Cauchy-loss least-squares refinements (:mod:`bbhec.refine`) from its answer
and from the last round's ranking fit (in the first round from :mod:`bbhec.robust_start`:
per-motion RANSAC essential matrices and a least-median hand-eye rotation, which gross outliers
cannot move where the L∞ fit over everything can be anywhere); the fit leaving the fewest kept
correspondences above ``ε`` ranks them by error.  Stop when one fits every kept correspondence
within ``ε``.  2. ``S`` = the worst half of those above ``ε`` (at least one).  3. Prove ``S``: decision
search on ``S`` alone.  If ``S`` can be fitted within ``ε``, add the worst kept correspondences at
that fit (``S`` grows by half each time, so a few searches settle it); if that fit fits every kept
correspondence, the rounds are done.  4. Remove ``S``.  A proof that runs out of its budget removes instead what the robust
least-squares fit of the kept set puts above ``ε``, recorded as unproven (``Round.proven``,
``Round.reason``): nothing is dropped silently.

**Re-admission.**  Removing ``S`` whole also removes the inliers in it.  When the rounds end at an
``X`` that fits every kept correspondence within ``ε`` (its least-squares refinement, when that
still fits), each removed correspondence whose error at that ``X`` is within ``ε`` is put back
(the same ``X`` then still fits the kept set, so the invariant holds).  After the certified L∞
solve over the kept set (:func:`bbhec.solve`), those whose error at the optimum is at most the
optimum's own max error are put back too: the optimum's error is unchanged and its lower bound
stays valid (adding correspondences can only raise the optimum), so nothing needs re-proving.
Any others within ``ε`` there need one more certified solve, which :func:`bbhec.solve` runs.

**The last step** (in :func:`bbhec.solve`): the inliers' robust least-squares fit is nearer the
truth than any L∞ fit, which a marginal correspondence can pull.  At that fit, removed
correspondences within ``ε`` are put back and kept ones above ``ε`` are removed (a round with
reason "robust fit": not proven by the search, since the L∞ fit could accommodate them, but
inconsistent with the statistical answer the user takes home); the change is kept only when the
certified L∞ optimum over the new set still fits within ``ε``.

What was not built: the exact "L∞ with at most k outliers" optimum by a tree search over the
infeasibility certificates (Chin et al., CVPR 2015).  There each certificate is a basis of at
most d+1 measurements; in the rotation search a certificate is a whole search tree whose cubes
each use their own 1-4 correspondences, so a node of that tree would branch over hundreds of
correspondences and cost a global search per node.  The rounds above keep the guarantee that
matters (every removal is justified), at a few searches per round.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from .errors import InputError
from .robust_start import RobustStart, robust_start

__all__ = ["Round", "OutlierRemoval", "remove_outliers", "readmit", "finish_removal"]

#: Cubes allowed to one decision search of a round (fit or proof): a node limit, not a time
#: limit, so that the rounds (and which removals are proven) do not depend on the machine's
#: speed or load.
ROUND_SEARCH_CUBES = 1_000_000
#: A safety cap on the seconds of one decision search.
ROUND_SEARCH_S = 120.0
#: Rounds at most (each removes at least one correspondence).
MAX_ROUNDS = 200


@dataclass
class Round:
    """One removal round."""

    #: Indices (into the input's correspondences) removed in this round.
    removed: np.ndarray
    #: True when the search proved that no X fits all of ``removed`` within the threshold
    #: (so at least one of them is an outlier); False for the fallback removal of one.
    proven: bool
    #: Largest error of the kept set at the round's fit, radians (before the removal).
    fit_error_rad: float
    #: Correspondences kept after the round.
    kept_after: int
    #: Decision searches this round ran, and its wall time.
    searches: int
    seconds: float
    #: Why the set was removed: "proven" (the search), or "robust fit" (above the threshold
    #: at the robust least-squares fit of the kept set: when a proof ran out of its budget, and
    #: in the last step of bbhec.api.solve).
    reason: str = "proven"

    def to_dict(self) -> dict[str, Any]:
        return {"removed": [int(i) for i in self.removed], "proven": bool(self.proven),
                "reason": self.reason,
                "fit_error_deg": math.degrees(self.fit_error_rad),
                "kept_after": int(self.kept_after), "searches": int(self.searches),
                "seconds": float(self.seconds)}


@dataclass
class OutlierRemoval:
    """The outcome of :func:`remove_outliers`."""

    #: The threshold ε, radians.
    threshold_rad: float
    #: (N,) True for the correspondences kept (the inliers).
    inliers: np.ndarray
    #: The removal rounds, in order.
    rounds: list = field(default_factory=list)
    #: Indices removed by a round and put back (their error at the final fit is within ε).
    readmitted: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    #: (4, 4) an X at which every kept correspondence has error within ε.
    X_fit: Optional[np.ndarray] = None
    #: Wall time, seconds.
    wall_time_s: float = 0.0
    #: The first ranking's robust start (:mod:`bbhec.robust_start`), None where it could not
    #: be formed.
    start: Optional[RobustStart] = None

    @property
    def outliers(self) -> np.ndarray:
        """Indices (into the input) of the correspondences removed."""
        return np.flatnonzero(~self.inliers).astype(np.int64)

    @property
    def all_proven(self) -> bool:
        return all(r.proven for r in self.rounds)

    def to_dict(self) -> dict[str, Any]:
        return {"threshold_deg": math.degrees(self.threshold_rad),
                "rounds": [r.to_dict() for r in self.rounds],
                "all_rounds_proven": self.all_proven,
                "readmitted": [int(i) for i in self.readmitted],
                "ranking_start": None if self.start is None else {
                    "motions_used": [int(k) for k in self.start.motions_used],
                    "ransac_inliers_per_motion": [int(c) for c in
                                                  self.start.inliers_per_motion]},
                "wall_time_s": float(self.wall_time_s)}


class _Searcher:
    """Decision searches of the core over subsets of one problem's correspondences."""

    def __init__(self, problem, t_max: float, threads: int, seed: int):
        from .api import core

        self.problem = problem
        self.core = core()
        self.base = {"rel_tol": 0.1, "abs_tol": 1e-9, "max_translation": float(t_max),
                     "threads": int(threads), "seed": int(seed)}
        self.count = 0

    def decide(self, mask: np.ndarray, target: float, prior: Optional[np.ndarray],
               seconds: float) -> Optional[dict]:
        """The core's decision search at ``target`` over the correspondences in ``mask``, or
        None when that subset is not observable on its own (too few rotating motions)."""
        from .api import _core_arrays

        sub = self.problem.select(corr=mask)
        opts = dict(self.base, target_error=float(target), time_limit_s=float(seconds),
                    node_limit=ROUND_SEARCH_CUBES)
        self.count += 1
        try:
            return self.core.solve(*_core_arrays(sub), opts, prior_rotation=prior)
        except ValueError as exc:
            if "unobservable" in str(exc):
                return None
            raise

    def errors(self, X: np.ndarray) -> np.ndarray:
        """Exact errors of every correspondence of the problem at X, radians."""
        from .api import _errors

        return _errors(self.core, self.problem, X)


def _X(raw: dict) -> np.ndarray:
    from .api import _X_of

    return _X_of(raw)


def _check_motions(problem, kept: np.ndarray, threshold_rad: float, *,
                   allow_empty: bool = False) -> None:
    """InputError when the kept set leaves a motion empty (unless ``allow_empty``: during the
    rounds, where re-admission may refill it) or fewer than two rotating motions."""
    from .io import MIN_AXIS_ANGLE_DEG, observability

    counts = np.bincount(problem.pair_index[kept], minlength=problem.n_motions)
    empty = np.flatnonzero(counts == 0)
    thr = f"{math.degrees(threshold_rad):.4g}°"
    if empty.size and not allow_empty:
        k = int(empty[0])
        pair = (int(problem.pairs[k, 0]), int(problem.pairs[k, 1]))
        raise InputError(
            f"inlier threshold {thr} leaves motion {k} {pair} without inliers (all "
            f"{int(np.sum(problem.pair_index == k))} of its correspondences exceed it; "
            f"{empty.size} motion(s) emptied): raise --inlier-threshold or remove the pair",
            key="inlier_threshold_deg")
    n_rot, spread = observability(problem.R_B[np.unique(problem.pair_index[kept])])
    if n_rot < 2 or spread <= MIN_AXIS_ANGLE_DEG:
        raise InputError(f"inlier threshold {thr} leaves fewer than two usable motions with "
                         "non-parallel rotation axes", key="inlier_threshold_deg")


def readmit(problem, kept: np.ndarray, errors: np.ndarray, threshold_rad: float) -> np.ndarray:
    """Indices of removed correspondences whose error (at an X that fits the kept set within
    the threshold) is within the threshold."""
    return np.flatnonzero(~kept & (errors <= threshold_rad)).astype(np.int64)


def remove_outliers(problem, threshold_rad: float, *, t_max: float, threads: int = 0,
                    seed: int = 0, prior: Optional[np.ndarray] = None,
                    search_seconds: float = ROUND_SEARCH_S,
                    progress: Optional[Callable[[dict], None]] = None) -> OutlierRemoval:
    """Remove correspondences until the rest fit within ``threshold_rad`` (see the module doc).

    ``t_max``: the translation bound of every search (the full problem's, so that all proofs
    hold for the same set of transforms).  ``prior``: a (3, 3) rotation to start from.
    ``progress`` is called after each round with ``{round, kept, removed, proven}``.
    Raises :class:`InputError` when the threshold empties a motion or leaves the problem
    unobservable.
    """
    from .refine.lsq import refine

    start = time.perf_counter()
    thr = float(threshold_rad)
    N = problem.n_corr
    kept = np.ones(N, dtype=bool)
    s = _Searcher(problem, t_max, threads, seed)
    result = OutlierRemoval(threshold_rad=thr, inliers=kept)
    R_prev = prior
    X_rank = None
    for n_round in range(MAX_ROUNDS):
        t_round = time.perf_counter()
        n_search0 = s.count
        _check_motions(problem, kept, thr, allow_empty=True)
        raw = s.decide(kept, thr, R_prev, search_seconds)
        if raw is None:
            raise InputError(f"inlier threshold {math.degrees(thr):.4g}° leaves an unobservable "
                             "set of correspondences", key="inlier_threshold_deg")
        X = _X(raw)
        err = s.errors(X)
        if err[kept].max() <= thr:
            result.X_fit = X
            break
        # Rank by a robust fit (the L∞ fit chases the outliers): from the search's X and from
        # the last ranking fit, in the first round the robust start (bbhec.robust_start), which
        # a minority of outliers per motion cannot move; the fit that leaves the fewest kept
        # correspondences above the threshold ranks (then the smaller max error).
        if n_round == 0:
            result.start = robust_start(problem, thr, seed)
            X_rank = None if result.start is None else result.start.X
        fits = [(X, err)]
        for X0 in (X, X_rank):
            if X0 is not None:
                X_r = refine(problem, X0, kept, loss="cauchy").X
                fits.append((X_r, s.errors(X_r)))
        fitted = next((f for f in fits[1:] if f[1][kept].max() <= thr), None)
        if fitted is not None:
            result.X_fit = fitted[0]
            break
        X, err = min(fits, key=lambda f: (int(np.sum(f[1][kept] > thr)), float(f[1][kept].max())))
        X_rank = X
        R_prev = np.ascontiguousarray(X[:3, :3])
        idx = np.flatnonzero(kept)
        order = idx[np.argsort(-err[idx], kind="stable")]
        n_viol = int(np.sum(err[idx] > thr))
        S = order[:max(1, (n_viol + 1) // 2)]
        proven, done = False, False
        fit_error = float(err[kept].max())
        while True:
            mask = np.zeros(N, dtype=bool)
            mask[S] = True
            raw_S = s.decide(mask, thr, R_prev, search_seconds)
            if raw_S is not None and raw_S["status"] == "target_unreachable":
                proven = True
                break
            if raw_S is not None and raw_S["status"] not in ("target_reached", "optimal"):
                break  # out of time: not proven
            if raw_S is not None:
                X_S = _X(raw_S)
                err_S = s.errors(X_S)
                if err_S[kept].max() <= thr:
                    result.X_fit, done = X_S, True
                    break
                rank = err_S
            else:
                rank = err
            rest = idx[~np.isin(idx, S)]
            rest = rest[np.argsort(-rank[rest], kind="stable")]
            grow = rest[:max(4, S.size // 2)]
            grow = grow[rank[grow] > thr] if raw_S is not None else grow
            if grow.size == 0:
                break
            S = np.concatenate([S, grow])
        if done:
            break
        reason = "proven"
        if not proven:
            # No proof within the budget (a set that is only just infeasible needs a deep
            # search): remove what the robust fit of the kept set puts above the threshold
            # (its errors are ``err`` when the refinement ranked), recorded as unproven.
            ref = refine(problem, X, kept, loss="huber")
            err_fit = s.errors(ref.X)
            S = np.flatnonzero(kept & (err_fit > thr))
            if S.size == 0:
                S = order[:1]
            reason = "robust fit"
        kept[S] = False
        result.rounds.append(Round(removed=np.sort(S).astype(np.int64), proven=proven,
                                   fit_error_rad=fit_error, kept_after=int(kept.sum()),
                                   searches=s.count - n_search0,
                                   seconds=time.perf_counter() - t_round,
                                   reason=reason))
        if progress is not None:
            progress({"round": len(result.rounds), "kept": int(kept.sum()),
                      "removed": int(S.size), "proven": proven})
    else:
        raise InputError(f"outlier removal did not converge in {MAX_ROUNDS} rounds",
                         key="inlier_threshold_deg")
    # Re-admit at the best fit we have: the robust refinement of X_fit when it still fits the
    # kept set within ε (it is nearer the truth, so more inliers come back), else X_fit.
    ref = refine(problem, result.X_fit, kept, loss="huber")
    err_ref = s.errors(ref.X)
    if err_ref[kept].max() <= thr:
        result.X_fit = ref.X
        err_fit = err_ref
    else:
        err_fit = s.errors(result.X_fit)
    back = readmit(problem, kept, err_fit, thr)
    kept[back] = True
    result.readmitted = back
    _check_motions(problem, kept, thr)
    result.inliers = kept
    result.wall_time_s = time.perf_counter() - start
    return result


def _motions_kept(problem, mask: np.ndarray) -> bool:
    """True when every motion keeps at least one correspondence in ``mask``."""
    return bool(np.all(np.bincount(problem.pair_index[mask], minlength=problem.n_motions) > 0))


def finish_removal(problem, removal: OutlierRemoval, raw: dict,
                   certified: Callable[[np.ndarray, Optional[np.ndarray]], dict],
                   errors: Callable[[np.ndarray], np.ndarray]) -> dict:
    """After the certified L∞ solve ``raw`` over ``removal.inliers``: the re-admission at its
    optimum and the last step at the robust fit (module doc).  ``certified(mask, prior_R)``
    runs the certified search over a mask of correspondences, ``errors(X)`` the exact errors of
    all of them.  Updates ``removal`` (inliers, readmitted, rounds) and returns the certified
    answer over the final inliers."""
    from .api import _X_of
    from .refine.lsq import refine

    thr = removal.threshold_rad
    inliers = removal.inliers.copy()
    # At the optimum: those within its own max error keep the certificate as it is; those
    # above it, within the threshold, need a new search.
    X_l = _X_of(raw)
    E_l = float(raw["error"])
    if E_l <= thr:
        err_l = errors(X_l)
        free = readmit(problem, inliers, err_l, E_l)
        inliers[free] = True
        more = readmit(problem, inliers, err_l, thr)
        if more.size:
            inliers[more] = True
            raw = certified(inliers, np.ascontiguousarray(X_l[:3, :3]))
        removal.readmitted = np.union1d(removal.readmitted,
                                        np.union1d(free, more)).astype(np.int64)
    # The last step, at the robust fit of the kept set (nearer the truth than any L∞ fit,
    # which a marginal correspondence can pull): kept only when the certified L∞ optimum of
    # the new set still fits within the threshold.
    if float(raw["error"]) <= thr:
        t_step = time.perf_counter()
        X_r = refine(problem, _X_of(raw), inliers, loss="huber").X
        err_r = errors(X_r)
        cand = readmit(problem, inliers, err_r, thr)
        drop = np.flatnonzero(inliers & (err_r > thr)).astype(np.int64)
        if cand.size or drop.size:
            trial = inliers.copy()
            trial[cand] = True
            trial[drop] = False
            raw2 = certified(trial, np.ascontiguousarray(X_r[:3, :3]))
            if float(raw2["error"]) <= thr and _motions_kept(problem, trial):
                inliers, raw = trial, raw2
                removal.readmitted = np.union1d(removal.readmitted, cand).astype(np.int64)
                if drop.size:
                    removal.rounds.append(Round(
                        removed=drop, proven=False, fit_error_rad=float(err_r[drop].max()),
                        kept_after=int(inliers.sum()), searches=1,
                        seconds=time.perf_counter() - t_step, reason="robust fit"))
    removal.inliers = inliers
    return raw
