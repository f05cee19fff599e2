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

from .geometry import quat_wxyz_from_R, rotvec_from_R

__all__ = ["MotionError", "InputInfo", "Solution", "Evaluation", "RESULT_KEYS", "per_motion_table",
           "jsonable"]

#: The keys of result.json (FORMAT.md), in the order they are written.
RESULT_KEYS = (
    "format", "format_version", "bbhec_version", "setup", "X", "rotation_quat_wxyz",
    "rotation_axis_angle", "translation", "units", "error_deg", "lower_bound_deg", "gap_deg",
    "status", "per_motion", "support", "stats", "options", "input",
)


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
    #: Largest correspondence error of the motion, degrees.
    max_error_deg: float
    #: Median correspondence error of the motion, degrees.
    median_error_deg: float

    def to_dict(self) -> dict[str, Any]:
        """The result.json form: ``{pair, correspondences, max_error_deg, median_error_deg}``."""
        return {
            "pair": [int(self.pair[0]), int(self.pair[1])],
            "correspondences": int(self.n_corr),
            "max_error_deg": jsonable(self.max_error_deg),
            "median_error_deg": jsonable(self.median_error_deg),
        }


def per_motion_table(pairs: np.ndarray, pair_index: np.ndarray, errors_rad: np.ndarray) -> list[MotionError]:
    """Per-motion max/median error (degrees) of per-correspondence errors (radians)."""
    out = []
    deg = np.degrees(np.asarray(errors_rad, dtype=float))
    for k in range(pairs.shape[0]):
        e = deg[pair_index == k]
        out.append(MotionError(
            index=k, pair=(int(pairs[k, 0]), int(pairs[k, 1])), n_corr=int(e.size),
            max_error_deg=float(e.max()) if e.size else float("nan"),
            median_error_deg=float(np.median(e)) if e.size else float("nan"),
        ))
    return out


def _format_table(rows: Sequence[MotionError], limit: Optional[int] = None) -> list[str]:
    lines = ["  motion  pair        corr   max err [deg]  median err [deg]"]
    shown = rows if limit is None or len(rows) <= limit else rows[:limit]
    for r in shown:
        lines.append(f"  {r.index:6d}  {f'({r.pair[0]}, {r.pair[1]})':10s}  {r.n_corr:5d}   "
                     f"{r.max_error_deg:13.6g}  {r.median_error_deg:16.6g}")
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
    #: wall_time_s, threads, ...).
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
            "stats": self.stats,
            "options": self.options,
            "input": self.input.to_dict(),
        }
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
        lines.append(f"  max angular error:        {self.error_deg:.6g} deg")
        lines.append(f"  certified lower bound:    {self.lower_bound_deg:.6g} deg "
                     f"(no X with |t|_inf <= {self.max_translation:.4g} {unit} does better)")
        lines.append(f"  gap:                      {self.gap_deg:.3g} deg "
                     f"(tolerance {math.degrees(self.tolerance_rad):.3g} deg)")
        extra = []
        if wall is not None:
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

    def __repr__(self) -> str:
        return f"Evaluation(max_deg={self.max_deg:.6g}, N={self.errors_rad.size}, M={len(self.per_motion)})"
