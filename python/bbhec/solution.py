"""Results: :class:`Solution` (a solve) and :class:`Evaluation` (the score of a given X).

``Solution.to_dict()`` is exactly the result.json object of FORMAT.md; every value is a plain
JSON type (no NaN/inf: a non-finite number becomes ``null``), so ``json.dumps(...,
allow_nan=False)`` always succeeds.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Optional, Sequence

import numpy as np

from .geometry import quat_wxyz_from_R, rotation_angle, rotvec_from_R

__all__ = ["MotionError", "InputInfo", "LinfOptimum", "Solution", "Evaluation", "RESULT_KEYS",
           "ROBUST_KEYS", "per_motion_table", "jsonable"]

#: The keys of result.json (FORMAT.md), in the order they are written.
RESULT_KEYS = (
    "format", "format_version", "bbhec_version", "setup", "X", "rotation_quat_wxyz",
    "rotation_axis_angle", "translation", "units", "error_deg", "lower_bound_deg", "gap_deg",
    "status", "per_motion", "support", "stats", "options", "input",
)
#: Keys written after RESULT_KEYS: the first two always, the others when the solve made them.
ROBUST_KEYS = ("inlier_threshold_deg", "outliers", "outlier_rounds", "linf", "refined",
               "uncertainty", "warnings")
#: The stages a solve times (summary label, ``stats`` key), in the order they run.
_STAGES = (("presolve", "presolve_time_s"), ("outlier rounds", "outlier_time_s"),
           ("search", "search_time_s"), ("refinement", "refine_time_s"),
           ("board", "board_time_s"))


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON types: numpy scalars/arrays to Python numbers/lists, tuples to
    lists, non-finite floats to ``None`` (so ``allow_nan=False`` never fails)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if value is None or isinstance(value, str):
        return value
    return str(value)


@dataclass(frozen=True)
class MotionError:
    """Error statistics of one motion under a given X."""

    #: The motion's index (row of ``pairs``).
    index: int
    #: The views (i, j) of the motion.
    pair: tuple[int, int]
    #: Number of correspondences of the motion.
    n_corr: int
    #: Largest error of the motion's inliers, degrees.
    max_error_deg: float
    #: Median error of the motion's inliers, degrees.
    median_error_deg: float
    #: Correspondences of the motion removed as outliers (0 without an inlier threshold).
    n_outliers: int = 0

    def to_dict(self) -> dict[str, Any]:
        """The result.json form: ``{pair, correspondences, outliers, max_error_deg,
        median_error_deg}`` (errors over the inliers)."""
        return {
            "pair": [int(self.pair[0]), int(self.pair[1])],
            "correspondences": int(self.n_corr),
            "outliers": int(self.n_outliers),
            "max_error_deg": jsonable(self.max_error_deg),
            "median_error_deg": jsonable(self.median_error_deg),
        }


def per_motion_table(pairs: np.ndarray, pair_index: np.ndarray, errors_rad: np.ndarray,
                     inliers: Optional[np.ndarray] = None) -> list[MotionError]:
    """Per-motion max/median error (degrees) of per-correspondence errors (radians), over the
    ``inliers`` (a boolean mask; default all) with the count of the others."""
    out = []
    deg = np.degrees(np.asarray(errors_rad, dtype=float))
    keep = np.ones(deg.shape, dtype=bool) if inliers is None else np.asarray(inliers, dtype=bool)
    for k in range(pairs.shape[0]):
        mine = pair_index == k
        e = deg[mine & keep]
        out.append(MotionError(
            index=k, pair=(int(pairs[k, 0]), int(pairs[k, 1])), n_corr=int(mine.sum()),
            max_error_deg=float(e.max()) if e.size else float("nan"),
            median_error_deg=float(np.median(e)) if e.size else float("nan"),
            n_outliers=int(np.sum(mine & ~keep)),
        ))
    return out


def _format_table(rows: Sequence[MotionError], limit: Optional[int] = None) -> list[str]:
    outl = any(r.n_outliers for r in rows)
    lines = ["  motion  pair        corr" + ("  outliers" if outl else "")
             + "   max err [deg]  median err [deg]" + ("  (inliers)" if outl else "")]
    shown = rows if limit is None or len(rows) <= limit else rows[:limit]
    for r in shown:
        lines.append(f"  {r.index:6d}  {f'({r.pair[0]}, {r.pair[1]})':10s}  {r.n_corr:5d}"
                     + (f"  {r.n_outliers:8d}" if outl else "")
                     + f"   {r.max_error_deg:13.6g}  {r.median_error_deg:16.6g}")
    if len(shown) < len(rows):
        lines.append(f"  ... {len(rows) - len(shown)} more motions")
    return lines


@dataclass(frozen=True)
class InputInfo:
    """Where the problem came from."""

    #: Path of the corr.npz (None for an in-memory problem).
    path: Optional[str]
    #: SHA-256 (hex) of the file (None for an in-memory problem).
    sha256: Optional[str]
    #: Number of correspondences.
    N: int
    #: Number of motions.
    M: int

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "sha256": self.sha256, "N": int(self.N), "M": int(self.M)}


def _fmt_matrix(X: np.ndarray, indent: str = "    ") -> list[str]:
    return [indent + "[" + "  ".join(f"{v: .9f}" for v in row) + "]" for row in X]


@dataclass(frozen=True)
class LinfOptimum:
    """The certified L∞ optimum over the inliers (the start of the refinement)."""

    #: (4, 4) the L∞-optimal X.
    X: np.ndarray
    #: Its max error over the inliers, radians.
    error_rad: float
    #: Certified lower bound over the inliers, radians.
    lower_bound_rad: float
    #: The search's status ("optimal", "time_limit", ...).
    status: str
    #: The tolerance the search stopped at, radians.
    tolerance_rad: float

    @property
    def gap_rad(self) -> float:
        return max(0.0, self.error_rad - self.lower_bound_rad)

    def to_dict(self) -> dict[str, Any]:
        """The ``linf`` block of result.json."""
        return jsonable({"X": self.X, "error_deg": math.degrees(self.error_rad),
                         "lower_bound_deg": math.degrees(self.lower_bound_rad),
                         "gap_deg": math.degrees(self.gap_rad), "status": self.status})


@dataclass(frozen=True)
class Solution:
    """The result of :func:`bbhec.solve`: the globally optimal X with its certificate.

    All angles with suffix ``_rad`` are radians, with ``_deg`` degrees.  The lower bound is
    certified: no hand-eye transform with ``|t|_∞ <= max_translation`` has a max error below
    it (ALGORITHM.md §4).
    """

    #: (4, 4) the hand-eye transform: T_gripper_cam (eye-in-hand) or T_base_cam (eye-to-hand).
    X: np.ndarray
    #: Achieved L∞ error E(R, t) (max angular error over all correspondences), radians.
    error_rad: float
    #: Certified lower bound on E over all X (with ``|t|_∞ <= max_translation``), radians.
    lower_bound_rad: float
    #: ``error_rad − lower_bound_rad``, radians.
    gap_rad: float
    #: The tolerance the search stopped at (from rel_tol/abs_tol), radians.
    tolerance_rad: float
    #: "optimal", "time_limit", "node_limit", "cancelled" or "resolution_limit".
    status: str
    #: (N,) per-correspondence error at X, radians.
    errors_rad: np.ndarray
    #: Indices of the correspondences at the maximum error (the L∞ support set).
    support: np.ndarray
    #: Per-motion error table (pair, correspondences, max and median error in degrees).
    per_motion: list
    #: The translation bound t_max the certificate holds for (robot units).
    max_translation: float
    #: Search statistics from the core (cubes_visited, cubes_pruned, lps, max_depth,
    #: wall_time_s: the final certified search, threads, ...), and from :func:`bbhec.solve` the
    #: wall seconds of each stage that ran: presolve_time_s, outlier_time_s (the outlier
    #: rounds), search_time_s (the final search and its bookkeeping), refine_time_s,
    #: board_time_s, and total_time_s (the whole solve).
    stats: dict
    #: Every solver option used, resolved (plus ``prior``: what seeded the upper bound).
    options: dict
    #: "eye-in-hand" or "eye-to-hand".
    setup: str
    #: Unit of the translation (from the input), or None.
    units: Optional[str]
    #: Where the input came from (path, sha256, N, M).
    input: InputInfo
    #: The bbhec version that produced the solution.
    bbhec_version: str = field(default="")
    #: The inlier threshold used, radians (None: pure L∞ over every correspondence).
    inlier_threshold_rad: Optional[float] = None
    #: Indices (into the input) of the correspondences removed as outliers.
    outliers: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    #: How the outliers were removed (:class:`bbhec.robust.OutlierRemoval`), or None.
    outlier_removal: Any = None
    #: The certified L∞ optimum over the inliers when the reported X is refined from it (or
    #: outliers were removed); None when X *is* the L∞ optimum over all correspondences.
    linf: Optional[LinfOptimum] = None
    #: The refinement (:class:`bbhec.refine.Refinement`) that gave X, or None (``refine=False``).
    refinement: Any = None
    #: 1-sigma of X (:class:`bbhec.refine.Uncertainty`), or None.
    uncertainty: Any = None
    #: Warnings for the user (poorly observed directions, pose conventions, ...).
    warnings: tuple = ()
    #: U and L against time (:meth:`bbhec.progress.Trajectory.to_dict`), or None; written to
    #: result.json as ``stats.trajectory`` (kept out of :attr:`stats`, which stays scalars).
    trajectory: Optional[dict] = None
    #: The target-based answer (:class:`bbhec.target.TargetSolution`) when the input has board
    #: keys and ``Options.board`` is "auto"; then :attr:`X` is its X, :attr:`linf` keeps the
    #: certified 2D-2D optimum and :attr:`refinement` the 2D-2D refinement.
    board: Any = None

    # -- other forms of X -------------------------------------------------------------
    @property
    def R(self) -> np.ndarray:
        """(3, 3) rotation part of X."""
        return self.X[:3, :3].copy()

    @property
    def t(self) -> np.ndarray:
        """(3,) translation part of X, robot units."""
        return self.X[:3, 3].copy()

    @property
    def quaternion_wxyz(self) -> np.ndarray:
        """Rotation as a unit quaternion ordered **w, x, y, z** (w >= 0)."""
        return quat_wxyz_from_R(self.X[:3, :3])

    @property
    def rotation_vector(self) -> np.ndarray:
        """Rotation as an axis-angle vector ``angle * axis`` (radians)."""
        return rotvec_from_R(self.X[:3, :3])

    @property
    def error_deg(self) -> float:
        """Achieved max angular error, degrees."""
        return math.degrees(self.error_rad)

    @property
    def lower_bound_deg(self) -> float:
        """Certified lower bound, degrees."""
        return math.degrees(self.lower_bound_rad)

    @property
    def gap_deg(self) -> float:
        """Gap between the achieved error and the lower bound, degrees."""
        return math.degrees(self.gap_rad)

    @property
    def optimal(self) -> bool:
        """True when the search finished within tolerance (status "optimal")."""
        return self.status == "optimal"

    @property
    def inliers(self) -> np.ndarray:
        """(N,) True for the correspondences kept (all of them without a threshold)."""
        m = np.ones(self.errors_rad.shape[0], dtype=bool)
        m[self.outliers] = False
        return m

    @property
    def inlier_threshold_deg(self) -> Optional[float]:
        """The inlier threshold used, degrees (None: pure L∞)."""
        return None if self.inlier_threshold_rad is None else math.degrees(self.inlier_threshold_rad)

    # -- serialisation ----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The result.json object of FORMAT.md (plain JSON types, no NaN)."""
        d = {
            "format": "bbhec-result",
            "format_version": 1,
            "bbhec_version": self.bbhec_version,
            "setup": self.setup,
            "X": self.X.tolist(),
            "rotation_quat_wxyz": self.quaternion_wxyz.tolist(),
            "rotation_axis_angle": self.rotation_vector.tolist(),
            "translation": self.t.tolist(),
            "units": self.units,
            "error_deg": self.error_deg,
            "lower_bound_deg": self.lower_bound_deg,
            "gap_deg": self.gap_deg,
            "status": self.status,
            "per_motion": [m.to_dict() for m in self.per_motion],
            "support": [int(i) for i in self.support],
            "stats": (self.stats if self.trajectory is None
                      else dict(self.stats, trajectory=self.trajectory)),
            "options": self.options,
            "input": self.input.to_dict(),
            "inlier_threshold_deg": self.inlier_threshold_deg,
            "outliers": [int(i) for i in self.outliers],
        }
        if self.outlier_removal is not None:
            d["outlier_rounds"] = self.outlier_removal.to_dict()
        if self.linf is not None:
            d["linf"] = self.linf.to_dict()
        if self.refinement is not None:
            d["refined"] = self.refinement.to_dict()
        if self.uncertainty is not None:
            d["uncertainty"] = self.uncertainty.to_dict()
        if self.board is not None:
            d["board"] = self.board.to_dict()
        if self.warnings:
            d["warnings"] = list(self.warnings)
        return jsonable(d)

    def to_json(self, indent: Optional[int] = 2) -> str:
        """result.json text (``allow_nan=False``)."""
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False) + "\n"

    def save_json(self, path: "os.PathLike[str] | str") -> None:
        """Write result.json atomically (never a partial file)."""
        from .io import atomic_write_bytes

        atomic_write_bytes(path, self.to_json().encode("utf-8"))

    # -- display ----------------------------------------------------------------------
    def summary(self, per_motion: bool = False) -> str:
        """A short human-readable report (X, quaternion wxyz, axis-angle, translation, error,
        certified lower bound, gap, status, time, cubes)."""
        unit = self.units or "robot units"
        frame = "T_base_cam" if self.setup == "eye-to-hand" else "T_gripper_cam"
        rv = self.rotation_vector
        angle = float(np.linalg.norm(rv))
        axis = rv / angle if angle > 0 else np.array([1.0, 0.0, 0.0])
        q = self.quaternion_wxyz
        wall = self.stats.get("wall_time_s")
        cubes = self.stats.get("cubes_visited")
        lines = [f"bbhec {self.setup} solution: status {self.status}"]
        lines.append(f"  X = {frame} (4x4):")
        lines += _fmt_matrix(self.X)
        lines.append("  rotation quaternion (w, x, y, z): "
                     + ", ".join(f"{v:.9f}" for v in q))
        lines.append(f"  rotation axis-angle: axis ({axis[0]:.6f}, {axis[1]:.6f}, {axis[2]:.6f}), "
                     f"angle {math.degrees(angle):.6f} deg")
        tt = self.t
        lines.append(f"  translation: ({tt[0]:.6f}, {tt[1]:.6f}, {tt[2]:.6f}) {unit}, "
                     f"|t| = {np.linalg.norm(tt):.6f} {unit}")
        over = " over the inliers" if self.inlier_threshold_rad is not None else ""
        if self.board is not None:
            lines.append("  X is the target-based answer (calibration board: PnP, convex "
                         "relaxation, bundle adjustment); the errors below are its 2D-2D errors")
            lines += self.board.summary_lines(self.units)
        if self.refinement is not None:
            r = self.refinement
            if self.board is not None:
                rot = math.degrees(float(rotation_angle(r.X[:3, :3].T @ self.X[:3, :3])))
                lines.append(f"  2D-2D refined X (not reported) is {rot:.3g}° / "
                             f"{float(np.linalg.norm(r.X[:3, 3] - self.X[:3, 3])):.3g} {unit} "
                             "from X")
        if self.refinement is not None and self.board is None:
            r = self.refinement
            if r.rejected:
                lines.append(f"  X is the certified L∞ optimum: the refinement (robust least squares, {r.loss} "
                             f"loss; moved {r.moved_rotation_deg:.3g}° / {r.moved_translation:.3g} {unit}) was "
                             f"rejected: {r.rejected}")
            else:
                lines.append(f"  X is refined (robust least squares, {r.loss} loss, from the certified "
                             f"L∞ optimum: moved {r.moved_rotation_deg:.3g}° / "
                             f"{r.moved_translation:.3g} {unit}); residual sigma "
                             f"{math.degrees(r.sigma_rad):.3g} deg")
            if r.model_choice is not None:
                mc = r.model_choice
                sc = ", ".join(f"{k} {v:.3g}" for k, v in mc.scores.items())
                lines.append(f"    noise model {mc.chosen} "
                             + (f"(view-fold cross-validation, held-out scores {sc})" if sc
                                else f"({mc.note})"))
            if r.tracks is not None:
                tk = r.tracks
                lines.append(f"    then over {tk.n_tracks} tracks ({tk.n_observations} observations, "
                             f"median {tk.median_views:g} views each; bundle adjustment of X and "
                             f"the scene points): reprojection sigma "
                             f"{math.degrees(tk.sigma_rad):.3g} deg per axis")
            if r.pose_noise is not None:
                pn = r.pose_noise
                per = pn.per
                un = set(pn.unresolved)
                rot = ("not resolved" if "rotation" in un
                       else f"{math.degrees(pn.sigma_rot_rad):.3g}°")
                tra = "not resolved" if "translation" in un else f"{pn.sigma_trans:.3g} {unit}"
                line = (f"    with the robot's pose errors modelled per {per}: estimated "
                        f"1-sigma {rot} / {tra} per {per.split(',')[0]}, images "
                        f"{math.degrees(pn.sigma_r_rad):.3g}°")
                if un:
                    line += (" (the data cannot tell the robot's "
                             + " and ".join(g for g in ("rotation", "translation") if g in un)
                             + " error from 0: taken as exact)")
                lines.append(line)
            jk = getattr(r, "jackknife", None)
            if jk is not None and jk.skipped is not None:
                lines.append(f"    1-sigma: the model's (block jackknife skipped: {jk.skipped})")
            elif jk is not None:
                lines.append(f"    1-sigma sized by a block jackknife over {len(jk.blocks)} runs of "
                             f"consecutive views (neighbouring views share the robot's errors): "
                             f"the model's variance x {jk.k_rotation:.3g} in rotation, "
                             f"x {jk.k_translation:.3g} in translation")
        lines.append(f"  max angular error:        {self.error_deg:.6g} deg{over}")
        if self.linf is not None:
            lines.append(f"  L∞ optimum:               {math.degrees(self.linf.error_rad):.6g} deg "
                         f"(status {self.linf.status})")
        lines.append(f"  certified lower bound:    {self.lower_bound_deg:.6g} deg "
                     f"(no X with |t|_inf <= {self.max_translation:.4g} {unit} does better{over})")
        lines.append(f"  gap:                      {self.gap_deg:.3g} deg "
                     f"(tolerance of the L∞ search {math.degrees(self.tolerance_rad):.3g} deg)")
        if self.inlier_threshold_rad is not None:
            n_out = int(self.outliers.size)
            rounds = self.outlier_removal.rounds if self.outlier_removal is not None else []
            proven = sum(1 for r in rounds if r.proven)
            fit = sum(r.removed.size for r in rounds if r.reason == "robust fit")
            lines.append(f"  inlier threshold {self.inlier_threshold_deg:.4g} deg: {n_out} of "
                         f"{self.input.N} correspondences removed as outliers in {len(rounds)} "
                         f"round(s) ({proven} proven to contain an outlier"
                         + (f"; {fit} above the threshold at the robust fit" if fit else "") + ")"
                         + ("; per motion: " + ", ".join(f"{m.index}: {m.n_outliers}"
                                                          for m in self.per_motion if m.n_outliers)
                            if n_out else ""))
        if self.uncertainty is not None:
            lines += self.uncertainty.summary_lines()
        shown = set(self.uncertainty.warnings if self.uncertainty is not None else ())
        if self.board is not None:
            shown |= set(self.board.warnings(self.units))
        for w in self.warnings:
            if w not in shown:
                lines.append(f"  warning: {w}")
        extra = []
        total = self.stats.get("total_time_s")
        if total is not None:
            parts = [(lab, self.stats.get(key)) for lab, key in _STAGES]
            parts = [f"{lab} {float(v):.2f} s" for lab, v in parts
                     if v is not None and math.isfinite(float(v)) and float(v) >= 0.005]
            extra.append(f"time {float(total):.2f} s" + (f" ({', '.join(parts)})" if parts else ""))
        elif wall is not None:
            extra.append(f"time {float(wall):.2f} s")
        if cubes is not None:
            extra.append(f"{int(cubes)} cubes")
        if "threads" in self.stats:
            extra.append(f"{int(self.stats['threads'])} threads")
        extra.append(f"{self.input.N} correspondences in {self.input.M} motions")
        lines.append("  " + ", ".join(extra))
        if per_motion:
            lines += _format_table(self.per_motion)
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        """Notebook view: a compact table and the error histogram (:mod:`bbhec.report`)."""
        from .report.notebook import solution_html

        return solution_html(self)

    def __repr__(self) -> str:
        q = ", ".join(f"{v:.6f}" for v in self.quaternion_wxyz)
        tt = ", ".join(f"{v:.6f}" for v in self.t)
        return (f"Solution(status={self.status!r}, error_deg={self.error_deg:.6g}, "
                f"lower_bound_deg={self.lower_bound_deg:.6g}, gap_deg={self.gap_deg:.3g}, "
                f"quat_wxyz=({q}), t=({tt}) {self.units or ''})").replace(" )", ")")


