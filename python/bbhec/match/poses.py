"""Robot pose files for ``bbhec match``: one ``T_base_gripper`` per image.

CSV (separators: comma, semicolon or whitespace; ``#`` comments; one optional header line of
names) or JSON (a list of rows, or ``{"poses": [...]}`` / ``{"T_base_gripper": [...]}``).
Each row is, by ``--pose-format``:

* ``matrix``: the 16 numbers of the 4x4 ``T_base_gripper``, row-major (in JSON also a nested
  4x4 list);
* ``xyz-qxyzw``: ``x y z qx qy qz qw`` (scalar-last quaternion, e.g. ROS, Eigen's coeffs());
* ``xyz-qwxyz``: ``x y z qw qx qy qz`` (scalar-first).

The quaternion order is never guessed: a row of 7 numbers under ``matrix`` is an error that
asks for the flag.  Quaternions must be unit within :data:`QUAT_TOL` (then they are
normalised); rotation matrices must be orthonormal within :data:`ROT_TOL` (then they are
projected onto the nearest rotation, so that they pass ``load_corr``'s strict rigidity check).
"""
from __future__ import annotations

import json
import os
import re
from typing import Any

import numpy as np

from ._common import InputError

__all__ = ["POSE_FORMATS", "QUAT_TOL", "ROT_TOL", "load_poses", "check_pose_format", "rows_to_poses"]

POSE_FORMATS = {
    "matrix": "16 numbers of T_base_gripper, row-major",
    "xyz-qxyzw": "x y z qx qy qz qw",
    "xyz-qwxyz": "x y z qw qx qy qz",
}
#: Largest accepted | |q| - 1 |.
QUAT_TOL = 1e-3
#: Largest accepted max |RᵀR − I| and |det R − 1| of a matrix row.
ROT_TOL = 1e-3


def check_pose_format(fmt: str) -> str:
    """Validate a ``--pose-format`` value; unknown orders fail with the accepted ones listed."""
    f = str(fmt).strip().lower()
    if f not in POSE_FORMATS:
        opts = "; ".join(f"{k} ({v})" for k, v in POSE_FORMATS.items())
        what = "quaternion order" if "q" in f.replace("matrix", "") else "pose format"
        raise InputError(f"unknown {what} --pose-format {fmt!r}: use one of {opts}", key="pose_format")
    return f


_SPLIT = re.compile(r"[,;\s]+")


def _read_csv_rows(path: str, text: str) -> list:
    rows = []
    header_seen = False
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        toks = [t for t in _SPLIT.split(line) if t]
        try:
            rows.append(([float(t) for t in toks], lineno))
        except ValueError:
            if rows or header_seen:
                raise InputError(f"{path}: line {lineno} is not a row of numbers: {line[:60]!r}", key="poses") from None
            header_seen = True  # one header line of column names is allowed
    return rows


def _read_json_rows(path: str, text: str) -> list:
    try:
        data: Any = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON: {e.msg} (line {e.lineno})", key="poses") from None
    if isinstance(data, dict):
        for key in ("poses", "T_base_gripper"):
            if key in data:
                data = data[key]
                break
        else:
            raise InputError(f"{path}: JSON object has no 'poses' or 'T_base_gripper' list", key="poses")
    if not isinstance(data, list):
        raise InputError(f"{path}: JSON must hold a list of poses", key="poses")
    rows = []
    for i, item in enumerate(data):
        try:
            arr = np.asarray(item, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InputError(f"{path}: pose {i} is not a list of numbers", key="poses") from None
        rows.append((list(arr), i + 1))
    return rows


def rows_to_poses(rows: list, fmt: str, where: str = "poses") -> tuple[np.ndarray, list]:
    """Rows of numbers -> (V, 4, 4) ``T_base_gripper`` and a list of notes (projections made)."""
    fmt = check_pose_format(fmt)
    notes = []
    out = []
    for vals, lineno in rows:
        label = f"{where}: row {len(out)} (line {lineno})"
        vals = np.asarray(vals, dtype=np.float64)
        if not np.all(np.isfinite(vals)):
            raise InputError(f"{label} has non-finite values", key="poses")
        if fmt == "matrix":
            if vals.size != 16:
                hint = (
                    "; rows of 7 numbers are x y z + quaternion: pass --pose-format xyz-qxyzw "
                    "(x y z qx qy qz qw) or xyz-qwxyz (x y z qw qx qy qz)"
                    if vals.size == 7
                    else ""
                )
                raise InputError(f"{label} has {vals.size} numbers; --pose-format matrix needs 16{hint}", key="poses")
            T = vals.reshape(4, 4)
            if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
                raise InputError(f"{label}: last matrix row is {T[3].tolist()}, not [0, 0, 0, 1]", key="poses")
            R = T[:3, :3]
            orth = float(np.abs(R.T @ R - np.eye(3)).max())
            det = float(np.linalg.det(R))
            if orth > ROT_TOL or abs(det - 1) > ROT_TOL:
                raise InputError(
                    f"{label}: rotation part is not a rotation (max |RᵀR − I| = {orth:.3g}, det = {det:.4g}; "
                    f"tolerance {ROT_TOL:g}); is the row order right (row-major T_base_gripper)?",
                    key="poses",
                )
            U, _, Vt = np.linalg.svd(R)
            Rn = U @ Vt
            if orth > 1e-9:
                notes.append(f"row {len(out)}: rotation re-orthonormalised (max |RᵀR − I| was {orth:.2g})")
            T = T.copy()
            T[:3, :3] = Rn
        else:
            if vals.size != 7:
                raise InputError(f"{label} has {vals.size} numbers; --pose-format {fmt} needs 7 ({POSE_FORMATS[fmt]})", key="poses")
            xyz = vals[:3]
            q = vals[3:]
            if fmt == "xyz-qxyzw":
                q = np.array([q[3], q[0], q[1], q[2]])
            n = float(np.linalg.norm(q))
            if abs(n - 1.0) > QUAT_TOL:
                raise InputError(
                    f"{label}: quaternion has norm {n:.6g}, not 1 (tolerance {QUAT_TOL:g}); "
                    f"check --pose-format ({POSE_FORMATS[fmt]})",
                    key="poses",
                )
            w, x, y, z = q / n
            T = np.eye(4)
            T[:3, :3] = [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
            T[:3, 3] = xyz
        out.append(T)
    if not out:
        raise InputError(f"{where}: no poses found", key="poses")
    return np.stack(out), notes


def load_poses(path: str, fmt: str) -> tuple[np.ndarray, list]:
    """Read a pose file; returns ``(T_base_gripper (V,4,4), notes)``."""
    fmt = check_pose_format(fmt)
    if not os.path.isfile(path):
        raise InputError(f"pose file {path!r} does not exist", key="poses")
    try:
        with open(path, "r", encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"pose file {path!r} cannot be read: {e}", key="poses") from None
    ext = os.path.splitext(path)[1].lower()
    if ext == ".json" or text.lstrip()[:1] in ("[", "{"):
        rows = _read_json_rows(path, text)
    else:
        rows = _read_csv_rows(path, text)
    return rows_to_poses(rows, fmt, where=path)
