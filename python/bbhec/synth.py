"""Synthetic hand-eye data sets (COLMAP-style scenes) that drive the tests and the sample.

The generator draws, deterministically from ``seed`` (a numpy ``Generator``):

* ``X_true``: a uniformly random rotation and a translation of length 0.05-0.25 units
  (``T_gripper_cam`` for eye-in-hand, ``T_base_cam`` for eye-to-hand);
* a chain of camera poses, each looking at the scene centre from ``distance`` (1.6-1.9) units, where
  consecutive cameras differ by a rotation of 20-60° about a random axis (axes of
  consecutive motions at least 20° apart, so the rotation is well observable);
* robot poses ``T_base_gripper = T_base_cam @ inv(X_true)`` (eye-to-hand: the poses are
  formed in the gripper frame and inverted, ALGORITHM.md §1);
* for every motion, ``points`` fresh scene points in a ball of radius ``scene_radius`` (1.0)
  around the centre, so every point is in front of both cameras at a depth of 0.6-2.9 (within
  0.5-3) units and within ±35° of the optical axis (a wide-angle view, which also keeps the
  rotation well constrained);
* Gaussian pixel noise of ``noise_px`` standard deviation (per coordinate, at focal length
  ``focal_px``) added to the normalised image coordinates of both views;
* a fraction ``outliers`` of correspondences whose second point is replaced by a random one,
  and then the file's ``inlier_threshold_deg`` (:func:`inlier_threshold_deg`), so that ``bbhec
  solve`` removes them with its defaults, as it does for the natural features of ``bbhec match``;
* optionally pixel output (``K``, ``dist``; the noisy normalised points distorted and mapped
  through K) and ``R_cam_rel`` (exact relative camera rotations).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Sequence, Union

import numpy as np

from .camera import DIST_LENGTHS, normalised_to_pixels
from .geometry import R_from_rotvec, axis_angle_between, inv_T, make_T, random_rotation
from .io import save_corr
from .problem import SETUPS, Problem

__all__ = ["make_arrays", "make_problem", "write_corr", "DEFAULT_DIST", "default_K",
           "inlier_threshold_deg", "INLIER_THRESHOLD_SIGMAS", "THRESHOLD_NOISE_FLOOR_PX"]

#: Distortion used for pixel output unless given (k1 k2 p1 p2 k3), a typical wide lens.
DEFAULT_DIST = np.array([-0.25, 0.08, 1e-3, -5e-4, -0.01])


#: The inlier threshold written with outliers, in pixel-noise sigmas (``noise_px / focal_px``
#: radians): the largest error of an inlier at X_true is 2.0-2.4 of them (measured: 20 seeds of
#: 7 motions x 50 points with 20 % outliers, at 0.25, 0.5, 1 and 2 px, the same ratio at every
#: noise level); 4, the factor ``bbhec match`` puts on its RANSAC threshold, leaves a margin.
INLIER_THRESHOLD_SIGMAS = 4.0
#: Noise below this (pixels) counts as this much for the threshold: noise-free inliers fit to
#: rounding, and a threshold of 0 is not an angle.
THRESHOLD_NOISE_FLOOR_PX = 0.05


def inlier_threshold_deg(noise_px: float, focal_px: float) -> float:
    """The ``inlier_threshold_deg`` a file with outliers gets (degrees):
    ``INLIER_THRESHOLD_SIGMAS · max(noise_px, THRESHOLD_NOISE_FLOOR_PX) / focal_px`` radians."""
    return float(np.degrees(INLIER_THRESHOLD_SIGMAS * max(noise_px, THRESHOLD_NOISE_FLOOR_PX)
                            / focal_px))


def default_K(focal_px: float = 800.0, width: int = 1440, height: int = 1200) -> np.ndarray:
    """Intrinsics with focal length ``focal_px`` and the principal point at the image centre."""
    return np.array([[focal_px, 0.0, width / 2.0], [0.0, focal_px, height / 2.0], [0.0, 0.0, 1.0]])


def _rotation_step(rng: np.random.Generator, prev_axis: Optional[np.ndarray],
                   min_deg: float, max_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """A rotation of min..max degrees about a random axis at least 20° from ``prev_axis``."""
    while True:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        if prev_axis is None or np.degrees(axis_angle_between(axis, prev_axis)) >= 20.0:
            break
    angle = np.radians(rng.uniform(min_deg, max_deg))
    return R_from_rotvec(angle * axis), axis


def _pairs(kind: Union[str, Sequence[Sequence[int]]], motions: int) -> tuple[np.ndarray, int]:
    if isinstance(kind, str):
        if kind == "consecutive":
            V = motions + 1
            return np.array([(v, v + 1) for v in range(motions)], dtype=np.int64), V
        if kind == "all":
            # The smallest V with V (V - 1) / 2 >= motions; the first `motions` pairs i < j.
            V = 2
            while V * (V - 1) // 2 < motions:
                V += 1
            allp = [(i, j) for i in range(V) for j in range(i + 1, V)]
            return np.array(allp[:motions], dtype=np.int64), V
        raise ValueError(f"pairs must be 'consecutive', 'all' or an (M, 2) array, got {kind!r}")
    p = np.asarray(kind, dtype=np.int64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] != motions:
        raise ValueError(f"pairs must have shape ({motions}, 2), got {p.shape}")
    return p, int(p.max()) + 1


def make_arrays(
    seed: int = 0,
    motions: int = 6,
    points: int = 50,
    noise_px: float = 0.0,
    outliers: float = 0.0,
    focal_px: float = 800.0,
    *,
    setup: str = "eye-in-hand",
    pairs: Union[str, Sequence[Sequence[int]]] = "consecutive",
    pixels: bool = False,
    K: Optional[np.ndarray] = None,
    dist: Optional[np.ndarray] = None,
    with_R_cam_rel: bool = False,
    rays: bool = False,
    min_rotation_deg: float = 20.0,
    max_rotation_deg: float = 60.0,
    scene_radius: float = 1.0,
    distance: tuple[float, float] = (1.6, 1.9),
    units: str = "m",
) -> dict[str, Any]:
    """The arrays of a synthetic corr.npz (FORMAT.md), deterministic from ``seed``.

    ``pixels=True`` writes x1/x2 as pixels with ``K`` (default :func:`default_K`) and ``dist``
    (default :data:`DEFAULT_DIST`; pass ``np.zeros(5)`` for none); ``rays=True`` writes (N, 3)
    unit rays instead of (N, 2) normalised coordinates.  The noise-free normalised points are
    also returned in the key ``x1_clean``/``x2_clean`` (extras, ignored by the solver), and the
    indices of outlier correspondences in ``outlier_index``.  With ``outliers > 0`` the arrays
    hold ``inlier_threshold_deg`` (:func:`inlier_threshold_deg`), the threshold ``bbhec solve``
    then removes outliers at by default (FORMAT.md).
    """
    if motions < 2:
        raise ValueError(f"motions must be >= 2, got {motions}")
    if points < 1:
        raise ValueError(f"points must be >= 1, got {points}")
    if not (0.0 <= outliers < 1.0):
        raise ValueError(f"outliers must be a fraction in [0, 1), got {outliers}")
    if noise_px < 0 or not np.isfinite(noise_px):
        raise ValueError(f"noise_px must be >= 0, got {noise_px}")
    if not focal_px > 0:
        raise ValueError(f"focal_px must be > 0, got {focal_px}")
    if setup not in SETUPS:
        raise ValueError(f"setup must be one of {SETUPS}, got {setup!r}")
    if pixels and rays:
        raise ValueError("pixels and rays are exclusive")
    if not (0.0 < min_rotation_deg <= max_rotation_deg < 180.0):
        raise ValueError("need 0 < min_rotation_deg <= max_rotation_deg < 180")
    d_lo, d_hi = (float(v) for v in distance)
    if not (0.0 < scene_radius and d_lo <= d_hi and d_lo - scene_radius >= 0.5
            and d_hi + scene_radius <= 3.0):
        raise ValueError("need depths in [0.5, 3]: distance[0] - scene_radius >= 0.5 and "
                         "distance[1] + scene_radius <= 3")

    rng = np.random.default_rng(seed)
    pair_arr, V = _pairs(pairs, motions)

    # The unknown: X = T_gripper_cam (eye-in-hand) or T_base_cam (eye-to-hand).
    R_X = random_rotation(rng)
    tdir = rng.normal(size=3)
    t_X = tdir / np.linalg.norm(tdir) * rng.uniform(0.05, 0.25)
    X = make_T(R_X, t_X)

    # Camera poses in the "world" (base frame; gripper frame for eye-to-hand), chained so that
    # consecutive views differ by a well-spread rotation, each looking at the scene centre.
    centre = rng.uniform(-0.5, 0.5, size=3) + np.array([0.0, 0.0, 1.0])
    R_wc = [random_rotation(rng)]
    prev_axis = None
    for _ in range(1, V):
        Rs, prev_axis = _rotation_step(rng, prev_axis, min_rotation_deg, max_rotation_deg)
        R_wc.append(R_wc[-1] @ Rs)
    T_wc = []
    for R in R_wc:
        d = rng.uniform(d_lo, d_hi)
        pos = centre - d * R[:, 2]  # optical axis (camera z) points at the centre
        T_wc.append(make_T(R, pos))
    T_wc = np.array(T_wc)
    # Formal poses P[v] with P[v] @ X = T_world_cam[v].
    P = T_wc @ inv_T(X)[None]
    T_base_gripper = inv_T(P) if setup == "eye-to-hand" else P

    # Correspondences: fresh points per motion in a ball around the centre.
    M = pair_arr.shape[0]
    pair_index = np.repeat(np.arange(M, dtype=np.int64), points)
    N = pair_index.size
    u = rng.normal(size=(N, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    Pw = centre + u * (scene_radius * rng.uniform(0.0, 1.0, size=(N, 1)) ** (1.0 / 3.0))

    def project(views: np.ndarray) -> np.ndarray:
        T_cw = inv_T(T_wc[views])
        pc = np.einsum("nij,nj->ni", T_cw[:, :3, :3], Pw) + T_cw[:, :3, 3]
        assert np.all(pc[:, 2] >= 0.5) and np.all(pc[:, 2] <= 3.0), "point depth out of range"
        return pc[:, :2] / pc[:, 2:3]

    clean1 = project(pair_arr[pair_index, 0])
    clean2 = project(pair_arr[pair_index, 1])
    sigma = noise_px / focal_px
    x1 = clean1 + rng.normal(scale=sigma, size=clean1.shape) if sigma > 0 else clean1.copy()
    x2 = clean2 + rng.normal(scale=sigma, size=clean2.shape) if sigma > 0 else clean2.copy()
    n_out = int(round(outliers * N))
    outlier_index = np.sort(rng.choice(N, size=n_out, replace=False)) if n_out else np.zeros(0, np.int64)
    if n_out:
        x2[outlier_index] = rng.uniform(-0.35, 0.35, size=(n_out, 2))

    out: dict[str, Any] = {
        "format_version": np.int64(1),
        "T_base_gripper": T_base_gripper,
        "pairs": pair_arr,
        "pair_index": pair_index,
        "setup": np.array(setup),
        "units": np.array(units),
        "X_true": X,
        "x1_clean": clean1,
        "x2_clean": clean2,
        "outlier_index": outlier_index.astype(np.int64),
        "synth_seed": np.int64(seed),
    }
    if pixels:
        Kp = default_K(focal_px) if K is None else np.asarray(K, dtype=float)
        dp = DEFAULT_DIST if dist is None else np.asarray(dist, dtype=float)
        if dp.size not in DIST_LENGTHS:
            raise ValueError(f"dist must have {DIST_LENGTHS} entries")
        out["x1"] = normalised_to_pixels(x1, Kp, dp)
        out["x2"] = normalised_to_pixels(x2, Kp, dp)
        out["K"] = Kp
        out["dist"] = dp
        # The same noisy points in normalised form, for comparisons.
        out["x1_normalised"] = x1
        out["x2_normalised"] = x2
    elif rays:
        r1 = np.column_stack([x1, np.ones(N)])
        r2 = np.column_stack([x2, np.ones(N)])
        out["x1"] = r1 / np.linalg.norm(r1, axis=1, keepdims=True)
        out["x2"] = r2 / np.linalg.norm(r2, axis=1, keepdims=True)
    else:
        out["x1"] = x1
        out["x2"] = x2
    if outliers > 0:
        out["inlier_threshold_deg"] = np.float64(inlier_threshold_deg(noise_px, focal_px))
    if with_R_cam_rel:
        # Camera motion A = inv(X) B X; its rotation maps camera-j directions to camera-i.
        Pf = P
        B = inv_T(Pf[pair_arr[:, 0]]) @ Pf[pair_arr[:, 1]]
        out["R_cam_rel"] = np.einsum("ji,mjk,kl->mil", R_X, B[:, :3, :3], R_X)
    return out


def make_problem(seed: int = 0, motions: int = 6, points: int = 50, noise_px: float = 0.0,
                 outliers: float = 0.0, focal_px: float = 800.0, **kwargs: Any) -> Problem:
    """A synthetic :class:`Problem` (see :func:`make_arrays` for the parameters)."""
    arrays = make_arrays(seed, motions, points, noise_px, outliers, focal_px, **kwargs)
    core = {k: arrays.pop(k) for k in ("T_base_gripper", "pairs", "x1", "x2", "pair_index")}
    arrays.pop("format_version")
    opt = {k: arrays.pop(k) for k in ("K", "dist", "R_cam_rel", "X_true", "inlier_threshold_deg")
           if k in arrays}
    setup = str(arrays.pop("setup"))
    units = str(arrays.pop("units"))
    return Problem.from_arrays(**core, **opt, setup=setup, units=units, extras=arrays)


def write_corr(path: Union[str, Path], seed: int = 0, motions: int = 6, points: int = 50,
               noise_px: float = 0.0, outliers: float = 0.0, focal_px: float = 800.0,
               **kwargs: Any) -> dict[str, Any]:
    """Generate with :func:`make_arrays` and write a corr.npz (atomically); returns the arrays."""
    arrays = make_arrays(seed, motions, points, noise_px, outliers, focal_px, **kwargs)
    save_corr(path, **arrays)
    return arrays
