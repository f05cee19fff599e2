"""``bbhec solve``: solve a corr.npz and write result.json."""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from ..errors import InputError, UsageError

HELP = "solve a corr.npz (globally optimal, certified) and write result.json"


def default_out(corr: str) -> Path:
    """``<folder>/<stem>.result.json`` next to the input (``data/sample.npz`` ->
    ``data/sample.result.json``)."""
    p = Path(corr)
    return p.with_name(p.stem + ".result.json")


def add_parser(subparsers) -> argparse.ArgumentParser:
    from ..api import BOARD_MODES, REFINE_MODELS
    from ..cli import add_verbosity
    from ..refine import LOSSES
    from ..target import INTRINSICS, ROBOT_ROTATION, SCALE_MODES

    p = subparsers.add_parser(
        "solve", help=HELP, description=HELP + ". The summary goes to stdout, progress to "
        "stderr. Exit code 0 when solved to tolerance, 4 when a limit stopped the search "
        "(result.json is still written, with its status and certified bound), 3 on bad input "
        "(nothing written).")
    p.add_argument("--corr", required=True, metavar="CORR.npz", help="input correspondences (FORMAT.md)")
    p.add_argument("--out", metavar="RESULT.json",
                   help="output file (default: <input stem>.result.json next to the input); "
                        "written atomically")
    p.add_argument("--tol", type=float, metavar="REL", default=None,
                   help="relative optimality tolerance (default 1e-3)")
    p.add_argument("--abs-tol", type=float, metavar="DEG", default=None,
                   help="absolute optimality tolerance in degrees (default 1e-9 rad = 5.7e-8 deg)")
    p.add_argument("--threads", type=int, metavar="N", default=None, help="worker threads (default 0 = all cores)")
    p.add_argument("--time-limit", type=float, metavar="S", default=None,
                   help="wall-clock limit of the presolve and the search, seconds (status "
                        "time_limit when hit; the bound of the cubes left open then takes at "
                        "most a tenth of it more, at most 5 s, and the refinement runs after it)")
    p.add_argument("--node-limit", type=int, metavar="N", default=None, help="limit on cubes visited")
    p.add_argument("--max-translation", type=float, metavar="T", default=None,
                   help="bound on |t|_inf of the hand-eye translation, robot units "
                        "(default 10 x the largest robot translation)")
    p.add_argument("--seed", type=int, metavar="S", default=None, help="seed of the randomised parts (default 0)")
    p.add_argument("--no-prior", action="store_true",
                   help="do not seed the search from R_cam_rel even if the file has it")
    p.add_argument("--inlier-threshold", metavar="DEG|none", default=None,
                   help="angular error (degrees) above which a correspondence is an outlier: "
                        "outliers are removed in rounds, each proven to remove one, and the "
                        "certificate is over the rest; 'none' = pure L-inf over everything "
                        "(default: the file's inlier_threshold_deg if it has one, else none)")
    p.add_argument("--presolve", action="store_true",
                   help="on more than 1500 correspondences, first solve a subsample and seed the "
                        "search from its refined answer (off by default: the search finds the "
                        "optimum as fast from its own seed)")
    p.add_argument("--no-refine", action="store_true",
                   help="report the certified L-inf optimum itself instead of its robust "
                        "least-squares refinement")
    p.add_argument("--refine-loss", default=None, choices=LOSSES,
                   help="robust loss of the refinement (default huber after outlier removal, "
                        "cauchy otherwise)")
    p.add_argument("--refine-model", default=None, choices=REFINE_MODELS,
                   help="noise model of the refinement: 'auto' (default) picks plain or "
                        "view-noise (tracks-view-noise where features are seen in more than "
                        "two views) by a cross-validation over the views; "
                        "'tracks-view-noise' bundle-adjusts X, the scene points and each view's "
                        "robot-pose error under priors estimated from the data; 'tracks' "
                        "bundle-adjusts X and the scene points over every view that sees them, "
                        "robot poses exact (for exact robots; never chosen by auto); "
                        "'view-noise' also "
                        "corrects each view's robot pose under a prior whose scales are estimated "
                        "from the data, 'pose-noise' each motion's instead, 'plain' takes the "
                        "robot poses as exact")
    p.add_argument("--refine-jackknife-blocks", type=int, default=None, metavar="N",
                   help="tracks-view-noise refinement: blocks of consecutive views of the "
                        "jackknife that sizes the stated 1-sigma where neighbouring views share "
                        "the robot's errors (default 6; 0: the model's covariance alone)")
    p.add_argument("--board", default=None, choices=BOARD_MODES,
                   help="with board keys in the input: 'auto' (default) also runs the "
                        "target-based solve (PnP, convex relaxation, bundle adjustment) and "
                        "reports its X, the certified 2D-2D optimum beside it; 'off': 2D-2D only")
    p.add_argument("--board-intrinsics", default=None, choices=INTRINSICS,
                   help="target-based solve: fx, fy, cx, cy 'auto' (default: refined only when "
                        "a likelihood-ratio test rejects the given ones), 'fixed' or 'free'")
    p.add_argument("--board-robot-rotation", default=None, choices=ROBOT_ROTATION,
                   help="target-based solve: the robot's rotation error 'anisotropic' "
                        "(default: a 3x3 covariance about the gripper axes, estimated where the "
                        "views resolve the robot's errors) or 'isotropic'")
    p.add_argument("--board-scale", default=None, choices=SCALE_MODES,
                   help="target-based solve: the board's scale against the robot's "
                        "translations: 'auto' (default: the robot's scale where its "
                        "translations clearly show the board off its given size, under a prior "
                        "of a printed board's tolerance; a warning where it is off), 'fixed' (as "
                        "given, e.g. for a board known to be exact; estimate reported) or 'free' "
                        "(estimated)")
    p.add_argument("--board-jackknife-blocks", type=int, default=None, metavar="N",
                   help="target-based solve: blocks of consecutive views of the jackknife that "
                        "sizes the stated 1-sigma (default 6; 0: the bundle adjustment's "
                        "covariance alone)")
    p.add_argument("--no-board-robot-noise", action="store_true",
                   help="target-based solve: take the robot poses as exact (default: each "
                        "pose's error is estimated, with its sigma)")
    p.add_argument("--rotation", metavar="R.txt", default=None,
                   help="take X's rotation from this file (3x3 or 4x4; .txt, .npy or a JSON "
                        "with 'X') and solve only for the L-inf-optimal translation (Heller et "
                        "al. 2011); no search over rotations, lower bound 0")
    p.add_argument("--no-convention-check", action="store_true",
                   help="skip the check that the poses are not fed the wrong way round")
    g = p.add_argument_group("search tuning (defaults: the core's; README \"Performance\")")
    g.add_argument("--max-open-cubes", type=int, metavar="N", default=None,
                   help="open cubes before the search goes depth-first, bounding its memory "
                        "(default 1048576: under 0.5 GB)")
    g.add_argument("--second-order-half-side", type=float, metavar="DEG", default=None,
                   help="cubes of at most this half-side also get the second-order test "
                        "(default 1.72 deg = 0.03 rad; 0 = off)")
    g.add_argument("--second-order-tighten", action=argparse.BooleanOptionalAction,
                   default=None,
                   help="tighten the translation box of a kept cube whose box is wide and hand "
                        "it to its children (default on: fewer cubes where the translation is "
                        "weakly observed)")
    g.add_argument("--second-order-prefilter", type=int, metavar="N", default=None,
                   help="on larger problems a second-order test first uses the N "
                        "correspondences nearest to cutting the witness (default 256)")
    g.add_argument("--second-order-lifted", action="store_true",
                   help="where the second-order test keeps a cube, test it again with the "
                        "rotation-translation products as LP unknowns (fewer cubes, more time "
                        "per cube; with --second-order-half-side 5.7 the README sample at "
                        "--tol 0.01 takes 42,551 cubes instead of 75,597)")
    g.add_argument("--coarse-half-side", type=float, metavar="DEG", default=None,
                   help="cubes larger than this get the first-order test over a subset of the "
                        "correspondences on large problems (default 1.72 deg = 0.03 rad)")
    g.add_argument("--coarse-max-corr", type=int, metavar="N", default=None,
                   help="most correspondences of that coarse test, on problems of more than 3 "
                        "times as many (default 256)")
    g.add_argument("--coarse-first-corr", type=int, metavar="N", default=None,
                   help="most correspondences of a smaller subset tested first, before the "
                        "coarse or the full test, on problems of more (default 128)")
    add_verbosity(p)
    return p


