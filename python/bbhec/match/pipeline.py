"""``bbhec match``: images + robot poses + intrinsics -> corr.npz (FORMAT.md, format_version 1).

Natural features: the file holds undistorted normalised image coordinates ``x1``/``x2`` (no
``K``).  Board mode (``--board``) with an OpenCV pinhole camera (4, 5 or 8 distortion
coefficients, what FORMAT.md's ``dist`` holds): the detected (distorted) corner pixels, with the
camera's ``K`` and ``dist``; otherwise (fisheye, 12 or 14 coefficients) normalised coordinates
as for natural features.  Board mode also writes the board keys (see :func:`_board_keys`):
``board_points`` (P, 3), the board's corners in its own frame in SQUARE units, which must be the
robot's, and ``board_uv`` (V, P, 2), where each view saw each corner (in the units of
``x1``/``x2``), NaN where not seen.  The file also holds the pairs
kept, ``T_base_gripper`` of every view, ``R_cam_rel`` (relative camera rotations, camera-j
directions to camera-i, for the solver's seed of ALGORITHM.md §5) and metadata keys that
``load_corr`` ignores: ``source``, ``match_mode``, ``image_files``, ``camera_matrix``,
``distortion_coefficients``, ``image_size``, ``match_options`` and ``match_summary`` (JSON),
and per correspondence ``match_score`` (Lowe ratio; 0 for board corners) and ``corner_id``
(board corner identity; -1 for natural features).

Natural features also get ``inlier_threshold_deg`` (FORMAT.md; ``bbhec solve`` removes what
cannot fit within it), see :func:`inlier_threshold_deg`.  Board corners carry identities, so they
have no wrong matches for a threshold to catch, and get none.

Every pair is checked against the robot (:mod:`.checks`): its camera rotation angle must equal
the robot's within ``--max-rotation-mismatch``, and, where a robust rotation-only hand-eye fit
over the pairs is justified, its whole relative rotation must agree with the robot's through
that fit within the same tolerance.  Pairs that fail are skipped and listed with both angles.
When most pairs fail the angle test and those that pass fit no hand-eye rotation, the images
are paired with the wrong poses and the match is refused (:func:`.checks.pairing_problem`);
when the angles agree but no hand-eye rotation fits, the other readings of the poses are fitted,
and a quaternion order that fits is named in a refusal (:func:`.checks.reading_problem`).
"""
from __future__ import annotations

import json
import os
import re
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Optional

import numpy as np

from ..camera import DIST_LENGTHS
from ..io import MIN_BOARD_POINTS, MIN_BOARD_VIEWS
from ._common import InputError, require_cv2
from .camera import Camera, load_camera
from .checks import (ANGLE_FAILED, fit_handeye_rotation, reading_problem, rejected_by_rotation_fit, robot_rotations,
                     wrong_pairing)
from .pairs import (DEFAULT_PAIRS, generated as generated_pairs, nearest_k, neighbour_order, walk_nearest,
                    robot_rotation_deg, select_pairs)
from .poses import load_poses

__all__ = ["IMAGE_EXTENSIONS", "list_images", "MatchOptions", "PairReport", "MatchResult", "MatchFailed", "match_images",
           "inlier_threshold_deg", "INLIER_THRESHOLD_FACTOR", "DEFAULT_MAX_ROTATION_MISMATCH_DEG"]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp")

#: Default ``--max-rotation-mismatch`` (degrees) per mode.  Natural features: 2°.  Measured
#: camera/robot rotation inconsistencies of correct pairs: koide_calib_a (this rig's robot is the
#: noisiest of the shared sets) SIFT pairs at most 0.9° in angle and 1.3° through the hand-eye
#: fit (most within 0.6°), board PnP at most 1.7° in angle; kuka_1 and the CS_synthetic sets
#: (PnP) at most 0.14°.  Wrong motions seen: 3.0-4.9° in angle (another koide image set),
#: 2.3-6.5° through the hand-eye fit (koide_calib_a, with various RANSAC and ratio settings).
#: Boards: 5°, since a board's corners are right even where its PnP rotation is off
#: (koide_calib_a: PnP 2.3° from the hand-eye fit on good corners); what the check must catch
#: there is a wrong corner labelling (a board symmetry: tens of degrees).
DEFAULT_MAX_ROTATION_MISMATCH_DEG = {"natural": 2.0, "board": 5.0}

