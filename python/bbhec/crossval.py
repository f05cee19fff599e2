"""Held-out checks by leave-motions-out cross-validation (``bbhec crossval``).

The motions of a problem are split into K folds.  For each fold, the other motions form the
training problem (:meth:`Problem.select`), which is solved with :func:`bbhec.solve`; every X
is then scored on the fold's held-out motions with :func:`bbhec.evaluate` (the exact errors of
ALGORITHM.md §2).  Each correspondence is held out exactly once, so the held-out errors of all
folds pool into one (N,) vector per method.

Methods scored the same way on the same held-out motions:

* ``bbhec``: the X a solve reports (``Solution.X``): with board keys the target-based answer
  (``Solution.board``: PnP, convex relaxation, bundle adjustment), else the 2D-2D refined one.
  The target-based solve fits one board pose Z to every view it sees, so the relative pose of
  any two of those views enters it, a held-out motion's included whenever its two views also
  belong to training pairs (under the interleaved rule, nearly always).  The fold's training
  problem therefore has the board observations blanked in **every view that a held-out motion
  touches** (and in views no training pair uses): the target-based X never sees either view of
  a held-out motion.  With 5 interleaved folds of consecutive pairs that leaves it 3 of every 5
  views, a cost the held-out split puts on it; where fewer than 3 views with a board pose
  remain, the solve reports its 2D-2D answer (a warning in the fold's solution),
* ``bbhec_2d2d`` (board input only): the 2D-2D refined X of the same solve
  (``Solution.refinement.X``), which the target-based X replaced,
* ``linf``: the certified L∞ optimum of the training set (``Solution.linf.X`` where the solve
  reports it, else the same X as ``bbhec``: ``same_as_bbhec`` says which),
* ``opencv:tsai (fold-fitted)``, ``opencv:park (fold-fitted)``, ... (the five
  ``cv2.calibrateHandEye`` methods and the two ``cv2.calibrateRobotWorldHandEye`` ones of
  :mod:`bbhec.baselines.opencv`) when the problem has board keys (``Problem.has_board``, e.g. a
  ``bbhec board-import`` of a per-view file) and OpenCV is installed: fitted in every fold on the
  PnP board poses of the training pairs' views only, passed as the training pairs' motions
  (below), and scored on the held-out motions exactly like ``bbhec``.  ``baselines=False``
  (``--no-baselines``) leaves them out; without board keys or OpenCV a note says why.
* ``furrer_ransac (fold-fitted)``, ``hua_sdp (fold-fitted)``, ``heller_linf_t (fold-fitted)``
  (:mod:`bbhec.baselines`; the same conditions, and clarabel for the last two): refitted in
  every fold.  ``furrer_ransac`` forms motions from a reference view to every other view, so it
  gets the training poses the OpenCV methods get (``opencv_poses``); ``hua_sdp`` uses the motions
  of the pairs it is given, so it gets the training pairs and the PnP poses of their views;
  ``heller_linf_t`` is the L∞-optimal translation on the training correspondences at that
  fold's ``hua_sdp`` rotation.  A baseline that gives no X in some fold is left out (a note
  says where and why).
* ``X_true`` (ground truth) and ``X_reference`` (``extras['X_reference']``) when the file
  carries them.  These are fixed: they are **not** fitted on the training motions (the
  reference was typically fitted on all motions, held-out ones included), so their held-out
  error is a yardstick, not a held-out check of their own; the fold-fitted OpenCV rows are the
  fair comparison.

How a fold's training data reach OpenCV (``opencv_poses="motions"``, the default).  OpenCV's
hand-eye functions take one absolute pose per view (robot pose, PnP board pose) and form a motion
from **every** pair of the views given (``i < j``, all of them, not only consecutive ones; the
robot-world methods use the absolute poses directly).  Giving them the views of the training
pairs would therefore also give them every held-out motion whose two views both belong to
training pairs, which under the interleaved rule is nearly every held-out motion (motion
``(k, k+1)`` held out, ``(k-1, k)`` and ``(k+1, k+2)`` in training).  Instead the poses passed
carry only the training pairs' motions: the training pairs join their views into connected
components (runs of consecutive views); within a component the views keep their real poses, so
every relative pose OpenCV forms there is a composition of training motions.  Each further
component is re-anchored (robot side ``H -> D H``, board side ``C -> C E``, with ``H`` the pose
for which ``H X C`` is the fixed board pose: ``T_base_gripper`` eye-in-hand, its inverse
eye-to-hand) so that its first view coincides with the first view of the largest component, which
is exact without noise (``D Z E = Z``) and uses no held-out data; the coinciding view is passed
once.  Relative poses across components are then products of training motions and that
identification, never a held-out pair's relative pose; their noise is that of the two identified
views, a cost the held-out split imposes on pose-based methods.  Only views with a PnP pose and
only training pairs whose two views have one are used (listed per fold).
``opencv_poses="views"`` passes the real poses of the training pairs' views instead (the union of
their views: held-out motions leak as above), for comparison.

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
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Callable, Mapping, Optional, Sequence, Union

import numpy as np

from .errors import InputError
from .geometry import rotation_angle, rotvec_from_R
from .problem import Problem
from .solution import InputInfo, Solution, jsonable

__all__ = ["crossval", "CrossvalResult", "FoldResult", "MethodScore", "fold_assignment",
           "training_poses", "opencv_method_name", "baseline_method_name", "POSE_BASELINES",
           "truth_errors_of", "DEFAULT_FOLDS", "DEFAULT_FOLD_TIME_LIMIT_S",
           "FOLD_RULES", "OPENCV_POSES"]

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

#: How a fold's training data are passed to OpenCV (module docstring): ``motions`` (default:
#: only the training pairs' relative poses) or ``views`` (the real poses of the training pairs'
#: views; OpenCV then also forms held-out motions from them).
OPENCV_POSES = ("motions", "views")

#: bbhec's methods whose X is fitted on each fold's training motions (the OpenCV ones are too:
#: :attr:`MethodScore.fold_fitted`).
FITTED = ("bbhec", "bbhec_2d2d", "linf")

#: The non-OpenCV baselines fitted per fold on board input (:mod:`bbhec.baselines`), in order.
POSE_BASELINES = ("furrer_ransac", "hua_sdp", "heller_linf_t")

#: Label of the file's X_reference in the summary table.
X_REFERENCE_LABEL = "X_reference (fitted on all motions)*"

_FITTED_ON = {
    "bbhec": "the training motions of each fold (the X bbhec reports)",
    "linf": "the training motions of each fold (the certified L-infinity optimum)",
    "bbhec_2d2d": "the training motions of each fold (the 2D-2D refined X of the solve, which "
                  "the target-based X replaced)",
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


def truth_errors_of(Xs: Sequence[np.ndarray], X_true: np.ndarray) -> dict[str, Any]:
    """Each fold's X against the ground truth: ``{rotation_deg, translation}`` (lists, one per
    fold; degrees and robot units) with their ``median_*`` and ``max_*``."""
    from .baselines.scoring import truth_errors

    errs = np.array([truth_errors(np.asarray(X, dtype=float), X_true) for X in Xs], dtype=float)
    return {"rotation_deg": errs[:, 0].tolist(), "translation": errs[:, 1].tolist(),
            "median_rotation_deg": float(np.median(errs[:, 0])),
            "median_translation": float(np.median(errs[:, 1])),
            "max_rotation_deg": float(errs[:, 0].max()), "max_translation": float(errs[:, 1].max())}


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
def opencv_method_name(method: str) -> str:
    """The crossval name of an OpenCV method fitted per fold: ``opencv:park (fold-fitted)``."""
    return f"opencv:{method.lower()} (fold-fitted)"


def baseline_method_name(method: str) -> str:
    """The crossval name of any baseline fitted per fold: ``opencv:park (fold-fitted)``,
    ``furrer_ransac (fold-fitted)``, ..."""
    if method in POSE_BASELINES:
        return f"{method} (fold-fitted)"
    return opencv_method_name(method)


def _baseline_fitted_on(method: str, mode: str) -> str:
    how = ("passed as the training pairs' motions" if mode == "motions"
           else "the real poses of those views (held-out motions between them leak)")
    if method == "furrer_ransac":
        return (f"the training motions of each fold (Furrer et al.'s RANSAC dual quaternions on "
                f"the PnP board poses of the training pairs' views, {how})")
    if method == "hua_sdp":
        return ("the training motions of each fold (Hua et al.'s dual-quaternion SDP on the "
                "training pairs' motions from their PnP board poses)")
    if method == "heller_linf_t":
        return ("the training motions of each fold (Heller et al.'s L-infinity translation on "
                "the training correspondences, at the fold's hua_sdp rotation)")
    return _opencv_fitted_on(method, mode)


def _opencv_fitted_on(method: str, mode: str) -> str:
    from .baselines.opencv import HAND_EYE_METHODS

    fn = ("cv2.calibrateHandEye" if method.upper() in HAND_EYE_METHODS
          else "cv2.calibrateRobotWorldHandEye")
    how = ("passed as the training pairs' motions" if mode == "motions"
           else "the real poses of those views (held-out motions between them leak)")
    return (f"the training motions of each fold ({fn} {method.upper()} on the PnP board poses of "
            f"the training pairs' views, {how})")


def _solver_pose(problem_setup: str, T: np.ndarray) -> np.ndarray:
    """H with ``H X C`` the fixed board pose: T_base_gripper eye-in-hand, its inverse eye-to-hand
    (its own inverse, so it also maps back)."""
    from .geometry import inv_T

    return T if problem_setup == "eye-in-hand" else inv_T(T)


def training_poses(problem: Problem, poses: Any, train_pairs: np.ndarray,
                   mode: str = "motions") -> dict[str, Any]:
    """The absolute poses one fold passes to OpenCV (module docstring): only the views of
    ``train_pairs`` (an (M_train, 2) array of view indices) that have a PnP pose in ``poses``
    (:class:`bbhec.baselines.opencv.BoardPoses`).

    ``mode="motions"``: the training pairs' connected components, each re-anchored so that its
    first view coincides with the first view of the largest component (passed once), so that
    every relative pose OpenCV forms is a product of training motions.  ``mode="views"``: the
    real poses of those views.

    Returns ``{T_base_gripper (n, 4, 4), T_cam_board (n, 4, 4), views (the real views used, in
    the order passed; anchors that coincide with the root left out), train_views (every view of
    a usable training pair), components (lists of views), pairs_used, pairs_without_pose}``.
    """
    from .geometry import inv_T

    if mode not in OPENCV_POSES:
        raise InputError(f"opencv_poses must be one of {', '.join(OPENCV_POSES)}, got {mode!r}",
                         key="opencv_poses")
    row = {int(v): k for k, v in enumerate(np.asarray(poses.views).tolist())}
    G = np.asarray(problem.T_base_gripper, dtype=float)
    C_all = np.asarray(poses.T_cam_board, dtype=float)
    pairs = [(int(a), int(b)) for a, b in np.asarray(train_pairs, dtype=np.int64).reshape(-1, 2)]
    usable = [(a, b) for a, b in pairs if a in row and b in row]
    without = [[a, b] for a, b in pairs if a not in row or b not in row]

    parent: dict[int, int] = {}

    def find(x: int) -> int:
        parent.setdefault(x, x)
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in usable:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    groups: dict[int, list] = {}
    for v in sorted({v for e in usable for v in e}):
        groups.setdefault(find(v), []).append(v)
    comps = sorted(groups.values(), key=lambda c: (-len(c), c[0]))
    train_views = sorted(v for c in comps for v in c)
    out = {"train_views": train_views, "components": comps, "pairs_used": len(usable),
           "pairs_without_pose": without}
    if mode == "views" or not comps:
        rows = [row[v] for v in train_views]
        out.update(T_base_gripper=G[train_views].reshape(-1, 4, 4),
                   T_cam_board=C_all[rows].reshape(-1, 4, 4), views=list(train_views))
        return out
    H = _solver_pose(problem.setup, G)
    root = comps[0][0]
    Hs = [H[v] for v in comps[0]]
    Cs = [C_all[row[v]] for v in comps[0]]
    used = list(comps[0])
    for comp in comps[1:]:
        a = comp[0]
        D = H[root] @ inv_T(H[a])                    # D H_a = H_root
        E = inv_T(C_all[row[a]]) @ C_all[row[root]]  # C_a E = C_root
        for v in comp[1:]:
            Hs.append(D @ H[v])
            Cs.append(C_all[row[v]] @ E)
            used.append(v)
    out.update(T_base_gripper=_solver_pose(problem.setup, np.array(Hs)), T_cam_board=np.array(Cs),
               views=used)
    return out


@dataclass
class _PoseInput:
    """What :func:`bbhec.baselines.opencv.hand_eye` reads from a problem: the robot poses (here
    one per pose passed) and the setup."""

    T_base_gripper: np.ndarray
    setup: str


def _fit_opencv(problem: Problem, poses: Any, train_pairs: np.ndarray, mode: str,
                methods: Sequence[str]) -> tuple[dict, dict, dict]:
    """Every OpenCV method on one fold's training poses: ({method: X}, {method: why it failed},
    info about the poses passed)."""
    from .baselines import opencv

    tp = training_poses(problem, poses, train_pairs, mode)
    n = len(tp["views"])
    info = {"views": tp["views"], "train_views": tp["train_views"],
            "components": len(tp["components"]), "poses_passed": n,
            "pairs_used": tp["pairs_used"], "pairs_without_pose": tp["pairs_without_pose"]}
    Xs: dict[str, np.ndarray] = {}
    failed: dict[str, str] = {}
    if n < opencv.MIN_POSE_VIEWS:
        why = (f"only {n} pose(s) to pass (the hand-eye methods need {opencv.MIN_POSE_VIEWS})")
        return {}, {m: why for m in methods}, info
    fake = _PoseInput(T_base_gripper=tp["T_base_gripper"], setup=problem.setup)
    bp = opencv.BoardPoses(views=np.arange(n, dtype=np.int64), T_cam_board=tp["T_cam_board"],
                           rms=np.zeros(n), K=poses.K, dist=poses.dist, units=poses.units)
    for m in methods:
        try:
            if m in opencv.HAND_EYE_METHODS:
                Xs[m] = opencv.hand_eye(fake, bp, m)  # type: ignore[arg-type]
            else:
                Xs[m] = opencv.robot_world_hand_eye(fake, bp, m)[0]  # type: ignore[arg-type]
        except opencv.BaselineError as exc:
            failed[m] = str(exc)
    return Xs, failed, info


def _fit_pose_baselines(problem: Problem, train: Problem, poses: Any, train_pairs: np.ndarray,
                        mode: str, methods: Sequence[str]) -> tuple[dict, dict]:
    """:data:`POSE_BASELINES` (those in ``methods``) on one fold's training data (module
    docstring): ({method: X}, {method: why it gave none})."""
    from .baselines import furrer, heller, hua

    Xs: dict[str, np.ndarray] = {}
    failed: dict[str, str] = {}
    if "furrer_ransac" in methods:
        tp = training_poses(problem, poses, train_pairs, mode)
        n = len(tp["views"])
        fake = _PoseInput(T_base_gripper=tp["T_base_gripper"], setup=problem.setup)
        try:
            Xs["furrer_ransac"] = furrer.furrer(fake, np.arange(n, dtype=np.int64),  # type: ignore[arg-type]
                                                tp["T_cam_board"]).X
        except (furrer.FurrerError, ValueError, np.linalg.LinAlgError) as exc:
            failed["furrer_ransac"] = str(exc)
    R_hua = None
    if "hua_sdp" in methods or "heller_linf_t" in methods:
        train_views = set(np.asarray(train_pairs, dtype=np.int64).ravel().tolist())
        keep = np.array([int(v) in train_views for v in poses.views], dtype=bool)
        try:
            r = hua.hua(train, np.asarray(poses.views)[keep], np.asarray(poses.T_cam_board)[keep])
        except (hua.HuaError, ValueError, np.linalg.LinAlgError) as exc:
            if "hua_sdp" in methods:
                failed["hua_sdp"] = str(exc)
            if "heller_linf_t" in methods:
                failed["heller_linf_t"] = f"no hua_sdp rotation: {exc}"
        else:
            R_hua = r.X[:3, :3]
            if "hua_sdp" in methods:
                Xs["hua_sdp"] = r.X
    if "heller_linf_t" in methods and R_hua is not None:
        try:
            Xs["heller_linf_t"] = heller.linf_translation(train, np.asarray(R_hua, dtype=float)).X
        except (ValueError, RuntimeError, np.linalg.LinAlgError) as exc:
            failed["heller_linf_t"] = str(exc)
    return Xs, failed


def _pose_baselines_available(poses: Any) -> tuple[list, list]:
    """(the :data:`POSE_BASELINES` that can run, [{name, reason}] of those that cannot)."""
    from .baselines import heller

    if poses is None:
        return [], []
    ok, why = heller.available()
    if ok:
        return list(POSE_BASELINES), []
    return ["furrer_ransac"], [{"name": baseline_method_name(m), "reason": why}
                               for m in ("hua_sdp", "heller_linf_t")]


def _board_of_training(problem: Problem, train: Problem, held_pairs: np.ndarray) -> Problem:
    """``train`` with the board observations blanked (NaN) in every view that a held-out motion
    touches (and every view no training pair uses), so that the fold's target-based solve never
    sees either view of a held-out motion (module docstring)."""
    if not problem.has_board:
        return train
    from dataclasses import replace

    keep = np.zeros(problem.board_uv.shape[0], dtype=bool)
    keep[np.asarray(train.pairs, dtype=np.int64).ravel()] = True
    keep[np.asarray(held_pairs, dtype=np.int64).ravel()] = False
    if keep.all():
        return train
    uv = np.array(problem.board_uv, dtype=float, copy=True)
    uv[~keep] = np.nan
    return replace(train, board_uv=uv)


def _prepare_opencv(problem: Problem, baselines: bool, notes: list) -> tuple[Any, dict]:
    """PnP board poses for the fold-fitted OpenCV methods, or None with the reason (a note)."""
    from .baselines import opencv

    all_methods = list(opencv.HAND_EYE_METHODS + opencv.ROBOT_WORLD_METHODS)
    state: dict[str, Any] = {"run": False, "reason": None, "methods": all_methods}
    if not baselines:
        state["reason"] = "not run (baselines=False / --no-baselines)"
        if problem.has_board:
            notes.append("OpenCV's methods were not fitted per fold (--no-baselines)")
        return None, state
    if not problem.has_board:
        state["reason"] = ("the input has no board keys (board_points, board_uv): OpenCV's "
                           "methods need PnP board poses")
        notes.append("no fold-fitted OpenCV rows: " + state["reason"] + "; convert a per-view "
                     "board file with bbhec board-import to get them")
        return None, state
    ok, why = opencv.available()
    if not ok:
        state["reason"] = why
        notes.append(f"no fold-fitted OpenCV rows: {why}")
        return None, state
    try:
        poses = opencv.board_poses(problem)
    except opencv.BaselineError as exc:
        state["reason"] = str(exc)
        notes.append(f"no fold-fitted OpenCV rows: {exc}")
        return None, state
    if poses.failed:
        shown = "; ".join(f"view {v}: {w}" for v, w in poses.failed[:5])
        notes.append(f"{len(poses.failed)} view(s) got no PnP pose; their pairs are left out of "
                     f"the OpenCV fits ({shown}{' ...' if len(poses.failed) > 5 else ''})")
    state.update(run=True, pnp_views=int(poses.views.size),
                 pnp_rms_median=float(np.median(poses.rms)), pnp_units=poses.units)
    return poses, state


# ---------------------------------------------------------------------------------------
@dataclass
class MethodScore:
    """One method's held-out errors, pooled over every fold's held-out correspondences."""

    #: Method name: ``bbhec``, ``linf``, ``opencv:<method> (fold-fitted)``, ``X_true`` or
    #: ``X_reference``.
    name: str
    #: What the X was fitted on (the reference: all motions; ground truth: nothing).
    fitted_on: str
    #: (N,) held-out error of every correspondence of the input (each held out once), radians.
    errors_rad: np.ndarray
    #: The X of each fold (K, 4, 4) (the same X in every fold for a fixed method).
    Xs: np.ndarray
    #: For ``linf``: True when its X equals ``bbhec``'s in every fold (no refinement).
    same_as_bbhec: Optional[bool] = None
    #: True for a baseline fitted on each fold's training data (the OpenCV methods).
    fold_fitted: bool = False
    #: With ground truth, for a fitted method: each fold's X against X_true
    #: (:func:`truth_errors_of`), else None.
    truth: Optional[dict] = None

    @property
    def fitted(self) -> bool:
        """Fitted on each fold's training motions (bbhec, linf, the OpenCV methods)."""
        return self.fold_fitted or self.name in FITTED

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
    #: The OpenCV fits of the fold (None when they did not run): the views whose poses were
    #: passed (``views``, in order; ``train_views``: every view of a usable training pair),
    #: ``components``, ``poses_passed``, ``pairs_used``, ``pairs_without_pose`` and ``failed``
    #: (method -> why OpenCV gave no X in this fold).
    opencv: Optional[dict] = None
    #: Method name -> the X a fold-fitted baseline (an OpenCV method) gave in this fold.
    baseline_X: dict = field(default_factory=dict)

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
            "opencv": None if self.opencv is None else {**self.opencv, "X": self.baseline_X},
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
    #: Method name -> :class:`MethodScore`, in report order (bbhec, linf, the fold-fitted
    #: OpenCV methods, X_true, X_reference).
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
    #: The fold-fitted baselines: ``{"opencv": {run, reason, methods, poses (how the training
    #: data were passed), skipped: [{name, reason}], pnp_views, pnp_rms_median, pnp_units}}``.
    baselines: dict = field(default_factory=dict)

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
                "fitted_on": m.fitted_on,
                "fitted": m.fitted,
                "fold_fitted_baseline": m.fold_fitted,
                "held_out": m.pooled,
                "per_fold": [_stats(f.held_out_errors[name]) for f in self.fold_results],
                "spread": m.spread,
            }
            if m.truth is not None:
                methods[name]["truth_errors"] = m.truth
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
            "baselines": self.baselines,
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
        def label_of(name: str) -> str:
            return X_REFERENCE_LABEL if name == "X_reference" else name

        w = max(13, *(len(label_of(n)) for n in self.methods))
        lines.append(f"  {'method':{w}s}  {'max [deg]':>10s}  {'median [deg]':>12s}  "
                     f"{'RMS [deg]':>10s}   spread of X across folds")
        linf = self.methods.get("linf")
        for name, m in self.methods.items():
            if name == "linf" and m.same_as_bbhec:
                continue
            p = m.pooled
            label = label_of(name)
            if m.fitted:
                sp = m.spread
                spread = (f"rotation {sp['rotation_max_deg']:.4g} deg, translation "
                          f"{sp['translation_max']:.4g} {unit} (largest pairwise)")
            else:
                spread = "(fixed X)"
            lines.append(f"  {label:{w}s}  {p['max_deg']:10.6g}  {p['median_deg']:12.6g}  "
                         f"{p['rms_deg']:10.6g}   {spread}")
        if linf is not None and linf.same_as_bbhec:
            lines.append("  (the certified L-infinity X is bbhec's X here: the solves report no "
                         "separate refined answer)")
        with_truth = [(n, m) for n, m in self.methods.items() if m.truth is not None
                      and not (n == "linf" and m.same_as_bbhec)]
        if with_truth:
            lines.append("each fold's X against X_true (median over folds / largest):")
            for name, m in with_truth:
                t = m.truth
                lines.append(f"  {label_of(name):{w}s}  rotation {t['median_rotation_deg']:.4g} / "
                             f"{t['max_rotation_deg']:.4g} deg, translation "
                             f"{t['median_translation']:.4g} / {t['max_translation']:.4g} {unit}")
        for name in FITTED:
            m = self.methods.get(name)
            if m is None or (name == "linf" and m.same_as_bbhec):
                continue
            sp = m.spread
            lines.append(f"  {name} X per-axis std across folds: rotation ("
                         + ", ".join(f"{v:.3g}" for v in sp["rotation_std_deg"])
                         + ") deg about the camera axes, translation ("
                         + ", ".join(f"{v:.3g}" for v in sp["translation_std"]) + f") {unit}")
        cv = self.baselines.get("opencv", {})
        if any(m.fold_fitted for m in self.methods.values()):
            how = ("passed as the training pairs' motions only" if cv.get("poses") == "motions"
                   else "the real poses of those views, so held-out motions between them leak")
            lines.append("  opencv:* (fold-fitted): OpenCV's method refitted in every fold on the "
                         f"PnP board poses of the training pairs' views ({how}), scored like "
                         "bbhec")
        if any(m.fold_fitted and not n.startswith("opencv:") for n, m in self.methods.items()):
            lines.append("  furrer_ransac / hua_sdp / heller_linf_t (fold-fitted): refitted in every "
                         "fold on the same training poses (hua_sdp: the training pairs' motions; "
                         "heller_linf_t: the L-inf translation on the training correspondences at "
                         "the fold's hua_sdp rotation)")
        if "bbhec_2d2d" in self.methods:
            lines.append("  bbhec is the target-based X (board; each fold's solve sees the board "
                         "only in views no held-out motion touches), bbhec_2d2d the 2D-2D refined "
                         "X of the same solve")
        if "X_reference" in self.methods:
            lines.append("  * X_reference is the file's, fitted on all motions including the "
                         "held-out ones: a yardstick, not a held-out fit"
                         + ("; compare the fold-fitted rows" if cv.get("run") else ""))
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
    baselines: bool = True,
    opencv_poses: str = "motions",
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
    ``baselines``: also fit OpenCV's methods in every fold when the problem has board keys and
    OpenCV is installed (else a note says why); ``opencv_poses``: how their training data are
    passed, ``"motions"`` (default) or ``"views"`` (module docstring).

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
    # A fold's solve is scored by its X alone: the jackknifes that size a stated 1-sigma would
    # only cost the fold its time (6 more bundle adjustments or tracks refits each).
    opts = replace(opts, board_jackknife_blocks=0, refine_jackknife_blocks=0)
    if opencv_poses not in OPENCV_POSES:
        raise InputError(f"opencv_poses must be one of {', '.join(OPENCV_POSES)}, got "
                         f"{opencv_poses!r}", key="opencv_poses")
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
        train = _board_of_training(problem, train, problem.pairs[held])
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

    poses, cv_state = _prepare_opencv(problem, baselines, notes)
    cv_state["poses"] = opencv_poses
    cv_methods = list(cv_state["methods"]) if poses is not None else []
    pose_methods, pose_skipped = _pose_baselines_available(poses)
    pose_state = {"run": bool(pose_methods), "methods": pose_methods,
                  "reason": cv_state["reason"] if poses is None else None,
                  "skipped": list(pose_skipped)}
    for sk in pose_skipped:
        notes.append(f"{sk['name']} not fitted: {sk['reason']}")
    cv_names = {m: baseline_method_name(m) for m in cv_methods + pose_methods}
    cv_failed: dict[str, str] = {}  # method -> first fold's failure
    fitted_X: dict[str, list] = {"bbhec": [], "bbhec_2d2d": [], "linf": []}
    any_board = False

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
        Xs = {"bbhec": sol.X, "linf": linf["X"] if linf is not None else sol.X}
        ref = getattr(sol, "refinement", None)
        X_2d2d = ref.X if getattr(sol, "board", None) is not None and ref is not None else sol.X
        any_board = any_board or getattr(sol, "board", None) is not None
        if problem.has_board and getattr(sol, "board", None) is None:
            why = next((w for w in sol.warnings if "target-based" in w), "it did not run")
            notes.append(f"fold {f + 1}: no target-based X ({why}; the board is blanked in "
                         f"every view a held-out motion touches, "
                         f"{len(train.board_views)} view(s) left): bbhec is the 2D-2D X")
        for name, X in (("bbhec", sol.X), ("bbhec_2d2d", X_2d2d), ("linf", Xs["linf"])):
            fitted_X[name].append(np.asarray(X, dtype=float))
        Xs["bbhec_2d2d"] = X_2d2d
        cv_info = None
        if poses is not None:
            cv_X, why, cv_info = _fit_opencv(problem, poses, problem.pairs[train_m],
                                             opencv_poses, cv_methods)
            cv_info["failed"] = {cv_names[m]: w for m, w in why.items()}
            for m, w in why.items():
                cv_failed.setdefault(m, f"fold {f + 1}: {w}")
            Xs.update({cv_names[m]: X for m, X in cv_X.items()})
            if pose_methods:
                pb_X, pb_why = _fit_pose_baselines(problem, train, poses, problem.pairs[train_m],
                                                   opencv_poses, pose_methods)
                cv_info["failed"].update({cv_names[m]: w for m, w in pb_why.items()})
                for m, w in pb_why.items():
                    cv_failed.setdefault(m, f"fold {f + 1}: {w}")
                Xs.update({cv_names[m]: X for m, X in pb_X.items()})
        Xs.update(fixed)
        held_errors = {name: evaluate(held, X).errors_rad for name, X in Xs.items()}
        linf_deg = linf["error_deg"] if linf is not None and linf["error_deg"] is not None \
            else sol.error_deg
        others = [n for n in Xs if n not in FITTED]
        train_deg = {"bbhec": sol.error_deg, "linf": linf_deg,
                     "bbhec_2d2d": evaluate(train, X_2d2d).max_deg,
                     **{name: evaluate(train, Xs[name]).max_deg for name in others}}
        fr_X = {n: Xs[n] for n in others if n not in fixed}
        below = sorted((n for n in others if train_deg[n] < linf_deg - 1e-9),
                       key=lambda n: train_deg[n])
        if below:
            who = f"{below[0]}'s {train_deg[below[0]]:.4g} deg" + (
                f" (the lowest of {len(below)} such X)" if len(below) > 1 else "")
            notes.append(
                f"fold {f + 1}: the solve's L-infinity error on its training motions, "
                f"{linf_deg:.4g} deg, is above {who} on the same motions: the search stopped "
                f"({sol.status}) before reaching the optimum (a longer time limit may help)")
        fr = FoldResult(
            index=f, train_motions=train_m, held_out_motions=held_m, n_train=train.n_corr,
            n_held_out=held.n_corr, solution=sol, linf=linf,
            train_corr_index=train.selected_indices()[0],
            held_out_corr_index=held.selected_indices()[0], held_out_pairs=held.pairs,
            held_out_pair_index=held.pair_index, held_out_errors=held_errors,
            train_max_deg=train_deg, wall_time_s=time.monotonic() - tf, opencv=cv_info,
            baseline_X=fr_X)
        fold_results.append(fr)
        if progress is not None:
            progress({**base, "event": "fold_done", "status": sol.status,
                      "error_deg": sol.error_deg, "linf_error_deg": linf_deg,
                      "lower_bound_deg": sol.lower_bound_deg,
                      "held_out_rms_deg": _stats(held_errors["bbhec"])["rms_deg"],
                      "wall_time_s": fr.wall_time_s})

    methods: dict[str, MethodScore] = {}
    skipped = []
    for m, why in cv_failed.items():
        skipped.append({"name": cv_names[m], "reason": why})
        who = "OpenCV" if m not in POSE_BASELINES else m
        notes.append(f"{cv_names[m]} left out: {who} gave no X in {why}")
        for fr in fold_results:
            fr.held_out_errors.pop(cv_names[m], None)
            fr.train_max_deg.pop(cv_names[m], None)
            fr.baseline_X.pop(cv_names[m], None)
    if not any_board:  # no target-based X in any fold: bbhec_2d2d is bbhec
        for fr in fold_results:
            fr.held_out_errors.pop("bbhec_2d2d", None)
            fr.train_max_deg.pop("bbhec_2d2d", None)
    cv_scored = [cv_names[m] for m in cv_methods + pose_methods if m not in cv_failed]
    cv_state["skipped"] = [s_ for s_ in skipped if s_["name"] not in
                           {cv_names[m] for m in pose_methods}]
    pose_state["skipped"] += [s_ for s_ in skipped if s_["name"] in
                              {cv_names[m] for m in pose_methods}]
    order = ("bbhec", *(("bbhec_2d2d",) if any_board else ()), "linf", *cv_scored, *fixed)
    for name in order:
        pooled = np.full(N, np.nan)
        for fr in fold_results:
            pooled[fr.held_out_corr_index] = fr.held_out_errors[name]
        assert not np.isnan(pooled).any(), "every correspondence is held out exactly once"
        if name in FITTED:
            Xs_f = np.array(fitted_X[name])
        elif name in fixed:
            Xs_f = np.repeat(fixed[name][None], K, axis=0)
        else:
            Xs_f = np.array([fr.baseline_X[name] for fr in fold_results])
        method = next((m for m, n in cv_names.items() if n == name), None)
        fitted_on = (_FITTED_ON[name] if method is None
                     else _baseline_fitted_on(method, opencv_poses))
        methods[name] = MethodScore(name=name, fitted_on=fitted_on, errors_rad=pooled,
                                    Xs=Xs_f, fold_fitted=method is not None)
        if "X_true" in fixed and methods[name].fitted:
            methods[name].truth = truth_errors_of(Xs_f, fixed["X_true"])
    methods["linf"].same_as_bbhec = bool(np.array_equal(methods["linf"].Xs, methods["bbhec"].Xs))

    return CrossvalResult(
        folds=K, rule=rule, fold_results=fold_results, methods=methods,
        options=jsonable(asdict(opts)),
        input=InputInfo(path=problem.path, sha256=problem.sha256, N=N, M=problem.n_motions),
        setup=problem.setup, units=problem.units, wall_time_s=time.monotonic() - t0,
        notes=notes, bbhec_version=_version(),
        baselines={"opencv": cv_state, "pose_baselines": pose_state})