def options_from_args(args) -> "Options":
    from ..api import Options

    o = Options()
    if args.tol is not None:
        o.rel_tol = args.tol
    if args.abs_tol is not None:
        o.abs_tol = math.radians(args.abs_tol)
    if args.threads is not None:
        o.threads = args.threads
    if args.time_limit is not None:
        o.time_limit_s = args.time_limit
    if args.node_limit is not None:
        o.node_limit = args.node_limit
    if args.max_translation is not None:
        o.max_translation = args.max_translation
    if args.seed is not None:
        o.seed = args.seed
    thr = getattr(args, "inlier_threshold", None)
    if thr is not None:
        if thr.strip().lower() == "none":
            o.inlier_threshold_deg = "none"
        else:
            try:
                o.inlier_threshold_deg = float(thr)
            except ValueError:
                raise UsageError(f"--inlier-threshold: expected an angle in degrees or 'none', "
                                 f"got {thr!r}") from None
    if getattr(args, "presolve", False):
        o.presolve = True
    if getattr(args, "no_refine", False):
        o.refine = False
    if getattr(args, "refine_loss", None) is not None:
        o.refine_loss = args.refine_loss
    if getattr(args, "refine_model", None) is not None:
        o.refine_model = args.refine_model
    if getattr(args, "refine_jackknife_blocks", None) is not None:
        o.refine_jackknife_blocks = args.refine_jackknife_blocks
    if getattr(args, "board", None) is not None:
        o.board = args.board
    if getattr(args, "board_intrinsics", None) is not None:
        o.board_intrinsics = args.board_intrinsics
    if getattr(args, "board_robot_rotation", None) is not None:
        o.board_robot_rotation = args.board_robot_rotation
    if getattr(args, "board_scale", None) is not None:
        o.board_scale = args.board_scale
    if getattr(args, "board_jackknife_blocks", None) is not None:
        o.board_jackknife_blocks = args.board_jackknife_blocks
    if getattr(args, "no_board_robot_noise", False):
        o.board_robot_noise = False
    for key in ("max_open_cubes", "second_order_prefilter"):
        if getattr(args, key, None) is not None:
            setattr(o, key, getattr(args, key))
    if getattr(args, "coarse_max_corr", None) is not None:
        o.coarse_max_correspondences = args.coarse_max_corr
    if getattr(args, "coarse_first_corr", None) is not None:
        o.coarse_first_correspondences = args.coarse_first_corr
    for key in ("second_order_half_side", "coarse_half_side"):
        if getattr(args, key, None) is not None:
            setattr(o, key, math.radians(getattr(args, key)))
    if getattr(args, "second_order_tighten", None) is not None:
        o.second_order_tighten = bool(args.second_order_tighten)
    if getattr(args, "second_order_lifted", False):
        o.second_order_lifted = True
    flag = {"max_open_cubes": "--max-open-cubes",
            "second_order_half_side": "--second-order-half-side",
            "second_order_prefilter": "--second-order-prefilter",
            "coarse_half_side": "--coarse-half-side",
            "coarse_max_correspondences": "--coarse-max-corr",
            "coarse_first_correspondences": "--coarse-first-corr",
            "rel_tol": "--tol", "abs_tol": "--abs-tol", "threads": "--threads",
            "time_limit_s": "--time-limit", "node_limit": "--node-limit",
            "max_translation": "--max-translation", "seed": "--seed",
            "inlier_threshold_deg": "--inlier-threshold", "refine_loss": "--refine-loss",
            "refine_jackknife_blocks": "--refine-jackknife-blocks"}
    try:
        o.check()
    except InputError as exc:
        raise UsageError(f"{flag.get(exc.key, exc.key)}: {exc}") from exc
    return o


