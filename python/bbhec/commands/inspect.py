"""``bbhec inspect``: what is in a corr.npz, with warnings about weak motions."""
from __future__ import annotations

import argparse
import textwrap
from typing import Optional

import numpy as np

HELP = "describe a corr.npz (views, motions, correspondences) and warn about weak motions"

#: A rotating motion below this angle is weak (it barely constrains the rotation axis).
WEAK_ROTATION_DEG = 5.0
#: All rotation axes within this angle of each other: the rotation is weakly observable.
NEAR_PARALLEL_DEG = 10.0
#: Fewer correspondences than this in a motion is worth a warning.
FEW_CORR = 5


def add_parser(subparsers) -> argparse.ArgumentParser:
    from ..cli import add_verbosity

    p = subparsers.add_parser("inspect", help=HELP, description=HELP + ". Exit code 0 when the "
                              "file is valid (warnings or not), 3 when it is not.")
    p.add_argument("corr", metavar="CORR.npz", nargs="?", default=None,
                   help="the file to describe (or --corr CORR.npz, as in the other commands)")
    p.add_argument("--corr", dest="corr_option", metavar="CORR.npz", default=None,
                   help=argparse.SUPPRESS)
    p.add_argument("--conventions", action="store_true",
                   help="also score the four pose readings (poses as given or inverted x "
                        "eye-in-hand / eye-to-hand) by a quick seeded solve of each distinct "
                        "problem (a few seconds) and warn when the declared one is not the best")
    p.add_argument("--threads", type=int, metavar="N", default=0,
                   help="solver threads for --conventions and the uncertainty (default 0 = all "
                        "cores)")
    p.add_argument("--no-uncertainty", action="store_true",
                   help="skip the quick solve that estimates how well the data determine X "
                        "(1-sigma per axis, weakest direction, the next motion to take)")
    p.add_argument("--uncertainty-time", type=float, metavar="S", default=5.0,
                   help="time limit of that quick solve, seconds (default 5)")
    add_verbosity(p)
    return p


def analyse(problem) -> tuple[list[dict], list[str], Optional[str], Optional[str]]:
    """Per-motion rows, warnings, the unobservability reason (None when observable) and the key
    it names (``'pairs'`` for the rotation, ``'T_base_gripper'`` for the translation)."""
    from ..geometry import axis_angle_between, rotation_angle, rotvec_from_R
    from ..io import (MIN_AXIS_ANGLE_DEG, MIN_MOTION_ROTATION_DEG, observability,
                      translation_observability)

    R_B, t_B = problem.R_B, problem.t_B
    angles = np.degrees(rotation_angle(R_B))
    tlen = np.linalg.norm(t_B, axis=1)
    scale = max(float(tlen.max()), 1e-300)
    counts = problem.corr_counts
    rows, warnings = [], []
    rotating = []
    for k in range(problem.n_motions):
        r = rotvec_from_R(R_B[k])
        axis = r / np.linalg.norm(r) if np.linalg.norm(r) > 0 else None
        note = ""
        pair = (int(problem.pairs[k, 0]), int(problem.pairs[k, 1]))
        if angles[k] <= MIN_MOTION_ROTATION_DEG:
            if tlen[k] <= 1e-9 * scale:
                note = "no motion"
                warnings.append(f"motion {k} {pair}: the robot did not move; "
                                "the motion carries no information")
            else:
                note = "pure translation"
                warnings.append(f"motion {k} {pair}: pure translation "
                                f"(rotation {angles[k]:.3g}°): adds no rotation axis")
        else:
            rotating.append((k, axis))
            if tlen[k] <= 1e-6 * scale:
                note = "pure rotation"
            if angles[k] < WEAK_ROTATION_DEG:
                note = "weak rotation"
                warnings.append(f"motion {k} {pair}: weak rotation "
                                f"({angles[k]:.6g}°, below {WEAK_ROTATION_DEG:g}°)")
        if counts[k] < FEW_CORR:
            warnings.append(f"motion {k} {pair}: only {counts[k]} correspondences")
        rows.append({"index": k, "pair": pair,
                     "corr": int(counts[k]), "rotation_deg": float(angles[k]), "axis": axis,
                     "translation": float(tlen[k]), "note": note})
    # Near-parallel rotation axes.
    n_rot, spread = observability(R_B)
    for a in range(1, len(rotating)):
        ka, axa = rotating[a]
        near = min(((np.degrees(axis_angle_between(axa, axb)), kb) for kb, axb in rotating[:a]))
        if near[0] < NEAR_PARALLEL_DEG:
            warnings.append(f"motions {near[1]} and {ka}: near-parallel rotation axes "
                            f"({near[0]:.3g}° apart)")
    if n_rot >= 2 and MIN_AXIS_ANGLE_DEG < spread < NEAR_PARALLEL_DEG:
        warnings.append(f"all {n_rot} rotating motions have rotation axes within {spread:.3g}° of "
                        "each other: the rotation is weakly observable")
    unused = sorted(set(range(problem.n_views)) - set(problem.pairs.reshape(-1).tolist()))
    if unused:
        warnings.append(f"views not used by any motion: {unused}")
    reason, key = None, None
    if n_rot < 2:
        reason = (f"unobservable: only {n_rot} of {problem.n_motions} motion(s) rotate by more than "
                  f"{MIN_MOTION_ROTATION_DEG}°; at least two motions with non-parallel rotation "
                  "axes are needed")
    elif spread <= MIN_AXIS_ANGLE_DEG:
        reason = (f"unobservable: the {n_rot} rotating motions all have rotation axes within "
                  f"{spread:.3g}° of each other; at least two non-parallel axes are needed")
    if reason is not None:
        key = "pairs"
    else:
        ok, why = translation_observability(problem)
        if not ok:
            reason, key = f"translation unobservable: {why}", "T_base_gripper"
        elif why:
            warnings.append(why)
    return rows, warnings, reason, key


