"""Calibration boards: the board keys of corr.npz, from per-view board files and synthetic boards.

A corr.npz may carry a calibration board (FORMAT.md): ``board_points`` (P, 3), the board's points
in its own frame, and ``board_uv`` (V, P, 2), where each view sees each point (pixels when ``K``
is given, else normalised image coordinates; NaN where not seen).  :func:`bbhec.load_corr`
validates them into ``Problem.board_points`` / ``Problem.board_uv``.

A board point index is the same physical point in every view, so the board also gives genuine
2D-2D correspondences: the points two views both see.  :func:`from_views` converts a per-view
board file (the layout of ``../shared/data/views/*.npz``, keys in that folder's README) into a
corr.npz with both: the board keys and the consecutive-pair correspondences the 2D-2D solver
uses, so the certified 2D-2D solve and the board-based methods (``bbhec compare``) run on the
same data.  ``bbhec board-import VIEWS.npz --out corr.npz`` writes it.

:func:`synthetic_views` makes such a per-view file from known poses (a planar grid seen by a
camera on a robot with a known ``X_true``), for tests.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np

from .camera import DIST_LENGTHS, normalised_to_pixels, undistort_points
from .errors import InputError
from .geometry import R_from_rotvec, inv_T, make_T, random_rotation

__all__ = ["from_views", "pair_correspondences", "consecutive_pairs", "synthetic_views",
           "grid_points", "VIEWS_REQUIRED"]

#: Keys a per-view file must have (``corners_px`` + ``K`` for pixel output, ``points_norm`` for
#: normalised output).
VIEWS_REQUIRED = ("board_points", "robot_poses_T_base_gripper")

PathLike = Union[str, "os.PathLike[str]"]


def _seen(board_uv: np.ndarray, min_points: int = 1) -> np.ndarray:
    """(V,) bool: the views with at least ``min_points`` finite board points."""
    return np.isfinite(board_uv).all(axis=2).sum(axis=1) >= min_points


def consecutive_pairs(board_uv: np.ndarray, min_points: int = 4) -> np.ndarray:
    """(M, 2) int64: each view that sees the board (at least ``min_points`` points) paired with
    the next such view, in view order."""
    views = np.flatnonzero(_seen(np.asarray(board_uv, dtype=float), min_points))
    return np.array([(a, b) for a, b in zip(views[:-1], views[1:])], dtype=np.int64).reshape(-1, 2)


def pair_correspondences(board_uv: np.ndarray, pairs: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list]:
    """The 2D-2D correspondences of board observations: for each pair (i, j), every board point
    both views see, in board point order.

    Returns ``(pairs_kept, x1, x2, pair_index, dropped)``: the pairs with at least one common
    point (in the given order), x1/x2 (N, 2) from views i/j in the units of ``board_uv``, the
    motion of each correspondence (a row of ``pairs_kept``), and the dropped pairs (no common
    point).
    """
    uv = np.asarray(board_uv, dtype=float)
    seen = np.isfinite(uv).all(axis=2)
    kept, x1, x2, index, dropped = [], [], [], [], []
    for i, j in np.asarray(pairs, dtype=np.int64).reshape(-1, 2):
        common = np.flatnonzero(seen[i] & seen[j])
        if common.size == 0:
            dropped.append((int(i), int(j)))
            continue
        index.append(np.full(common.size, len(kept), dtype=np.int64))
        kept.append((int(i), int(j)))
        x1.append(uv[i, common])
        x2.append(uv[j, common])
    if not kept:
        return (np.zeros((0, 2), np.int64), np.zeros((0, 2)), np.zeros((0, 2)),
                np.zeros(0, np.int64), dropped)
    return (np.array(kept, dtype=np.int64), np.concatenate(x1), np.concatenate(x2),
            np.concatenate(index), dropped)


def _views_mapping(source: Union[PathLike, Mapping[str, Any]]) -> tuple[dict, str]:
    if isinstance(source, Mapping):
        return dict(source), "<views>"
    p = Path(os.fspath(source))
    label = str(p)
    if not p.is_file():
        raise InputError(f"{label}: no such file", key=None)
    try:
        with np.load(p, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}, label
    except (ValueError, OSError, EOFError) as exc:
        raise InputError(f"{label}: not a readable .npz archive ({exc})", key=None)


def _text(value: Any) -> Optional[str]:
    a = np.asarray(value)
    if a.shape == () and a.dtype.kind in "US":
        return str(a.item())
    return None


def from_views(source: Union[PathLike, Mapping[str, Any]], *, pixels: bool = True,
               pairs: Union[str, Sequence[Sequence[int]], None] = None,
               setup: str = "eye-in-hand", units: str = "m") -> dict[str, Any]:
    """Convert a per-view board file into the arrays of a corr.npz (board keys included).

    ``source``: the path of a per-view file (the layout of ``../shared/data/views/*.npz``:
    ``board_points`` (P, 3), ``corners_px`` (V, P, 2) distorted pixels and/or ``points_norm``
    (V, P, 2) undistorted normalised coordinates (NaN where not detected), ``K``, ``dist``,
    ``robot_poses_T_base_gripper`` (V, 4, 4), optional ``valid`` (V,), ``pairs`` (M, 2),
    ``X_ref_gripper_cam``, ``X_ref_method``, ``X_gt_gripper_cam``, ``format`` (JSON with
    ``source``/``note``), ``name``), or a mapping of the same arrays.

    ``pixels=True`` (default): ``x1``/``x2``/``board_uv`` are the detected pixels with ``K``
    and ``dist`` (bbhec undistorts them; on the shared files this gives the rays of
    ``points_norm`` to 1e-15).  ``pixels=False``: the undistorted ``points_norm``, no K.
    ``pairs``: ``None`` (default) the file's ``pairs`` when it has them, else ``"consecutive"``
    (each view that sees the board with the next one); or an (M, 2) array.  Each pair's
    correspondences are the board points both views see, in point order; pairs without a common
    point are left out.  Views marked invalid (``valid`` false) count as not seeing the board.

    Returns a dict for :func:`bbhec.io.save_corr`: ``format_version``, ``T_base_gripper``,
    ``pairs``, ``x1``, ``x2``, ``pair_index``, (``K``, ``dist``), ``setup``, ``units``,
    ``board_points``, ``board_uv``, and where the file has them ``X_reference`` (from
    ``X_ref_gripper_cam``), ``X_reference_method``, ``X_true`` (from ``X_gt_gripper_cam``),
    ``source``, ``note``, ``name``, ``image_size``; ``converted_from`` names the input and
    ``dropped_pairs`` lists pairs left out.  The result is validated
    like :func:`bbhec.load_corr` (observability aside); faults raise :class:`bbhec.InputError`
    naming the key.
    """
    from .io import problem_from_mapping

    data, label = _views_mapping(source)

    def fail(key: str, msg: str) -> InputError:
        return InputError(f"{label}: '{key}': {msg}", key=key)

    for key in VIEWS_REQUIRED:
        if key not in data:
            raise fail(key, "is missing (a per-view board file has board_points, "
                            "corners_px/K or points_norm, robot_poses_T_base_gripper)")
    T = np.asarray(data["robot_poses_T_base_gripper"], dtype=np.float64)
    pts = np.asarray(data["board_points"], dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise fail("robot_poses_T_base_gripper", f"must have shape (V, 4, 4), got {T.shape}")
    V = T.shape[0]
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise fail("board_points", f"must have shape (P, 3), got {pts.shape}")
    P = pts.shape[0]
    obs_key = "corners_px" if pixels else "points_norm"
    if obs_key not in data:
        other = "pixels=False (points_norm)" if pixels else "pixels=True (corners_px and K)"
        raise fail(obs_key, f"is missing; convert with {other}")
    if pixels and "K" not in data:
        raise fail("K", "is missing: pixel output needs the intrinsics (or use pixels=False)")
    uv = np.array(data[obs_key], dtype=np.float64)
    if uv.shape != (V, P, 2):
        raise fail(obs_key, f"must have shape (V, P, 2) = ({V}, {P}, 2), got {uv.shape}")
    if "valid" in data:
        valid = np.asarray(data["valid"]).astype(bool).reshape(-1)
        if valid.shape != (V,):
            raise fail("valid", f"must have shape ({V},), got {valid.shape}")
        uv[~valid] = np.nan
    # A point is seen only when both coordinates are finite (FORMAT.md: NaN in both otherwise).
    uv[~np.isfinite(uv).all(axis=2)] = np.nan

    if pairs is None:
        pairs = "file" if "pairs" in data else "consecutive"
    if isinstance(pairs, str):
        if pairs == "file":
            if "pairs" not in data:
                raise fail("pairs", "is missing (use pairs='consecutive')")
            pair_arr = np.asarray(data["pairs"], dtype=np.int64)
        elif pairs == "consecutive":
            pair_arr = consecutive_pairs(uv)
        else:
            raise InputError(f"pairs must be 'file', 'consecutive' or an (M, 2) array, got "
                             f"{pairs!r}", key="pairs")
    else:
        pair_arr = np.asarray(pairs, dtype=np.int64)
    if pair_arr.ndim != 2 or pair_arr.shape[1] != 2 or pair_arr.size == 0:
        raise fail("pairs", f"must be a non-empty (M, 2) array, got shape {pair_arr.shape}")
    if pair_arr.min() < 0 or pair_arr.max() >= V:
        raise fail("pairs", f"references a view out of range 0..{V - 1}")
    kept, x1, x2, pair_index, dropped = pair_correspondences(uv, pair_arr)
    if kept.shape[0] == 0:
        raise fail(obs_key, "no pair of views sees a common board point")

    out: dict[str, Any] = {
        "format_version": np.int64(1),
        "T_base_gripper": T,
        "pairs": kept,
        "x1": x1,
        "x2": x2,
        "pair_index": pair_index,
        "setup": np.array(setup),
        "units": np.array(units),
        "board_points": pts,
        "board_uv": uv,
    }
    if pixels:
        out["K"] = np.asarray(data["K"], dtype=np.float64)
        if "dist" in data:
            out["dist"] = np.asarray(data["dist"], dtype=np.float64).reshape(-1)
    if "X_ref_gripper_cam" in data:
        out["X_reference"] = np.asarray(data["X_ref_gripper_cam"], dtype=np.float64)
        method = _text(data.get("X_ref_method"))
        if method is not None:
            out["X_reference_method"] = np.array(method)
    if "X_gt_gripper_cam" in data:
        out["X_true"] = np.asarray(data["X_gt_gripper_cam"], dtype=np.float64)
    fmt = _text(data.get("format")) if "format" in data else None
    if fmt is not None:
        try:
            meta = json.loads(fmt)
        except ValueError:
            meta = {}
        for key in ("source", "note"):
            if isinstance(meta, dict) and isinstance(meta.get(key), str):
                out[key] = np.array(meta[key])
    for key in ("source", "note", "name"):
        text = _text(data[key]) if key in data else None
        if text is not None:
            out[key] = np.array(text)
    if "image_size" in data:
        out["image_size"] = np.asarray(data["image_size"])
    out["converted_from"] = np.array(Path(label).name if label != "<views>" else label)
    if dropped:
        out["dropped_pairs"] = np.array(dropped, dtype=np.int64)
    problem_from_mapping(out, source=label, check_observability=False)
    return out


# ---------------------------------------------------------------------------------------
def grid_points(cols: int = 8, rows: int = 6, square: float = 0.03) -> np.ndarray:
    """(cols*rows, 3) a planar grid (a chessboard's inner corners) in the board frame, z = 0,
    row by row, ``square`` apart."""
    r, c = np.mgrid[0:rows, 0:cols]
    return np.stack([c.ravel() * square, r.ravel() * square, np.zeros(r.size)], axis=1).astype(float)


def synthetic_views(seed: int = 0, views: int = 12, *, cols: int = 8, rows: int = 6,
                    square: float = 0.03, noise_px: float = 0.0, pose_noise_deg=0.0,
                    pose_noise_m: float = 0.0, K: Optional[np.ndarray] = None,
                    dist: Optional[np.ndarray] = None, distance: tuple[float, float] = (0.45, 0.7),
                    tilt_deg: tuple[float, float] = (10.0, 40.0),
                    image_size: tuple[int, int] = (1280, 960)) -> dict[str, Any]:
    """A per-view board file (the layout :func:`from_views` reads) from known poses, eye-in-hand.

    A ``cols`` x ``rows`` grid (:func:`grid_points`) is fixed in the base frame at
    ``T_base_board``; each camera looks at the board centre from ``distance`` (metres), tilted
    ``tilt_deg`` from the board normal at a random azimuth, with a random roll about its optical
    axis; the robot poses are ``T_base_cam @ inv(X_true)`` for a random ``X_true`` (rotation
    uniform, translation 5-15 cm), then perturbed by ``pose_noise_deg`` / ``pose_noise_m``
    (Gaussian per axis; ``pose_noise_deg`` may be three sigmas, about the gripper x/y/z axes)
    when given.  Corners are projected through ``K``/``dist`` (default:
    f = 900 px, centred; no distortion) with Gaussian pixel noise ``noise_px``; every view sees
    every point inside the image.  Deterministic from ``seed``.  Extra keys: ``X_gt_gripper_cam``
    (X_true), ``T_base_board`` and ``T_cam_board_true`` (V, 4, 4).
    """
    rng = np.random.default_rng(seed)
    W, H = image_size
    Kp = np.array([[900.0, 0.0, W / 2.0], [0.0, 900.0, H / 2.0], [0.0, 0.0, 1.0]]) \
        if K is None else np.asarray(K, dtype=float)
    dp = np.zeros(5) if dist is None else np.asarray(dist, dtype=float).reshape(-1)
    if dp.size not in DIST_LENGTHS:
        raise ValueError(f"dist must have {DIST_LENGTHS} entries")
    pts = grid_points(cols, rows, square)
    centre = pts.mean(axis=0)
    R_X = random_rotation(rng)
    tdir = rng.normal(size=3)
    X = make_T(R_X, tdir / np.linalg.norm(tdir) * rng.uniform(0.05, 0.15))
    Z = make_T(R_from_rotvec(rng.normal(scale=0.3, size=3)),
               np.array([0.6, 0.0, 0.0]) + rng.uniform(-0.1, 0.1, size=3))
    T_board_cam, uv = [], []
    for _ in range(views):
        for _attempt in range(100):
            tilt = np.radians(rng.uniform(*tilt_deg))
            az = rng.uniform(0.0, 2.0 * np.pi)
            # Camera on the board's -z side looking along +z (at the board centre).
            d = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
            pos = centre + rng.uniform(*distance) * d
            z = (centre + rng.normal(scale=0.01, size=3)) - pos
            z /= np.linalg.norm(z)
            x = np.cross(rng.normal(size=3), z)
            x /= np.linalg.norm(x)
            R = np.column_stack([x, np.cross(z, x), z])
            Tbc = make_T(R, pos)
            pc = pts @ inv_T(Tbc)[:3, :3].T + inv_T(Tbc)[:3, 3]
            if np.any(pc[:, 2] <= 0.1):
                continue
            px = normalised_to_pixels(pc[:, :2] / pc[:, 2:3], Kp, dp)
            margin = 20.0
            if np.all((px[:, 0] > margin) & (px[:, 0] < W - margin) &
                      (px[:, 1] > margin) & (px[:, 1] < H - margin)):
                break
        else:  # pragma: no cover - the defaults always find a view
            raise RuntimeError("no camera pose sees the whole board; widen distance/tilt")
        T_board_cam.append(Tbc)
        uv.append(px)
    T_board_cam = np.array(T_board_cam)
    uv = np.array(uv)
    if noise_px > 0:
        uv = uv + rng.normal(scale=noise_px, size=uv.shape)
    T_base_cam = Z[None] @ T_board_cam
    T_bg = T_base_cam @ inv_T(X)[None]
    if np.any(np.asarray(pose_noise_deg) > 0) or pose_noise_m > 0:
        for v in range(views):
            dR = R_from_rotvec(np.radians(rng.normal(scale=pose_noise_deg, size=3)))
            T_bg[v, :3, :3] = T_bg[v, :3, :3] @ dR
            T_bg[v, :3, 3] += rng.normal(scale=pose_noise_m, size=3)
    norm, _ = undistort_points(uv.reshape(-1, 2), Kp, dp)
    return {
        "name": np.array(f"synthetic_board_{seed}"),
        "board_points": pts,
        "square_size": np.float64(square),
        "corners_px": uv,
        "points_norm": norm.reshape(views, -1, 2),
        "valid": np.ones(views, dtype=bool),
        "K": Kp,
        "dist": dp,
        "image_size": np.array(image_size, dtype=np.int64),
        "robot_poses_T_base_gripper": T_bg,
        "pairs": np.array([(v, v + 1) for v in range(views - 1)], dtype=np.int64),
        "X_gt_gripper_cam": X,
        "T_base_board": Z,
        "T_cam_board_true": inv_T(T_board_cam),
    }
