"""Reading and writing corr.npz files (FORMAT.md), with every check on the input.

:func:`load_corr` turns a corr.npz into a validated :class:`~bbhec.problem.Problem`, or
raises one :class:`~bbhec.errors.InputError` whose one-line message names the key and the
fault.  The same checks run for :meth:`Problem.from_arrays` (in-memory input).
"""
from __future__ import annotations

import hashlib
import math
import io as _io
import os
import tempfile
import warnings
import zipfile
from pathlib import Path
from typing import Any, Mapping, Optional, Union

import numpy as np

from .camera import DIST_LENGTHS, undistort_points
from .errors import InputError
from .geometry import RIGID_TOL, axis_angle_between, rigid_fault, rotation_angle, rotation_fault, rotvec_from_R
from .problem import SETUPS, Problem

__all__ = [
    "load_corr",
    "save_corr",
    "problem_from_mapping",
    "atomic_write_bytes",
    "observability",
    "translation_observability",
    "MIN_MOTION_ROTATION_DEG",
    "MIN_BASELINE_REL",
    "MIN_AXIS_ANGLE_DEG",
    "UNDISTORT_TOL",
    "MIN_BOARD_POINTS",
    "MIN_BOARD_VIEWS",
]

#: The format_version this bbhec reads and writes.
FORMAT_VERSION = 1
#: Keys of FORMAT.md; everything else goes to ``Problem.extras``.
KNOWN_KEYS = ("format_version", "T_base_gripper", "pairs", "x1", "x2", "pair_index", "K", "dist",
              "setup", "R_cam_rel", "X_true", "units", "inlier_threshold_deg", "board_points",
              "board_uv")
REQUIRED_KEYS = ("format_version", "T_base_gripper", "pairs", "x1", "x2", "pair_index")
#: A motion whose gripper rotation is at most this angle does not count as rotating for the
#: observability check (it still constrains the translation).
MIN_MOTION_ROTATION_DEG = 0.5
#: Two rotating motions count as having non-parallel axes when their axes differ by more.
MIN_AXIS_ANGLE_DEG = 0.5
#: A gripper translation (or the baseline left at the best common rotation centre) counts as zero
#: when it is at most this fraction of the robot's reach (the largest pose or motion
#: translation): 1e-5 is 10 µm on a 1 m arm, below any robot's repeatability (20-100 µm), and
#: above the rounding of poses written with 6 decimals or stored as float32.
MIN_BASELINE_REL = 1e-5
#: Largest accepted residual of the undistortion (normalised units; ≈1e-6 px at f = 1000).
UNDISTORT_TOL = 1e-9
#: A board needs this many points, and a view sees the board when it sees this many of them
#: (the fewest a PnP pose of a planar board takes).
MIN_BOARD_POINTS = 4
#: Target-based calibration needs this many views that see the board (two give one motion,
#: and a rotation needs two motions with non-parallel axes).
MIN_BOARD_VIEWS = 3

PathLike = Union[str, "os.PathLike[str]"]


