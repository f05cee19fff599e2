"""Scoring any hand-eye answer the same way (``bbhec compare``): numpy only, no OpenCV.

* :func:`angular_stats`: the exact angular errors of ALGORITHM.md §2 on the 2D-2D
  correspondences (:func:`bbhec.evaluate`): max (the L∞ error E(X)), median and RMS, degrees.
* :func:`reprojection`: the board points projected through the hand-eye chain into every view
  that sees the board, against ``board_uv``: RMS and max of the per-point distance, pixels (in
  normalised units for normalised input).  Eye-in-hand ``T_cam_board[v] = inv(X) @
  inv(T_base_gripper[v]) @ Z`` with Z = T_base_board; eye-to-hand ``inv(X) @ T_base_gripper[v]
  @ Z`` with X = T_base_cam, Z = T_gripper_board.
* :func:`mean_Z`: the board pose Z for a method that gives only X: every view's PnP pose carried
  into the base frame (eye-in-hand ``T_base_gripper[v] @ X @ T_cam_board[v]``; eye-to-hand
  ``inv(T_base_gripper[v]) @ X @ T_cam_board[v]``), rotations averaged by the chordal L2 mean
  (the sum projected onto SO(3)), translations by the arithmetic mean.
* :func:`truth_errors`: rotation angle (degrees) and translation distance (robot units) to a
  known X (``X_true``).
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from ..camera import normalised_to_pixels
from ..geometry import inv_T, make_T, rotation_angle
from ..problem import Problem

__all__ = ["angular_stats", "reprojection", "mean_Z", "chordal_mean", "truth_errors",
           "camera_board_poses"]


def angular_stats(problem: Problem, X: np.ndarray) -> dict:
    """``{max_deg, median_deg, rms_deg}`` of the exact angular errors at X (bbhec.evaluate)."""
    from ..api import evaluate

    d = evaluate(problem, X).errors_deg
    return {"max_deg": float(d.max()), "median_deg": float(np.median(d)),
            "rms_deg": float(np.sqrt(np.mean(d * d)))}


def chordal_mean(Rs: np.ndarray) -> np.ndarray:
    """The chordal L2 mean of rotations (3, 3) stacked: the sum projected onto SO(3)."""
    U, _, Vt = np.linalg.svd(np.asarray(Rs, dtype=float).sum(axis=0))
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt


def _robot(problem: Problem, views: np.ndarray) -> np.ndarray:
    T = np.asarray(problem.T_base_gripper, dtype=float)[views]
    return T if problem.setup == "eye-in-hand" else inv_T(T)


def mean_Z(problem: Problem, X: np.ndarray, views: np.ndarray, T_cam_board: np.ndarray
           ) -> np.ndarray:
    """Z (T_base_board; T_gripper_board eye-to-hand) from X and the PnP poses of ``views``:
    the chordal mean of the per-view rotations, the mean of the translations."""
    Zs = _robot(problem, views) @ np.asarray(X, dtype=float)[None] @ np.asarray(T_cam_board)
    return make_T(chordal_mean(Zs[:, :3, :3]), Zs[:, :3, 3].mean(axis=0))


def camera_board_poses(problem: Problem, X: np.ndarray, Z: np.ndarray,
                       views: np.ndarray) -> np.ndarray:
    """(len(views), 4, 4) T_cam_board that X and Z predict for ``views``."""
    P = _robot(problem, views)  # solver poses: T_base_gripper, inverted for eye-to-hand
    return inv_T(np.asarray(X, dtype=float))[None] @ inv_T(P) @ np.asarray(Z, dtype=float)[None]


def reprojection(problem: Problem, X: np.ndarray, Z: np.ndarray,
                 views: Optional[np.ndarray] = None) -> dict:
    """Reprojection of the board through X and Z: ``{rms, max, n, behind, units}``.

    Over every board point seen (finite ``board_uv``) in ``views`` (default: the views that see
    the board).  Pixel input is projected through K and dist (OpenCV's model) and compared with
    the detected pixels; normalised input in normalised units.  Points the chain puts behind the
    camera are counted in ``behind`` and left out of rms/max (whose values are then None when no
    point is in front).
    """
    if views is None:
        views = problem.board_views
    views = np.asarray(views, dtype=np.int64)
    T_cb = camera_board_poses(problem, X, Z, views)
    seen = problem.board_seen
    pts = np.asarray(problem.board_points, dtype=float)
    sq = []
    behind = 0
    for k, v in enumerate(views):
        m = seen[v]
        pc = pts[m] @ T_cb[k, :3, :3].T + T_cb[k, :3, 3]
        front = pc[:, 2] > 0
        behind += int(np.count_nonzero(~front))
        xy = pc[front, :2] / pc[front, 2:3]
        if problem.K is not None:
            xy = normalised_to_pixels(xy, problem.K, problem.dist)
        d = xy - problem.board_uv[v, m][front]
        sq.append(np.sum(d * d, axis=1))
    sq = np.concatenate(sq) if sq else np.zeros(0)
    units = "px" if problem.K is not None else "normalised"
    if sq.size == 0:
        return {"rms": None, "max": None, "n": 0, "behind": behind, "units": units}
    return {"rms": float(np.sqrt(sq.mean())), "max": float(np.sqrt(sq.max())), "n": int(sq.size),
            "behind": behind, "units": units}


def truth_errors(X: np.ndarray, X_true: np.ndarray) -> tuple[float, float]:
    """(rotation angle of ``R_trueᵀ R`` in degrees, ``|t - t_true|`` in robot units)."""
    X = np.asarray(X, dtype=float)
    X_true = np.asarray(X_true, dtype=float)
    rot = math.degrees(float(rotation_angle(X_true[:3, :3].T @ X[:3, :3])))
    return rot, float(np.linalg.norm(X[:3, 3] - X_true[:3, 3]))
