"""``bbhec compare``: bbhec and the classical hand-eye methods on the same data, scored the same way.

Methods (each gives X; some also the board pose Z):

* ``opencv_tsai``, ``opencv_park``, ``opencv_horaud``, ``opencv_andreff``, ``opencv_daniilidis``:
  ``cv2.calibrateHandEye`` on the robot poses and the board poses from PnP
  (:mod:`bbhec.baselines.opencv`); X only.
* ``opencv_shah``, ``opencv_li``: ``cv2.calibrateRobotWorldHandEye``; X and Z.
* ``furrer_ransac``: the Furrer et al. (FSR 2017) pipeline on the PnP poses: screw-axis
  pre-filter, RANSAC by scalar-part equality, Daniilidis' dual quaternions
  (:mod:`bbhec.baselines.furrer`); X only.
* ``hua_sdp``: the dual-quaternion SDP relaxation after Hua et al. (Sensors 2024) on the PnP
  poses, its certificate in ``certificate`` (duality gap, eigenvalue ratio, relaxation gap;
  :mod:`bbhec.baselines.hua`); X only.
* ``heller_linf_t``: Heller et al.'s (CVPR 2011) L∞-optimal translation for a fixed rotation
  (:mod:`bbhec.baselines.heller`), at the rotation of ``hua_sdp`` where it ran, else the core's
  classical rotation-only estimate from the correspondences (``rotation_from``); from the 2D-2D
  correspondences, so it runs without a board.  ``translation_lower_bound_deg``: certified over
  t at that rotation only (``lower_bound_deg`` is bbhec's bound over every X).
* ``bbhec``: the X :func:`bbhec.solve` reports: with board keys the target-based answer
  (``Solution.board``: PnP, convex relaxation, bundle adjustment with robot-pose errors; its own
  Z), else the 2D-2D refined X; ``bbhec_2d2d``: the 2D-2D refined X (``Solution.refinement.X``)
  where the target-based X replaced it; ``bbhec_linf``: the certified L∞ optimum of the 2D-2D
  correspondences (``Solution.linf.X``); ``bbhec_relaxation``: the target solve's
  convex-relaxation start (its own Z) with its certificate (:func:`bbhec_answers`).  One solve
  gives them all (``time_s`` on ``bbhec``).
* ``X_reference``, ``X_true``: the file's, where present.

Scores (:mod:`bbhec.baselines.scoring`): the exact max / median / RMS angular error on the 2D-2D
correspondences; with a board, the reprojection RMS / max of the board points through the robot
poses, X and Z (pixels; normalised units for normalised input), where Z is the method's own
(``Z_source`` "method") or, for methods that give only X, the mean of the per-view PnP poses
carried into the base frame by X ("mean of PnP poses", :func:`scoring.mean_Z`); with ``X_true``,
the rotation (degrees) and translation (robot units) error to it.

Methods that need a board (the OpenCV ones, ``furrer_ransac``, ``hua_sdp``: all use the PnP
poses) are skipped without board keys or without OpenCV, and the conic-solver ones
(``hua_sdp``, ``heller_linf_t``) without clarabel; :attr:`CompareResult.skipped` says why.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from ..problem import Problem
from ..solution import jsonable
from . import furrer, heller, hua, opencv, scoring

__all__ = ["compare", "CompareResult", "MethodResult", "Z_FROM_METHOD", "Z_FROM_MEAN",
           "BASELINES", "bbhec_answers"]

#: The methods of :mod:`.furrer`, :mod:`.hua` and :mod:`.heller`, in the report's order.
BASELINES = ("furrer_ransac", "hua_sdp", "heller_linf_t")

#: ``Z_source`` of a method that estimates the board pose itself.
Z_FROM_METHOD = "method"
#: ``Z_source`` of a method that gives X only: Z averaged from X and the PnP poses.
Z_FROM_MEAN = "mean of PnP poses"


@dataclass
class MethodResult:
    """One method's answer and its scores (None where a score does not apply)."""

    name: str
    #: "opencv", "baseline" (furrer_ransac, hua_sdp, heller_linf_t), "bbhec" or "file".
    family: str
    X: np.ndarray
    max_deg: float
    median_deg: float
    rms_deg: float
    #: The board pose used for the reprojection (None without a board).
    Z: Optional[np.ndarray] = None
    #: :data:`Z_FROM_METHOD` or :data:`Z_FROM_MEAN` (None without a board).
    Z_source: Optional[str] = None
    reprojection_rms_px: Optional[float] = None
    reprojection_max_px: Optional[float] = None
    #: Board points the chain puts behind the camera (left out of the reprojection figures).
    reprojection_behind: int = 0
    rotation_error_deg: Optional[float] = None
    translation_error: Optional[float] = None
    #: Wall time of the method itself, seconds (PnP excluded; None for fixed X).
    time_s: Optional[float] = None
    #: Method-specific details (bbhec: status, error and bound of the certified search).
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = {"name": self.name, "family": self.family, "X": self.X, "max_deg": self.max_deg,
             "median_deg": self.median_deg, "rms_deg": self.rms_deg,
             "reprojection_rms_px": self.reprojection_rms_px,
             "reprojection_max_px": self.reprojection_max_px,
             "reprojection_behind": self.reprojection_behind,
             "Z": self.Z, "Z_source": self.Z_source,
             "rotation_error_deg": self.rotation_error_deg,
             "translation_error": self.translation_error, "time_s": self.time_s}
        d.update(self.info)
        return jsonable(d)