def check_writable(out: Path) -> None:
    """Fail early (before a long solve) when the output cannot be written."""
    parent = out.parent if str(out.parent) else Path(".")
    if out.is_dir():
        raise UsageError(f"--out {out}: is a directory")
    if not parent.is_dir():
        raise UsageError(f"--out {out}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"--out {out}: folder {parent} is not writable")


def with_convention_warning(problem, sol):
    """``sol`` with a warning added when the poses fit clearly better read the other way round
    (:mod:`bbhec.conventions`; scored on the inliers, with the L∞ error of the same set), and
    those of :func:`bbhec.conventions.rotation_check`."""
    import dataclasses

    from ..conventions import convention_warning, rotation_check

    inl = problem if sol.outliers.size == 0 else problem.select(corr=sol.inliers)
    e = sol.linf.error_rad if sol.linf is not None else sol.error_rad
    w = convention_warning(inl, e, threads=int(sol.options.get("threads", 0) or 0))
    # The file's camera rotations against the robot's (R_cam_rel, where the file has it): a
    # pairing or reading that no hand-eye rotation fits, including one the readings above
    # cannot undo (a quaternion order permuted when the file was made).
    extra = ((w,) if w else ()) + tuple(rotation_check(problem)[1])
    return dataclasses.replace(sol, warnings=sol.warnings + extra) if extra else sol


def run(args) -> int:
    from .. import api
    from ..cli import EXIT_NOT_SOLVED, EXIT_OK
    from ..io import load_corr
    from ..progress import Progress

    quiet = bool(getattr(args, "quiet", False))
    verbose = bool(getattr(args, "verbose", False))
    options = options_from_args(args)
    out = Path(args.out) if args.out else default_out(args.corr)
    check_writable(out)
    rotation = None
    if getattr(args, "rotation", None):
        from .evaluate import read_transform_or_rotation

        rotation = read_transform_or_rotation(args.rotation, key="rotation")
    problem = load_corr(args.corr)
    if rotation is not None:
        sol = api.solve_translation(problem, rotation, options)
    else:
        with Progress(quiet=quiet) as progress:
            sol = api.solve(problem, options, progress=None if quiet else progress,
                            use_R_cam_rel=not args.no_prior)
    if rotation is None and not getattr(args, "no_convention_check", False):
        sol = with_convention_warning(problem, sol)
    sol.save_json(out)
    if not quiet:
        print(sol.summary(per_motion=verbose))
        if verbose:
            print("  stats: " + ", ".join(f"{k} {v}" for k, v in sol.stats.items()))
        print(f"wrote {out}")
    if not sol.optimal:
        print(f"bbhec: not solved to tolerance: status {sol.status}, gap {sol.gap_deg:.3g} deg "
              f"(the certified lower bound {sol.lower_bound_deg:.6g} deg still holds)", file=sys.stderr)
        return EXIT_NOT_SOLVED
    return EXIT_OK
