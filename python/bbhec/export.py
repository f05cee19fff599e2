"""The hand-eye answer in the forms robot software loads (``bbhec export``).

A result.json's X (``T_gripper_cam`` eye-in-hand, ``T_base_cam`` eye-to-hand) is the pose of
the camera frame in the parent frame: it maps camera-frame points into the parent frame, which
is exactly what a tf ``parent -> child`` transform, a URDF joint's ``<origin>`` and an
easy_handeye ``transformation`` hold.  No inversion is needed.  The camera frame of bbhec is the
optical frame (z forward, x right, y down: image coordinates are ``(x/z, y/z)``), so the child
frame is the camera's ``*_optical_frame`` in ROS terms (REP 103), not its ``camera_link``.

Conventions (each stated in the output too):

* **Quaternion order.** ROS writes ``x y z w`` (scalar last); result.json's
  ``rotation_quat_wxyz`` is ``w x y z`` (scalar first).  Exported quaternions have ``w >= 0``.
* **rpy** (URDF ``<origin rpy>``, tf2 ``setRPY``, ROS 2 ``static_transform_publisher --roll
  --pitch --yaw``): fixed-axis roll-pitch-yaw in radians, ``R = Rz(yaw) Ry(pitch) Rx(roll)``
  (roll about the fixed x axis first, then pitch about y, then yaw about z).  Near gimbal lock
  (pitch = ±90°) roll and yaw are not unique; :func:`rpy_from_R` returns angles that rebuild R
  to rounding error there too.
* **Units.** ROS wants metres: the translation is scaled by :func:`metres_per_unit` of
  result.json's ``units`` (m, cm, mm); another or no unit needs an explicit scale.
* **Numbers** are written with Python's shortest round-trip ``repr``, so every format parses
  back to the same float64 values.

Formats (:data:`FORMATS`): ``ros-static-tf`` (the ROS 2 and ROS 1 ``static_transform_publisher``
command lines), ``urdf`` (a fixed ``<joint>``), ``yaml`` (an easy_handeye calibration file, the
layout of easy_handeye 0.4: ``parameters`` and ``transformation``), ``moveit`` (the launch file
MoveIt's hand-eye calibration plugin saves: a ROS 2 Python launch file like MoveIt 2's, or with
``ros_version=1`` the ROS 1 XML ``.launch`` of moveit_calibration).
"""
from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from .errors import InputError, UsageError
from .geometry import quat_wxyz_from_R

__all__ = [
    "FORMATS", "WHICH", "UNIT_SCALES", "DEFAULT_FRAMES", "Export", "load_result", "select_X",
    "metres_per_unit", "default_frames", "check_frame", "rpy_from_R", "R_from_rpy",
    "quat_xyzw_from_R", "render", "export_result",
]

#: Output formats of ``bbhec export``.
FORMATS = ("ros-static-tf", "urdf", "yaml", "moveit")
#: Which X to export: the reported one (result.json's ``X``) or the certified L∞ optimum.
WHICH = ("reported", "linf")

#: Metres per unit for the units result.json may name (lower-case, surrounding blanks ignored).
UNIT_SCALES = {
    "m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0,
    "cm": 0.01, "centimeter": 0.01, "centimeters": 0.01, "centimetre": 0.01, "centimetres": 0.01,
    "mm": 0.001, "millimeter": 0.001, "millimeters": 0.001, "millimetre": 0.001,
    "millimetres": 0.001,
}

#: Default (parent, child) frames by setup: the ROS-Industrial tool flange / base link names and
#: the camera's optical frame (bbhec's camera frame is the optical one).
DEFAULT_FRAMES = {
    "eye-in-hand": ("tool0", "camera_optical_frame"),
    "eye-to-hand": ("base_link", "camera_optical_frame"),
}

#: A tf frame id bbhec writes: letters, digits, ``_ . / -``, not starting with ``/`` or ``-``
#: (tf2 refuses a leading slash; the set needs no quoting in a shell, XML, YAML or Python).
_FRAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_./-]*")


# -- rotations ---------------------------------------------------------------------------------
def R_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``Rz(yaw) @ Ry(pitch) @ Rx(roll)``: URDF's fixed-axis roll-pitch-yaw (radians)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ Ry @ Rx


