"""``bbhec import colmap|rosbag``: a corr.npz from a COLMAP model or a ROS bag.

Needs the extra ``bbhec[import]`` (pycolmap for colmap; rosbags + OpenCV for rosbag), imported
only when the command runs.  Exit codes: 0 written, 2 usage (a package missing, output folder
missing), 3 bad input (nothing written).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "make a corr.npz from a COLMAP sparse model or a ROS bag (extra bbhec[import])"

COLMAP_DESCRIPTION = """\
Read a COLMAP sparse model (cameras, images, points3D; .bin or .txt) and robot poses, and write
the solver's input: correspondences from the model's tracks between the two images of each
motion (normalised, undistorted with the model's camera), R_cam_rel from the model's camera
poses, the camera model as OpenCV intrinsics (metadata), inlier_threshold_deg for bbhec solve.

Pairing images with poses: --pair-by name (default): rows that start with the image name, or
rows in the file-name order of the images of --images DIR (as bbhec match), or of the model's
images when it has one per row.  --pair-by timestamp: rows start with a time in seconds; each
image's time is the first number in its name (--image-time-unit); poses are interpolated
(slerp + lerp), images outside the rows' time range are skipped.

Camera models: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV,
SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE, OPENCV_FISHEYE (those with an exact OpenCV equivalent);
others are refused (undistort the model with colmap image_undistorter, or reconstruct with
OPENCV).  Motions whose camera rotation disagrees with the robot's are skipped and listed."""

ROSBAG_DESCRIPTION = """\
Read a ROS 1 (.bag) or ROS 2 (folder) bag without ROS: images of --image-topic, intrinsics from
--camera FILE or a CameraInfo topic, T_base_gripper from /tf and /tf_static (composed along the
tf tree, interpolated at each image stamp: slerp + lerp, never extrapolated).

The clock offset time_offset_s = t_tf - t_image (the pose of an image stamped s is tf's at
s + offset) is estimated from pairs of consecutive images: their camera rotation angles are
aligned with the gripper's over a scan of --max-offset (angular speed, after Furrer et al.),
then the offset and the hand-eye rotation are refined together on the whole rotations.  It needs
a robot whose angular velocity changes while images are taken.  --time-offset S fixes it.
The file gets time_offset_s, time_offset_sigma_s (1-sigma; 0 when fixed), time_offset_method,
time_offset_coarse_s, time_offset_pairs, time_offset_residual_deg and image_stamps_ns.

Then --views images spread over the tf range are matched as bbhec match does (natural features,
or --board SPEC)."""


def _common(p) -> None:
    from ..cli import add_verbosity

    p.add_argument("--out", required=True, metavar="CORR.npz", help="output file (written atomically)")
    p.add_argument("--units", default="m", metavar="UNIT", help="unit of the robot translations, m (default) or mm")
    p.add_argument("--setup", default="eye-in-hand", metavar="SETUP", help="eye-in-hand (default) or eye-to-hand")
    p.add_argument("--min-matches", type=int, default=20, help="skip motions with fewer correspondences (default 20)")
    p.add_argument("--min-rotation-deg", type=float, default=1.0,
                   help="skip motions whose robot rotation is smaller (default 1.0)")
    p.add_argument("--max-matches", type=int, default=500, help="keep at most this many per motion (default 500)")
    p.add_argument("--max-rotation-mismatch", type=float, default=None, metavar="DEG",
                   help="skip motions whose camera rotation differs more from the robot's (default 2; "
                        "5 for rosbag --board)")
    p.add_argument("--seed", type=int, default=0, help="seed of the randomised parts (default 0)")
    add_verbosity(p)


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("import", help=HELP, description=HELP)
    sub = p.add_subparsers(dest="source", metavar="SOURCE", parser_class=type(p))
    sub.required = True

    c = sub.add_parser("colmap", help="a COLMAP sparse model + robot poses (needs pycolmap)",
                       description=COLMAP_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("model", metavar="MODEL_DIR", help="COLMAP sparse model folder (e.g. sparse/0)")
    c.add_argument("--poses", required=True, metavar="POSES", help="robot poses T_base_gripper (CSV; JSON by order)")
    c.add_argument("--pose-format", default="matrix", metavar="FORMAT",
                   help="matrix (default) | xyz-qxyzw | xyz-qwxyz, the numbers after the name/time column")
    c.add_argument("--pair-by", default="name", choices=("name", "timestamp"),
                   help="pair images with pose rows by name (default) or by timestamp")
    c.add_argument("--images", default=None, metavar="DIR",
                   help="image folder whose sorted file names the pose rows follow (--pair-by name)")
    c.add_argument("--image-time-unit", default="s", choices=("s", "ms", "us", "ns"),
                   help="unit of the time in image names (--pair-by timestamp; default s)")
    c.add_argument("--pairs", default="nearest:3", metavar="WHICH",
                   help="nearest:K (each view with the K views nearest in robot rotation whose pairs pass; "
                        "default nearest:3, as bbhec match), consecutive, all, rotation:LO-HI, or a FILE with "
                        "two view indices/names per line")
    c.add_argument("--inlier-px", type=float, default=2.0,
                   help="inlier_threshold_deg = 4 x this / focal (default 2.0 px, as bbhec match)")
    c.add_argument("--camera-id", type=int, default=None, help="use the images of this COLMAP camera only")
    _common(c)

    r = sub.add_parser("rosbag", help="a ROS 1/2 bag with images and tf (needs rosbags and OpenCV)",
                       description=ROSBAG_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("bag", metavar="BAG", help="ROS 1 .bag file or ROS 2 bag folder")
    r.add_argument("--image-topic", required=True, metavar="T", help="sensor_msgs/Image or CompressedImage topic")
    r.add_argument("--base-frame", required=True, metavar="B", help="tf frame of the robot base")
    r.add_argument("--gripper-frame", required=True, metavar="G", help="tf frame of the gripper (flange/tool)")
    r.add_argument("--camera", default=None, metavar="FILE", help="intrinsics file (as bbhec match --camera)")
    r.add_argument("--camera-info-topic", default=None, metavar="T",
                   help="CameraInfo topic (default: camera_info beside the image topic)")
    r.add_argument("--stamp", default="header", choices=("header", "bag"),
                   help="image time: header stamp (default) or the bag's recording time")
    r.add_argument("--time-offset", type=float, default=None, metavar="S",
                   help="fix t_tf - t_image to S seconds instead of estimating it")
    r.add_argument("--max-offset", type=float, default=0.5, metavar="S",
                   help="largest offset the estimate scans, seconds (default 0.5)")
    r.add_argument("--sync-pairs", type=int, default=150, help="consecutive image pairs for the estimate (default 150)")
    r.add_argument("--views", type=int, default=20, help="images to match, spread over the tf range (default 20)")
    r.add_argument("--board", default=None, metavar="SPEC", help="as bbhec match --board (default: natural features)")
    r.add_argument("--ransac-px", type=float, default=2.0, help="as bbhec match --ransac-px (default 2.0)")
    r.add_argument("--max-features", type=int, default=4000, help="as bbhec match --max-features (default 4000)")
    _common(r)
    return p


def run(args) -> int:
    from ..errors import UsageError
    from ..importers import MissingDependency

    out = Path(args.out)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(f"--out {out}: folder {parent} does not exist")
    quiet = bool(getattr(args, "quiet", False))
    try:
        if args.source == "colmap":
            res, arrays, summary = _colmap(args)
        else:
            res, arrays, summary = _rosbag(args, quiet)
    except MissingDependency as exc:
        raise UsageError(str(exc)) from None
    from ..importers._common import write_corr

    write_corr(str(out), arrays)
    if not quiet:
        print(summary)
        print(f"wrote {out}: {len(arrays['T_base_gripper'])} views, {len(arrays['pairs'])} motions, "
              f"{len(arrays['x1'])} correspondences, setup {args.setup}, units {args.units}")
    return 0


def _colmap(args):
    from ..importers.colmap import ColmapOptions, import_colmap

    opt = ColmapOptions(pose_format=args.pose_format, pair_by=args.pair_by, images_dir=args.images,
                        image_time_unit=args.image_time_unit, units=args.units, setup=args.setup, pairs=args.pairs,
                        min_matches=args.min_matches, min_rotation_deg=args.min_rotation_deg,
                        max_matches=args.max_matches, inlier_px=args.inlier_px,
                        max_rotation_mismatch_deg=2.0 if args.max_rotation_mismatch is None else args.max_rotation_mismatch,
                        camera_id=args.camera_id, seed=args.seed)
    res = import_colmap(args.model, args.poses, opt)
    return res, res.arrays, res.summary_table()


def _rosbag(args, quiet: bool):
    from ..importers.rosbag import RosbagOptions, import_rosbag
    from ..match import MatchOptions

    mopt = MatchOptions(units=args.units, setup=args.setup, board=args.board, min_matches=args.min_matches,
                        min_rotation_deg=args.min_rotation_deg, max_matches=args.max_matches,
                        ransac_px=args.ransac_px, max_features=args.max_features,
                        max_rotation_mismatch_deg=args.max_rotation_mismatch, seed=args.seed)
    opt = RosbagOptions(image_topic=args.image_topic, base_frame=args.base_frame, gripper_frame=args.gripper_frame,
                        camera=args.camera, camera_info_topic=args.camera_info_topic, stamp=args.stamp,
                        time_offset=args.time_offset, max_offset=args.max_offset, sync_pairs=args.sync_pairs,
                        views=args.views, match=mopt)
    res = import_rosbag(args.bag, opt, progress=not quiet, stream=sys.stderr)
    o = res.offset
    lines = [res.match.summary_table()]
    if o.method == "fixed":
        lines.append(f"time offset t_tf - t_image: {o.offset_s * 1e3:+.3f} ms (fixed by --time-offset)")
    else:
        lines.append(f"time offset t_tf - t_image: {o.offset_s * 1e3:+.3f} ± {o.sigma_s * 1e3:.3f} ms (1-sigma; "
                     f"angular-speed scan {o.coarse_s * 1e3:+.2f} ms, {o.n_pairs} image pairs, rms rotation "
                     f"residual {o.residual_deg:.3f}°)")
    lines.extend(res.notes)
    return res, res.arrays, "\n".join(lines)
