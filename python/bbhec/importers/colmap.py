"""``bbhec import colmap``: a COLMAP sparse model + robot poses -> corr.npz.

The model (``cameras``, ``images``, ``points3D``, binary ``.bin`` or text ``.txt``, as COLMAP's
mapper or pycolmap writes it) is read with pycolmap (extra ``bbhec[import]``).

* **Views**: the model's registered images that have a robot pose, in name order (or time order
  with ``pair_by="timestamp"``).  Robot poses are paired with images **by name**: a pose file
  whose rows start with the image name (``000.jpg, 16 numbers`` or ``name x y z q...``), or rows
  in the sorted order of the images of ``images_dir`` (as ``bbhec match``), or, without either,
  of the model's own images when it holds one image per pose row; or **by timestamp**: rows
  start with a time in seconds, each image's time is the first number in its file name (unit
  ``image_time_unit``), and its pose is interpolated between the rows around it (slerp + lerp);
  images outside the rows' time range are skipped (and counted in the notes).
* **Motions** (``pairs``, as ``bbhec match --pairs``): by default ``nearest:3``, each view with
  the 3 views nearest to it in robot rotation whose pairs pass the checks below
  (:func:`bbhec.match.pairs.walk_nearest`).  Measured on pycolmap's reconstructions of koide's
  rig (all other defaults; distances of X to the refined 2D-2D X of the same set's board
  corners): koide_calib_a 0.31° / 2.5 mm (consecutive views 0.44° / 1.9 mm; from X_reference
  0.89° / 6.6 mm against 1.00° / 8.3 mm), calib_b 0.20° / 0.9 mm (consecutive 0.48° / 9.8 mm).
* **Correspondences** of a motion are the model's 3D points whose track holds both images: the two observations,
  undistorted with the camera model, as normalised coordinates.  At most ``max_matches`` per
  motion, those with the smallest mean reprojection error first.
* ``R_cam_rel`` from the model's camera poses (``R_i R_jᵀ``, ``R`` = cam_from_world).  Each
  motion passes the checks of ``bbhec match`` (:mod:`bbhec.match.checks`): its camera rotation
  angle must equal the robot's within ``max_rotation_mismatch_deg`` (a wrong pairing of images
  and poses shows up here), and so must its whole rotation through a robust rotation-only
  hand-eye fit; motions that fail are skipped and listed.  Where more motions fail the angle
  test than pass it and those that pass fit no hand-eye rotation, the import is refused (the
  pairing of images and poses is wrong, and the motions that pass agree by chance); so is a
  quaternion order that the poses fit only read the other way (:mod:`bbhec.match.checks`).
* ``inlier_threshold_deg`` as ``bbhec match`` writes it (:func:`bbhec.match.pipeline.inlier_threshold_deg`,
  ``4 · inlier_px / focal``), for ``bbhec solve``'s outlier removal.

**Camera models.** Supported are those with an exact OpenCV equivalent, which the file records
as ``camera_matrix`` / ``distortion_coefficients`` / ``distortion_model`` (OpenCV pixel
convention: COLMAP's principal point is shifted by −0.5 px, COLMAP putting the first pixel's
centre at 0.5): ``SIMPLE_PINHOLE``, ``PINHOLE``, ``SIMPLE_RADIAL``, ``RADIAL``, ``OPENCV``,
``FULL_OPENCV`` (OpenCV's pinhole model) and ``SIMPLE_RADIAL_FISHEYE``, ``RADIAL_FISHEYE``,
``OPENCV_FISHEYE`` (``cv2.fisheye``).  Others (``FOV``, ``THIN_PRISM_FISHEYE``,
``RAD_TAN_THIN_PRISM_FISHEYE``, ``SIMPLE_DIVISION``, ``DIVISION``, ``SIMPLE_FISHEYE``,
``FISHEYE``, ``EUCM``, ``EQUIRECTANGULAR``, ...) are refused; undistort the model first
(``colmap image_undistorter`` writes a ``PINHOLE`` model) or reconstruct with ``OPENCV``.
The views must share one camera (hand-eye calibration is of one camera).

Extra keys (``load_corr`` ignores them): ``source`` (the model folder), ``image_files``,
``colmap_camera_model``, ``colmap_camera_params``, ``colmap_image_ids``, ``colmap_point3D_id``
(per correspondence), ``match_mode`` (``"colmap"``), ``match_options`` / ``match_summary`` (JSON),
besides ``camera_matrix``, ``distortion_coefficients``, ``distortion_model``, ``image_size``.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import asdict, dataclass, field, replace
from typing import Optional

import numpy as np

from ..errors import InputError
from ._common import require

__all__ = ["ColmapOptions", "ColmapImport", "SUPPORTED_MODELS", "camera_from_colmap", "import_colmap"]

#: COLMAP model -> (OpenCV model, function params -> (fx, fy, cx, cy, dist)).
SUPPORTED_MODELS = {
    "SIMPLE_PINHOLE": ("pinhole", lambda p: (p[0], p[0], p[1], p[2], [0, 0, 0, 0, 0])),
    "PINHOLE": ("pinhole", lambda p: (p[0], p[1], p[2], p[3], [0, 0, 0, 0, 0])),
    "SIMPLE_RADIAL": ("pinhole", lambda p: (p[0], p[0], p[1], p[2], [p[3], 0, 0, 0, 0])),
    "RADIAL": ("pinhole", lambda p: (p[0], p[0], p[1], p[2], [p[3], p[4], 0, 0, 0])),
    "OPENCV": ("pinhole", lambda p: (p[0], p[1], p[2], p[3], [p[4], p[5], p[6], p[7], 0])),
    "FULL_OPENCV": ("pinhole", lambda p: (p[0], p[1], p[2], p[3], list(p[4:12]))),
    "SIMPLE_RADIAL_FISHEYE": ("fisheye", lambda p: (p[0], p[0], p[1], p[2], [p[3], 0, 0, 0])),
    "RADIAL_FISHEYE": ("fisheye", lambda p: (p[0], p[0], p[1], p[2], [p[3], p[4], 0, 0])),
    "OPENCV_FISHEYE": ("fisheye", lambda p: (p[0], p[1], p[2], p[3], list(p[4:8]))),
}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


@dataclass
class ColmapOptions:
    """Parameters of a COLMAP import (CLI flags of the same names)."""

    pose_format: str = "matrix"
    pair_by: str = "name"
    images_dir: Optional[str] = None
    image_time_unit: str = "s"
    units: str = "m"
    setup: str = "eye-in-hand"
    pairs: str = "nearest:3"
    min_matches: int = 20
    min_rotation_deg: float = 1.0
    max_matches: int = 500
    inlier_px: float = 2.0
    max_rotation_mismatch_deg: float = 2.0
    camera_id: Optional[int] = None
    seed: int = 0


@dataclass
class ColmapImport:
    arrays: dict
    reports: list  # bbhec.match.PairReport per candidate motion
    notes: list = field(default_factory=list)

    def summary_table(self) -> str:
        from ..match.pipeline import MatchResult

        return MatchResult(arrays=self.arrays, reports=self.reports, notes=self.notes).summary_table()


def camera_from_colmap(cam, where: str = "model"):
    """A pycolmap camera -> :class:`bbhec.match.Camera` (OpenCV pixel convention); InputError
    for models without an exact OpenCV equivalent."""
    from ..match import Camera

    name = cam.model.name if hasattr(cam.model, "name") else str(cam.model)
    if name not in SUPPORTED_MODELS:
        raise InputError(f"{where}: camera {cam.camera_id} uses COLMAP camera model {name}, which bbhec import does "
                         f"not support (supported: {', '.join(SUPPORTED_MODELS)}); undistort the model first "
                         "(colmap image_undistorter writes PINHOLE) or reconstruct with OPENCV", key="camera_model")
    kind, conv = SUPPORTED_MODELS[name]
    fx, fy, cx, cy, dist = conv([float(v) for v in np.asarray(cam.params, float)])
    K = np.array([[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]])
    return Camera(K=K, dist=np.asarray(dist, float), model=kind, width=int(cam.width), height=int(cam.height),
                  path=f"{where} camera {cam.camera_id} ({name})")


_NUM = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?$")


def _read_keyed_rows(path: str) -> tuple:
    """Rows of a CSV whose first column is a key (an image name or a time): ``(keys, rows)``;
    ``keys`` is None when the first column is numeric on no row (a plain pose file)."""
    if not os.path.isfile(path):
        raise InputError(f"pose file {path!r} does not exist", key="poses")
    keys, rows = [], []
    with open(path, "r", encoding="utf-8") as f:
        for lineno, raw in enumerate(f, 1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            toks = [t for t in re.split(r"[,;\s]+", line) if t]
            nums = [t for t in toks[1:] if _NUM.match(t)]
            if len(nums) != len(toks) - 1:
                if not rows:
                    continue  # a header line of column names
                raise InputError(f"{path}: line {lineno} is not a key followed by numbers: {line[:60]!r}", key="poses")
            keys.append(toks[0])
            rows.append(([float(t) for t in toks[1:]], lineno))
    return keys, rows


def _image_time(name: str, unit: str) -> Optional[float]:
    m = re.search(r"\d+(?:\.\d+)?", os.path.basename(name))
    return None if m is None else float(m.group(0)) * TIME_UNITS[unit]


def _pair_poses(model_names: list, opt: ColmapOptions, poses: str) -> tuple:
    """``{model image name: T_base_gripper}`` and notes."""
    from ..match import list_images, load_poses
    from ..match.poses import rows_to_poses

    notes: list = []
    if opt.pair_by == "timestamp":
        from .interpolate import PoseTrack

        keys, rows = _read_keyed_rows(poses)
        if not rows:
            raise InputError(f"{poses}: no pose rows", key="poses")
        try:
            t = np.array([float(k) for k in keys])
        except ValueError:
            raise InputError(f"{poses}: --pair-by timestamp needs rows that start with a time in seconds", key="poses") from None
        T, pnotes = rows_to_poses(rows, opt.pose_format, where=poses)
        track = PoseTrack(t, T)
        out, outside, untimed = {}, [], []
        for n in model_names:
            ti = _image_time(n, opt.image_time_unit)
            if ti is None:
                untimed.append(n)
            elif not track.inside(ti):
                outside.append(n)
            else:
                out[n] = track.at(ti)[0]
        if untimed:
            raise InputError(f"--pair-by timestamp: image name {untimed[0]!r} holds no number to read a time from",
                             key="pair_by")
        if outside:
            notes.append(f"{len(outside)} images lie outside the poses' time range "
                         f"[{track.t_min:.6f}, {track.t_max:.6f}] s and are not used (e.g. {outside[0]})")
        return out, notes + list(pnotes)
    if opt.pair_by != "name":
        raise InputError(f"--pair-by {opt.pair_by!r}: use name or timestamp", key="pair_by")
    keys, rows = _read_keyed_rows(poses) if not poses.lower().endswith(".json") else (None, None)
    if keys and not all(_NUM.match(k) for k in keys):
        T, pnotes = rows_to_poses(rows, opt.pose_format, where=poses)
        by = {}
        for k, Tk in zip(keys, T):
            by[k] = Tk
            by.setdefault(os.path.basename(k), Tk)
        out = {n: by.get(n, by.get(os.path.basename(n))) for n in model_names}
        missing = [n for n, v in out.items() if v is None]
        if missing:
            notes.append(f"{len(missing)} model images have no row in {poses} and are not used (e.g. {missing[0]})")
        return {n: v for n, v in out.items() if v is not None}, notes + list(pnotes)
    T, pnotes = load_poses(poses, opt.pose_format)
    if opt.images_dir:
        names = list_images(opt.images_dir)
        src = f"{opt.images_dir!r}"
    else:
        names = sorted(model_names)
        src = "the model"
    if len(names) != len(T):
        raise InputError(f"{poses} has {len(T)} poses but {src} has {len(names)} images; pass --images DIR (the "
                         "image folder, one pose row per image in file-name order) or start each row with the "
                         "image name", key="poses")
    by = dict(zip(names, T))
    out = {n: by.get(n, by.get(os.path.basename(n))) for n in model_names}
    missing = [n for n, v in out.items() if v is None]
    if missing:
        raise InputError(f"model image {missing[0]!r} is not among the images of {src}", key="images")
    return out, list(pnotes)


def import_colmap(model_dir: str, poses: str, opt: Optional[ColmapOptions] = None) -> ColmapImport:
    """Run the import (see the module docstring); raises InputError / MissingDependency."""
    from ..match.checks import (ANGLE_FAILED, fit_handeye_rotation, reading_problem, rejected_by_rotation_fit,
                                robot_rotations, wrong_pairing)
    from ..match.pairs import nearest_k, neighbour_order, robot_rotation_deg, select_pairs, walk_nearest
    from ..match.pipeline import PairReport, _angle_deg, inlier_threshold_deg

    opt = opt or ColmapOptions()
    pycolmap = require("pycolmap", "pycolmap", "bbhec import colmap")
    if opt.units not in ("m", "mm"):
        raise InputError(f"--units {opt.units!r}: use m or mm", key="units")
    if opt.setup not in ("eye-in-hand", "eye-to-hand"):
        raise InputError(f"--setup {opt.setup!r}: use eye-in-hand or eye-to-hand", key="setup")
    if opt.image_time_unit not in TIME_UNITS:
        raise InputError(f"--image-time-unit {opt.image_time_unit!r}: use one of {', '.join(TIME_UNITS)}",
                         key="image_time_unit")
    if not os.path.isdir(model_dir):
        raise InputError(f"COLMAP model folder {model_dir!r} does not exist", key="model")
    have = set(os.listdir(model_dir))
    for ext in (".bin", ".txt"):
        if {f"cameras{ext}", f"images{ext}", f"points3D{ext}"} <= have:
            break
    else:
        raise InputError(f"{model_dir!r} is not a COLMAP sparse model (no cameras, images and points3D .bin or "
                         ".txt; a mapper's output holds one per numbered subfolder, e.g. sparse/0)", key="model")
    try:
        rec = pycolmap.Reconstruction(model_dir)
    except Exception as exc:
        raise InputError(f"COLMAP model {model_dir!r} cannot be read: {exc}", key="model") from None

    images = {iid: im for iid, im in rec.images.items() if im.has_pose}
    if opt.camera_id is not None:
        images = {iid: im for iid, im in images.items() if im.camera_id == opt.camera_id}
    if len(images) < 3:
        raise InputError(f"COLMAP model {model_dir!r} has {len(images)} registered images"
                         + (f" of camera {opt.camera_id}" if opt.camera_id is not None else "") + " (at least 3 needed)",
                         key="model")
    cam_ids = sorted({im.camera_id for im in images.values()})
    if len(cam_ids) > 1:
        raise InputError(f"COLMAP model {model_dir!r} has {len(cam_ids)} cameras (ids {cam_ids}) among its registered "
                         "images; bbhec calibrates one camera: pass --camera-id", key="camera_id")
    cam = rec.cameras[cam_ids[0]]
    camera = camera_from_colmap(cam, f"COLMAP model {model_dir!r}")
    name_of = {iid: im.name for iid, im in images.items()}
    T_of, notes = _pair_poses(list(name_of.values()), opt, poses)
    views = [iid for iid in images if name_of[iid] in T_of]
    if opt.pair_by == "timestamp":
        views.sort(key=lambda i: (_image_time(name_of[i], opt.image_time_unit), name_of[i]))
    else:
        views.sort(key=lambda i: name_of[i])
    if len(views) < 3:
        raise InputError(f"{len(views)} registered images of {model_dir!r} have a robot pose (at least 3 needed)",
                         key="poses")
    names = [name_of[i] for i in views]
    T = np.stack([T_of[n] for n in names])
    R_w = [images[i].cam_from_world().rotation.matrix() if callable(images[i].cam_from_world)
           else images[i].cam_from_world.rotation.matrix() for i in views]
    obs = []
    for i in views:
        d = {}
        for p in images[i].points2D:
            if p.has_point3D():
                d[int(p.point3D_id)] = np.asarray(p.xy, float)
        obs.append(d)
    err = {int(pid): float(p.error) for pid, p in rec.points3D.items()}

    reports, passed = [], []
    tol = float(opt.max_rotation_mismatch_deg)

    def test_pair(i: int, j: int) -> bool:
        """The per-pair checks of (i, j): its report, and its data in ``passed`` where it passes."""
        rep = PairReport(pair=(i, j), names=(names[i], names[j]))
        reports.append(rep)
        rep.rot_robot_deg = robot_rotation_deg(T, i, j)
        common = sorted(set(obs[i]) & set(obs[j]), key=lambda pid: (err.get(pid, np.inf), pid))
        rep.matches = len(common)
        R_rel = R_w[i] @ R_w[j].T  # camera-j -> world -> camera-i
        rep.rot_cam_deg = _angle_deg(R_rel)
        if rep.rot_robot_deg < opt.min_rotation_deg:
            rep.skipped = f"robot rotation {rep.rot_robot_deg:.2f}° < --min-rotation-deg {opt.min_rotation_deg:g}"
        elif len(common) < opt.min_matches:
            rep.skipped = f"{len(common)} common 3D points < --min-matches {opt.min_matches}"
        elif abs(rep.rot_cam_deg - rep.rot_robot_deg) > tol:
            rep.skipped = (f"{ANGLE_FAILED} by {abs(rep.rot_cam_deg - rep.rot_robot_deg):.2f}° > "
                           f"--max-rotation-mismatch {tol:g}° (camera {rep.rot_cam_deg:.2f}°, robot "
                           f"{rep.rot_robot_deg:.2f}°): is each image paired with its own pose?")
        else:
            keep = common[: opt.max_matches]
            uv1 = np.stack([obs[i][p] for p in keep]) - 0.5  # COLMAP -> OpenCV pixel centres
            uv2 = np.stack([obs[j][p] for p in keep]) - 0.5
            passed.append((rep, R_rel, camera.undistort(uv1), camera.undistort(uv2), np.asarray(keep, np.int64)))
            return True
        return False

    k_nearest = nearest_k(opt.pairs)
    if k_nearest is None:
        for (i, j) in select_pairs(opt.pairs, names, [True] * len(names), T):
            test_pair(i, j)
    else:
        # As bbhec match: each view with its K nearest views in robot rotation whose pairs pass
        # (match/pairs.py), leaving out those the rotation-only hand-eye fit rejects.
        order = neighbour_order(T, [True] * len(names), opt.min_rotation_deg)

        def rejected_by_fit():
            return rejected_by_rotation_fit([c[0].pair for c in passed], [c[1] for c in passed], T, opt.setup,
                                            tol, seed=opt.seed)

        walk = walk_nearest(order, k_nearest, test_pair, rejected_by_fit)
        reports.sort(key=lambda r: tuple(r.pair))
        passed.sort(key=lambda c: tuple(c[0].pair))
    reading = None
    if passed:
        fit = fit_handeye_rotation(np.stack([c[1] for c in passed]),
                                   robot_rotations(T, [c[0].pair for c in passed], opt.setup), tol, seed=opt.seed)
        if fit.R_X is None:
            notes.append(f"hand-eye rotation check {fit.note}")

            def reload(fmt):
                again, _ = _pair_poses(list(name_of.values()), replace(opt, pose_format=fmt), poses)
                return np.stack([again[n] for n in names])

            reading = reading_problem(np.stack([c[1] for c in passed]), [c[0].pair for c in passed], T, opt.setup,
                                      opt.pose_format, reload, fit, tol, seed=opt.seed)
        else:
            for k, c in enumerate(passed):
                c[0].rot_residual_deg = float(fit.residual_deg[k])
                if not fit.consistent[k]:
                    c[0].skipped = (f"rotation {c[0].rot_residual_deg:.2f}° from the robot's through the hand-eye "
                                    f"rotation fitted to the motions > --max-rotation-mismatch {tol:g}°")
    kept = [c for c in passed if not c[0].skipped]
    for c in kept:
        c[0].kept = len(c[2])
    if k_nearest is not None:
        line = walk.note(order, [tuple(c[0].pair) for c in kept], k_nearest, names)
        if line:
            notes.append(line)
    # Images paired with the wrong poses (match/checks.py): most motions fail the angle test and
    # the few that pass, by chance, fit no common hand-eye rotation.
    wrong = wrong_pairing(reports, len(passed), fit if passed else None)
    if wrong:
        raise InputError(f"COLMAP model {model_dir!r}: {wrong}", key="poses")
    if len(kept) < 2:
        reasons = "; ".join(f"{r.pair[0]}-{r.pair[1]}: {r.skipped}" for r in reports if r.skipped)[:300]
        raise InputError(f"only {len(kept)} of {len(reports)} motions of {model_dir!r} are usable (a solve needs at "
                         f"least 2)" + (f": {reasons}" if reasons else ""), key="pairs")
    thr = inlier_threshold_deg(opt.inlier_px, camera.focal)
    notes.append(f"inlier_threshold_deg {thr:.3f}° written for bbhec solve (4 x --inlier-px {opt.inlier_px:g} px / "
                 f"focal {camera.focal:.1f} px)")
    params = asdict(opt)
    params["inlier_threshold_deg"] = thr
    arrays = {
        "format_version": np.array(1, np.int64),
        "T_base_gripper": np.ascontiguousarray(T, np.float64),
        "pairs": np.array([c[0].pair for c in kept], np.int64).reshape(-1, 2),
        "x1": np.concatenate([c[2] for c in kept]),
        "x2": np.concatenate([c[3] for c in kept]),
        "pair_index": np.concatenate([np.full(len(c[2]), m, np.int64) for m, c in enumerate(kept)]),
        "R_cam_rel": np.stack([c[1] for c in kept]),
        "inlier_threshold_deg": np.array(thr, np.float64),
        "setup": np.array(opt.setup),
        "units": np.array(opt.units),
        "source": np.array(os.path.abspath(model_dir)),
        "match_mode": np.array("colmap"),
        "image_files": np.array(names),
        "colmap_image_ids": np.array(views, np.int64),
        "colmap_point3D_id": np.concatenate([c[4] for c in kept]),
        "colmap_camera_model": np.array(camera.path.rsplit("(", 1)[-1].rstrip(")")),
        "colmap_camera_params": np.asarray(cam.params, np.float64),
        "camera_matrix": camera.K,
        "distortion_coefficients": camera.dist,
        "distortion_model": np.array(camera.model),
        "image_size": np.array([camera.width, camera.height], np.int64),
        "match_options": np.array(json.dumps(params, allow_nan=False)),
        "match_summary": np.array(json.dumps([asdict(r) for r in reports], default=float)),
    }
    if reading is not None:
        # Told apart by the translations where two readings' rotations fit (conventions.py).
        from ..conventions import reading_verdict

        refusal, note = reading_verdict(reading, arrays, opt.pose_format, f"COLMAP model {model_dir!r}")
        if refusal:
            raise InputError(f"COLMAP model {model_dir!r}: {refusal}", key="pose_format")
        if note:
            notes.append(note)
    return ColmapImport(arrays=arrays, reports=reports, notes=notes)
