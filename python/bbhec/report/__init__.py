"""See a calibration: the ``bbhec report`` page and the notebook views.

* :func:`load_inputs` reads and cross-checks a result.json, an optional corr.npz (its sha256
  must be the result's ``input.sha256``) and an optional ``bbhec compare --json`` report; every
  fault is one :class:`bbhec.InputError`.
* :func:`build_report` makes one self-contained HTML page (figures inline as PNG data, no
  script, no network): summary, the calibration board (only for a result with a ``board``
  block: its X beside the 2D-2D ones, reprojection per view with the robot-pose outliers, the
  estimated noise, the intrinsics decision, the relaxation certificate, its 1-sigma), U and L
  against time (``stats.trajectory``), per-motion error box plots, the error histogram with
  the inlier threshold and the removed outliers, residuals on the image plane per motion, the base / gripper / camera frames in 3D, the uncertainty of
  X, and the compare table.  The figures that need the correspondences (box plots, histogram,
  image residuals, frames) come with ``--corr``; without it the page says so and shows the
  per-motion table of result.json.
* :mod:`bbhec.report.notebook`: the ``_repr_html_`` of ``Solution``, ``Evaluation`` and
  ``Problem``.

matplotlib (``pip install 'bbhec[plot]'``) draws the figures, on the Agg backend.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from ..errors import InputError

__all__ = ["ReportInputs", "load_inputs", "load_compare", "build_report", "write_report"]

PathLike = Union[str, "os.PathLike[str]"]


@dataclass
class ReportInputs:
    """What a report is made of: the result.json object, the problem (or None) and the compare
    report (or None)."""

    result: dict
    problem: Any = None
    compare: Optional[dict] = None
    result_path: Optional[str] = None


def load_compare(path: PathLike, result: Optional[dict] = None) -> dict:
    """A ``bbhec compare --json`` report (an object with a ``methods`` list); when it names its
    input's sha256 and ``result`` does too, they must agree."""
    p = Path(os.fspath(path))
    try:
        obj = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{p}: no such file", key="compare")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: not a bbhec compare --json report ({exc})", key="compare")
    if not isinstance(obj, dict) or not isinstance(obj.get("methods"), list) or not all(
            isinstance(m, dict) and "name" in m for m in obj["methods"]):
        raise InputError(f"{p}: 'methods': missing or not a list of methods; not a bbhec "
                         "compare --json report", key="methods")
    mine = ((result or {}).get("input") or {}).get("sha256")
    theirs = (obj.get("input") or {}).get("sha256") if isinstance(obj.get("input"), dict) else None
    if mine and theirs and mine != theirs:
        raise InputError(f"{p}: 'input.sha256': {theirs[:12]}... is not the result's "
                         f"{mine[:12]}...; the comparison was made on another input",
                         key="input.sha256")
    return obj


def _check_result(result: dict, source: str) -> None:
    from ..export import select_X

    select_X(result, "reported", source)
    for key in ("error_deg", "lower_bound_deg", "status", "per_motion", "input"):
        if key not in result:
            raise InputError(f"{source}: '{key}': missing", key=key)
    if not isinstance(result["per_motion"], list) or not isinstance(result["input"], dict):
        raise InputError(f"{source}: 'per_motion'/'input': not a list/object", key="per_motion")


def load_inputs(result_path: PathLike, corr: Optional[PathLike] = None,
                compare: Optional[PathLike] = None) -> ReportInputs:
    """Read and cross-check the report's inputs (:class:`InputError` on any fault): a bbhec
    result.json, a corr.npz whose sha256 is the result's ``input.sha256`` (or, for a result of
    an in-memory problem, whose N and M agree), a compare report of the same input."""
    from ..export import load_result
    from ..io import load_corr

    result = load_result(result_path)
    _check_result(result, str(result_path))
    problem = None
    if corr is not None:
        problem = load_corr(corr)
        inp = result["input"]
        want = inp.get("sha256")
        if want and problem.sha256 != want:
            raise InputError(f"{corr}: sha256 {problem.sha256[:12]}... does not match "
                             f"{result_path}'s input.sha256 {str(want)[:12]}... (the result was "
                             f"solved from another file: {inp.get('path')})", key="sha256")
        if (inp.get("N"), inp.get("M")) != (problem.n_corr, problem.n_motions):
            raise InputError(f"{corr}: {problem.n_corr} correspondences in {problem.n_motions} "
                             f"motions, but {result_path} was solved on {inp.get('N')} in "
                             f"{inp.get('M')}", key="input")
    cmp = None if compare is None else load_compare(compare, result)
    return ReportInputs(result=result, problem=problem, compare=cmp,
                        result_path=str(result_path))


