"""Held-out checks by leave-motions-out cross-validation (``bbhec crossval``).

The motions of a problem are split into K folds.  For each fold, the other motions form the
training problem (:meth:`Problem.select`), which is solved with :func:`bbhec.solve`; every X
is then scored on the fold's held-out motions with :func:`bbhec.evaluate` (the exact errors of
ALGORITHM.md §2).  Each correspondence is held out exactly once, so the held-out errors of all
folds pool into one (N,) vector per method.

Methods scored the same way on the same held-out motions:

* ``bbhec``: the X a solve reports (``Solution.X``; the refined answer once solves refine),
* ``linf``: the certified L∞ optimum of the training set (``Solution.linf.X`` where the solve
  reports it, else the same X as ``bbhec``: ``same_as_bbhec`` says which),
* ``X_true`` (ground truth) and ``X_reference`` (``extras['X_reference']``) when the file
  carries them.  These are fixed: they are **not** fitted on the training motions (the
  reference was typically fitted on all motions, held-out ones included), so their held-out
  error is a yardstick, not a held-out check of their own.

Fold rule (default ``"interleaved"``): motion ``k`` is held out in fold ``k mod K``.  Motions
are usually consecutive pairs along a robot trajectory, so a contiguous block of motions is a
region of pose space (often one kind of motion: a run of pure translations or rotations about
one axis); holding it out would leave training sets that differ wildly from fold to fold and are
more often unobservable.  Interleaving gives every training set motions from the whole
trajectory, so the folds are alike and the spread of X across folds measures the data's noise.
The price: a held-out motion ``(k, k+1)`` shares its views with its training neighbours, so the
same detections (e.g. board corners in view ``k+1``) enter both; X has 6 degrees of freedom fitted
to thousands of correspondences, so this leak is small.  ``rule="blocks"`` (contiguous blocks,
``numpy.array_split`` of the motion order) is the stricter test of extrapolating to unseen poses.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Mapping, Optional, Sequence, Union

import numpy as np

from .errors import InputError
from .geometry import rotation_angle, rotvec_from_R
from .problem import Problem
from .solution import InputInfo, Solution, jsonable

__all__ = ["crossval", "CrossvalResult", "FoldResult", "MethodScore", "fold_assignment",
           "DEFAULT_FOLDS", "DEFAULT_FOLD_TIME_LIMIT_S", "FOLD_RULES"]

#: Default number of folds.
DEFAULT_FOLDS = 5
#: Default wall-clock limit of each fold's solve, seconds (used when ``options`` is None; the
#: CLI's ``--time-limit`` default).  The certified search may not finish on large real sets;
#: their seeded, polished upper bound is reached within about a second (kuka_1: 0.4 s), and the
#: rest of the time only tightens the training set's lower bound, which the held-out scores do
#: not use.  5 folds of kuka_1 (13,804 correspondences) then take about 2.5 minutes on 2 cores.
DEFAULT_FOLD_TIME_LIMIT_S = 30.0
#: The fold rules: ``interleaved`` (motion k in fold k mod K) and ``blocks`` (contiguous).
FOLD_RULES = ("interleaved", "blocks")

#: Methods whose X is fitted on each fold's training motions.
FITTED = ("bbhec", "linf")

_FITTED_ON = {
    "bbhec": "the training motions of each fold (the X bbhec reports)",
    "linf": "the training motions of each fold (the certified L-infinity optimum)",
    "X_true": "ground truth (not fitted)",
    "X_reference": "all motions, including the held-out ones (from the file; not a held-out fit)",
}


def fold_assignment(n_motions: int, folds: int, rule: str = "interleaved") -> list[np.ndarray]:
    """The held-out motions of each fold: ``rule="interleaved"`` puts motion ``k`` in fold
    ``k mod folds``; ``"blocks"`` splits the motions into contiguous blocks of near-equal size.
    Every motion is held out exactly once; each fold holds out at least one (``folds <= M``)."""
    if rule not in FOLD_RULES:
        raise InputError(f"fold rule must be one of {', '.join(FOLD_RULES)}, got {rule!r}",
                         key="rule")
    _check_folds(folds, n_motions)
    idx = np.arange(n_motions, dtype=np.int64)
    if rule == "interleaved":
        return [idx[f::folds] for f in range(folds)]
    return [np.asarray(b, dtype=np.int64) for b in np.array_split(idx, folds)]


def _check_folds(folds: Any, n_motions: int) -> int:
    if isinstance(folds, bool) or not isinstance(folds, (int, np.integer)):
        raise InputError(f"folds must be an integer, got {folds!r}", key="folds")
    k = int(folds)
    if k < 2:
        raise InputError(f"folds must be at least 2 (one fold to train on, one to hold out), "
                         f"got {k}", key="folds")
    if k > n_motions:
        raise InputError(f"folds must be at most the number of motions ({n_motions}): each fold "
                         f"holds out at least one motion, got {k}", key="folds")
    return k


def _observable_fault(train: Problem) -> Optional[str]:
    """Why the training problem's rotation is unobservable (io.observability), or None."""
    from .io import MIN_AXIS_ANGLE_DEG, MIN_MOTION_ROTATION_DEG, observability

    n_rot, spread = observability(train.R_B)
    if n_rot < 2:
        return (f"only {n_rot} of its {train.n_motions} motion(s) rotate the gripper by more than "
                f"{MIN_MOTION_ROTATION_DEG}°")
    if spread <= MIN_AXIS_ANGLE_DEG:
        return (f"its {n_rot} rotating motions all have rotation axes within {spread:.3g}° of "
                "each other")
    return None


