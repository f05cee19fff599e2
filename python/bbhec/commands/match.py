"""``bbhec match``: correspondences from images + robot poses + intrinsics -> corr.npz.

Needs OpenCV (``pip install 'bbhec[vision]'``), imported only when the command runs.
Exit codes: 0 written, 2 usage (OpenCV missing, output folder missing), 3 bad input (image
folder, pose file, camera file, --pose-format, --board, option values, too few usable pairs).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "make a corr.npz from images, robot poses and camera intrinsics (needs OpenCV)"

DESCRIPTION = """\
Match the images of a hand-eye calibration run and write the solver's input (corr.npz with
R_cam_rel from the essential matrices or board poses; natural features as normalised
undistorted coordinates, board corners as the detected pixels with K/dist).

Images: png/jpg/jpeg/bmp in IMAGES_DIR, sorted by name, one per robot pose (row of --poses).
Poses (CSV or JSON): --pose-format matrix = 16 numbers of T_base_gripper per row (row-major);
xyz-qxyzw = x y z qx qy qz qw; xyz-qwxyz = x y z qw qx qy qz (the quaternion order is never
guessed: where the robot's rotations fit the images only read in the other order, the match is
refused and names it).
Camera: OpenCV YAML/JSON (camera_matrix, distortion_coefficients, image_width, image_height) or
ROS camera_info YAML (K, D, width, height, distortion_model plumb_bob).

Default: natural features (SIFT, Lowe ratio + mutual check, essential-matrix RANSAC per pair);
the file then carries inlier_threshold_deg = 4 x --ransac-px / focal (radians, written in
degrees: a RANSAC inlier's angular error is at most ransac-px/focal under its pair's own
epipolar geometry; the factor allows for the robot's pose errors), which bbhec solve uses to
remove outliers.
Pairs whose camera rotation disagrees with the robot's (--max-rotation-mismatch) are skipped
and listed in the summary table with both angles; when most do and the rest fit no hand-eye
rotation, the images are paired with the wrong poses and the match is refused (exit 3).
--board chessboard:COLSxROWS[:SQUARE] uses the inner corners of a chessboard (COLS per row);
the 180-degree ambiguity of symmetric boards is resolved with the robot motion (the camera's
relative rotation angle must equal the gripper's).  --board
charuco:COLSxROWS:SQUARE:MARKER:DICT[:legacy] uses ChArUco corners (COLSxROWS squares, e.g.
charuco:7x5:0.04:0.03:DICT_4X4_50).  For eye-to-hand, use a board held by the gripper (natural
features would match the static background).
Board mode also writes the board keys for the target-based solve of bbhec solve: board_points
(the corners in the board's frame, SQUARE apart) and board_uv (where each view saw each corner,
NaN where not seen).  SQUARE must be in the robot's units (those of the pose translations,
--units); a chessboard spec without SQUARE gets no board keys."""


def add_parser(subparsers) -> argparse.ArgumentParser:
    from ..cli import add_verbosity

    p = subparsers.add_parser("match", help=HELP, description=DESCRIPTION,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("images", metavar="IMAGES_DIR", help="folder of images, one per robot pose")
    p.add_argument("--poses", required=True, metavar="POSES", help="robot poses T_base_gripper (CSV or JSON)")
    p.add_argument("--camera", required=True, metavar="CAMERA", help="intrinsics (OpenCV or ROS camera_info YAML/JSON)")
    p.add_argument("--out", required=True, metavar="CORR.npz", help="output file (written atomically)")
    p.add_argument("--pose-format", default="matrix", metavar="FORMAT",
                   help="matrix (default) | xyz-qxyzw | xyz-qwxyz; required for quaternion rows")
    p.add_argument("--units", default="m", metavar="UNIT",
                   help="unit of the robot translations, m (default) or mm; recorded in the file")
    p.add_argument("--setup", default="eye-in-hand", metavar="SETUP", help="eye-in-hand (default) or eye-to-hand")
    p.add_argument("--board", default=None, metavar="SPEC",
                   help="chessboard:COLSxROWS[:SQUARE] or charuco:COLSxROWS:SQUARE:MARKER:DICT[:legacy] "
                        "(default: natural features); SQUARE/MARKER in the robot's units")
    p.add_argument("--pairs", default=None, metavar="WHICH",
                   help="nearest:K (each view with the K views nearest to it in robot rotation "
                        "whose pairs pass the checks; default nearest:3 for natural features), "
                        "consecutive (default for boards), all, rotation:LO-HI (every pair of views "
                        "whose robot rotation is LO-HI degrees, e.g. rotation:8-30), or a FILE with "
                        "two view indices/names per line")
    p.add_argument("--min-matches", type=int, default=20, help="skip pairs with fewer kept matches (default 20)")
    p.add_argument("--min-rotation-deg", type=float, default=1.0,
                   help="skip pairs whose robot rotation is smaller (default 1.0)")
    p.add_argument("--max-matches", type=int, default=500,
                   help="keep at most this many matches per pair, best first (default 500)")
    p.add_argument("--ratio", type=float, default=0.8, help="Lowe ratio test threshold (default 0.8)")
    p.add_argument("--ransac-px", type=float, default=2.0,
                   help="essential-matrix RANSAC threshold (Sampson distance) in pixels (default 2.0)")
    p.add_argument("--max-features", type=int, default=4000, help="SIFT keypoints per image, 0 = all (default 4000)")
    p.add_argument("--max-rotation-mismatch", dest="max_rotation_mismatch", type=float, default=None, metavar="DEG",
                   help="skip pairs whose camera rotation angle differs more from the robot's, or (where a "
                        "robust rotation-only hand-eye fit over the pairs is possible) whose camera rotation "
                        "differs more from the robot's through that fit (default 2 for natural features, "
                        "5 for boards)")
    p.add_argument("--max-angle-mismatch-deg", dest="max_rotation_mismatch", type=float, help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=0, help="RANSAC seed (default 0)")
    add_verbosity(p)
    return p


def run(args) -> int:
    from ..errors import UsageError
    from ..match import MatchFailed, MatchOptions, MissingOpenCV, match_images, require_cv2

    quiet = bool(getattr(args, "quiet", False))
    try:
        require_cv2()
    except MissingOpenCV as exc:
        raise UsageError(str(exc)) from None
    out = Path(args.out)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(f"--out {out}: folder {parent} does not exist")
    opts = MatchOptions(
        pose_format=args.pose_format, units=args.units, setup=args.setup, board=args.board,
        pairs=args.pairs, min_matches=args.min_matches, min_rotation_deg=args.min_rotation_deg,
        max_matches=args.max_matches, ratio=args.ratio, ransac_px=args.ransac_px,
        max_features=args.max_features, max_rotation_mismatch_deg=args.max_rotation_mismatch, seed=args.seed,
    )
    try:
        res = match_images(args.images, args.poses, args.camera, opts, progress=not quiet)
    except MatchFailed as exc:
        if not quiet:
            print(exc.result.summary_table(), file=sys.stderr)
        raise
    res.save(str(out))
    if not quiet:
        print(res.summary_table())
        a = res.arrays
        print(f"wrote {out}: {str(a['match_mode'])}, {len(a['T_base_gripper'])} views, "
              f"{len(a['pairs'])} pairs, {len(a['x1'])} correspondences, setup {opts.setup}, units {opts.units}")
    return 0