@dataclass
class CompareResult:
    """What :func:`compare` found: the scored methods, the skipped ones and the board poses."""

    methods: list
    #: ``[{"name", "reason"}]`` of the methods that did not run.
    skipped: list
    #: PnP summary (``views``, ``pnp_rms_px`` median/max, ``units``), None without a board.
    board: Optional[dict]
    units: Optional[str]
    reprojection_units: Optional[str]
    has_truth: bool
    input: dict
    notes: list = field(default_factory=list)

    def method(self, name: str) -> Optional[MethodResult]:
        for m in self.methods:
            if m.name == name:
                return m
        return None

    def to_dict(self) -> dict[str, Any]:
        return jsonable({
            "input": self.input,
            "units": self.units,
            "reprojection_units": self.reprojection_units,
            "board": self.board,
            "methods": [m.to_dict() for m in self.methods],
            "skipped": self.skipped,
            "notes": self.notes,
        })

    def table(self) -> str:
        """The report as a text table (one row per method, then the skipped ones)."""
        rp = "px" if self.reprojection_units == "px" else "norm."
        u = self.units or "units"
        head = ["method", "max deg", "median deg", "RMS deg"]
        if self.board is not None:
            head += [f"reproj RMS {rp}", "Z from"]
        if self.has_truth:
            head += ["rot err deg", f"trans err {u}"]

        def num(v: Optional[float], fmt: str = ".4g") -> str:
            return "-" if v is None or not math.isfinite(v) else format(v, fmt)

        rows = []
        for m in self.methods:
            r = [m.name, num(m.max_deg), num(m.median_deg), num(m.rms_deg)]
            if self.board is not None:
                r += [num(m.reprojection_rms_px) + (f" ({m.reprojection_behind} behind)"
                                                    if m.reprojection_behind else ""),
                      "own" if m.Z_source == Z_FROM_METHOD else "PnP mean"]
            if self.has_truth:
                r += [num(m.rotation_error_deg), num(m.translation_error)]
            rows.append(r)
        widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
                  for i, h in enumerate(head)]
        lines = []
        inp = self.input
        lines.append(f"bbhec compare: {inp.get('path') or '<memory>'} ({inp['setup']}, "
                     f"{inp['views']} views, {inp['motions']} motions, {inp['N']} correspondences"
                     + (f", board of {inp['board_points']} points, PnP poses in "
                        f"{self.board['views']} views" if self.board is not None else
                        f", board of {inp['board_points']} points, no PnP poses"
                        if inp.get("board_points") else ", no board") + ")")
        lines.append("  ".join(h.ljust(w) if i == 0 else h.rjust(w)
                               for i, (h, w) in enumerate(zip(head, widths))))
        for r in rows:
            lines.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                                   for i, (c, w) in enumerate(zip(r, widths))))
        if self.board is not None:
            b = self.board
            lines.append(f"board poses: cv2.solvePnP in {b['views']} views, own reprojection RMS "
                         f"median {b['pnp_rms_median']:.4g} / max {b['pnp_rms_max']:.4g} {rp}; "
                         "'PnP mean': Z averaged from X and the PnP poses (rotation by chordal "
                         "mean), for methods that give X only")
        grouped: dict = {}
        for s in self.skipped:  # one line per reason, in order
            grouped.setdefault(s["reason"], []).append(s["name"])
        for reason, names in grouped.items():
            lines.append(f"skipped {', '.join(names)}: {reason}")
        for n in self.notes:
            lines.append(f"note: {n}")
        return "\n".join(lines)