# ---------------------------------------------------------------------------------------
def _stats(errors_rad: np.ndarray) -> dict[str, Any]:
    d = np.degrees(np.asarray(errors_rad, dtype=float))
    if d.size == 0:
        return {"n": 0, "max_deg": None, "median_deg": None, "rms_deg": None}
    return {"n": int(d.size), "max_deg": float(d.max()), "median_deg": float(np.median(d)),
            "rms_deg": float(np.sqrt(np.mean(d * d)))}


def _mean_rotation(Rs: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of rotations (the sum projected onto SO(3))."""
    U, _, Vt = np.linalg.svd(Rs.sum(axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def spread_of(Xs: Sequence[np.ndarray]) -> dict[str, Any]:
    """Spread of transforms: the largest pairwise rotation angle (degrees) and translation
    distance (robot units), and per-axis sample standard deviations (ddof=1) of the rotation
    (degrees, rotation vectors of ``R_mean^T R`` about the camera axes) and of the translation
    (robot units, in the gripper frame, or the base frame for eye-to-hand)."""
    Xs = np.asarray(Xs, dtype=float)
    R = Xs[:, :3, :3]
    t = Xs[:, :3, 3]
    n = Xs.shape[0]
    rot_max = 0.0
    tr_max = 0.0
    for a in range(n):
        for b in range(a + 1, n):
            rot_max = max(rot_max, float(rotation_angle(R[a].T @ R[b])))
            tr_max = max(tr_max, float(np.linalg.norm(t[a] - t[b])))
    Rm = _mean_rotation(R)
    dr = np.array([rotvec_from_R(Rm.T @ Rk) for Rk in R])
    ddof = 1 if n > 1 else 0
    return {
        "rotation_max_deg": math.degrees(rot_max),
        "translation_max": tr_max,
        "rotation_std_deg": np.degrees(dr.std(axis=0, ddof=ddof)).tolist(),
        "translation_std": t.std(axis=0, ddof=ddof).tolist(),
    }


def _linf_info(sol: Solution) -> Optional[dict[str, Any]]:
    """The solve's certified L∞ optimum as ``{X, error_deg, lower_bound_deg, gap_deg, status}``
    from ``Solution.linf`` (an object or a dict; radians or degrees), or None when absent."""
    linf = getattr(sol, "linf", None)
    if linf is None:
        return None

    def get(name: str) -> Any:
        if isinstance(linf, Mapping):
            return linf.get(name)
        return getattr(linf, name, None)

    X = get("X")
    if X is None:
        return None
    out: dict[str, Any] = {"X": np.asarray(X, dtype=float).reshape(4, 4)}
    for base in ("error", "lower_bound", "gap"):
        deg, rad = get(base + "_deg"), get(base + "_rad")
        out[base + "_deg"] = (float(deg) if deg is not None
                              else math.degrees(float(rad)) if rad is not None else None)
    st = get("status")
    out["status"] = None if st is None else str(st)
    return out


# ---------------------------------------------------------------------------------------
@dataclass
class MethodScore:
    """One method's held-out errors, pooled over every fold's held-out correspondences."""

    #: Method name: ``bbhec``, ``linf``, ``X_true`` or ``X_reference``.
    name: str
    #: What the X was fitted on (the reference: all motions; ground truth: nothing).
    fitted_on: str
    #: (N,) held-out error of every correspondence of the input (each held out once), radians.
    errors_rad: np.ndarray
    #: The X of each fold (K, 4, 4) (the same X in every fold for a fixed method).
    Xs: np.ndarray
    #: For ``linf``: True when its X equals ``bbhec``'s in every fold (no refinement).
    same_as_bbhec: Optional[bool] = None

    @property
    def fitted(self) -> bool:
        return self.name in FITTED

    @property
    def pooled(self) -> dict[str, Any]:
        """``{n, max_deg, median_deg, rms_deg}`` over all held-out correspondences."""
        return _stats(self.errors_rad)

    @property
    def spread(self) -> Optional[dict[str, Any]]:
        """Spread of X across folds (:func:`spread_of`), None for a fixed method."""
        return spread_of(self.Xs) if self.fitted else None


@dataclass
class FoldResult:
    """One fold: its training and held-out motions, the training solve and held-out scores."""

    #: Fold number, 0-based.
    index: int
    #: Input motion indices the fold was trained on / held out.
    train_motions: np.ndarray
    held_out_motions: np.ndarray
    #: Number of training / held-out correspondences.
    n_train: int
    n_held_out: int
    #: The training problem's solve (its indices refer to the training problem).
    solution: Solution
    #: The certified L∞ optimum when the solve reports one separately (see ``_linf_info``).
    linf: Optional[dict]
    #: Input indices of the training problem's correspondences (to map the solve's indices).
    train_corr_index: np.ndarray
    #: Input indices of the held-out correspondences.
    held_out_corr_index: np.ndarray
    #: The held-out problem's motions (pairs), for the per-motion tables.
    held_out_pairs: np.ndarray
    #: Held-out motion of each held-out correspondence (0-based within the held-out problem).
    held_out_pair_index: np.ndarray
    #: Method name -> (n_held_out,) errors on the held-out correspondences, radians.
    held_out_errors: dict = field(default_factory=dict)
    #: Method name -> E(X) on the fold's training motions, degrees (the solve's own error for
    #: ``bbhec``/``linf``): a fixed X below the L∞ solve's says the search stopped early.
    train_max_deg: dict = field(default_factory=dict)
    #: Wall time of the fold (solve and scores), seconds.
    wall_time_s: float = 0.0

    def held_out_table(self, name: str) -> list[dict[str, Any]]:
        e = self.held_out_errors[name]
        rows = []
        for k, m in enumerate(self.held_out_motions):
            s = _stats(e[self.held_out_pair_index == k])
            rows.append({"motion": int(m), "pair": [int(v) for v in self.held_out_pairs[k]],
                         "correspondences": s["n"], "max_error_deg": s["max_deg"],
                         "median_error_deg": s["median_deg"], "rms_error_deg": s["rms_deg"]})
        return rows

    def solution_dict(self) -> dict[str, Any]:
        """The fold's result.json object, with ``support`` and ``outliers`` mapped to the
        input's correspondence indices and each ``per_motion`` row given its input ``motion``."""
        d = self.solution.to_dict()
        for key in ("support", "outliers"):
            if isinstance(d.get(key), list):
                d[key] = [int(self.train_corr_index[int(i)]) for i in d[key]]
        if isinstance(d.get("per_motion"), list):
            for k, row in enumerate(d["per_motion"]):
                if isinstance(row, dict) and k < self.train_motions.size:
                    row["motion"] = int(self.train_motions[k])
        return d

    def to_dict(self, methods: Sequence[str]) -> dict[str, Any]:
        sol = self.solution
        return jsonable({
            "fold": self.index,
            "train_motions": self.train_motions,
            "held_out_motions": self.held_out_motions,
            "n_train": self.n_train,
            "n_held_out": self.n_held_out,
            "status": sol.status,
            "error_deg": sol.error_deg,
            "lower_bound_deg": sol.lower_bound_deg,
            "gap_deg": sol.gap_deg,
            "X": sol.X,
            "linf": self.linf,
            "train_max_error_deg": self.train_max_deg,
            "wall_time_s": self.wall_time_s,
            "held_out": {m: {**_stats(self.held_out_errors[m]),
                             "per_motion": self.held_out_table(m)} for m in methods},
            "solution": self.solution_dict(),
        })


@dataclass
class CrossvalResult:
    """What :func:`crossval` returns: the folds and every method's pooled held-out errors."""

    #: Number of folds K and the fold rule.
    folds: int
    rule: str
    #: The folds, in order.
    fold_results: list
    #: Method name -> :class:`MethodScore`, in report order (bbhec, linf, X_true, X_reference).
    methods: dict
    #: The options each fold was solved with.
    options: dict
    #: Where the input came from (path, sha256, N, M), its setup and units.
    input: InputInfo
    setup: str
    units: Optional[str]
    #: Total wall time, seconds.
    wall_time_s: float = 0.0
    #: Notes for the reader (e.g. an X_reference that could not be used).
    notes: list = field(default_factory=list)
    bbhec_version: str = ""

    def errors_deg(self, method: str) -> np.ndarray:
        """(N,) pooled held-out errors of a method, degrees."""
        return np.degrees(self.methods[method].errors_rad)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON report (no NaN): input, folds, options, per method its pooled held-out
        max/median/RMS (degrees), per-fold scores and the spread of X across folds, and per fold
        the training/held-out motions, the solve's status, error, lower bound, X, its held-out
        scores per method and motion, and the fold's full result.json object (``solution``)."""
        names = list(self.methods)
        methods = {}
        for name, m in self.methods.items():
            methods[name] = {
                "fitted_on": _FITTED_ON.get(name, ""),
                "fitted": m.fitted,
                "held_out": m.pooled,
                "per_fold": [_stats(f.held_out_errors[name]) for f in self.fold_results],
                "spread": m.spread,
            }
            if m.same_as_bbhec is not None:
                methods[name]["same_as_bbhec"] = m.same_as_bbhec
            if not m.fitted:
                methods[name]["X"] = m.Xs[0]
        return jsonable({
            "format": "bbhec-crossval",
            "format_version": 1,
            "bbhec_version": self.bbhec_version,
            "input": self.input.to_dict(),
            "setup": self.setup,
            "units": self.units,
            "folds": self.folds,
            "fold_rule": self.rule,
            "options": self.options,
            "wall_time_s": self.wall_time_s,
            "methods": methods,
            "fold_results": [f.to_dict(names) for f in self.fold_results],
            "notes": self.notes,
        })

    def summary(self) -> str:
        """A human-readable report: one line per fold, then the pooled held-out errors and
        the spread of X per method."""
        unit = self.units or "robot units"
        K = self.folds
        rule = (f"interleaved: motion k held out in fold k mod {K}" if self.rule == "interleaved"
                else "contiguous blocks of motions")
        src = self.input.path or "<memory>"
        lines = [f"bbhec crossval: {src}: {self.input.M} motions, {self.input.N} correspondences, "
                 f"{K} folds ({rule})"]
        lines.append("  fold  training: motions  corr  held out: motions  corr  status      "
                     "L-inf E [deg]  bound [deg]  held-out RMS [deg]  time [s]")
        for f in self.fold_results:
            s = f.solution
            rms = _stats(f.held_out_errors["bbhec"])["rms_deg"]
            lines.append(f"  {f.index + 1:4d}  {f.train_motions.size:17d}  {f.n_train:5d}  "
                         f"{f.held_out_motions.size:17d}  {f.n_held_out:5d}  {s.status:10s}  "
                         f"{f.train_max_deg['linf']:13.6g}  {s.lower_bound_deg:11.4g}  "
                         f"{rms:18.6g}  {f.wall_time_s:8.1f}")
        lines.append("  (L-inf E and bound: the certified search on the training motions; held-out "
                     "RMS: bbhec's X on the held-out motions)")
        n_opt = sum(f.solution.status == "optimal" for f in self.fold_results)
        if n_opt < K:
            lines.append(f"  ({K - n_opt} of {K} folds stopped at a limit: their X is the best "
                         "found, their lower bound still certified)")
        lines.append(f"held-out error, pooled over the {self.input.N} correspondences (each held "
                     "out once):")
        lines.append(f"  {'method':13s}  {'max [deg]':>10s}  {'median [deg]':>12s}  "
                     f"{'RMS [deg]':>10s}   spread of X across folds")
        linf = self.methods.get("linf")
        for name, m in self.methods.items():
            if name == "linf" and m.same_as_bbhec:
                continue
            p = m.pooled
            label = name + ("*" if name == "X_reference" else "")
            if m.fitted:
                sp = m.spread
                spread = (f"rotation {sp['rotation_max_deg']:.4g} deg, translation "
                          f"{sp['translation_max']:.4g} {unit} (largest pairwise)")
            else:
                spread = "(fixed X)"
            lines.append(f"  {label:13s}  {p['max_deg']:10.6g}  {p['median_deg']:12.6g}  "
                         f"{p['rms_deg']:10.6g}   {spread}")
        if linf is not None and linf.same_as_bbhec:
            lines.append("  (the certified L-infinity X is bbhec's X here: the solves report no "
                         "separate refined answer)")
        for name in FITTED:
            m = self.methods.get(name)
            if m is None or (name == "linf" and m.same_as_bbhec):
                continue
            sp = m.spread
            lines.append(f"  {name} X per-axis std across folds: rotation ("
                         + ", ".join(f"{v:.3g}" for v in sp["rotation_std_deg"])
                         + ") deg about the camera axes, translation ("
                         + ", ".join(f"{v:.3g}" for v in sp["translation_std"]) + f") {unit}")
        if "X_reference" in self.methods:
            lines.append("  * X_reference is the file's, fitted on all motions including the "
                         "held-out ones: a yardstick, not a held-out fit")
        for note in self.notes:
            lines.append(f"  note: {note}")
        lines.append(f"  total time {self.wall_time_s:.1f} s")
        return "\n".join(lines)


# ---------------------------------------------------------------------------------------
def crossval(
    problem: Union[Problem, str, Any],
    folds: int = DEFAULT_FOLDS,
    options: Any = None,
    progress: Optional[Callable[[dict], None]] = None,
    *,
    rule: str = "interleaved",
    use_R_cam_rel: bool = True,
) -> CrossvalResult:
    """Leave-motions-out cross-validation of the solve (module docstring: fold rule, methods).

    ``problem``: a :class:`Problem` or a corr.npz path.  ``folds``: K, 2 <= K <= M.
    ``options``: :class:`bbhec.Options` (or a dict) for every fold's solve, used as given;
    None = default options with ``time_limit_s = DEFAULT_FOLD_TIME_LIMIT_S``.
    ``progress``: called with dicts that all carry ``event``, ``fold`` (0-based) and ``folds``:
    ``event="fold_start"`` (``train_motions``, ``held_out_motions``, ``n_train``,
    ``n_held_out``), ``"solve"`` (the solve's progress update, see :func:`bbhec.solve`),
    ``"fold_done"`` (``status``, ``error_deg`` of the reported X, ``linf_error_deg`` of the
    certified search, ``lower_bound_deg``, ``held_out_rms_deg``, ``wall_time_s``).

    Raises :class:`InputError` with ``key="folds"`` for K out of range and ``key="pairs"``
    when a fold's training motions are unobservable (checked for every fold before any solve).
    A solve cancelled by Ctrl-C raises KeyboardInterrupt.
    """
    from .api import Options, _as_options, _version, as_transform, evaluate, solve
    from .io import load_corr

    t0 = time.monotonic()
    problem = load_corr(problem)
    if options is None:
        opts = Options(time_limit_s=DEFAULT_FOLD_TIME_LIMIT_S)
    else:
        opts = _as_options(options)
    opts.check()
    K = _check_folds(folds, problem.n_motions)
    held_sets = fold_assignment(problem.n_motions, K, rule)
    all_motions = np.arange(problem.n_motions, dtype=np.int64)

    # Every training set must be observable: check them all before the first solve.
    plans = []
    for f, held in enumerate(held_sets):
        train_m = np.setdiff1d(all_motions, held)
        train = problem.select(motions=train_m)
        fault = _observable_fault(train)
        if fault:
            hint = "use fewer folds" + (" or the interleaved rule" if rule == "blocks" else "")
            raise InputError(
                f"fold {f + 1} of {K} holds out motion(s) "
                f"{', '.join(str(int(m)) for m in held)} and leaves its training motions "
                f"unobservable: {fault}; {hint}", key="pairs")
        plans.append((train_m, held, train, problem.select(motions=held)))

    fixed: dict[str, np.ndarray] = {}
    notes: list[str] = []
    if problem.X_true is not None:
        fixed["X_true"] = as_transform(problem.X_true, key="X_true")
    if "X_reference" in problem.extras:
        try:
            fixed["X_reference"] = as_transform(problem.extras["X_reference"], key="X_reference")
        except InputError as exc:
            notes.append(f"X_reference not scored: {exc}")

    N = problem.n_corr
    fold_results: list[FoldResult] = []
    for f, (train_m, held_m, train, held) in enumerate(plans):
        tf = time.monotonic()
        base = {"fold": f, "folds": K}
        if progress is not None:
            progress({**base, "event": "fold_start", "train_motions": train_m.tolist(),
                      "held_out_motions": held_m.tolist(), "n_train": train.n_corr,
                      "n_held_out": held.n_corr})
        cb = None if progress is None else (lambda u, _b=base: progress({**_b, **u,
                                                                         "event": "solve"}))
        sol = solve(train, opts, progress=cb, use_R_cam_rel=use_R_cam_rel)
        if sol.status == "cancelled":
            raise KeyboardInterrupt
        linf = _linf_info(sol)
        Xs = {"bbhec": sol.X, "linf": linf["X"] if linf is not None else sol.X, **fixed}
        held_errors = {name: evaluate(held, X).errors_rad for name, X in Xs.items()}
        linf_deg = linf["error_deg"] if linf is not None and linf["error_deg"] is not None \
            else sol.error_deg
        train_deg = {"bbhec": sol.error_deg, "linf": linf_deg,
                     **{name: evaluate(train, X).max_deg for name, X in fixed.items()}}
        for name in fixed:
            if train_deg[name] < linf_deg - 1e-9:
                notes.append(
                    f"fold {f + 1}: the solve's L-infinity error on its training motions, "
                    f"{linf_deg:.4g} deg, is above {name}'s {train_deg[name]:.4g} deg on the same "
                    f"motions: the search stopped ({sol.status}) before reaching the optimum "
                    "(a longer time limit may help)")
        fr = FoldResult(
            index=f, train_motions=train_m, held_out_motions=held_m, n_train=train.n_corr,
            n_held_out=held.n_corr, solution=sol, linf=linf,
            train_corr_index=train.selected_indices()[0],
            held_out_corr_index=held.selected_indices()[0], held_out_pairs=held.pairs,
            held_out_pair_index=held.pair_index, held_out_errors=held_errors,
            train_max_deg=train_deg, wall_time_s=time.monotonic() - tf)
        fold_results.append(fr)
        if progress is not None:
            progress({**base, "event": "fold_done", "status": sol.status,
                      "error_deg": sol.error_deg, "linf_error_deg": linf_deg,
                      "lower_bound_deg": sol.lower_bound_deg,
                      "held_out_rms_deg": _stats(held_errors["bbhec"])["rms_deg"],
                      "wall_time_s": fr.wall_time_s})

    methods: dict[str, MethodScore] = {}
    for name in ("bbhec", "linf", *fixed):
        pooled = np.full(N, np.nan)
        for fr in fold_results:
            pooled[fr.held_out_corr_index] = fr.held_out_errors[name]
        assert not np.isnan(pooled).any(), "every correspondence is held out exactly once"
        if name in FITTED:
            Xs_f = np.array([fr.solution.X if name == "bbhec" else
                             (fr.linf["X"] if fr.linf is not None else fr.solution.X)
                             for fr in fold_results])
        else:
            Xs_f = np.repeat(fixed[name][None], K, axis=0)
        methods[name] = MethodScore(name=name, fitted_on=_FITTED_ON[name], errors_rad=pooled,
                                    Xs=Xs_f)
    methods["linf"].same_as_bbhec = bool(np.array_equal(methods["linf"].Xs, methods["bbhec"].Xs))

    return CrossvalResult(
        folds=K, rule=rule, fold_results=fold_results, methods=methods,
        options=jsonable(asdict(opts)),
        input=InputInfo(path=problem.path, sha256=problem.sha256, N=N, M=problem.n_motions),
        setup=problem.setup, units=problem.units, wall_time_s=time.monotonic() - t0,
        notes=notes, bbhec_version=_version())