#: ``inlier_threshold_deg = INLIER_THRESHOLD_FACTOR · ransac_px / focal`` (radians, written in
#: degrees); see :func:`inlier_threshold_deg`.
INLIER_THRESHOLD_FACTOR = 4.0


def inlier_threshold_deg(ransac_px: float, focal_px: float, factor: float = INLIER_THRESHOLD_FACTOR) -> float:
    """The angular inlier threshold written for natural features (degrees):
    ``factor · ransac_px / focal`` radians (defaults: 4 · 2 px / focal; 0.66° at koide's 698 px).

    **Pixels to the error of ALGORITHM.md §2.**  RANSAC keeps a match when its Sampson distance
    to the pair's essential matrix, in normalised (undistorted, z = 1) coordinates, is at most
    ``τ = ransac_px / focal``.  The §2 error is the angle by which *each* of the two rays must
    turn.  To first order it is ``|x_jᵀ E x_i| / (g_i + g_j)``, with ``g_i, g_j`` the gradient
    lengths of the epipolar constraint in the two images, while the Sampson distance is
    ``|x_jᵀ E x_i| / sqrt(g_i² + g_j²)``: so ``e`` is between ``1/√2`` of it (both points equally
    far from their epipolar lines: each ray turns half the point-line distance) and all of it,
    and a normalised distance ``d`` at an angle ``θ`` off the optical axis subtends at most ``d``
    radians (``d cos²θ`` radially).  A RANSAC inlier therefore has ``e ≤ τ`` radians under its
    own pair's motion (tests/test_match_checks.py checks this against the exact error: median
    ``e/τ`` 0.68).

    **The factor.**  The solver scores every pair under the one hand-eye motion ``X⁻¹ B X`` with
    the robot's measured ``B`` instead of the pair's own fit, so the robot's pose errors add to
    every correspondence of a pair.  A rotation inconsistency ``δ`` of a pair (what the pair
    checks measure) moves each ray by up to ``δ / 2``.  ``factor = 4`` allows ``3τ`` for it
    (0.49° at 2 px and 698 px: a rotation inconsistency near 1°; the pairs kept on
    koide_calib_a, the noisiest robot of the shared sets, are within 0.6° except one at 1.3°).
    Measured on the shared koide_calib_a images (SIFT, 2 px): at X_reference 4 of 1737 matches
    (0.2 %) exceed 0.66° (median 0.057°, 95th percentile 0.32°, 99th 0.55°), the certified L∞
    optimum of all matches is 0.40°, so a robust solve removes none of them; with 1 % random
    wrong matches added (0-1.8° at X_reference) it removes 10 of the 17 and 2 others.
    """
    return float(np.degrees(factor * float(ransac_px) / float(focal_px)))


def _natural_key(name: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name)]


def list_images(folder: str) -> list:
    """Image file names in ``folder`` (png/jpg/jpeg/bmp), sorted by name.

    Names whose order as text differs from their order with numbers read as numbers
    (``img10.png`` before ``img2.png``) are refused: the pose rows would silently be paired
    with the wrong images under one of the two readings.
    """
    if not os.path.isdir(folder):
        raise InputError(f"image folder {folder!r} does not exist or is not a folder", key="images")
    names = sorted(n for n in os.listdir(folder)
                   if n.lower().endswith(IMAGE_EXTENSIONS) and os.path.isfile(os.path.join(folder, n)))
    if not names:
        raise InputError(f"image folder {folder!r} holds no images ({', '.join(IMAGE_EXTENSIONS)})", key="images")
    nat = sorted(names, key=_natural_key)
    if nat != names:
        k = next(i for i in range(len(names)) if nat[i] != names[i])
        raise InputError(
            f"image names in {folder!r} sort differently as text and by number ({names[k]!r} vs {nat[k]!r}); "
            "zero-pad the numbers so that the pose rows map to the images unambiguously",
            key="images",
        )
    return names