def compare(problem: Problem, options: Any = None, *, run_bbhec: bool = True,
            progress: Optional[Callable[[dict], None]] = None,
            hand_eye_methods: tuple = opencv.HAND_EYE_METHODS,
            robot_world_methods: tuple = opencv.ROBOT_WORLD_METHODS,
            baselines: tuple = BASELINES) -> CompareResult:
    """Run and score every method on ``problem`` (a :class:`Problem` or a corr.npz path).

    ``options``: the :class:`bbhec.Options` of the bbhec solve (default: ``bbhec.Options()``
    with a 30 s time limit); ``run_bbhec=False`` leaves bbhec out (skipped, with the reason).
    ``progress`` gets the solve's progress updates.  ``baselines``: which of
    :data:`BASELINES` to run.
    """
    from ..api import Options, solve
    from ..io import load_corr

    problem = load_corr(problem)
    if options is None:
        options = Options(time_limit_s=30.0)
    skipped: list = []
    notes: list = []
    answers: list = []  # (name, family, X, Z or None, time_s or None, info)

    poses = None
    if not problem.has_board:
        why = "the input has no board keys (board_points, board_uv): PnP board poses need a board"
        for m in opencv.HAND_EYE_METHODS + opencv.ROBOT_WORLD_METHODS:
            skipped.append({"name": f"opencv_{m.lower()}", "reason": why})
    else:
        ok, why = opencv.available()
        if not ok:
            for m in opencv.HAND_EYE_METHODS + opencv.ROBOT_WORLD_METHODS:
                skipped.append({"name": f"opencv_{m.lower()}", "reason": why})
        else:
            try:
                poses = opencv.board_poses(problem)
            except opencv.BaselineError as exc:
                for m in opencv.HAND_EYE_METHODS + opencv.ROBOT_WORLD_METHODS:
                    skipped.append({"name": f"opencv_{m.lower()}", "reason": str(exc)})
            if poses is not None and poses.failed:
                shown = "; ".join(f"view {v}: {why}" for v, why in poses.failed[:5])
                notes.append(f"{len(poses.failed)} view(s) that see the board got no PnP pose and "
                             f"are left out of the board-based methods and the reprojection "
                             f"({shown}{' ...' if len(poses.failed) > 5 else ''})")
    if poses is not None:
        for m in hand_eye_methods:
            t0 = time.perf_counter()
            try:
                X = opencv.hand_eye(problem, poses, m)
            except opencv.BaselineError as exc:
                skipped.append({"name": f"opencv_{m.lower()}", "reason": str(exc)})
                continue
            answers.append((f"opencv_{m.lower()}", "opencv", X, None,
                            time.perf_counter() - t0, {}))
        for m in robot_world_methods:
            t0 = time.perf_counter()
            try:
                X, Z = opencv.robot_world_hand_eye(problem, poses, m)
            except opencv.BaselineError as exc:
                skipped.append({"name": f"opencv_{m.lower()}", "reason": str(exc)})
                continue
            answers.append((f"opencv_{m.lower()}", "opencv", X, Z,
                            time.perf_counter() - t0, {}))

    answers += _baselines(problem, poses, baselines, skipped, notes)

    if run_bbhec:
        t0 = time.perf_counter()
        sol = solve(problem, options, progress=progress)
        dt = time.perf_counter() - t0
        answers += bbhec_answers(sol, dt)
        if sol.board is not None:
            r, b = sol.board.relaxation, sol.board.bundle
            notes.append(f"bbhec: X is the target-based answer (board); its bundle adjustment's "
                         f"own reprojection RMS, through its corrected robot poses and "
                         f"intrinsics, is {b.reprojection_rms:.4g} (the column uses the recorded "
                         f"ones, like every row); bbhec_relaxation: its convex-relaxation start, "
                         f"relative gap {r.relative_gap:.2g}, eigenvalue ratio "
                         f"{r.eigenvalue_ratio:.2g} ("
                         + ("tight: globally optimal" if r.relative_gap < 1e-6
                            and r.eigenvalue_ratio < 1e-4 else "not tight") + ")")
            sc = sol.board.scale
            from ..target.scale import WARN_REL

            if sc is not None and abs(sc["used"] - 1.0) > WARN_REL:
                notes.append(f"bbhec: the board's given size disagrees with the robot's "
                             f"translations (factor {sc['used']:.5g}): the target-based solve "
                             "scaled its points by that factor, while every row's reprojection "
                             "here, like the PnP poses of the OpenCV rows, uses the board as "
                             "given; check the square size")
        if sol.status != "optimal":
            notes.append(f"the bbhec solve stopped with status {sol.status}: its X is the best "
                         f"found, its certified lower bound so far "
                         f"{math.degrees(sol.lower_bound_rad):.4g} deg")
        if problem.has_board and sol.board is None:
            why = next((w for w in sol.warnings if "target-based" in w),
                       "the target-based solve did not run")
            skipped.append({"name": "bbhec_relaxation", "reason": why})
            notes.append(f"bbhec: {why}")
    else:
        skipped.append({"name": "bbhec", "reason": "not run (run_bbhec=False / --no-solve)"})
    X_ref = problem.extras.get("X_reference")
    if X_ref is not None:
        answers.append(("X_reference", "file", np.asarray(X_ref, dtype=float), None, None, {}))
    if problem.X_true is not None:
        answers.append(("X_true", "file", problem.X_true, None, None, {}))

    methods = []
    for name, family, X, Z, dt, info in answers:
        st = scoring.angular_stats(problem, X)
        res = MethodResult(name=name, family=family, X=np.asarray(X, dtype=float), time_s=dt,
                           info=dict(info), **st)
        if poses is not None:
            if Z is None:
                Z = scoring.mean_Z(problem, X, poses.views, poses.T_cam_board)
                res.Z_source = Z_FROM_MEAN
            else:
                res.Z_source = Z_FROM_METHOD
            res.Z = Z
            rp = scoring.reprojection(problem, X, Z, poses.views)
            res.reprojection_rms_px, res.reprojection_max_px = rp["rms"], rp["max"]
            res.reprojection_behind = rp["behind"]
        if problem.X_true is not None:
            res.rotation_error_deg, res.translation_error = scoring.truth_errors(X, problem.X_true)
        methods.append(res)

    board = None
    if poses is not None:
        board = {"views": int(poses.views.size), "pnp_rms_median": float(np.median(poses.rms)),
                 "pnp_rms_max": float(poses.rms.max()), "units": poses.units,
                 "views_without_pose": [v for v, _ in poses.failed],
                 "pnp": "cv2.solvePnP (SOLVEPNP_ITERATIVE)" + ("" if problem.K is not None else
                                                             ", K = identity (normalised input)")}
    if problem.has_board and poses is None:
        notes.append("no board poses (see skipped): the reprojection is not scored")
    inp = {"path": problem.path, "sha256": problem.sha256, "setup": problem.setup,
           "views": problem.n_views, "motions": problem.n_motions, "N": problem.n_corr,
           "board_points": None if not problem.has_board else int(problem.board_points.shape[0]),
           "input_kind": problem.input_kind}
    return CompareResult(methods=methods, skipped=skipped, board=board, units=problem.units,
                         reprojection_units=None if poses is None else poses.units,
                         has_truth=problem.X_true is not None, input=inp, notes=notes)


