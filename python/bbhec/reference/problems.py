"""Small problems for the reference's tests and for ``bbhec bench``, in raw arrays.

Kept independent of ``bbhec.synth``/``bbhec.io`` (another part of the package) so that the
reference can be exercised on its own; ``bbhec bench`` prefers ``bbhec.synth`` when present.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .geometry import rotation_from_rotvec

__all__ = ["RawProblem", "make_small_problem", "load_corr_arrays", "problem_arrays"]


@dataclass
class RawProblem:
    """The solver's input of ALGORITHM.md §1 (same names as the ``bbhec.Problem`` properties)."""

    rays1: np.ndarray        # (N, 3) unit rays in camera i
    rays2: np.ndarray        # (N, 3) unit rays in camera j
    pair_index: np.ndarray   # (N,) int64
    R_B: np.ndarray          # (M, 3, 3)
    t_B: np.ndarray          # (M, 3)
    X_true: Optional[np.ndarray] = None
    extras: Optional[dict] = None
    name: str = ""

    @property
    def n_corr(self) -> int:
        return int(self.rays1.shape[0])

    @property
    def n_motions(self) -> int:
        return int(self.R_B.shape[0])


def problem_arrays(problem):
    """(rays_i, rays_j, motion_index, R_B, t_B) of a ``bbhec.Problem`` or :class:`RawProblem`."""
    return (np.asarray(problem.rays1, float), np.asarray(problem.rays2, float),
            np.asarray(problem.pair_index, np.int64), np.asarray(problem.R_B, float),
            np.asarray(problem.t_B, float))


def _T(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _inv(T):
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def _random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _look_at(centre, position, rng):
    """A camera rotation (camera -> world) whose optical axis z points from position to centre."""
    z = centre - position
    z /= np.linalg.norm(z)
    a = rng.normal(size=3)
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def make_small_problem(seed: int = 0, motions: int = 4, points: int = 20, noise_px: float = 0.0,
                       outliers: float = 0.0, focal_px: float = 800.0,
                       pure_translations: int = 0, scene_radius: float = 0.4,
                       distance=(1.5, 2.5), rotation_deg=(20.0, 60.0)) -> RawProblem:
    """A random eye-in-hand problem, deterministic from ``seed``.

    The cameras look at a ball of scene points (radius ``scene_radius``) from ``distance``
    units; consecutive views differ by ``rotation_deg`` degrees of rotation (the first ``pure_translations`` motions are
    pure translations of the gripper instead, R_B = I).  Pixel noise of ``noise_px`` (std per coordinate at
    focal length ``focal_px``) is added to both views' normalised coordinates; a fraction
    ``outliers`` of correspondences gets a random second point.
    """
    rng = np.random.default_rng(seed)
    R_X = _random_rotation(rng)
    d = rng.normal(size=3)
    t_X = d / np.linalg.norm(d) * rng.uniform(0.05, 0.25)
    X = _T(R_X, t_X)
    centre = np.array([0.0, 0.0, 1.0]) + rng.uniform(-0.3, 0.3, size=3)
    V = motions + 1
    T_wc = []
    pos = centre + rng.uniform(*distance) * _unit(rng.normal(size=3))
    R = _look_at(centre, pos, rng)
    T_wc.append(_T(R, pos))
    for v in range(1, V):
        if v <= pure_translations:
            Rn = T_wc[-1][:3, :3]
            pn = T_wc[-1][:3, 3] + 0.3 * _unit(rng.normal(size=3))
        else:
            ang = np.radians(rng.uniform(*rotation_deg))
            Rn = T_wc[-1][:3, :3] @ rotation_from_rotvec(ang * _unit(rng.normal(size=3)))
            pn = centre - rng.uniform(*distance) * Rn[:, 2]
        T_wc.append(_T(Rn, pn))
    T_wc = np.array(T_wc)
    T_bg = np.array([T @ _inv(X) for T in T_wc])

    pair_index = np.repeat(np.arange(motions, dtype=np.int64), points)
    N = pair_index.size
    u = rng.normal(size=(N, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    P = centre + scene_radius * u * rng.uniform(0, 1, size=(N, 1)) ** (1 / 3)

    def project(views):
        out = np.empty((N, 2))
        for k in range(N):
            Tcw = _inv(T_wc[views[k]])
            pc = Tcw[:3, :3] @ P[k] + Tcw[:3, 3]
            assert pc[2] > 0.1, "scene point behind a camera"
            out[k] = pc[:2] / pc[2]
        return out

    x1 = project(pair_index)          # view i of motion m is m
    x2 = project(pair_index + 1)      # view j is m + 1
    s = noise_px / focal_px
    if s > 0:
        x1 = x1 + rng.normal(scale=s, size=x1.shape)
        x2 = x2 + rng.normal(scale=s, size=x2.shape)
    n_out = int(round(outliers * N))
    if n_out:
        k = rng.choice(N, size=n_out, replace=False)
        x2[k] = rng.uniform(-0.4, 0.4, size=(n_out, 2))
    B = np.array([_inv(T_bg[m]) @ T_bg[m + 1] for m in range(motions)])
    r1 = np.column_stack([x1, np.ones(N)])
    r2 = np.column_stack([x2, np.ones(N)])
    return RawProblem(
        rays1=r1 / np.linalg.norm(r1, axis=1, keepdims=True),
        rays2=r2 / np.linalg.norm(r2, axis=1, keepdims=True),
        pair_index=pair_index, R_B=B[:, :3, :3].copy(), t_B=B[:, :3, 3].copy(), X_true=X,
        extras={"T_base_gripper": T_bg},
        name=f"small(seed={seed},M={motions},n={points},noise={noise_px:g},out={outliers:g})",
    )


def _unit(v):
    return v / np.linalg.norm(v)


def load_corr_arrays(path) -> RawProblem:
    """A minimal corr.npz reader (FORMAT.md) for normalised (N, 2) or ray (N, 3) input.

    Pixel input (``K``) is refused here (use ``bbhec.load_corr``).  Eye-to-hand poses are
    inverted (ALGORITHM.md §1).  ``X_reference``/``X_true`` are kept in ``extras``/``X_true``.
    """
    with np.load(path, allow_pickle=False) as d:
        keys = set(d.files)
        if int(d["format_version"]) != 1:
            raise ValueError(f"{path}: format_version must be 1")
        if "K" in keys:
            raise ValueError(f"{path}: pixel input (K) is not supported by this reader")
        T = np.asarray(d["T_base_gripper"], float)
        pairs = np.asarray(d["pairs"], np.int64)
        x1 = np.asarray(d["x1"], float)
        x2 = np.asarray(d["x2"], float)
        pi = np.asarray(d["pair_index"], np.int64)
        setup = str(d["setup"]) if "setup" in keys else "eye-in-hand"
        extras = {k: np.asarray(d[k]) for k in keys if k in ("X_reference", "R_cam_rel", "units")}
        X_true = np.asarray(d["X_true"], float) if "X_true" in keys else None
    if setup == "eye-to-hand":
        T = np.array([_inv(Tv) for Tv in T])

    def rays(x):
        if x.shape[1] == 2:
            x = np.column_stack([x, np.ones(len(x))])
        return x / np.linalg.norm(x, axis=1, keepdims=True)

    B = np.array([_inv(T[i]) @ T[j] for i, j in pairs])
    return RawProblem(rays1=rays(x1), rays2=rays(x2), pair_index=pi, R_B=B[:, :3, :3].copy(),
                      t_B=B[:, :3, 3].copy(), X_true=X_true, extras=extras,
                      name=str(path).rsplit("/", 1)[-1].removesuffix(".npz"))
