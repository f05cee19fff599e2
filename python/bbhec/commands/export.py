"""``bbhec export``: a result.json's X in the forms robot software loads (see :mod:`bbhec.export`)."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import UsageError

HELP = "write a result.json's X as a ROS static tf, a URDF joint, easy_handeye YAML or a MoveIt launch file"

DESCRIPTION = HELP + """.

The transform is the pose of the child frame in the parent frame (tf parent -> child), exactly
result.json's X: T_gripper_cam eye-in-hand, T_base_cam eye-to-hand. The child is the camera's
optical frame (z forward, x right, y down), bbhec's camera frame. Quaternions are written in ROS
order x y z w (scalar last); result.json's rotation_quat_wxyz is w x y z. rpy (URDF, and the
commented --roll/--pitch/--yaw of the MoveIt launch file) is fixed-axis roll-pitch-yaw in
radians: R = Rz(yaw) Ry(pitch) Rx(roll). Translations are converted to metres from result.json's
units (m, cm, mm); another or no unit needs --units-scale. Exit codes: 0 written, 2 usage,
3 bad input (not a bbhec result.json, a non-rigid X, an unknown unit; nothing is written)."""

FORMAT_HELP = (
    "ros-static-tf: the ROS 2 and ROS 1 tf2_ros static_transform_publisher command lines "
    "(x y z qx qy qz qw); urdf: a <joint type=\"fixed\"> with <origin xyz rpy>; yaml: an "
    "easy_handeye calibration file (parameters + transformation x y z qx qy qz qw); moveit: the "
    "launch file MoveIt's hand-eye calibration plugin saves (ROS 2 Python launch file; "
    "--ros-version 1: ROS 1 XML)")


def add_parser(subparsers) -> argparse.ArgumentParser:
    from ..cli import add_verbosity
    from ..export import DEFAULT_FRAMES, FORMATS, WHICH

    p = subparsers.add_parser("export", help=HELP, description=DESCRIPTION,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("result", metavar="RESULT.json", help="a result.json of bbhec solve")
    p.add_argument("--format", required=True, choices=FORMATS, dest="fmt", help=FORMAT_HELP)
    eih, eth = DEFAULT_FRAMES["eye-in-hand"], DEFAULT_FRAMES["eye-to-hand"]
    p.add_argument("--parent", metavar="FRAME",
                   help=f"parent frame (default by setup: {eih[0]} eye-in-hand, the gripper/tool "
                        f"frame; {eth[0]} eye-to-hand, the robot base)")
    p.add_argument("--child", metavar="FRAME",
                   help=f"child frame, the camera's optical frame (default {eih[1]})")
    p.add_argument("--which", choices=WHICH, default="reported",
                   help="reported: result.json's X (default); linf: the certified L-inf optimum "
                        "linf.X (X itself when the file has no linf block)")
    p.add_argument("--units-scale", type=float, metavar="S",
                   help="metres per robot unit, e.g. 0.001 for millimetres (needed when "
                        "result.json's units are unknown or null; overrides them otherwise)")
    p.add_argument("--ros-version", type=int, choices=(1, 2), default=2,
                   help="--format moveit only: 2 (default) a ROS 2 Python launch file, 1 a ROS 1 "
                        "XML .launch")
    p.add_argument("--out", metavar="FILE",
                   help="write to FILE (atomically) instead of stdout")
    add_verbosity(p)
    return p


def run(args) -> int:
    from ..export import export_result
    from ..io import atomic_write_bytes
    from .solve import check_writable

    out = Path(args.out) if args.out else None
    if out is not None:
        check_writable(out)
        src = Path(args.result)
        if src.exists() and out.exists() and out.resolve() == src.resolve():
            raise UsageError(f"--out {out}: is the input RESULT.json; it would be overwritten")
    text = export_result(args.result, args.fmt, parent=args.parent, child=args.child,
                         which=args.which, units_scale=args.units_scale,
                         ros_version=args.ros_version)
    if out is None:
        print(text, end="")
        return 0
    try:
        atomic_write_bytes(out, text.encode("utf-8"))
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write ({exc.strerror or exc})") from exc
    if not getattr(args, "quiet", False):
        print(f"wrote {out} ({args.fmt})")
    return 0