def print_uncertainty(problem, seconds: float, threads: int) -> None:
    """How well the data determine X: a quick solve (relative tolerance 0.1, the file's inlier
    threshold, refined) and the 1-sigma of :mod:`bbhec.refine.uncertainty` at its answer, with
    the weakest direction and the next motion that would shrink it most."""
    from ..api import Options, solve
    from ..errors import UsageError

    if not (seconds > 0):
        raise UsageError(f"--uncertainty-time: must be > 0 seconds, got {seconds}")
    try:
        sol = solve(problem, Options(rel_tol=0.1, time_limit_s=seconds, threads=threads))
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        # InputError is a ValueError: a threshold that empties a motion, say.  inspect still
        # describes the file; the uncertainty is just not available.
        print(f"  how well the data determine X: not estimated ({exc})")
        return
    print(f"  how well the data determine X (quick solve, {sol.stats.get('wall_time_s', 0):.1f} s"
          f" search; max error {sol.error_deg:.3g}°"
          + (f", {sol.outliers.size} outliers at the file's threshold" if sol.outliers.size else "")
          + "):")
    for line in sol.uncertainty.summary_lines():
        print("  " + line)


def _corr_path(args) -> str:
    """The file to describe: the positional CORR.npz or ``--corr`` (one of them)."""
    from ..errors import UsageError

    given = [c for c in (args.corr, getattr(args, "corr_option", None)) if c is not None]
    if not given:
        raise UsageError("inspect: give the file to describe (bbhec inspect CORR.npz)")
    if len(given) == 2 and given[0] != given[1]:
        raise UsageError(f"inspect: two files given ({given[0]} and --corr {given[1]}); "
                         "it describes one")
    return given[0]