def _errors(problem, result: dict) -> tuple[np.ndarray, np.ndarray]:
    """(errors in degrees at the result's X, inlier mask) on the problem."""
    from ..api import evaluate

    ev = evaluate(problem, np.asarray(result["X"], dtype=float))
    inl = np.ones(problem.n_corr, bool)
    out = np.asarray(result.get("outliers") or [], dtype=np.int64)
    inl[out[(out >= 0) & (out < problem.n_corr)]] = False
    return ev.errors_deg, inl


def build_report(inputs: ReportInputs, title: Optional[str] = None) -> str:
    """The HTML page of a report (a str; see the module doc for what it shows)."""
    from . import figures as F
    from .html import compare_table, esc, figure, page, summary_rows, table, uncertainty_rows

    F.require_matplotlib()
    res, prob = inputs.result, inputs.problem
    units = res.get("units")
    name = (res.get("input") or {}).get("path") or inputs.result_path or "result"
    title = title or f"bbhec report: {Path(str(name)).name}"
    X = np.asarray(res["X"], dtype=float)
    thr = res.get("inlier_threshold_deg")
    parts = [f"<h1>{esc(title)}</h1>",
             f'<p class="note">From {esc(inputs.result_path or "result.json")}'
             + (f" and {esc(prob.path)}" if prob is not None else " (no --corr: the figures "
                "that need the correspondences are left out)") + ".</p>",
             table(summary_rows(res), raw=True)]
    for w in res.get("warnings") or []:
        parts.append(f'<p class="warn">warning: {esc(w)}</p>')
    parts += _board_section(res, prob)

    parts.append("<h2>Upper and lower bound against time</h2>")
    parts.append(figure(F.png_data_uri(F.bounds((res.get("stats") or {}).get("trajectory"),
                                                float(res["error_deg"]),
                                                float(res["lower_bound_deg"]))),
                        "U: the best max error found so far; L: the certified lower bound (no X "
                        "does better). The gap closes as the search proves it. Each search of "
                        "the solve (outlier rounds, re-admission) starts again from L = 0.",
                        "bounds against time"))

    parts.append("<h2>Errors</h2>")
    if prob is not None:
        e, inl = _errors(prob, res)
        parts.append(figure(F.png_data_uri(F.per_motion_box(e, prob.pair_index, prob.n_motions,
                                                            inl, prob.pairs)),
                            "Angular error (ALGORITHM.md §2) of each correspondence at the "
                            "reported X, per motion.", "per-motion error box plots"))
        parts.append(figure(F.png_data_uri(F.error_histogram(e, inl, thr, float(e[inl].max()))),
                            "Every correspondence's error; removed outliers in red"
                            + ("" if thr is None else ", the inlier threshold in orange")
                            + ". Counts on a symmetric log scale.", "error histogram"))
        parts.append("<h2>Residuals on the image plane</h2>")
        parts.append(figure(F.png_data_uri(F.image_plane_residuals(
            prob.rays1, prob.rays2, prob.pair_index, prob.R_B, prob.t_B, X, e, inl, K=prob.K,
            pairs=prob.pairs), dpi=90),
            "Each correspondence at its point in the first image of its motion; the arrow shows "
            "where its ray must turn to meet the epipolar plane that X and the robot motion give "
            "its partner, scaled by its error. A motion whose arrows all point one way is a "
            "robot pose or X error; scattered arrows are image noise.",
            "image plane residuals per motion"))
    else:
        parts.append(figure(F.png_data_uri(F.per_motion_bars(res["per_motion"])),
                            "Max and median error per motion (from result.json; give --corr for "
                            "the box plots, the histogram and the image residuals).",
                            "per-motion errors"))
    rows = [[m.get("pair", ["?", "?"])[0], m.get("pair", ["?", "?"])[1],
             m.get("correspondences"), m.get("outliers", 0), m.get("max_error_deg"),
             m.get("median_error_deg")] for m in res["per_motion"]]
    parts.append("<details><summary>Per-motion table</summary>"
                 + table([[k] + r for k, r in enumerate(rows)],
                         head=["motion", "view i", "view j", "corr", "outliers", "max °",
                               "median °"]) + "</details>")

    parts.append("<h2>Frames</h2>")
    parts.append(figure(F.png_data_uri(F.frames_3d(None if prob is None else prob.T_base_gripper,
                                                   X, str(res.get("setup")), units)),
                        "In the robot's base frame: the base, the gripper at every view and the "
                        "camera through X" + ("" if prob is not None else
                                              " (no --corr: the gripper at the origin only)")
                        + ".", "base, gripper and camera frames in 3D"))

    unc = res.get("uncertainty")
    parts.append("<h2>Uncertainty of X</h2>")
    if isinstance(unc, dict):
        parts.append(table(uncertainty_rows(unc, units), raw=True))
        parts.append(figure(F.png_data_uri(F.uncertainty_bars(unc, units)),
                            "1-sigma of the rotation about the camera axes and of the "
                            "translation per axis.", "uncertainty of X"))
        for w in unc.get("warnings") or []:
            if w in (res.get("warnings") or []):
                continue  # shown at the top
            parts.append(f'<p class="warn">warning: {esc(w)}</p>')
    else:
        parts.append('<p class="note">This result.json has no uncertainty block.</p>')

    if inputs.compare is not None:
        parts.append("<h2>Compared with other methods</h2>")
        parts.append(compare_table(inputs.compare))
    parts.append(f'<p class="note">Made by bbhec report {esc(_version())}.</p>')
    return page(title, "\n".join(parts))