class _Checker:
    """Validation of one mapping of arrays; every fault raises one InputError."""

    def __init__(self, data: Mapping[str, Any], source: str):
        self.data = data
        self.source = source

    def fail(self, key: Optional[str], msg: str) -> "InputError":
        where = f"'{key}': " if key else ""
        return InputError(f"{self.source}: {where}{msg}", key=key)

    # -- raw access --------------------------------------------------------------------
    def raw(self, key: str) -> Any:
        try:
            return self.data[key]
        except ValueError as exc:  # np.load refuses object arrays without pickle
            raise self.fail(key, "is stored as a pickled object array; bbhec reads files with "
                                 f"allow_pickle=False, store a plain numeric/string array ({exc})")

    def array(self, key: str) -> np.ndarray:
        value = self.raw(key)
        try:
            arr = np.asarray(value)
        except Exception as exc:  # ragged lists and the like
            raise self.fail(key, f"cannot be read as an array ({exc})")
        if arr.dtype == object:
            raise self.fail(key, "is an object array; expected a numeric array")
        return arr

    def float_array(self, key: str, ndim: Optional[int] = None, shape_text: str = "") -> np.ndarray:
        arr = self.array(key)
        if arr.dtype.kind not in "fiu":
            raise self.fail(key, f"must be a real numeric (float64) array, got dtype {arr.dtype}")
        if ndim is not None and arr.ndim != ndim:
            raise self.fail(key, f"must have shape {shape_text}, got {tuple(arr.shape)}")
        arr = arr.astype(np.float64)
        if not np.all(np.isfinite(arr)):
            bad = np.argwhere(~np.isfinite(arr))[0]
            idx = ", ".join(str(int(i)) for i in bad)
            raise self.fail(key, f"contains non-finite values (first at [{idx}]: {arr[tuple(bad)]})")
        return arr

    def int_array(self, key: str, ndim: int, shape_text: str) -> np.ndarray:
        arr = self.array(key)
        if arr.dtype.kind not in "iu":
            raise self.fail(key, f"must be an integer (int64) array, got dtype {arr.dtype}")
        if arr.ndim != ndim:
            raise self.fail(key, f"must have shape {shape_text}, got {tuple(arr.shape)}")
        if arr.dtype.kind == "u" and arr.size and arr.max() > np.iinfo(np.int64).max:
            raise self.fail(key, "has values too large for int64")
        return arr.astype(np.int64)

    def string(self, key: str) -> str:
        arr = self.array(key)
        if arr.dtype.kind not in "US" or arr.shape != ():
            raise self.fail(key, f"must be a string (0-d str array), got dtype {arr.dtype} "
                                 f"with shape {tuple(arr.shape)}")
        value = arr.item()
        if isinstance(value, bytes):
            try:
                value = value.decode("utf-8")
            except UnicodeDecodeError:
                raise self.fail(key, "is not valid UTF-8 text")
        return str(value)


def _rigid_stack(ck: _Checker, key: str, T: np.ndarray) -> None:
    for v in range(T.shape[0]):
        fault = rigid_fault(T[v], RIGID_TOL)
        if fault:
            raise ck.fail(key, f"{key}[{v}] (view {v}) is not a rigid transform: {fault}")


def _rays(ck: _Checker, key: str, x: np.ndarray, K: Optional[np.ndarray],
          dist: Optional[np.ndarray]) -> np.ndarray:
    if K is not None:
        xy, res = undistort_points(x, K, dist)
        bad = np.flatnonzero(~(res <= UNDISTORT_TOL))
        if bad.size:
            i = int(bad[0])
            raise ck.fail("dist", f"the distortion model cannot be inverted at {key}[{i}] = "
                                  f"pixel ({x[i, 0]:.6g}, {x[i, 1]:.6g}) (residual {res[i]:.3g}); "
                                  f"{bad.size} point(s) affected: check K/dist and the pixel units")
        x = xy
    if x.shape[1] == 2:
        x = np.column_stack([x, np.ones(len(x))])
    n = np.linalg.norm(x, axis=1)
    zero = np.flatnonzero(~(n > 1e-300))
    if zero.size:
        raise ck.fail(key, f"{key}[{int(zero[0])}] is the zero vector, not a ray direction")
    return x / n[:, None]