@dataclass
class MatchOptions:
    """Parameters of a match run (CLI flags of the same names)."""

    pose_format: str = "matrix"
    units: str = "m"
    setup: str = "eye-in-hand"
    board: Optional[str] = None
    #: ``--pairs`` (pairs.py); None: :data:`DEFAULT_PAIRS` of the mode (``nearest:3`` for natural
    #: features, ``consecutive`` for boards).
    pairs: Optional[str] = None
    min_matches: int = 20
    min_rotation_deg: float = 1.0
    max_matches: int = 500
    ratio: float = 0.8
    #: Essential-matrix RANSAC threshold (Sampson distance, pixels at the mean focal length).
    #: 2 px: on koide_calib_a the Sampson distances of the matches to a pair's E spread well past
    #: 1 px (about 80 % of the genuine ones are within 1 px, 96 % within 2 px; wrong matches form
    #: a floor of about 40 per px over all pairs), and a match within 2 px of its epipolar line
    #: is not a gross error.  1 px keeps 1512 matches after the pair checks, 2 px 1737.  Match +
    #: solve (default refinement) at 0.5, 1, 1.5, 2, 3 px gave X 1.17°, 1.21°, 1.01°, 0.97°,
    #: 0.98° from X_reference (6-8 mm); with ``--refine-model pose-noise`` 0.95°, 1.00°, 0.90°,
    #: 0.31°, 1.27°: the rotation about the optical axis moves by tenths of a degree with the set
    #: of matches, so the choice rests on the distribution above, and 2 px is never worse than 1.
    ransac_px: float = 2.0
    max_features: int = 4000
    #: ``--max-rotation-mismatch`` in degrees; None: :data:`DEFAULT_MAX_ROTATION_MISMATCH_DEG`
    #: of the mode (2 for natural features, 5 for boards).
    max_rotation_mismatch_deg: Optional[float] = None
    seed: int = 0

    def rotation_tolerance_deg(self) -> float:
        """The rotation tolerance in effect (the option, or the mode's default)."""
        if self.max_rotation_mismatch_deg is not None:
            return float(self.max_rotation_mismatch_deg)
        return DEFAULT_MAX_ROTATION_MISMATCH_DEG["board" if self.board else "natural"]

    def pairs_in_effect(self) -> str:
        """The ``--pairs`` in effect (the option, or the mode's default)."""
        if self.pairs is not None:
            return str(self.pairs).strip()
        return DEFAULT_PAIRS["board" if self.board else "natural"]

    def check(self) -> None:
        nearest_k(self.pairs_in_effect())  # a malformed nearest:K names the flag
        if self.units not in ("m", "mm"):
            raise InputError(f"--units {self.units!r}: use m or mm", key="units")
        if self.setup not in ("eye-in-hand", "eye-to-hand"):
            raise InputError(f"--setup {self.setup!r}: use eye-in-hand or eye-to-hand", key="setup")
        for name, lo in (("min_matches", 5), ("max_matches", 5), ("max_features", 0)):
            v = getattr(self, name)
            if int(v) != v or v < lo:
                raise InputError(f"--{name.replace('_', '-')} must be an integer >= {lo}, got {v}", key=name)
        if self.max_matches < self.min_matches:
            raise InputError(f"--max-matches ({self.max_matches}) is below --min-matches ({self.min_matches})", key="max_matches")
        if not (0 < self.ratio <= 1):
            raise InputError(f"--ratio must be in (0, 1], got {self.ratio}", key="ratio")
        if not (self.ransac_px > 0):
            raise InputError(f"--ransac-px must be positive, got {self.ransac_px}", key="ransac_px")
        if not (0 <= self.min_rotation_deg < 180):
            raise InputError(f"--min-rotation-deg must be in [0, 180), got {self.min_rotation_deg}", key="min_rotation_deg")
        tol = self.max_rotation_mismatch_deg
        if tol is not None and not (isinstance(tol, (int, float)) and 0 < tol <= 180):
            raise InputError(f"--max-rotation-mismatch must be an angle in (0, 180] degrees, got {tol}",
                             key="max_rotation_mismatch_deg")


@dataclass
class PairReport:
    pair: tuple
    names: tuple
    matches: int = 0  # candidate matches (ratio + mutual) or common board corners
    kept: int = 0
    inlier_ratio: Optional[float] = None  # RANSAC inliers / candidates (natural features)
    rot_robot_deg: float = float("nan")
    rot_cam_deg: Optional[float] = None
    #: ∠(R_cam, R_Xᵀ R_B R_X) under the rotation-only hand-eye fit over the pairs (None when
    #: the fit was not made: too few pairs, or the pair failed an earlier test).
    rot_residual_deg: Optional[float] = None
    skipped: str = ""  # reason; empty when the pair is kept


