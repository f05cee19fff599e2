"""OpenCV's classical hand-eye methods on board poses from PnP (baselines for ``bbhec compare``).

* :func:`board_poses`: ``cv2.solvePnP`` (``SOLVEPNP_ITERATIVE``: homography start, then
  Levenberg-Marquardt) of ``board_points`` / ``board_uv`` in every view that sees at least 4
  board points, with the problem's K/dist (pixel input) or K = identity and no distortion
  (normalised input).
* :func:`hand_eye`: ``cv2.calibrateHandEye`` (TSAI, PARK, HORAUD, ANDREFF, DANIILIDIS) of the
  robot poses and the PnP poses; gives X only.
* :func:`robot_world_hand_eye`: ``cv2.calibrateRobotWorldHandEye`` (SHAH, LI); gives X and the
  board's pose Z.

Conventions (FORMAT.md): eye-in-hand X = T_gripper_cam and Z = T_base_board (the board is fixed
in the base frame); eye-to-hand X = T_base_cam and Z = T_gripper_board (the board rides on the
gripper).  OpenCV's eye-to-hand recipe (its documentation) passes the inverted robot poses to
``calibrateHandEye``, which then returns T_base_cam; for ``calibrateRobotWorldHandEye`` the roles
of camera and board swap (see :func:`robot_world_hand_eye`).

Needs OpenCV (``pip install ".[vision]"``); :func:`available` says whether it is installed.
Imports nothing from the rest of :mod:`bbhec.baselines`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..geometry import inv_T, make_T, rotation_fault
from ..problem import Problem

__all__ = ["available", "BoardPoses", "board_poses", "hand_eye", "robot_world_hand_eye",
           "HAND_EYE_METHODS", "ROBOT_WORLD_METHODS", "BaselineError"]

#: ``cv2.calibrateHandEye`` methods, in OpenCV's order.
HAND_EYE_METHODS = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")
#: ``cv2.calibrateRobotWorldHandEye`` methods.
ROBOT_WORLD_METHODS = ("SHAH", "LI")


class BaselineError(RuntimeError):
    """A baseline could not give an answer (OpenCV failed or returned no rigid transform)."""


def _cv2():
    try:
        import cv2  # type: ignore[import-not-found]
    except ImportError as exc:
        raise BaselineError(f"OpenCV (cv2) is not installed: pip install \".[vision]\" "
                            f"(opencv-python-headless) [{exc}]") from exc
    return cv2


def available() -> tuple[bool, str]:
    """(OpenCV importable, why not)."""
    try:
        cv2 = _cv2()
    except BaselineError as exc:
        return False, str(exc)
    for name in ("calibrateHandEye", "calibrateRobotWorldHandEye", "solvePnP"):
        if not hasattr(cv2, name):
            return False, f"this OpenCV ({cv2.__version__}) has no cv2.{name}"
    return True, ""


@dataclass
class BoardPoses:
    """The board's pose in each camera, from PnP."""

    #: Indices of the views with a pose (those that see at least 4 board points).
    views: np.ndarray
    #: (len(views), 4, 4) T_cam_board of each such view.
    T_cam_board: np.ndarray
    #: (len(views),) RMS reprojection error of each view's own PnP pose (pixels; normalised units
    #: for normalised input).
    rms: np.ndarray
    #: The intrinsics used (the problem's K, or the identity for normalised input).
    K: np.ndarray
    #: The distortion used (None for none).
    dist: Optional[np.ndarray]
    #: ``"px"`` for pixel input, ``"normalised"`` otherwise.
    units: str
    #: ``[(view, reason)]`` of the views that see the board but got no pose (left out).
    failed: list = field(default_factory=list)


def _as_rotation(R: np.ndarray, what: str) -> np.ndarray:
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    if not np.all(np.isfinite(R)):
        raise BaselineError(f"{what} returned a non-finite rotation")
    U, _, Vt = np.linalg.svd(R)
    Rn = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    if np.abs(Rn - R).max() > 1e-6 or rotation_fault(Rn):
        raise BaselineError(f"{what} returned a matrix that is not a rotation "
                            f"(max deviation {np.abs(Rn - R).max():.3g} from the nearest one)")
    return Rn


def _as_transform(R: np.ndarray, t: np.ndarray, what: str) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(t)):
        raise BaselineError(f"{what} returned a non-finite translation")
    return make_T(_as_rotation(R, what), t)


def _cv_message(exc: Exception) -> str:
    """The reason of a cv2.error, without OpenCV's source location."""
    text = " ".join(str(exc).split())
    if "in function" in text and "> " in text:
        text = text.split("> ", 1)[1].replace(" > ", " ")
    return text.split(" (expected:", 1)[0]


#: PnP needs this many views with a pose (the hand-eye methods need 3 poses, 2 motions).
MIN_POSE_VIEWS = 3


