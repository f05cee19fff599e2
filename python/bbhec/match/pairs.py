"""Which views are paired into motions (``--pairs``), and the robot's rotation per pair.

* ``consecutive`` (default): each usable view with the next usable one, in image order;
* ``all``: every pair ``i < j`` of usable views;
* ``rotation:LO-HI``: every pair ``i < j`` of usable views whose robot rotation angle is within
  [LO, HI] degrees: enough rotation to observe X's, little enough for the views to match.
  Measured on koide's rig (natural features, all other defaults), ``rotation:8-30`` against
  consecutive views: calib_b (19 views; its consecutive views turn 7-86°, 7 of 18 pairs were
  skipped) 0.33° / 2.1 mm from the refined 2D-2D X of its board corners, against 0.74° /
  13.4 mm; koide_calib_a 0.12° / 1.6 mm against 0.23° / 3.7 mm (0.69° / 7.1 mm from its
  X_reference, against 0.50° / 8.4 mm).  The window suits the scene and lens, so it is not the
  default;
* ``FILE``: one pair per line, two 0-based view indices or two image file names, separated by
  a comma or whitespace (``#`` comments, blank lines ignored).
"""
from __future__ import annotations

import math
import os
import re
from typing import Optional

import numpy as np

from ._common import InputError

__all__ = ["select_pairs", "robot_rotation_deg", "generated"]


def robot_rotation_deg(T: np.ndarray, i: int, j: int) -> float:
    """Rotation angle (degrees) of the gripper motion ``inv(T[i]) @ T[j]`` (same for eye-to-hand)."""
    R = T[i, :3, :3].T @ T[j, :3, :3]
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.degrees(np.arctan2(0.5 * np.linalg.norm(w), 0.5 * (np.trace(R) - 1.0))))


def _read_pair_file(path: str, names: list) -> list:
    if not os.path.isfile(path):
        raise InputError(
            f"--pairs {path!r}: not 'consecutive', 'all', 'rotation:LO-HI' or an existing file",
            key="pairs"
        )
    lookup = {n: k for k, n in enumerate(names)}
    lookup.update({os.path.splitext(n)[0]: k for k, n in enumerate(names)})
    out = []
    with open(path, "r", encoding="utf-8") as f:
        for lineno, raw in enumerate(f, 1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            toks = [t for t in re.split(r"[,;\s]+", line) if t]
            if len(toks) != 2:
                raise InputError(f"{path}: line {lineno}: expected two views, got {line!r}", key="pairs")
            ij = []
            for t in toks:
                if re.fullmatch(r"\d+", t):
                    k = int(t)
                    if k >= len(names):
                        raise InputError(f"{path}: line {lineno}: view {k} out of range (0..{len(names) - 1})", key="pairs")
                elif t in lookup:
                    k = lookup[t]
                else:
                    raise InputError(f"{path}: line {lineno}: {t!r} is neither a view index nor an image name", key="pairs")
                ij.append(k)
            if ij[0] == ij[1]:
                raise InputError(f"{path}: line {lineno}: a pair needs two different views", key="pairs")
            out.append((ij[0], ij[1]))
    if not out:
        raise InputError(f"{path}: no pairs listed", key="pairs")
    return out


def generated(spec: str) -> bool:
    """Whether ``--pairs spec`` forms its pairs from the usable views (``consecutive``,
    ``all``, ``rotation:LO-HI``) rather than reading them from a FILE."""
    s = str(spec).strip()
    return s in ("consecutive", "all") or s.startswith("rotation:")


def _rotation_window(spec: str) -> tuple[float, float]:
    """(LO, HI) of ``rotation:LO-HI`` (degrees, 0 <= LO < HI <= 180)."""
    m = re.fullmatch(r"rotation:\s*([0-9]*\.?[0-9]+)\s*-\s*([0-9]*\.?[0-9]+)", spec)
    lo, hi = (float(m.group(1)), float(m.group(2))) if m else (math.nan, math.nan)
    if not (0.0 <= lo < hi <= 180.0):
        raise InputError(f"--pairs {spec!r}: rotation:LO-HI needs degrees 0 <= LO < HI <= 180, "
                         "e.g. rotation:8-30", key="pairs")
    return lo, hi


def select_pairs(spec: str, names: list, usable: list,
                 T: Optional[np.ndarray] = None) -> list:
    """The candidate pairs ``(i, j)`` (view indices into ``names``) for ``--pairs spec``.

    ``usable[v]`` is False for views that cannot take part (board not detected): such views are
    skipped by ``consecutive`` / ``all`` / ``rotation:LO-HI``; pairs from a FILE that use them are
    kept (and are then reported as skipped by the caller).  ``T``: the robot poses
    T_base_gripper (V, 4, 4), which ``rotation:LO-HI`` needs.
    """
    s = str(spec).strip()
    live = [v for v in range(len(names)) if usable[v]]
    if s == "consecutive":
        return [(live[k], live[k + 1]) for k in range(len(live) - 1)]
    every = [(a, b) for ia, a in enumerate(live) for b in live[ia + 1 :]]
    if s == "all":
        return every
    if s.startswith("rotation:"):
        lo, hi = _rotation_window(s)
        if T is None:
            raise InputError(f"--pairs {s}: needs the robot poses", key="pairs")
        out = [(a, b) for a, b in every if lo <= robot_rotation_deg(T, a, b) <= hi]
        if not out:
            raise InputError(f"--pairs {s}: no two usable views are {lo:g}-{hi:g}° apart in "
                             "robot rotation; widen the window", key="pairs")
        return out
    return _read_pair_file(s, names)