class Progress:
    """Progress over a known number of steps: a tqdm bar when tqdm is installed and the stream
    is a terminal, else a plain line every ~10 % of the steps or 5 s."""

    def __init__(self, total: int, desc: str, enabled: bool, stream=None):
        self.total, self.desc, self.enabled = total, desc, enabled
        self.stream = stream if stream is not None else sys.stderr
        self.n = 0
        self.bar = None
        self.t_last = time.monotonic()
        self.n_last = 0
        isatty = getattr(self.stream, "isatty", None)
        if enabled and isatty is not None and isatty():
            try:
                from tqdm import tqdm  # type: ignore

                self.bar = tqdm(total=total, desc=desc, file=self.stream, leave=False, dynamic_ncols=True)
            except ImportError:
                self.bar = None

    def step(self, info: str = "") -> None:
        self.n += 1
        if not self.enabled:
            return
        if self.bar is not None:
            if info:
                self.bar.set_postfix_str(info, refresh=False)
            self.bar.update(1)
            return
        now = time.monotonic()
        if self.n == self.total or now - self.t_last >= 5.0 or (self.n - self.n_last) * 10 >= max(self.total, 1):
            print(f"{self.desc}: {self.n}/{self.total}" + (f" ({info})" if info else ""), file=self.stream, flush=True)
            self.t_last, self.n_last = now, self.n

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@dataclass
class MatchResult:
    arrays: dict
    reports: list
    view_notes: dict = field(default_factory=dict)  # view index -> note (not detected, ...)
    notes: list = field(default_factory=list)

    @property
    def n_pairs(self) -> int:
        return len(self.arrays.get("pairs", ()))

    def save(self, path: str) -> None:
        """Write the corr.npz (compressed; strings as numpy unicode, readable without pickle)."""
        d = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(d):
            raise InputError(f"--out {path!r}: folder {d!r} does not exist", key="out")
        tmp = path + ".tmp.npz"
        np.savez_compressed(tmp, **self.arrays)
        os.replace(tmp, path)

    def summary_table(self) -> str:
        rows = [("pair", "images", "matches", "kept", "inliers", "rot robot", "rot cam", "rot resid", "status")]
        for r in self.reports:
            rows.append((
                f"{r.pair[0]}-{r.pair[1]}",
                f"{r.names[0]} {r.names[1]}",
                str(r.matches),
                str(r.kept),
                "-" if r.inlier_ratio is None else f"{r.inlier_ratio:.2f}",
                f"{r.rot_robot_deg:.2f}°",
                "-" if r.rot_cam_deg is None else f"{r.rot_cam_deg:.2f}°",
                "-" if r.rot_residual_deg is None else f"{r.rot_residual_deg:.2f}°",
                "ok" if not r.skipped else "skipped: " + r.skipped,
            ))
        widths = [max(len(row[c]) for row in rows) for c in range(len(rows[0]) - 1)]
        lines = []
        for row in rows:
            lines.append("  ".join(cell.rjust(w) if 2 <= c <= 7 else cell.ljust(w) for c, (cell, w) in enumerate(zip(row, widths))) + "  " + row[-1])
        lines.append("rot robot/cam: the motion's rotation angles (equal for AX = XB); rot resid: camera rotation "
                     "vs the robot's through a rotation-only hand-eye fit over the pairs")
        kept = [r for r in self.reports if not r.skipped]
        n = sum(r.kept for r in kept)
        lines.append(f"{len(kept)} of {len(self.reports)} pairs kept, {n} correspondences")
        for v, note in sorted(self.view_notes.items()):
            lines.append(f"view {v}: {note}")
        lines.extend(self.notes)
        return "\n".join(lines)


class MatchFailed(InputError):
    """Too few usable pairs to write a solvable file; ``result`` holds the per-pair reports."""

    def __init__(self, message: str, result: MatchResult, key: str = "pairs"):
        super().__init__(message, key=key)
        self.result = result


#: A note is printed when the board's PnP positions spread more than this factor more (or less)
#: than the gripper's: SQUARE is then probably not in the robot's units (see
#: :func:`.board.square_scale_ratio`; m against mm is a factor 1000).
SQUARE_SCALE_WARN = 5.0


