"""Which views are paired into motions (``--pairs``), and the robot's rotation per pair.

* ``nearest:K`` (natural features' default, ``nearest:3``): each view with the K views nearest
  to it in robot rotation (at least ``--min-rotation-deg`` away) whose pair passes every
  per-pair test; the matcher walks each view's other views in order of robot rotation and tries
  pairs until K have passed (within a budget of :data:`NEAREST_TRIES_PER_K` · K tries per
  view on average, spent where the near views fail), so it
  adapts to how far apart the views are and to what matches.  Views close in rotation share
  the most scene and match best; the pairs that fail (too few matches, a motion that
  disagrees with the robot) are listed and the next nearest is tried.  Measured on koide's
  rig (natural features, match and solve with all other defaults; distances of X to the
  refined 2D-2D X of the same set's board corners, the same epipolar information from exact
  correspondences): koide_calib_a 0.12° / 1.7 mm (consecutive 0.23° / 3.7 mm, every pair
  0.41° / 2.3 mm), calib_b (19 views, consecutive ones 7-86° apart) 0.25° / 1.3 mm
  (consecutive 0.73° / 13.4 mm, every pair 0.29° / 2.6 mm); on the KUKA rig of kuka_1
  (RWHE-Calib's kuka_3 images, 29 views) 0.034° / 2.9 mm from the set's board 2D-2D X and
  0.021° / 1.3 mm from kuka_1's, where consecutive pairs (13 kept) were 0.29° / 9.2 mm and
  0.26° / 9.5 mm away.  K from the pairs of the
  every-pair match that passed, each view's K nearest of them: K = 2 0.23° / 3.5 mm and
  0.26° / 1.3 mm, K = 3 0.12° / 1.7 mm and 0.25° / 1.3 mm, K = 4 0.33° / 2.2 mm and 0.19° /
  1.9 mm, K = 6 0.43° / 2.5 mm and 0.22° / 2.9 mm; a minimum rotation of 1-10° changed
  nothing;
* ``consecutive`` (boards' default): each usable view with the next usable one, in image order;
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
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from ._common import InputError

__all__ = ["select_pairs", "robot_rotation_deg", "generated", "nearest_k", "neighbour_order",
           "walk_nearest", "NearestWalk", "NEAREST_TRIES_PER_K", "NEAREST_ROUNDS", "DEFAULT_PAIRS"]

#: ``--pairs`` when none is given: natural features pair each view with its nearest views (see
#: above); boards consecutive views (a board gives every view its own pose, which the
#: target-based solve uses whatever the pairs).
DEFAULT_PAIRS = {"natural": "nearest:3", "board": "consecutive"}
#: ``nearest:K`` tries at most this many times K pairs per view on average (a budget over all
#: views: a view whose near views fail may try farther ones; the match stays linear in the
#: views unless most pairs fail).  A cap of 12 per view instead left koide_calib_a's view 9 and
#: calib_b's view 12, which match only views 120-170° away, without a pair: 0.13° / 2.6 mm and
#: 0.40° / 1.6 mm from the board's 2D-2D X against 0.12° / 1.7 mm and 0.25° / 1.3 mm.
NEAREST_TRIES_PER_K = 4
#: ``nearest:K``: rounds of pair tries (the views that the hand-eye rotation check left short of
#: K pairs try their next nearest views).
NEAREST_ROUNDS = 3


def robot_rotation_deg(T: np.ndarray, i: int, j: int) -> float:
    """Rotation angle (degrees) of the gripper motion ``inv(T[i]) @ T[j]`` (same for eye-to-hand)."""
    R = T[i, :3, :3].T @ T[j, :3, :3]
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.degrees(np.arctan2(0.5 * np.linalg.norm(w), 0.5 * (np.trace(R) - 1.0))))


def _read_pair_file(path: str, names: list) -> list:
    if not os.path.isfile(path):
        raise InputError(
            f"--pairs {path!r}: not 'nearest:K', 'consecutive', 'all', 'rotation:LO-HI' or an existing file",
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
    ``all``, ``rotation:LO-HI``, ``nearest:K``) rather than reading them from a FILE."""
    s = str(spec).strip()
    return s in ("consecutive", "all") or s.startswith(("rotation:", "nearest:"))