def rpy_from_R(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians with ``R = Rz(yaw) Ry(pitch) Rx(roll)``; pitch in
    [-π/2, π/2], roll and yaw in (-π, π].

    pitch and yaw are read from R's first column (``atan2``, accurate at every angle); roll is
    then solved from what is left, ``Ry(pitch)ᵀ Rz(yaw)ᵀ R = Rx(roll)``.  Near gimbal lock
    (|pitch| → 90°) yaw is ill-determined, but roll absorbs its error, so the angles rebuild R to
    rounding error even there (at exactly ±90° yaw comes out 0 or arbitrary and roll takes the
    whole in-plane angle)."""
    R = np.asarray(R, dtype=float)
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    yaw = math.atan2(R[1, 0], R[0, 0])
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    M = Ry.T @ Rz.T @ R  # = Rx(roll) up to rounding
    roll = math.atan2(M[2, 1] - M[1, 2], M[1, 1] + M[2, 2])
    return roll, pitch, yaw


def quat_xyzw_from_R(R: np.ndarray) -> np.ndarray:
    """Unit quaternion in **ROS order (x, y, z, w)**, ``w >= 0``."""
    w, x, y, z = quat_wxyz_from_R(R)
    return np.array([x, y, z, w])


# -- reading result.json -----------------------------------------------------------------------
def load_result(path: Union[str, "os.PathLike[str]"]) -> dict:
    """Read a bbhec result.json (``format: bbhec-result``); one :class:`InputError` naming the
    fault otherwise (missing, unreadable, not JSON, not an object, another format)."""
    p = Path(os.fspath(path))
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected a bbhec result.json")
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror or exc})")
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a bbhec result.json (not UTF-8 text)")
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{p}: not a bbhec result.json (invalid JSON: {exc.msg} at line "
                         f"{exc.lineno} column {exc.colno})")
    if not isinstance(obj, dict):
        raise InputError(f"{p}: not a bbhec result.json (a JSON {type(obj).__name__}, expected an "
                         "object)")
    if obj.get("format") != "bbhec-result":
        got = "missing" if "format" not in obj else f"is {obj['format']!r}"
        raise InputError(f"{p}: 'format': {got}; not a bbhec result.json (expected "
                         "\"format\": \"bbhec-result\", which bbhec solve writes)", key="format")
    if obj.get("format_version") != 1:
        raise InputError(f"{p}: 'format_version': is {obj.get('format_version')!r}; this bbhec "
                         "reads format_version 1", key="format_version")
    setup = obj.get("setup")
    if setup not in DEFAULT_FRAMES:
        raise InputError(f"{p}: 'setup': is {setup!r}; expected 'eye-in-hand' or 'eye-to-hand'",
                         key="setup")
    return obj


def select_X(result: dict, which: str = "reported", source: str = "result.json"
             ) -> tuple[np.ndarray, str]:
    """The X to export and the key it came from: ``X`` (the reported answer) or, for
    ``which="linf"``, ``linf.X`` (the certified L∞ optimum; result.json has no ``linf`` block
    when X *is* that optimum, and then ``X`` is returned).  It must be a rigid 4x4 (3x4)
    transform (within 1e-6)."""
    from .api import as_transform

    if which not in WHICH:
        raise UsageError(f"--which: expected one of {', '.join(WHICH)}, got {which!r}")
    key, value = "X", result.get("X")
    if which == "linf" and "linf" in result:
        linf = result["linf"]
        if not isinstance(linf, dict) or "X" not in linf:
            raise InputError(f"{source}: 'linf.X': missing (the 'linf' block has no X)",
                             key="linf.X")
        key, value = "linf.X", linf["X"]
    elif "X" not in result:
        raise InputError(f"{source}: 'X': missing", key="X")
    try:
        return as_transform(value, key=key), key
    except InputError as exc:
        raise InputError(f"{source}: {exc}", key=key) from exc


def metres_per_unit(units: Any, units_scale: Optional[float] = None,
                    source: str = "result.json") -> tuple[float, str]:
    """Metres per robot unit and a note on where it came from.  ``units_scale`` (the
    ``--units-scale`` option) wins; otherwise result.json's ``units`` must be one of
    :data:`UNIT_SCALES` (m, cm, mm, spelled out or not)."""
    if units_scale is not None:
        s = float(units_scale)
        if not (math.isfinite(s) and s > 0):
            raise UsageError(f"--units-scale: must be a positive number (metres per robot unit), "
                             f"got {units_scale!r}")
        return s, f"result.json's units {units!r}, x {s!r} from --units-scale"
    hint = ("pass --units-scale S (metres per robot unit, e.g. 0.001 for millimetres) to export "
            "it")
    if units is None:
        raise InputError(f"{source}: 'units': is null (the input named no unit), and ROS wants "
                         f"metres; {hint}", key="units")
    name = str(units).strip().lower() if isinstance(units, str) else None
    if name not in UNIT_SCALES:
        raise InputError(f"{source}: 'units': unknown unit {units!r} (known: m, cm, mm), and ROS "
                         f"wants metres; {hint}", key="units")
    s = UNIT_SCALES[name]
    return s, (f"result.json's units {units!r}" if s == 1.0 else
               f"result.json's units {units!r}, x {s!r}")


def default_frames(setup: str) -> tuple[str, str]:
    """(parent, child) frame names by setup (:data:`DEFAULT_FRAMES`)."""
    return DEFAULT_FRAMES[setup]


def check_frame(name: str, option: str) -> str:
    """``name`` if it is a frame id bbhec writes (letters, digits, ``_ . / -``; no leading ``/``
    or ``-``), else a :class:`UsageError` naming ``option``."""
    if not _FRAME_RE.fullmatch(name or ""):
        why = ("tf2 frame ids do not start with '/'" if name.startswith("/") else
               "use letters, digits and _ . / - only, not starting with - or /")
        raise UsageError(f"{option}: invalid frame name {name!r} ({why})")
    return name


# -- rendering ---------------------------------------------------------------------------------
def _num(v: float) -> str:
    """Shortest round-trip text of a float (``repr``), ``0.0`` for ``-0.0``."""
    v = float(v)
    return repr(v + 0.0) if v == 0.0 else repr(v)


def _yaml_num(v: float) -> str:
    """A float YAML 1.1 (PyYAML) reads as a float: its float syntax needs a '.' (``1e-05`` would
    be a string there, ``1.0e-05`` is a float)."""
    s = _num(v)
    mant, e, exp = s.partition("e")
    if e and "." not in mant:
        s = f"{mant}.0e{exp}"
    return s


_YAML_WORDS = {"y", "n", "yes", "no", "true", "false", "on", "off", "null", "~"}


def _yaml_str(s: str) -> str:
    """A YAML scalar that reads back as the string ``s`` (quoted where a plain scalar would be a
    number, bool or null)."""
    if re.fullmatch(r"[A-Za-z_/][A-Za-z0-9_./-]*", s) and s.lower() not in _YAML_WORDS:
        return s
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _xml_comment(text: str) -> str:
    """``<!-- text -->`` (``--`` may not occur inside an XML comment)."""
    while "--" in text:
        text = text.replace("--", "- -")
    return f"<!-- {text.rstrip('-')} -->"


@dataclass(frozen=True)
class Export:
    """One transform ready to write: ``X`` (4x4, translation in **metres**) from ``parent`` to
    ``child`` (the pose of ``child`` in ``parent``), with what to say about where it came from."""

    X: np.ndarray
    parent: str
    child: str
    setup: str
    #: e.g. "X (the reported answer) of r.json"
    origin: str
    #: e.g. "result.json's units 'mm', x 0.001"
    units_note: str

    @property
    def xyz(self) -> np.ndarray:
        return self.X[:3, 3].copy()

    @property
    def quat_xyzw(self) -> np.ndarray:
        return quat_xyzw_from_R(self.X[:3, :3])

    @property
    def rpy(self) -> tuple[float, float, float]:
        return rpy_from_R(self.X[:3, :3])

    def header(self) -> list[str]:
        """The lines every format states (as comments)."""
        frame = "T_base_cam" if self.setup == "eye-to-hand" else "T_gripper_cam"
        return [
            f"bbhec export: {self.origin}: {frame} ({self.setup}), the pose of child frame "
            f"{self.child} in parent frame {self.parent}",
            f"translation in metres ({self.units_note}); the child is the camera's optical frame "
            "(z forward, x right, y down)",
        ]


_QUAT_NOTE = "quaternion order x y z w (ROS, scalar last); result.json's rotation_quat_wxyz is w x y z"
_RPY_NOTE = ("rpy in radians, fixed axes: R = Rz(yaw) Ry(pitch) Rx(roll) (URDF's <origin rpy>, "
             "tf2 setRPY)")


def _ros_static_tf(e: Export) -> str:
    x, y, z = (_num(v) for v in e.xyz)
    qx, qy, qz, qw = (_num(v) for v in e.quat_xyzw)
    lines = [f"# {h}" for h in e.header()]
    lines += [
        f"# {_QUAT_NOTE}",
        "# ROS 2:",
        f"ros2 run tf2_ros static_transform_publisher --x {x} --y {y} --z {z} --qx {qx} --qy {qy} "
        f"--qz {qz} --qw {qw} --frame-id {e.parent} --child-frame-id {e.child}",
        "# ROS 1 (arguments: x y z qx qy qz qw frame_id child_frame_id):",
        f"rosrun tf2_ros static_transform_publisher {x} {y} {z} {qx} {qy} {qz} {qw} {e.parent} "
        f"{e.child}",
    ]
    return "\n".join(lines) + "\n"


def _joint_name(child: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", child) + "_joint"


def _urdf(e: Export) -> str:
    xyz = " ".join(_num(v) for v in e.xyz)
    rpy = " ".join(_num(v) for v in e.rpy)
    lines = [_xml_comment(h) for h in e.header()]
    lines += [
        _xml_comment(_RPY_NOTE + "; add <link name=\"" + e.child + "\"/> if the robot has no such "
                     "link"),
        f'<joint name="{_joint_name(e.child)}" type="fixed">',
        f'  <parent link="{e.parent}"/>',
        f'  <child link="{e.child}"/>',
        f'  <origin xyz="{xyz}" rpy="{rpy}"/>',
        "</joint>",
    ]
    return "\n".join(lines) + "\n"


def _yaml(e: Export) -> str:
    eye_on_hand = e.setup == "eye-in-hand"
    # The frame that is not in the transform is metadata only (easy_handeye's publisher uses the
    # effector frame eye-on-hand, the base frame eye-on-base, and tracking_base_frame).
    base = e.parent if not eye_on_hand else DEFAULT_FRAMES["eye-to-hand"][0]
    effector = e.parent if eye_on_hand else DEFAULT_FRAMES["eye-in-hand"][0]
    ns = "/bbhec_eye_on_hand/" if eye_on_hand else "/bbhec_eye_on_base/"
    x, y, z = (_yaml_num(v) for v in e.xyz)
    qx, qy, qz, qw = (_yaml_num(v) for v in e.quat_xyzw)
    lines = [f"# {h}" for h in e.header()]
    lines += [
        "# easy_handeye calibration file (layout of easy_handeye 0.4, ~/.ros/easy_handeye/NAME.yaml):",
        "# transformation = pose of tracking_base_frame (the camera) in robot_effector_frame",
        "# (eye_on_hand: true) or robot_base_frame (eye_on_hand: false); "
        + ("robot_base_frame" if eye_on_hand else "robot_effector_frame")
        + " and tracking_marker_frame are not part of it",
        f"# {_QUAT_NOTE}",
        "parameters:",
        f"  eye_on_hand: {'true' if eye_on_hand else 'false'}",
        "  freehand_robot_movement: false",
        "  move_group: manipulator",
        "  move_group_namespace: /",
        f"  namespace: {ns}",
        f"  robot_base_frame: {_yaml_str(base)}",
        f"  robot_effector_frame: {_yaml_str(effector)}",
        f"  tracking_base_frame: {_yaml_str(e.child)}",
        "  tracking_marker_frame: tracking_marker",
        "transformation:",
        f"  qw: {qw}",
        f"  qx: {qx}",
        f"  qy: {qy}",
        f"  qz: {qz}",
        f"  x: {x}",
        f"  y: {y}",
        f"  z: {z}",
    ]
    return "\n".join(lines) + "\n"


def _moveit_ros2(e: Export) -> str:
    x, y, z = (_num(v) for v in e.xyz)
    qx, qy, qz, qw = (_num(v) for v in e.quat_xyzw)
    r, p, yw = (_num(v) for v in e.rpy)
    setup = "EYE-IN-HAND" if e.setup == "eye-in-hand" else "EYE-TO-HAND"
    args = [("--frame-id", e.parent), ("--child-frame-id", e.child), ("--x", x), ("--y", y),
            ("--z", z), ("--qx", qx), ("--qy", qy), ("--qz", qz), ("--qw", qw)]
    lines = ['""" Static transform publisher acquired via bbhec hand-eye calibration '
             '(bbhec export --format moveit) """',
             f'""" {setup}: {e.parent} -> {e.child} """']
    lines += [f"# {h}" for h in e.header()]
    lines += [
        f"# {_QUAT_NOTE}",
        f"# {_RPY_NOTE}; the --roll/--pitch/--yaw below are the same rotation",
        "from launch import LaunchDescription",
        "from launch_ros.actions import Node",
        "",
        "",
        "def generate_launch_description() -> LaunchDescription:",
        "    nodes = [",
        "        Node(",
        '            package="tf2_ros",',
        '            executable="static_transform_publisher",',
        '            output="log",',
        "            arguments=[",
    ]
    for flag, value in args:
        lines += [f'                "{flag}",', f'                "{value}",']
    for flag, value in (("--roll", r), ("--pitch", p), ("--yaw", yw)):
        lines += [f'                # "{flag}",', f'                # "{value}",']
    lines += [
        "            ],",
        "        ),",
        "    ]",
        "    return LaunchDescription(nodes)",
    ]
    return "\n".join(lines) + "\n"