def _outlier_view_rms(problem, board: dict) -> dict:
    """{view: reprojection RMS through the board's X and Z at the view's recorded robot pose} of
    the views left out as robot-pose outliers (empty without the problem)."""
    if problem is None or not getattr(problem, "has_board", False):
        return {}
    from ..baselines.scoring import reprojection

    X, Z = np.asarray(board["X"], dtype=float), np.asarray(board["Z"], dtype=float)
    return {int(o["view"]): reprojection(problem, X, Z, [int(o["view"])])["rms"]
            for o in board.get("robot_pose_outliers") or []}


def _outlier_caption(outliers: list, prob) -> str:
    if not outliers:
        return "No view was left out as a robot-pose outlier."
    return ("Red: views left out as robot-pose outliers, labelled with their estimated rotation / "
            "translation error" + (", at their RMS through X and Z from the recorded robot pose"
                                   if prob is not None else " (give --corr for their RMS)") + ".")


def _board_section(res: dict, prob) -> list[str]:
    """The "Calibration board" section of a result with a ``board`` block (the target-based
    solve): its X beside the 2D-2D ones, reprojection, per-view RMS with the robot-pose
    outliers, the estimated noise, the intrinsics decision, the relaxation certificate and its
    1-sigma; nothing without a board block."""
    board = res.get("board")
    if not isinstance(board, dict) or board.get("X") is None:
        return []
    from . import figures as F
    from .html import (board_rows, board_x_rows, esc, figure, intrinsics_rows, pose_outlier_rows,
                       table, uncertainty_rows)

    units = res.get("units")
    u = esc(units or "robot units")
    px = "px" if board.get("units") == "px" else "normalised"
    parts = ["<h2>Calibration board</h2>",
             '<p class="note">The reported X is the target-based answer (' + esc(
                 board.get("method") or "board") + "). The 2D-2D errors of the summary are its "
             "errors on the correspondences.</p>",
             table(board_x_rows(res), head=["X", "quaternion (w, x, y, z)", f"translation [{u}]",
                                            "max 2D-2D error °", "rotation from board X °",
                                            f"translation from board X [{u}]"], raw=True)]
    if not (res.get("refined") or {}).get("X"):
        parts.append('<p class="note">This result.json does not record the 2D-2D refined X '
                     "(in Python: <code>Solution.refinement.X</code>).</p>")
    parts.append(table(board_rows(board, units), raw=True))
    outliers = board.get("robot_pose_outliers") or []
    parts.append(figure(F.png_data_uri(F.per_view_reprojection(
        board.get("per_view_rms") or [], outliers, _outlier_view_rms(prob, board),
        board.get("reprojection_rms_px"), px, units)),
        "Reprojection RMS of each view's board points at the answer (with its fitted robot-pose "
        "error); the dashed line is the RMS over all views. " + _outlier_caption(outliers, prob),
        "board reprojection per view"))
    if outliers:
        parts.append("<h3>Views left out: robot-pose outliers</h3>")
        parts.append(table(pose_outlier_rows(board), head=[
            "view", "rotation error °", f"translation error [{u}]", "χ² statistic",
            "image shift px"]))
    parts.append("<h3>Intrinsics</h3>")
    parts.append(table(intrinsics_rows(board, None if prob is None else prob.K), raw=True))
    unc = board.get("uncertainty")
    if isinstance(unc, dict):
        parts.append("<h3>1-sigma of the board X</h3>")
        parts.append(table(uncertainty_rows(unc, units), raw=True))
        parts.append(f'<p class="note">Rotation about the {esc(unc.get("rotation_frame") or "camera axes")}'
                     f'; translation along the {esc(unc.get("translation_frame") or "axes")}; '
                     "marginalised over Z and the robot-pose errors.</p>")
    return parts


def _version() -> str:
    from .._version import __version__

    return __version__


def write_report(inputs: ReportInputs, out: PathLike, title: Optional[str] = None) -> Path:
    """Build the page and write it atomically to ``out``."""
    from ..io import atomic_write_bytes

    text = build_report(inputs, title)
    atomic_write_bytes(out, text.encode("utf-8"))
    return Path(os.fspath(out))