def _board_keys(spec, boards: list, reports: list, T: np.ndarray, setup: str, pixels: bool,
                names: list) -> tuple:
    """``(arrays, notes)``: the board keys of a board-mode file, or none (with a note saying why).

    ``board_uv`` has a row for every view of the file.  A view's corners are written when the
    board was detected and labelled there, except for a view none of whose pairs was kept while
    two or more were skipped for disagreeing with the robot's rotation: its robot pose, not its
    corners, is then the suspect, and the target-based solve would trust it (one failed pair
    does not say which of its two views is off).  Nothing is written
    for a chessboard without SQUARE (no metric size; SQUARE must be in the robot's units) or
    when fewer than ``MIN_BOARD_VIEWS`` views see ``MIN_BOARD_POINTS`` corners (``load_corr``
    would refuse the file).
    """
    from .board import board_observations, square_scale_ratio

    if not spec.has_square:
        return {}, [f"board keys not written: --board {spec.text} gives no SQUARE (append :SQUARE, the "
                    "square's side in the robot's units, for the target-based solve)"]
    kept = {v for r in reports if not r.skipped for v in r.pair}
    robot_off = np.zeros(len(boards), int)  # pairs of each view skipped by the rotation checks
    for r in reports:
        if r.skipped.startswith("rotation"):
            robot_off[list(r.pair)] += 1
    views = list(boards)
    notes = []
    for v in np.flatnonzero(robot_off >= 2):
        if v not in kept and views[v] is not None:
            views[v] = None
            notes.append(f"view {v}: {names[v]}: board corners left out of board_uv (every pair of the view "
                         "disagrees with the robot's rotation)")
    pts, uv = board_observations(views, spec, pixels)
    seen = np.isfinite(uv).all(axis=2).sum(axis=1)
    n_views = int(np.count_nonzero(seen >= MIN_BOARD_POINTS))
    if n_views < MIN_BOARD_VIEWS:
        notes.append(f"board keys not written: {n_views} view(s) see at least {MIN_BOARD_POINTS} corners; the "
                     f"target-based solve needs {MIN_BOARD_VIEWS}")
        return {}, notes
    unit = "pixels, with K/dist" if pixels else "normalised coordinates"
    notes.append(f"board keys: {len(pts)} points (SQUARE {spec.square:g} in the robot's units), seen in "
                 f"{n_views} of {len(uv)} views ({unit})")
    ratio = square_scale_ratio(views, T, setup)
    if ratio is not None and not (1.0 / SQUARE_SCALE_WARN <= ratio <= SQUARE_SCALE_WARN):
        notes.append(f"note: the board's PnP positions spread {ratio:.3g} times as far as the gripper's: is "
                     f"SQUARE ({spec.square:g}) in the unit of the robot translations? (a 1000 is mm against m)")
    return {"board_points": pts, "board_uv": uv}, notes


def _angle_deg(R: np.ndarray) -> float:
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.degrees(np.arctan2(0.5 * np.linalg.norm(w), 0.5 * (np.trace(R) - 1.0))))


def _read_gray(cv2, folder: str, name: str, camera: Camera) -> np.ndarray:
    path = os.path.join(folder, name)
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(f"image {path!r} cannot be read as an image", key="images")
    if camera.width is not None and (img.shape[1], img.shape[0]) != (camera.width, camera.height):
        raise InputError(
            f"image {name!r} is {img.shape[1]}x{img.shape[0]} but {camera.path} says {camera.width}x{camera.height}",
            key="image_width",
        )
    return img