def _moveit_ros1(e: Export) -> str:
    x, y, z = (_num(v) for v in e.xyz)
    qx, qy, qz, qw = (_num(v) for v in e.quat_xyzw)
    xyz = " ".join((x, y, z))
    rpy = " ".join(_num(v) for v in e.rpy)
    lines = ["<launch>"]
    lines += ["  " + _xml_comment(h) for h in e.header()]
    lines += [
        "  " + _xml_comment(_QUAT_NOTE),
        "  " + _xml_comment(_RPY_NOTE),
        "  " + _xml_comment(f'xyz="{xyz}" rpy="{rpy}"'),
        '  <node pkg="tf2_ros" type="static_transform_publisher" name="camera_link_broadcaster"',
        f'      args="{xyz}   {qx} {qy} {qz} {qw} {e.parent} {e.child}" />',
        "</launch>",
    ]
    return "\n".join(lines) + "\n"


def render(fmt: str, e: Export, ros_version: int = 2) -> str:
    """The text of format ``fmt`` (:data:`FORMATS`) for ``e``; ``ros_version`` picks the MoveIt
    launch file (2: Python launch file, 1: XML)."""
    if fmt == "ros-static-tf":
        return _ros_static_tf(e)
    if fmt == "urdf":
        return _urdf(e)
    if fmt == "yaml":
        return _yaml(e)
    if fmt == "moveit":
        if ros_version not in (1, 2):
            raise UsageError(f"--ros-version: expected 1 or 2, got {ros_version!r}")
        return _moveit_ros2(e) if ros_version == 2 else _moveit_ros1(e)
    raise UsageError(f"--format: expected one of {', '.join(FORMATS)}, got {fmt!r}")