def _board(ck: _Checker, keys: list, V: int, K: Optional[np.ndarray],
           dist: Optional[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The board keys (FORMAT.md): ``board_points`` (P, 3) finite, at least
    :data:`MIN_BOARD_POINTS` and not all on one line; ``board_uv`` (V, P, 2), each entry a finite
    point or NaN in both coordinates (not seen); at least :data:`MIN_BOARD_VIEWS` views see
    :data:`MIN_BOARD_POINTS` or more points; pixel input must be undistortable."""
    if "board_points" not in keys:
        raise ck.fail("board_points", "is missing: 'board_uv' is given, and the board's "
                                      "observations need its geometry (board_points, (P, 3))")
    if "board_uv" not in keys:
        raise ck.fail("board_uv", "is missing: 'board_points' is given without its observations "
                                  "(board_uv, (V, P, 2), NaN where a view does not see a point)")
    pts = ck.float_array("board_points", 2, "(P, 3)")
    if pts.shape[1] != 3:
        raise ck.fail("board_points", f"must have shape (P, 3), got {tuple(pts.shape)}")
    P = pts.shape[0]
    if P < MIN_BOARD_POINTS:
        raise ck.fail("board_points", f"has {P} point(s); a board needs at least "
                                      f"{MIN_BOARD_POINTS} (a view's board pose takes 4)")
    s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if not s[1] > 1e-9 * max(s[0], 1e-300):
        raise ck.fail("board_points", f"all {P} points lie on one line (or coincide): a board's "
                                      "pose is undetermined about that line")
    uv = ck.array("board_uv")
    if uv.dtype.kind not in "fiu":
        raise ck.fail("board_uv", f"must be a real numeric (float64) array, got dtype {uv.dtype}")
    if uv.shape != (V, P, 2):
        raise ck.fail("board_uv", f"must have shape (V, P, 2) = ({V}, {P}, 2) (the views of "
                                  f"T_base_gripper, the points of board_points), got "
                                  f"{tuple(uv.shape)}")
    uv = uv.astype(np.float64)
    nan = np.isnan(uv)
    bad = np.argwhere(~np.isfinite(uv) & ~nan)
    if bad.size:
        v, q, c = (int(i) for i in bad[0])
        raise ck.fail("board_uv", f"board_uv[{v}, {q}, {c}] = {uv[v, q, c]}: only NaN marks a "
                                  "point that is not seen; infinite values are not allowed")
    half = np.argwhere(nan[..., 0] != nan[..., 1])
    if half.size:
        v, q = (int(i) for i in half[0])
        raise ck.fail("board_uv", f"board_uv[{v}, {q}] = ({uv[v, q, 0]}, {uv[v, q, 1]}) has one "
                                  "NaN coordinate: a point not seen is NaN in both")
    seen = ~nan[..., 0]
    n_views = int(np.count_nonzero(seen.sum(axis=1) >= MIN_BOARD_POINTS))
    if n_views < MIN_BOARD_VIEWS:
        raise ck.fail("board_uv", f"only {n_views} view(s) see the board (at least "
                                  f"{MIN_BOARD_POINTS} of its points finite); target-based "
                                  f"calibration needs at least {MIN_BOARD_VIEWS}")
    if K is not None and seen.any():
        _, res = undistort_points(uv[seen], K, dist)
        wrong = np.flatnonzero(~(res <= UNDISTORT_TOL))
        if wrong.size:
            v, q = (int(i) for i in np.argwhere(seen)[wrong[0]])
            raise ck.fail("dist", f"the distortion model cannot be inverted at board_uv[{v}, {q}] "
                                  f"= pixel ({uv[v, q, 0]:.6g}, {uv[v, q, 1]:.6g}) (residual "
                                  f"{res[wrong[0]]:.3g}); {wrong.size} point(s) affected: check "
                                  "K/dist and the pixel units")
    return pts, uv


def observability(R_B: np.ndarray) -> tuple[int, float]:
    """(number of rotating motions, largest angle in degrees between their rotation axes).

    A motion rotates when its angle exceeds :data:`MIN_MOTION_ROTATION_DEG`.  The rotation
    of the hand-eye transform is observable iff the count is >= 2 and the angle exceeds
    :data:`MIN_AXIS_ANGLE_DEG` (two motions with non-parallel rotation axes).
    """
    angles = np.degrees(rotation_angle(R_B))
    axes = [rotvec_from_R(R) for R, a in zip(R_B, angles) if a > MIN_MOTION_ROTATION_DEG]
    spread = 0.0
    for a in range(len(axes)):
        for b in range(a + 1, len(axes)):
            spread = max(spread, np.degrees(axis_angle_between(axes[a], axes[b])))
            if spread >= 45.0:  # enough to decide; spares O(M^2) on long sequences
                return len(axes), spread
    return len(axes), spread


def translation_observability(problem: Problem) -> tuple[bool, str]:
    """Can the images fix the hand-eye translation t?  ``(ok, why)``.

    ``ok`` False: t is unobservable (its scale along some line is free), ``why`` says why;
    ``load_corr`` refuses such input (InputError naming 'T_base_gripper') and ``bbhec inspect``
    reports it and exits 3.  ``ok`` True with a non-empty ``why``: t is observable up to one
    direction (a warning for ``bbhec inspect``); ``(True, "")``: nothing to report.

    Why (ALGORITHM.md §1-2).  The images of motion k fix only the *direction* of the camera
    baseline ``tau_k = (R_B - I) t + t_B`` (each motion's correspondences are independent, so
    each has its own unknown scale), and ``tau = 0`` gives ``e = 0`` whatever the rays.  So:

    * A pure translation (``R_B = I``) has ``tau = t_B`` whatever t: it fixes R, never t.
    * A rotating motion fixes t up to the set of ``u`` with ``(R_B - I) u`` parallel to tau.
      When the motion also translates along its rotation axis ``a`` (``a·t_B != 0``; ``a·tau``
      equals ``a·t_B`` for every t) that set is the line along ``a``: two such motions with
      non-parallel axes fix t.  When it does not (``a·t_B = 0``: a rotation about a fixed line
      ``L`` of the gripper), tau only tells that t lies in the plane through ``L`` and the
      camera: one constraint instead of two.
    * Refused (not ok): every rotating motion turns the gripper about one common point ``w``
      of the gripper frame (``(R_B - I) w + t_B = 0`` for all of them; ``w = 0`` when no motion
      translates the gripper at all).  Then ``tau_k = (R_B - I)(t - w)``: the images fix the
      direction of ``t - w`` but never its length (every baseline scales with it), and at
      ``t = w`` every baseline is zero, so ``E = 0`` for every rotation: the solver would
      report a meaningless t (t = 0, E = 0 when nothing translates).  Pure translations do not
      help (above).  A spherical wrist turned alone (its axes meet in one point) is this case.
    * Warned (ok, with why): exactly two rotating motions and neither translates along its
      axis (e.g. two single-joint rotations whose axes do not meet): two planes through t
      leave t free along their line of intersection.  Three or more such motions fix t unless
      their axes meet in one point (the refused case).  Whether other motions leave some
      direction unobserved depends on the unknown t itself, so it is not checked here.

    Zero: a translation, ``a·t_B`` or the baseline left at the least-squares common point counts
    as zero when it is at most :data:`MIN_BASELINE_REL` times the robot's reach (the largest
    translation of any pose or motion); the rotating motions are those of :func:`observability`.
    """
    R_B, t_B = problem.R_B, problem.t_B
    M = R_B.shape[0]
    units = f" {problem.units}" if problem.units else ""
    tlen = np.linalg.norm(t_B, axis=1)
    reach = max(float(np.linalg.norm(problem.solver_poses[:, :3, 3], axis=1).max()),
                float(tlen.max()) if M else 0.0)
    tol = MIN_BASELINE_REL * reach
    if M == 0:
        return True, ""
    if float(tlen.max()) <= tol:
        return False, (f"no motion translates the gripper (all {M} motion translations |t_B| are "
                       f"at most {tol:.3g}{units}, {MIN_BASELINE_REL:g} of the robot's reach): "
                       "the images fix the hand-eye translation only up to scale, and t = 0 "
                       "fits any rotation with error 0; add motions that move the gripper")
    rotating = np.flatnonzero(np.degrees(rotation_angle(R_B)) > MIN_MOTION_ROTATION_DEG)
    if rotating.size == 0:
        return True, ""  # the rotation check refuses this input
    A = R_B[rotating] - np.eye(3)
    w, *_ = np.linalg.lstsq(A.reshape(-1, 3), -t_B[rotating].reshape(-1), rcond=None)
    left = np.linalg.norm(np.einsum("kij,j->ki", A, w) + t_B[rotating], axis=1)
    if float(left.max()) <= tol:
        where = ", ".join(f"{v:.4g}" for v in w)
        return False, (f"every rotating motion ({rotating.size} of {M}) turns the gripper about one "
                       f"common point ({where}){units} of the gripper frame (baselines there at "
                       f"most {tol:.3g}{units}) and pure translations do not constrain t: the "
                       "camera's distance from that point is unobservable from images; add "
                       "motions that also translate the gripper")
    axes = []
    for k in rotating:
        r = rotvec_from_R(R_B[k])
        axes.append(r / np.linalg.norm(r))
    along = np.abs(np.einsum("ki,ki->k", np.array(axes), t_B[rotating]))
    if rotating.size == 2 and bool(np.all(along <= tol)):
        k1, k2 = (int(k) for k in rotating)
        return True, (f"the hand-eye translation is unobserved along one direction: the only two "
                      f"rotating motions ({k1} and {k2}) are rotations about fixed lines (no "
                      "translation along their axes), each fixing only the plane through its axis "
                      "and the camera; add a motion about a third axis, or one that also "
                      "translates along its rotation axis")
    return True, ""


def problem_from_mapping(data: Mapping[str, Any], source: str = "<memory>", *,
                         path: Optional[str] = None, sha256: Optional[str] = None,
                         check_observability: bool = True) -> Problem:
    """Validate a mapping of corr.npz arrays and build the :class:`Problem` (see load_corr)."""
    ck = _Checker(data, source)
    keys = list(data.keys())

    # format_version first, so a file of another version gets that message, not a shape fault.
    if "format_version" in keys:
        fv = ck.array("format_version")
        if fv.dtype.kind not in "iu" or fv.shape != ():
            raise ck.fail("format_version", f"must be a 0-d integer, got dtype {fv.dtype} with "
                                            f"shape {tuple(fv.shape)}")
        if int(fv) != FORMAT_VERSION:
            raise ck.fail("format_version", f"is {int(fv)}; this bbhec reads format_version "
                                            f"{FORMAT_VERSION} only")
    missing = [k for k in REQUIRED_KEYS if k not in keys]
    if missing:
        names = ", ".join(f"'{k}'" for k in missing)
        raise InputError(f"{source}: missing required key{'s' if len(missing) > 1 else ''} {names} "
                         "(see FORMAT.md: format_version, T_base_gripper, pairs, x1, x2, pair_index)",
                         key=missing[0])

    # Robot poses.
    T = ck.float_array("T_base_gripper", 3, "(V, 4, 4)")
    if T.shape[1:] != (4, 4):
        raise ck.fail("T_base_gripper", f"must have shape (V, 4, 4), got {tuple(T.shape)}")
    V = T.shape[0]
    if V < 2:
        raise ck.fail("T_base_gripper", f"needs at least 2 views, got {V}")
    _rigid_stack(ck, "T_base_gripper", T)

    # Motions.
    pairs = ck.int_array("pairs", 2, "(M, 2)")
    if pairs.shape[1] != 2:
        raise ck.fail("pairs", f"must have shape (M, 2), got {tuple(pairs.shape)}")
    M = pairs.shape[0]
    if M < 1:
        raise ck.fail("pairs", "is empty: at least one motion (pair of views) is needed")
    out = np.flatnonzero(((pairs < 0) | (pairs >= V)).any(axis=1))
    if out.size:
        k = int(out[0])
        raise ck.fail("pairs", f"pairs[{k}] = ({pairs[k, 0]}, {pairs[k, 1]}) references a view out "
                               f"of range: T_base_gripper has {V} views (0..{V - 1})")
    same = np.flatnonzero(pairs[:, 0] == pairs[:, 1])
    if same.size:
        k = int(same[0])
        raise ck.fail("pairs", f"pairs[{k}] = ({pairs[k, 0]}, {pairs[k, 1]}) pairs a view with itself")

    # Correspondences.
    x1 = ck.float_array("x1", 2, "(N, 2) or (N, 3)")
    x2 = ck.float_array("x2", 2, "(N, 2) or (N, 3)")
    for key, x in (("x1", x1), ("x2", x2)):
        if x.shape[1] not in (2, 3):
            raise ck.fail(key, f"must have shape (N, 2) or (N, 3), got {tuple(x.shape)}")
    if x1.shape != x2.shape:
        raise ck.fail("x2", f"has shape {tuple(x2.shape)} but x1 has shape {tuple(x1.shape)}; "
                            "they must match (one row per correspondence)")
    N = x1.shape[0]
    if N < 1:
        raise ck.fail("x1", "has no correspondences (N = 0)")
    pair_index = ck.int_array("pair_index", 1, "(N,)")
    if pair_index.shape[0] != N:
        raise ck.fail("pair_index", f"has {pair_index.shape[0]} entries but x1/x2 have {N} rows; "
                                    "they must have the same length")
    bad = np.flatnonzero((pair_index < 0) | (pair_index >= M))
    if bad.size:
        i = int(bad[0])
        raise ck.fail("pair_index", f"pair_index[{i}] = {pair_index[i]} is out of range: there are "
                                    f"{M} motions (rows of pairs, 0..{M - 1})")
    counts = np.bincount(pair_index, minlength=M)
    empty = np.flatnonzero(counts == 0)
    if empty.size:
        k = int(empty[0])
        raise ck.fail("pair_index", f"motion {k} (pairs[{k}] = ({pairs[k, 0]}, {pairs[k, 1]})) has "
                                    f"no correspondences ({empty.size} motion(s) without any); "
                                    "remove the pair or add its correspondences")

    # Intrinsics and distortion.
    K = dist = None
    if "K" in keys:
        K = ck.float_array("K", 2, "(3, 3)")
        if K.shape != (3, 3):
            raise ck.fail("K", f"must have shape (3, 3), got {tuple(K.shape)}")
        if abs(K[2, 0]) > 1e-12 or abs(K[2, 1]) > 1e-12 or abs(K[2, 2] - 1.0) > 1e-12 or \
                abs(K[1, 0]) > 1e-12:
            raise ck.fail("K", "must be upper triangular with last row [0, 0, 1] "
                               f"(got rows {K.tolist()})")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise ck.fail("K", f"focal lengths must be positive, got fx = {K[0, 0]}, fy = {K[1, 1]}")
        if x1.shape[1] != 2:
            raise ck.fail("K", f"is given, so x1/x2 must be (N, 2) pixel coordinates, got "
                               f"{tuple(x1.shape)}")
    if "dist" in keys:
        if K is None:
            raise ck.fail("dist", "is given without 'K' (distortion applies to pixel input only)")
        dist = ck.float_array("dist", 1, "(k,)")
        if dist.shape[0] not in DIST_LENGTHS:
            raise ck.fail("dist", f"must have 4, 5 or 8 OpenCV coefficients (k1 k2 p1 p2 [k3 [k4 k5 "
                                  f"k6]]), got {dist.shape[0]}")
    rays1 = _rays(ck, "x1", x1, K, dist)
    rays2 = _rays(ck, "x2", x2, K, dist)
    input_kind = "pixels" if K is not None else ("rays" if x1.shape[1] == 3 else "normalised")

    # Optional metadata.
    setup = "eye-in-hand"
    if "setup" in keys:
        setup = ck.string("setup")
        if setup not in SETUPS:
            raise ck.fail("setup", f"unknown setup {setup!r}; expected 'eye-in-hand' or 'eye-to-hand'")
    units = ck.string("units") if "units" in keys else None
    R_cam_rel = None
    if "R_cam_rel" in keys:
        R_cam_rel = ck.float_array("R_cam_rel", 3, "(M, 3, 3)")
        if R_cam_rel.shape != (M, 3, 3):
            raise ck.fail("R_cam_rel", f"must have shape (M, 3, 3) = ({M}, 3, 3), got "
                                       f"{tuple(R_cam_rel.shape)}")
        for k in range(M):
            fault = rotation_fault(R_cam_rel[k], RIGID_TOL)
            if fault:
                raise ck.fail("R_cam_rel", f"R_cam_rel[{k}] (motion {k}) is not a rotation: {fault}")
    X_true = None
    if "X_true" in keys:
        X_true = ck.float_array("X_true", 2, "(4, 4)")
        if X_true.shape != (4, 4):
            raise ck.fail("X_true", f"must have shape (4, 4), got {tuple(X_true.shape)}")
        fault = rigid_fault(X_true, RIGID_TOL)
        if fault:
            raise ck.fail("X_true", f"is not a rigid transform: {fault}")

    inlier_threshold_deg = None
    if "inlier_threshold_deg" in keys:
        thr = ck.array("inlier_threshold_deg")
        if thr.shape != () or thr.dtype.kind not in "iuf":
            raise ck.fail("inlier_threshold_deg", f"must be a 0-d number (degrees), got dtype "
                                                  f"{thr.dtype} with shape {tuple(thr.shape)}")
        inlier_threshold_deg = float(thr)
        if not (math.isfinite(inlier_threshold_deg) and 0.0 < inlier_threshold_deg < 90.0):
            raise ck.fail("inlier_threshold_deg", f"must be a finite angle in (0, 90) degrees, "
                                                  f"got {inlier_threshold_deg!r}")

    board_points = board_uv = None
    if "board_points" in keys or "board_uv" in keys:
        board_points, board_uv = _board(ck, keys, V, K, dist)

    extras: dict[str, Any] = {}
    for key in keys:
        if key in KNOWN_KEYS:
            continue
        try:
            value = data[key]
        except ValueError:
            warnings.warn(f"{source}: extra key '{key}' is a pickled object array; it is ignored "
                          "(bbhec reads with allow_pickle=False)", stacklevel=3)
            continue
        if isinstance(value, np.ndarray) and value.shape == ():
            value = value.item()
        extras[key] = value

    problem = Problem(
        T_base_gripper=np.ascontiguousarray(T),
        pairs=np.ascontiguousarray(pairs),
        rays1=np.ascontiguousarray(rays1),
        rays2=np.ascontiguousarray(rays2),
        pair_index=np.ascontiguousarray(pair_index),
        setup=setup,
        units=units,
        R_cam_rel=R_cam_rel,
        X_true=X_true,
        path=path,
        sha256=sha256,
        extras=extras,
        input_kind=input_kind,
        K=K,
        dist=dist,
        inlier_threshold_deg=inlier_threshold_deg,
        board_points=None if board_points is None else np.ascontiguousarray(board_points),
        board_uv=None if board_uv is None else np.ascontiguousarray(board_uv),
    )
    if check_observability:
        n_rot, spread = observability(problem.R_B)
        if n_rot < 2 or spread <= MIN_AXIS_ANGLE_DEG:
            if n_rot < 2:
                why = (f"only {n_rot} of {M} motion(s) rotate the gripper by more than "
                       f"{MIN_MOTION_ROTATION_DEG}°")
            else:
                why = (f"the {n_rot} rotating motions (of {M}) all have rotation axes within "
                       f"{spread:.3g}° of each other")
            raise ck.fail("pairs", f"unobservable: {why}; hand-eye calibration needs at least two "
                                   "motions with non-parallel rotation axes (from T_base_gripper "
                                   "and pairs; `bbhec inspect` lists the motions)")
        ok, why = translation_observability(problem)
        if not ok:
            raise ck.fail("T_base_gripper", f"translation unobservable: {why}")
    return problem




#: First bytes of a zip archive (an .npz: a local file header, or the end record of an empty one).
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
#: First bytes of a single .npy array.
_NPY_MAGIC = b"\x93NUMPY"


def load_corr(path: Union[PathLike, Problem], *, check_observability: bool = True) -> Problem:
    """Read and validate a corr.npz file (FORMAT.md); returns a :class:`Problem`.

    A :class:`Problem` passed in is returned unchanged (so every API accepts either).

    Checks, each failing with one :class:`InputError` that names the key: missing keys, wrong
    shapes or dtypes, non-finite values, poses that are not rigid transforms (orthonormality,
    determinant and last row within 1e-6; the view is named), pair indices out of range, pairs
    referencing views out of range, motions without correspondences, x1/x2/pair_index length
    mismatches, an unknown ``setup``, ``format_version`` other than 1, the board keys
    (``board_points`` (P, 3) finite, at least 4 points, not collinear; ``board_uv`` (V, P, 2),
    NaN in both coordinates where not seen; each key needs the other; at least 3 views that see
    4 or more points), and (unless
    ``check_observability=False``) fewer than two motions with non-parallel rotation axes or a
    translation the images cannot fix (:func:`translation_observability`).  A file that is not
    a zip archive (by its first bytes) is "not an .npz archive".

    Pixel input (``K``, optional ``dist``) is undistorted to rays; (N, 2) input is taken as
    normalised image coordinates (ray ``(x, y, 1)/norm``); (N, 3) rays are normalised.  For
    eye-to-hand the poses are inverted when forming motions (``Problem.R_B``/``t_B``).  Keys not
    in FORMAT.md are kept in ``Problem.extras``.  Files are read with ``allow_pickle=False``.
    """
    if isinstance(path, Problem):
        return path
    p = Path(os.fspath(path))
    label = str(p)
    if not p.exists():
        raise InputError(f"{label}: no such file", key=None)
    if p.is_dir():
        raise InputError(f"{label}: is a directory, expected a corr.npz file", key=None)
    try:
        with open(p, "rb") as f:
            blob = f.read()
    except OSError as exc:
        raise InputError(f"{label}: cannot read ({exc.strerror or exc})", key=None)
    sha = hashlib.sha256(blob).hexdigest()
    # Magic bytes first: np.load takes anything that is neither a zip nor an .npy for pickled
    # data, which misleads for a text file or an image given as corr.npz.
    if blob.startswith(_NPY_MAGIC):
        raise InputError(f"{label}: is a single .npy array, expected an .npz archive with the keys "
                         "of FORMAT.md", key=None)
    if not blob.startswith(_ZIP_MAGIC):
        what = "is empty" if not blob else f"starts with {blob[:8]!r}"
        raise InputError(f"{label}: not an .npz archive: the file {what}, where an .npz (a zip "
                         f"archive) starts with {_ZIP_MAGIC[0]!r}; it is not a readable .npz "
                         "(was another file given as CORR.npz?)", key=None)
    try:
        npz = np.load(_io.BytesIO(blob), allow_pickle=False)
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(f"{label}: not a readable .npz archive ({exc})", key=None)
    if not isinstance(npz, np.lib.npyio.NpzFile):
        raise InputError(f"{label}: is a single .npy array, expected an .npz archive with the keys "
                         "of FORMAT.md", key=None)
    with npz:
        try:
            data = _NpzMapping(npz)
            return problem_from_mapping(data, source=label, path=str(p), sha256=sha,
                                        check_observability=check_observability)
        except (zipfile.BadZipFile, OSError, EOFError) as exc:
            raise InputError(f"{label}: corrupt .npz archive ({exc})", key=None)


class _NpzMapping(Mapping):
    """Read-once view of an NpzFile (each key is decompressed at most once)."""

    def __init__(self, npz: "np.lib.npyio.NpzFile"):
        self._npz = npz
        self._cache: dict[str, Any] = {}

    def __getitem__(self, key: str) -> Any:
        if key not in self._cache:
            if key not in self._npz.files:
                raise KeyError(key)
            self._cache[key] = self._npz[key]
        return self._cache[key]

    def __iter__(self):
        return iter(self._npz.files)

    def __len__(self) -> int:
        return len(self._npz.files)


def atomic_write_bytes(path: PathLike, payload: bytes) -> None:
    """Write ``payload`` to ``path`` atomically: a temporary file in the same folder, fsync,
    then rename over the target.  A crash leaves either the old file or the new one, never a
    partial file."""
    p = Path(os.fspath(path))
    directory = p.parent if str(p.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def save_corr(path: PathLike, **arrays: Any) -> None:
    """Write a corr.npz (compressed) from keyword arrays, after validating them.

    The arrays are first checked exactly like :func:`load_corr` would check the file (so an
    invalid file is never written); strings are stored as 0-d str arrays.  The write is atomic.
    """
    arrays = dict(arrays)
    arrays.setdefault("format_version", np.int64(FORMAT_VERSION))
    problem_from_mapping(arrays, source=str(path), check_observability=False)
    prepared = {}
    for k, v in arrays.items():
        if isinstance(v, str):
            v = np.array(v)
        prepared[k] = np.asarray(v)
    buf = _io.BytesIO()
    np.savez_compressed(buf, **prepared)
    atomic_write_bytes(path, buf.getvalue())