def board_poses(problem: Problem) -> BoardPoses:
    """PnP pose of the board in every view that sees it (``cv2.solvePnP``, iterative).

    A view whose points give no pose (e.g. all on one line) is left out and listed in
    ``failed``; fewer than 3 poses raise :class:`BaselineError`.
    """
    cv2 = _cv2()
    if not problem.has_board:
        raise BaselineError("the input has no board keys (board_points, board_uv)")
    pixels = problem.K is not None
    K = np.asarray(problem.K, dtype=np.float64) if pixels else np.eye(3)
    dist = None
    if pixels and problem.dist is not None:
        dist = np.asarray(problem.dist, dtype=np.float64)
    seen = problem.board_seen
    views = problem.board_views
    obj_all = np.asarray(problem.board_points, dtype=np.float64)
    Ts, rms, used, failed = [], [], [], []
    for v in views:
        m = seen[v]
        obj = np.ascontiguousarray(obj_all[m]).reshape(-1, 1, 3)
        img = np.ascontiguousarray(problem.board_uv[v, m]).reshape(-1, 1, 2)
        try:
            ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
            if not ok:
                raise BaselineError("cv2.solvePnP found no pose")
            R, _ = cv2.Rodrigues(rvec)
            T = _as_transform(R, tvec, "cv2.solvePnP")
        except cv2.error as exc:
            failed.append((int(v), _cv_message(exc)))
            continue
        except BaselineError as exc:
            failed.append((int(v), str(exc)))
            continue
        proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
        d = proj.reshape(-1, 2) - img.reshape(-1, 2)
        Ts.append(T)
        used.append(int(v))
        rms.append(float(np.sqrt(np.mean(np.sum(d * d, axis=1)))))
    if len(used) < MIN_POSE_VIEWS:
        detail = "; ".join(f"view {v}: {why}" for v, why in failed[:3])
        raise BaselineError(f"only {len(used)} view(s) got a board pose from cv2.solvePnP (the "
                            f"hand-eye methods need {MIN_POSE_VIEWS})"
                            + (f"; {detail}" if detail else ""))
    return BoardPoses(views=np.array(used, dtype=np.int64), T_cam_board=np.array(Ts),
                      rms=np.array(rms), K=K, dist=dist, units="px" if pixels else "normalised",
                      failed=failed)


def _robot(problem: Problem, poses: BoardPoses) -> np.ndarray:
    return np.asarray(problem.T_base_gripper, dtype=np.float64)[poses.views]


def hand_eye(problem: Problem, poses: BoardPoses, method: str) -> np.ndarray:
    """X by ``cv2.calibrateHandEye`` with ``method`` (one of :data:`HAND_EYE_METHODS`)."""
    cv2 = _cv2()
    if method not in HAND_EYE_METHODS:
        raise ValueError(f"method must be one of {HAND_EYE_METHODS}, got {method!r}")
    T_bg = _robot(problem, poses)
    # Eye-to-hand (OpenCV's documentation): pass base->gripper, get cam->base = T_base_cam.
    G = inv_T(T_bg) if problem.setup == "eye-to-hand" else T_bg
    C = poses.T_cam_board
    try:
        R, t = cv2.calibrateHandEye([g[:3, :3] for g in G], [g[:3, 3].reshape(3, 1) for g in G],
                                    [c[:3, :3] for c in C], [c[:3, 3].reshape(3, 1) for c in C],
                                    method=getattr(cv2, f"CALIB_HAND_EYE_{method}"))
    except cv2.error as exc:
        raise BaselineError(f"cv2.calibrateHandEye ({method}) failed: "
                            f"{_cv_message(exc)}") from exc
    return _as_transform(R, t, f"cv2.calibrateHandEye ({method})")


def robot_world_hand_eye(problem: Problem, poses: BoardPoses, method: str
                         ) -> tuple[np.ndarray, np.ndarray]:
    """(X, Z) by ``cv2.calibrateRobotWorldHandEye`` with ``method`` (SHAH or LI).

    OpenCV solves ``cTw wTb = cTg gTb`` for wTb and cTg.  Eye-in-hand: its world is the board and
    its camera ours, so ``cTw`` = T_cam_board (PnP), ``gTb`` = inv(T_base_gripper), and
    X = inv(cTg), Z = T_base_board = inv(wTb).  Eye-to-hand: its "camera" is our board (riding on
    the gripper) and its "world" our fixed camera, so ``cTw`` = T_board_cam = inv(PnP) and
    X = T_base_cam = inv(wTb), Z = T_gripper_board = inv(cTg).
    """
    cv2 = _cv2()
    if method not in ROBOT_WORLD_METHODS:
        raise ValueError(f"method must be one of {ROBOT_WORLD_METHODS}, got {method!r}")
    B = inv_T(_robot(problem, poses))  # gTb
    A = poses.T_cam_board if problem.setup == "eye-in-hand" else inv_T(poses.T_cam_board)
    try:
        R_wb, t_wb, R_cg, t_cg = cv2.calibrateRobotWorldHandEye(
            [a[:3, :3] for a in A], [a[:3, 3].reshape(3, 1) for a in A],
            [b[:3, :3] for b in B], [b[:3, 3].reshape(3, 1) for b in B],
            method=getattr(cv2, f"CALIB_ROBOT_WORLD_HAND_EYE_{method}"))
    except cv2.error as exc:
        raise BaselineError(f"cv2.calibrateRobotWorldHandEye ({method}) failed: "
                            f"{_cv_message(exc)}") from exc
    what = f"cv2.calibrateRobotWorldHandEye ({method})"
    wTb = _as_transform(R_wb, t_wb, what)
    cTg = _as_transform(R_cg, t_cg, what)
    if problem.setup == "eye-in-hand":
        return inv_T(cTg), inv_T(wTb)
    return inv_T(wTb), inv_T(cTg)