def bbhec_answers(sol: Any, dt: Optional[float]) -> list:
    """bbhec's rows from one :func:`bbhec.solve` (``(name, family, X, Z, time_s, info)``):

    * ``bbhec``: the X the solve reports (``Solution.X``): the target-based answer when the
      input has a board (``Solution.board``; its own Z), else the 2D-2D refined one;
    * ``bbhec_2d2d``: the 2D-2D refined X (``Solution.refinement.X``) where the target-based X
      replaced it;
    * ``bbhec_linf``: the certified L∞ optimum (``Solution.linf.X``);
    * ``bbhec_relaxation``: the target solve's convex-relaxation start (its own Z), with its
      certificate (``relative_gap``, ``eigenvalue_ratio``, SDP ``lower``/``upper``).
    """
    board = getattr(sol, "board", None)
    info = {"status": sol.status, "lower_bound_deg": math.degrees(sol.lower_bound_rad),
            "outliers": int(sol.outliers.size),
            "source": "target-based (board)" if board is not None else "2D-2D"}
    if board is not None:
        b = board.bundle
        info["bundle"] = {"reprojection_rms_px": b.reprojection_rms,
                          "reprojection_max_px": b.reprojection_max,
                          "note": "the bundle adjustment's own reprojection, through its "
                                  "corrected robot poses and intrinsics (reprojection_rms_px "
                                  "is through the recorded ones, like every other row)"}
    out = [("bbhec", "bbhec", sol.X, None if board is None else board.Z, dt, info)]
    ref = getattr(sol, "refinement", None)
    if board is not None and ref is not None and not np.array_equal(ref.X, sol.X):
        out.append(("bbhec_2d2d", "bbhec", ref.X, None, None,
                    {"source": "2D-2D robust refinement of the certified L-inf optimum"}))
    if sol.linf is not None:
        out.append(("bbhec_linf", "bbhec", sol.linf.X, None, None,
                    {"status": sol.linf.status,
                     "lower_bound_deg": math.degrees(sol.linf.lower_bound_rad)}))
    if board is not None:
        r = board.relaxation
        out.append(("bbhec_relaxation", "bbhec", r.X, r.Z, None,
                    {"certificate": {**r.to_dict(),
                                     "tight": bool(r.relative_gap < 1e-6
                                                   and r.eigenvalue_ratio < 1e-4)}}))
    return out