def nearest_k(spec: str) -> Optional[int]:
    """K of ``nearest:K`` (an integer >= 1), or None for any other ``--pairs``."""
    s = str(spec).strip()
    if not s.startswith("nearest:"):
        return None
    k = s[len("nearest:"):].strip()
    if not re.fullmatch(r"[0-9]+", k) or int(k) < 1:
        raise InputError(f"--pairs {s!r}: nearest:K needs a whole number K >= 1, e.g. nearest:3", key="pairs")
    return int(k)


def neighbour_order(T: np.ndarray, usable: list, min_rotation_deg: float) -> dict:
    """For each usable view, the other usable views at least ``min_rotation_deg`` away in robot
    rotation, nearest first (ties by index): ``{view: [(other, degrees), ...]}``."""
    live = [v for v in range(len(T)) if usable[v]]
    order = {}
    for v in live:
        near = [(u, robot_rotation_deg(T, min(u, v), max(u, v))) for u in live if u != v]
        near = [(u, a) for u, a in near if a >= min_rotation_deg]
        order[v] = sorted(near, key=lambda ua: (ua[1], ua[0]))
    return order


@dataclass
class NearestWalk:
    """What :func:`walk_nearest` tried."""

    #: ``{(i, j): passed}`` for every pair tried (i < j).
    outcome: dict = field(default_factory=dict)
    #: Pairs that passed their own tests but that the hand-eye rotation check rejected.
    rejected: set = field(default_factory=set)
    #: Tries made and the budget they came from.
    tried: int = 0
    budget: int = 0

    @property
    def spent(self) -> bool:
        return self.tried >= self.budget

    def short_views(self, order: dict, kept_pairs: list, k: int) -> list:
        """The views of ``order`` left with fewer than K of ``kept_pairs``: ``[(view, kept,
        tried), ...]``."""
        out = []
        for v in order:
            kept = sum(v in p for p in kept_pairs)
            if kept < k:
                out.append((v, kept, sum(v in p for p in self.outcome)))
        return out

    def note(self, order: dict, kept_pairs: list, k: int, names: list) -> Optional[str]:
        """One line naming the views left short of K kept pairs (None when none is)."""
        short = self.short_views(order, kept_pairs, k)
        if not short:
            return None
        return (f"pairs nearest:{k}: "
                + ", ".join(f"view {v} ({names[v]}) {kept} kept of {tried} tried" for v, kept, tried in short)
                + (f" (the budget of {self.budget} tries, {NEAREST_TRIES_PER_K * k} per view, was spent)"
                   if self.spent else " (every other view tried)")
                + "; a view without a kept pair takes no part")


def walk_nearest(order: dict, k: int, test_pair: Callable[[int, int], bool],
                 rejected_by_fit: Callable[[], Optional[set]],
                 progress: Optional[Callable[[int], object]] = None) -> NearestWalk:
    """The pairs of ``nearest:K``: each view of ``order`` (:func:`neighbour_order`) walks its
    other views nearest first and tries pairs (``test_pair(i, j)``, i < j, True where the pair
    passed its own tests) until K have passed; a pair tried for one view counts for the other
    when its turn comes.  Tries come from one budget of :data:`NEAREST_TRIES_PER_K` · K per view
    on average.  After each round ``rejected_by_fit()`` gives the pairs that the rotation-only
    hand-eye check rejects among those passed so far (None where no fit can be made); they do
    not count, and the views left short try their next nearest (at most
    :data:`NEAREST_ROUNDS` rounds; the caller's own check over the pairs has the last word).
    ``progress(round)``: a progress bar for that round (``step(text)``, ``close()``) or None."""
    walk = NearestWalk(budget=NEAREST_TRIES_PER_K * k * len(order))
    for rnd in range(NEAREST_ROUNDS):
        prog = progress(rnd) if progress is not None else None
        new = 0
        try:
            for v, near in order.items():
                good = 0
                for u, _ in near:
                    if good >= k:
                        break
                    key = (min(u, v), max(u, v))
                    if key not in walk.outcome:
                        if walk.spent:
                            break
                        walk.outcome[key] = bool(test_pair(*key))
                        walk.tried += 1
                        new += 1
                    good += walk.outcome[key] and key not in walk.rejected
                if prog is not None:
                    prog.step(f"{good} kept")
        finally:
            if prog is not None:
                prog.close()
        if not new:
            break
        now = rejected_by_fit()
        if now is None or now <= walk.rejected:
            break
        walk.rejected |= now
    return walk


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
    if nearest_k(s) is not None:
        raise ValueError("nearest:K pairs are chosen while matching (see neighbour_order)")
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