def match_images(
    images_dir: str,
    poses_path: str,
    camera_path: str,
    options: Optional[MatchOptions] = None,
    progress: bool = True,
    stream=None,
) -> MatchResult:
    """Run the whole match (see the module docstring); raises InputError / MissingOpenCV."""
    opt = options or MatchOptions()
    opt.check()
    board_spec = None
    if opt.board:
        from .board import parse_board_spec

        board_spec = parse_board_spec(opt.board)
    names = list_images(images_dir)
    T, pose_notes = load_poses(poses_path, opt.pose_format)
    if len(T) != len(names):
        raise InputError(
            f"{poses_path} has {len(T)} poses but {images_dir!r} has {len(names)} images (one pose per image, in file-name order)",
            key="poses",
        )
    camera = load_camera(camera_path)
    cv2 = require_cv2()
    cv2.setRNGSeed(int(opt.seed))
    V = len(names)
    view_notes: dict = {}

    # Per-view detection.
    feats: list = [None] * V
    boards: list = [None] * V
    prog = Progress(V, "match: views", progress, stream)
    try:
        for v, name in enumerate(names):
            gray = _read_gray(cv2, images_dir, name, camera)
            if board_spec is None:
                from .features import detect_features

                f = detect_features(gray, opt.max_features)
                f.norm = camera.undistort(f.uv)
                feats[v] = f
                prog.step(f"{len(f.uv)} keypoints")
            else:
                from .board import detect_board

                bv = detect_board(gray, board_spec, camera)
                if bv is None:
                    view_notes[v] = f"{name}: board not detected"
                boards[v] = bv
                prog.step("board found" if bv is not None else "no board")
    finally:
        prog.close()
    if board_spec is not None and board_spec.kind == "chessboard":
        from .board import canonicalise_chessboards

        before = list(boards)
        boards = canonicalise_chessboards(boards, T[:, :3, :3])
        for v in range(V):
            if before[v] is not None and boards[v] is None:
                view_notes[v] = f"{names[v]}: {before[v].note}"
    if board_spec is not None:
        for v in range(V):
            if boards[v] is not None and boards[v].note:
                view_notes[v] = f"{names[v]}: {boards[v].note}"
    usable = [True] * V if board_spec is None else [b is not None for b in boards]
    if board_spec is not None and sum(usable) < 2 and generated_pairs(opt.pairs_in_effect()):
        found = [names[v] for v in range(V) if usable[v]]
        raise InputError(
            f"--board {board_spec.text}: the board is usable in {len(found)} of {V} images"
            + (f" ({', '.join(found)})" if found else "")
            + "; check COLSxROWS (inner corners for a chessboard, squares for ChArUco) and the images",
            key="board",
        )
    pairs_spec = opt.pairs_in_effect()
    k_nearest = nearest_k(pairs_spec)
    cand = None if k_nearest is not None else select_pairs(pairs_spec, names, usable, T)
    # Board corners are written as detected pixels with K/dist where FORMAT.md can express the
    # camera model; the matcher's own checks below use the normalised coordinates either way.
    pixels = board_spec is not None and camera.model == "pinhole" and camera.dist.size in DIST_LENGTHS

    reports: list = []
    passed: list = []  # (report, R_rel, x1, x2, score, corner ids) of pairs that pass the per-pair tests
    X1, X2, PI, SCORE, CID, PAIRS, RREL = [], [], [], [], [], [], []
    thr = opt.ransac_px / camera.focal
    tol = opt.rotation_tolerance_deg()

    def test_pair(i: int, j: int) -> bool:
        """Runs the per-pair tests of (i, j); appends its report (and, where it passes, its
        data to ``passed``); True where it passed."""
        rep = PairReport(pair=(i, j), names=(names[i], names[j]))
        reports.append(rep)
        rep.rot_robot_deg = robot_rotation_deg(T, i, j)
        if rep.rot_robot_deg < opt.min_rotation_deg:
            rep.skipped = f"robot rotation {rep.rot_robot_deg:.2f}° < --min-rotation-deg {opt.min_rotation_deg:g}"
            return False
        if board_spec is None:
            from .features import essential_filter, match_descriptors

            idx, ratio = match_descriptors(feats[i].desc, feats[j].desc, opt.ratio)
            rep.matches = len(idx)
            if len(idx) < opt.min_matches:
                rep.skipped = f"{len(idx)} matches < --min-matches {opt.min_matches}"
                return False
            n1 = feats[i].norm[idx[:, 0]]
            n2 = feats[j].norm[idx[:, 1]]
            pm = essential_filter(n1, n2, thr, seed=opt.seed)
            if pm.R is None:
                rep.skipped = pm.reason
                return False
            inl = np.flatnonzero(pm.inliers)
            rep.inlier_ratio = len(inl) / len(idx)
            R_rel = pm.R.T  # recoverPose: camera-i -> camera-j; FORMAT.md wants camera-j -> camera-i
            # Most self-consistent first (Sampson distance to the recovered model).
            keep = inl[np.argsort(pm.residual[inl], kind="stable")[: opt.max_matches]]
            x1, x2, score = n1[keep], n2[keep], ratio[keep]
            cid = np.full(len(keep), -1, np.int64)
            n_good = len(inl)
        else:
            bi, bj = boards[i], boards[j]
            if bi is None or bj is None:
                rep.skipped = "board not detected in " + " and ".join(
                    names[v] for v, b in ((i, bi), (j, bj)) if b is None)
                return False
            vi = np.ones(len(bi.ids), bool) if bi.valid is None else bi.valid
            vj = np.ones(len(bj.ids), bool) if bj.valid is None else bj.valid
            common, ia, ja = np.intersect1d(bi.ids[vi], bj.ids[vj], return_indices=True)
            rep.matches = len(common)
            x1, x2 = (bi.uv[vi][ia], bj.uv[vj][ja]) if pixels else (bi.norm[vi][ia], bj.norm[vj][ja])
            score = np.zeros(len(common))
            cid = common.astype(np.int64)
            R_rel = bi.R_cam_board @ bj.R_cam_board.T  # camera-j -> board -> camera-i
            n_good = len(common)
            if len(common) > opt.max_matches:
                # Keep a spread-out subset (every k-th corner id) rather than one corner of the board.
                sel = np.round(np.linspace(0, len(common) - 1, opt.max_matches)).astype(int)
                x1, x2, score, cid = x1[sel], x2[sel], score[sel], cid[sel]
        rep.rot_cam_deg = _angle_deg(R_rel)
        if n_good < opt.min_matches:
            rep.skipped = f"{n_good} {'inliers' if board_spec is None else 'common corners'} < --min-matches {opt.min_matches}"
            return False
        mism = abs(rep.rot_cam_deg - rep.rot_robot_deg)
        if mism > tol:
            # A = X⁻¹ B X: the camera's rotation angle must equal the gripper's (checks.py).
            # The mismatch is a lower bound of the rotation error: the essential matrix (or
            # PnP) found a wrong motion, or the robot poses of the pair are off.
            rep.skipped = (f"{ANGLE_FAILED} by {mism:.2f}° > --max-rotation-mismatch {tol:g}° "
                           f"(camera {rep.rot_cam_deg:.2f}°, robot {rep.rot_robot_deg:.2f}°)")
            return False
        passed.append((rep, R_rel, x1, x2, score, cid))
        return True

    if k_nearest is None:
        prog = Progress(len(cand), "match: pairs", progress, stream)
        try:
            for (i, j) in cand:
                ok = test_pair(i, j)
                prog.step(f"{len(passed[-1][2])} matches" if ok else "")
        finally:
            prog.close()
    else:
        # Each view's nearest views in robot rotation, tried in that order until K pairs passed,
        # in rounds that leave out the pairs the rotation-only hand-eye fit rejects (pairs.py;
        # the fit below has the last word).
        order = neighbour_order(T, usable, opt.min_rotation_deg)

        def rejected_by_fit():
            return rejected_by_rotation_fit([c[0].pair for c in passed], [c[1] for c in passed], T, opt.setup,
                                            tol, seed=opt.seed)

        # (Progress for the first round only: the later ones try the few views left short.)
        walk = walk_nearest(order, k_nearest, test_pair, rejected_by_fit,
                            lambda rnd: Progress(len(order), f"match: pairs (the {k_nearest} nearest per view)",
                                                 progress and rnd == 0, stream))
        outcome = walk.outcome
        order_ix = {p: n for n, p in enumerate(sorted(outcome))}
        # Reports and pairs in (i, j) order, as the other modes give them.
        reports.sort(key=lambda r: order_ix[tuple(r.pair)])
        passed.sort(key=lambda c: order_ix[tuple(c[0].pair)])

    # The whole relative rotation against the robot's, through a robust rotation-only hand-eye
    # fit over the pairs that passed (checks.py; applied only where the fit is justified).
    notes: list = []
    reading = None
    if passed:
        R_cam = np.stack([c[1] for c in passed])
        fit = fit_handeye_rotation(R_cam, robot_rotations(T, [c[0].pair for c in passed], opt.setup), tol,
                                   seed=opt.seed)
        if fit.R_X is None:
            notes.append(f"hand-eye rotation check {fit.note}")
            reading = reading_problem(R_cam, [c[0].pair for c in passed], T, opt.setup, opt.pose_format,
                                      lambda fmt: load_poses(poses_path, fmt)[0], fit, tol, seed=opt.seed)
        else:
            for k, c in enumerate(passed):
                rep = c[0]
                rep.rot_residual_deg = float(fit.residual_deg[k])
                if not fit.consistent[k]:
                    rep.skipped = (f"rotation {rep.rot_residual_deg:.2f}° from the robot's through the hand-eye "
                                   f"rotation fitted to the pairs > --max-rotation-mismatch {tol:g}° "
                                   f"(camera {rep.rot_cam_deg:.2f}°, robot {rep.rot_robot_deg:.2f}°)")
    for rep, R_rel, x1, x2, score, cid in passed:
        if rep.skipped:
            continue
        rep.kept = len(x1)
        m = len(PAIRS)
        PAIRS.append(rep.pair)
        RREL.append(R_rel)
        X1.append(x1)
        X2.append(x2)
        SCORE.append(score)
        CID.append(cid)
        PI.append(np.full(len(x1), m, np.int64))

    if k_nearest is not None:
        line = walk.note(order, [tuple(p) for p in PAIRS], k_nearest, names)
        if line:
            notes.append(line)
    mode = "sift" if board_spec is None else board_spec.text
    params = asdict(opt)
    params["max_rotation_mismatch_deg"] = tol
    params["pairs"] = pairs_spec
    extra_arrays = {}
    if board_spec is None:
        thr_deg = inlier_threshold_deg(opt.ransac_px, camera.focal)
        extra_arrays["inlier_threshold_deg"] = np.array(thr_deg, dtype=np.float64)
        params["inlier_threshold_deg"] = thr_deg
        params["inlier_threshold_factor"] = INLIER_THRESHOLD_FACTOR
        notes.append(f"inlier_threshold_deg {thr_deg:.3f}° written for bbhec solve "
                     f"({INLIER_THRESHOLD_FACTOR:g} x --ransac-px {opt.ransac_px:g} px / focal {camera.focal:.1f} px)")
    if board_spec is not None:
        board_arrays, board_notes = _board_keys(board_spec, boards, reports, T, opt.setup, pixels, names)
        extra_arrays.update(board_arrays)
        notes.extend(board_notes)
    if pixels:
        extra_arrays["K"] = camera.K.copy()
        extra_arrays["dist"] = camera.dist.astype(np.float64).reshape(-1)
    summary = [asdict(r) for r in reports]
    arrays = {
        "format_version": np.array(1, dtype=np.int64),
        "T_base_gripper": np.ascontiguousarray(T, dtype=np.float64),
        "pairs": np.asarray(PAIRS, dtype=np.int64).reshape(-1, 2),
        "x1": np.concatenate(X1).astype(np.float64) if X1 else np.zeros((0, 2)),
        "x2": np.concatenate(X2).astype(np.float64) if X2 else np.zeros((0, 2)),
        "pair_index": np.concatenate(PI) if PI else np.zeros(0, np.int64),
        "R_cam_rel": np.asarray(RREL, dtype=np.float64).reshape(-1, 3, 3),
        "setup": np.array(opt.setup),
        "units": np.array(opt.units),
        "source": np.array(os.path.abspath(images_dir)),
        "match_mode": np.array(mode),
        "image_files": np.array(names),
        "camera_matrix": camera.K.copy(),
        "distortion_coefficients": camera.dist.copy(),
        "distortion_model": np.array(camera.model),
        "image_size": np.array([camera.width or 0, camera.height or 0], dtype=np.int64),
        "match_score": np.concatenate(SCORE).astype(np.float64) if SCORE else np.zeros(0),
        "corner_id": np.concatenate(CID) if CID else np.zeros(0, np.int64),
        "match_options": np.array(json.dumps(params, allow_nan=False)),
        "match_summary": np.array(json.dumps(summary, default=float)),
        **extra_arrays,
    }
    reading_refusal = None
    if reading is not None:
        # Told apart by the translations where two readings' rotations fit (conventions.py).
        from ..conventions import reading_verdict

        reading_refusal, reading_note = reading_verdict(reading, arrays, opt.pose_format)
        if reading_note:
            notes.append(reading_note)
    result = MatchResult(arrays=arrays, reports=reports, view_notes=view_notes, notes=list(pose_notes) + notes)
    wrong = wrong_pairing(reports, len(passed), fit if passed else None)
    if wrong:
        raise MatchFailed(wrong, result, key="poses")
    if reading_refusal:
        raise MatchFailed(reading_refusal, result, key="pose_format")
    if len(PAIRS) < 2:
        reasons = "; ".join(f"{r.pair[0]}-{r.pair[1]}: {r.skipped}" for r in reports if r.skipped)[:300]
        raise MatchFailed(
            f"only {len(PAIRS)} of {len(reports)} pairs are usable (a solve needs at least 2 motions)"
            + (f": {reasons}" if reasons else ""),
            result,
        )
    return result