def _no_poses_reason(problem: Problem, skipped: list) -> str:
    """Why the PnP poses are missing (the reason the OpenCV methods were skipped with)."""
    if not problem.has_board:
        return ("the input has no board keys (board_points, board_uv): it runs on PnP board "
                "poses, which need a board")
    for s in skipped:
        if s["name"].startswith("opencv_"):
            return f"no PnP board poses: {s['reason']}"
    return "no PnP board poses"


def _baselines(problem: Problem, poses: Optional[opencv.BoardPoses], which: tuple,
               skipped: list, notes: list) -> list:
    """The answers of :data:`BASELINES` (those in ``which``), skipping with a reason."""
    out: list = []
    ok_conic, why_conic = heller.available()  # clarabel, for hua_sdp and heller_linf_t
    R_hua = None
    if "furrer_ransac" in which:
        if poses is None:
            skipped.append({"name": "furrer_ransac", "reason": _no_poses_reason(problem, skipped)})
        else:
            t0 = time.perf_counter()
            try:
                r = furrer.furrer(problem, poses.views, poses.T_cam_board)
                out.append(("furrer_ransac", "baseline", r.X, None, time.perf_counter() - t0,
                            r.info()))
            except furrer.FurrerError as exc:
                skipped.append({"name": "furrer_ransac", "reason": str(exc)})
    if "hua_sdp" in which:
        if poses is None:
            skipped.append({"name": "hua_sdp", "reason": _no_poses_reason(problem, skipped)})
        elif not ok_conic:
            skipped.append({"name": "hua_sdp", "reason": why_conic})
        else:
            t0 = time.perf_counter()
            try:
                r = hua.hua(problem, poses.views, poses.T_cam_board)
            except hua.HuaError as exc:
                skipped.append({"name": "hua_sdp", "reason": str(exc)})
            else:
                c = r.certificate
                cert = {k: c[k] for k in ("status", "duality_gap", "eigenvalue_ratio",
                                          "rotation_block_eigenvalue_ratio", "relaxation_gap",
                                          "relaxation_value", "motions")}
                out.append(("hua_sdp", "baseline", r.X, None, time.perf_counter() - t0,
                            {"certificate": cert}))
                R_hua = r.X[:3, :3]
                notes.append(f"hua_sdp: SDP relaxation (Clarabel {c['status']}), duality gap "
                             f"{c['duality_gap']:.2g}, eigenvalue ratio l2/l1 "
                             f"{c['eigenvalue_ratio']:.2g} (rotation block "
                             f"{c['rotation_block_eigenvalue_ratio']:.2g}), relaxation gap "
                             f"{c['relaxation_gap']:.2g} of {c['relaxation_value']:.3g}")
    if "heller_linf_t" in which:
        if not ok_conic:
            skipped.append({"name": "heller_linf_t", "reason": why_conic})
        else:
            rot_from = "hua_sdp"
            R = R_hua
            if R is None:
                from ..api import _core_arrays, core

                R = core().seed_rotation(*_core_arrays(problem), problem.R_cam_rel)
                rot_from = ("R_cam_rel (classical rotation-only)" if problem.R_cam_rel is not
                            None else "essential matrices (classical rotation-only)")
            if R is None:
                skipped.append({"name": "heller_linf_t",
                                "reason": "no rotation to fix: hua_sdp did not run and the "
                                          "core's classical rotation-only estimate found none "
                                          "(e.g. every motion's points on one plane)"})
            else:
                t0 = time.perf_counter()
                r = heller.linf_translation(problem, np.asarray(R, dtype=float))
                X = np.eye(4)
                X[:3, :3], X[:3, 3] = R, r.t
                out.append(("heller_linf_t", "baseline", X, None, time.perf_counter() - t0,
                            {"rotation_from": rot_from,
                             "translation_lower_bound_deg": math.degrees(r.lower_bound_rad),
                             "socps": r.socps, "active_set": r.active}))
                notes.append(f"heller_linf_t: rotation from {rot_from}; its L-inf-optimal "
                             f"translation certified to within "
                             f"{math.degrees(r.gap_rad):.2g} deg ({r.socps} SOCPs)")
    return out