@dataclass(frozen=True)
class Evaluation:
    """The exact L∞ error (ALGORITHM.md §2) of a given hand-eye transform on a problem."""

    #: (4, 4) the evaluated X.
    X: np.ndarray
    #: (N,) error of every correspondence, radians.
    errors_rad: np.ndarray
    #: Per-motion error table.
    per_motion: list
    #: Indices of the correspondences at the maximum (within 1e-12 rad).
    support: np.ndarray

    @property
    def errors_deg(self) -> np.ndarray:
        """(N,) error of every correspondence, degrees."""
        return np.degrees(self.errors_rad)

    @property
    def max_rad(self) -> float:
        """E(X), the max angular error, radians."""
        return float(self.errors_rad.max())

    @property
    def max_deg(self) -> float:
        """E(X), the max angular error, degrees."""
        return math.degrees(self.max_rad)

    def to_dict(self) -> dict[str, Any]:
        return jsonable({
            "X": self.X,
            "max_error_deg": self.max_deg,
            "median_error_deg": float(np.median(self.errors_deg)),
            "per_motion": [m.to_dict() for m in self.per_motion],
            "support": self.support,
        })

    def summary(self, limit: Optional[int] = None) -> str:
        lines = [f"max angular error E(X): {self.max_deg:.6g} deg "
                 f"(median {float(np.median(self.errors_deg)):.6g} deg over {self.errors_rad.size} "
                 f"correspondences; support {', '.join(str(int(i)) for i in self.support[:8])}"
                 f"{' ...' if self.support.size > 8 else ''})"]
        lines += _format_table(self.per_motion, limit)
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        """Notebook view: a compact table and the error per motion (:mod:`bbhec.report`)."""
        from .report.notebook import evaluation_html

        return evaluation_html(self)

    def __repr__(self) -> str:
        return f"Evaluation(max_deg={self.max_deg:.6g}, N={self.errors_rad.size}, M={len(self.per_motion)})"
