"""The robust start of the outlier rounds (bbhec.robust_start)."""
from __future__ import annotations

import math

import numpy as np
import pytest

import bbhec.synth as synth
from bbhec.geometry import R_from_rotvec, rotation_angle
from bbhec.robust_start import MIN_INLIERS, essential_ransac, robust_start


def _angle_deg(A, B):
    return math.degrees(rotation_angle(A.T @ B))


def test_essential_ransac_recovers_the_motion_among_outliers():
    rng = np.random.default_rng(3)
    R = R_from_rotvec(np.array([0.1, -0.3, 0.2]))
    t = np.array([0.4, -0.1, 0.05])
    P_j = np.column_stack([rng.uniform(-1, 1, 80), rng.uniform(-1, 1, 80), rng.uniform(3, 5, 80)])
    P_i = P_j @ R.T + t  # P_i = R P_j + t
    a = P_i / np.linalg.norm(P_i, axis=1, keepdims=True)
    b = P_j / np.linalg.norm(P_j, axis=1, keepdims=True)
    bad = rng.choice(80, 24, replace=False)  # 30 % random points
    b[bad] = np.column_stack([rng.uniform(-0.3, 0.3, (24, 2)), np.ones(24)])
    b[bad] /= np.linalg.norm(b[bad], axis=1, keepdims=True)
    R_est, t_est, inl = essential_ransac(a, b, 1e-4, np.random.default_rng(0))
    assert _angle_deg(R_est, R) < 1e-6
    assert np.degrees(np.arccos(min(1.0, t_est @ t / np.linalg.norm(t)))) < 1e-5
    good = np.ones(80, bool)
    good[bad] = False
    assert np.all(inl[good]) and inl[bad].sum() <= 2  # a random point may lie on its line


def test_essential_ransac_needs_rays_in_front():
    rays = np.tile([0.0, 0.0, -1.0], (MIN_INLIERS + 5, 1))
    assert essential_ransac(rays, rays, 1e-3, np.random.default_rng(0)) is None


@pytest.mark.parametrize("frac, setup", [(0.1, "eye-in-hand"), (0.3, "eye-in-hand"),
                                         (0.2, "eye-to-hand")])
def test_start_is_near_the_truth_with_gross_outliers(frac, setup):
    for seed in range(3):
        p = synth.make_problem(seed=seed, motions=7, points=50, noise_px=0.5, outliers=frac,
                               setup=setup)
        st = robust_start(p, math.radians(0.15), seed=0)
        assert st is not None and st.motions_used.size == 7
        assert _angle_deg(st.X[:3, :3], p.X_true[:3, :3]) < 0.5
        assert np.linalg.norm(st.X[:3, 3] - p.X_true[:3, 3]) < 0.03


def test_start_is_none_without_two_motions():
    p = synth.make_problem(seed=1, motions=3, points=30, noise_px=0.5).select(motions=[0])
    assert robust_start(p, math.radians(0.15)) is None
