"""``bbhec board-import``: a per-view board file (``../shared/data/views`` layout) to a corr.npz
with the board keys and the consecutive-pair correspondences (:func:`bbhec.board.from_views`)."""
from __future__ import annotations

import os

import numpy as np

from ..errors import UsageError

HELP = "convert a per-view board file (board points, corners per view, robot poses) to a corr.npz"


def add_parser(subparsers):
    from ..cli import add_verbosity

    p = subparsers.add_parser(
        "board-import", help=HELP, description=HELP + " with the board keys (board_points, "
        "board_uv) and the 2D-2D correspondences of each pair of views (the board points both "
        "see), so that bbhec solve and bbhec compare run on it. The input has the keys of "
        "../shared/data/README.md (board_points, corners_px + K/dist or points_norm, "
        "robot_poses_T_base_gripper; optional valid, pairs, X_ref_gripper_cam, X_gt_gripper_cam). "
        "Exit code 0 when written, 3 on bad input (nothing written).")
    p.add_argument("views", metavar="VIEWS.npz", help="the per-view board file")
    p.add_argument("--out", required=True, metavar="CORR.npz", help="the corr.npz to write")
    p.add_argument("--normalised", action="store_true",
                   help="write the undistorted normalised coordinates (points_norm) instead of "
                        "the detected pixels with K/dist (the default)")
    p.add_argument("--pairs", choices=("auto", "file", "consecutive"), default="auto",
                   help="motions: the file's pairs ('file'), each view that sees the board with "
                        "the next one ('consecutive'), or 'auto' (default): the file's when it "
                        "has them, else consecutive")
    add_verbosity(p)
    return p


def run(args) -> int:
    from ..board import from_views
    from ..cli import EXIT_OK
    from ..io import save_corr

    if os.path.abspath(args.out) == os.path.abspath(args.views):
        raise UsageError(f"--out {args.out}: is the input file; write the corr.npz elsewhere")
    arrays = from_views(args.views, pixels=not args.normalised,
                        pairs=None if args.pairs == "auto" else args.pairs)
    save_corr(args.out, **arrays)
    if not getattr(args, "quiet", False):
        uv = arrays["board_uv"]
        seen = (~np.isnan(uv[..., 0])).sum(axis=1) >= 4
        kind = "normalised" if args.normalised else "pixels with K/dist"
        extra = [k for k in ("X_reference", "X_true") if k in arrays]
        print(f"bbhec board-import: wrote {args.out}: {uv.shape[0]} views ({int(seen.sum())} see "
              f"the board), board of {arrays['board_points'].shape[0]} points, "
              f"{arrays['pairs'].shape[0]} motions, {arrays['x1'].shape[0]} correspondences "
              f"({kind})" + (f"; with {', '.join(extra)}" if extra else ""))
        if "dropped_pairs" in arrays:
            print(f"  left out {len(arrays['dropped_pairs'])} pair(s) without a common board "
                  f"point: {', '.join(str(tuple(p)) for p in arrays['dropped_pairs'].tolist())}")
    return EXIT_OK