def export_result(path: Union[str, "os.PathLike[str]"], fmt: str, *, parent: Optional[str] = None,
                  child: Optional[str] = None, which: str = "reported",
                  units_scale: Optional[float] = None, ros_version: int = 2) -> str:
    """Read result.json at ``path`` and return the text of ``fmt``.  Every check runs first
    (:class:`InputError` for the file, :class:`UsageError` for an option), so a caller writes
    nothing on failure."""
    if fmt not in FORMATS:
        raise UsageError(f"--format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    src = str(path)
    result = load_result(path)
    X, key = select_X(result, which, source=src)
    scale, note = metres_per_unit(result.get("units"), units_scale, source=src)
    d_parent, d_child = default_frames(result["setup"])
    parent = check_frame(d_parent if parent is None else parent, "--parent")
    child = check_frame(d_child if child is None else child, "--child")
    if parent == child:
        raise UsageError(f"--parent/--child: both are {parent!r}; a transform needs two frames")
    Xm = X.copy()
    Xm[:3, 3] *= scale
    if key == "linf.X":
        what = "linf.X (the certified L-inf optimum)"
    elif which == "linf":  # no linf block: X is the L-inf optimum itself
        what = "X (the certified L-inf optimum; the file has no separate linf block)"
    else:
        what = "X (the reported answer)"
    e = Export(X=Xm, parent=parent, child=child, setup=result["setup"],
               origin=f"{what} of {Path(src).name}", units_note=note)
    return render(fmt, e, ros_version)