def run(args) -> int:
    from ..errors import InputError
    from ..io import load_corr

    corr = _corr_path(args)
    problem = load_corr(corr, check_observability=False)
    rows, warnings, reason, key = analyse(problem)
    unit = problem.units or "robot units"
    counts = problem.corr_counts
    if not getattr(args, "quiet", False):
        print(f"{problem.path}")
        print(f"  sha256 {problem.sha256}")
        kind = {"normalised": "normalised image coordinates (N, 2)", "rays": "rays (N, 3)",
                "pixels": "pixels with K" + (f" and {problem.dist.size} distortion coefficients"
                                             if problem.dist is not None else " (no distortion)")}
        print(f"  setup {problem.setup}, units {problem.units or '(not given)'}, "
              f"input {kind[problem.input_kind]}")
        print(f"  views {problem.n_views}, motions {problem.n_motions}, correspondences "
              f"{problem.n_corr} (per motion min {counts.min()}, median {int(np.median(counts))}, "
              f"max {counts.max()})")
        present = [k for k, v in (("R_cam_rel", problem.R_cam_rel), ("X_true", problem.X_true)) if v is not None]
        if problem.inlier_threshold_deg is not None:
            present.append(f"inlier_threshold_deg ({problem.inlier_threshold_deg:.4g}°: bbhec "
                           "solve removes what cannot fit within it)")
        print(f"  optional keys: {', '.join(present) if present else '(none)'}; extra keys: "
              f"{', '.join(sorted(problem.extras)) if problem.extras else '(none)'}")
        if problem.has_board:
            per_view = problem.board_seen[problem.board_views].sum(axis=1)
            print(f"  board: {problem.board_points.shape[0]} points, seen by "
                  f"{problem.board_views.size} of {problem.n_views} views (points per view min "
                  f"{per_view.min()}, median {int(np.median(per_view))}); bbhec solve also runs "
                  "the target-based solve (--board off for 2D-2D only)")
            from ..target import board_scale_check

            sc = board_scale_check(problem)
            if sc is not None:
                print(f"  board scale from the robot's translations (linear estimate): "
                      f"{sc['estimate']:.4g} ± {sc['sigma']:.2g} of the given size")
                if sc["gross"]:
                    warnings.append(f"the board's given size disagrees with the robot's "
                                    f"translations by a factor {sc['estimate']:.4g}: check the "
                                    "square size and its unit (bbhec solve corrects it, "
                                    "--board-scale auto)")
        print(f"  motion  pair        corr  rotation [deg]  axis                        translation [{unit}]")
        for r in rows:
            ax = ("(" + ", ".join(f"{v:+.3f}" for v in r["axis"]) + ")"
                  if r["axis"] is not None and r["note"] not in ("pure translation", "no motion") else "-")
            print(f"  {r['index']:6d}  {str(r['pair']):10s}  {r['corr']:4d}  {r['rotation_deg']:14.3f}  "
                  f"{ax:26s}  {r['translation']:.6g}  {r['note']}")
        from ..conventions import rotation_check

        rot_lines, rot_warnings = rotation_check(problem)
        for line in rot_lines:
            print(f"  {line}")
        warnings = warnings + rot_warnings
        for w in warnings:
            print(f"  warning: {w}")
        if not warnings and reason is None:
            print("  no warnings")
    if reason is not None:
        raise InputError(f"{problem.path}: '{key}': {reason}", key=key)
    from ..errors import UsageError

    if getattr(args, "threads", 0) < 0:
        raise UsageError(f"--threads: must be >= 0 (0 = all cores), got {args.threads}")
    if not getattr(args, "no_uncertainty", False) and not getattr(args, "quiet", False):
        print_uncertainty(problem, float(getattr(args, "uncertainty_time", 5.0)),
                          int(getattr(args, "threads", 0)))
    if getattr(args, "conventions", False) and not getattr(args, "quiet", False):
        from ..conventions import score_readings

        report = score_readings(problem, threads=args.threads)
        print(textwrap.indent(report.summary(), "  "))
        best = report.best
        if report.verdict != "other" and not best.declared and best.problem != 0:
            # Not clearly better (no warning by the rule of bbhec.conventions), but the best.
            print(f"  warning: '{best.label}' fits slightly better ({best.error_deg:.3g}° against "
                  f"{report.declared.error_deg:.3g}° declared), not clearly: the readings are "
                  "not told apart (the declared one is kept)")
    return 0
