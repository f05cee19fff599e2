"""bbhec.match.checks (pair rotations against the robot's) and the inlier threshold of
bbhec.match.pipeline: numpy only except where the exact error needs the core.  Fast (< 1 s)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bbhec.match.checks import (angle_mismatch_deg, fit_handeye_rotation, handeye_rotation_residuals_deg,
                                robot_rotations, rotation_angle_deg)
from bbhec.match.pipeline import INLIER_THRESHOLD_FACTOR, MatchOptions, inlier_threshold_deg


def _exp(w):
    w = np.asarray(w, float)
    th = np.linalg.norm(w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-15:
        return np.eye(3)
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th ** 2 * K @ K


def _random_rotation(rng, deg_lo=0.0, deg_hi=180.0):
    ax = rng.normal(size=3)
    ax /= np.linalg.norm(ax)
    return _exp(ax * math.radians(rng.uniform(deg_lo, deg_hi)))


def _motions(rng, M=10, noise_deg=0.1):
    """Robot rotations R_B, an R_X, and camera rotations R_Xᵀ R_B R_X with small noise."""
    R_X = _random_rotation(rng)
    R_B = np.stack([_random_rotation(rng, 10, 90) for _ in range(M)])
    R_A = np.stack([R_X.T @ R @ R_X @ _exp(rng.normal(size=3) * math.radians(noise_deg) / math.sqrt(3))
                    for R in R_B])
    return R_X, R_B, R_A


def test_robot_rotations_match_the_solver_and_keep_the_angle():
    import bbhec

    rng = np.random.default_rng(1)
    T = np.tile(np.eye(4), (5, 1, 1))
    for v in range(5):
        T[v, :3, :3] = _random_rotation(rng)
        T[v, :3, 3] = rng.normal(size=3)
    pairs = np.array([[0, 1], [1, 2], [2, 4], [3, 0]])
    x = rng.normal(size=(8, 3)) + [0, 0, 5]
    for setup in ("eye-in-hand", "eye-to-hand"):
        p = bbhec.Problem.from_arrays(T, pairs, x[:, :2] / x[:, 2:], x[:, :2] / x[:, 2:] + 0.01,
                                      np.repeat(np.arange(4), 2), setup=setup)
        np.testing.assert_allclose(robot_rotations(T, pairs, setup), p.R_B, atol=1e-12)
    # Inverting the poses changes the axes but not the angles (the angle test needs no setup).
    a, b = robot_rotations(T, pairs, "eye-in-hand"), robot_rotations(T, pairs, "eye-to-hand")
    np.testing.assert_allclose(rotation_angle_deg(a), rotation_angle_deg(b), atol=1e-9)
    assert rotation_angle_deg(np.einsum("mji,mjk->mik", a, b)).min() > 1.0


def test_handeye_fit_flags_an_axis_error_the_angle_test_misses():
    rng = np.random.default_rng(2)
    R_X, R_B, R_A = _motions(rng, M=10)
    # Pair 3: the same rotation angle about a wrong axis (conjugated by a 20° turn).
    C = _exp([0, math.radians(20), 0])
    R_A[3] = C @ R_A[3] @ C.T
    # Pair 7: an angle 3° too large.
    R_A[7] = R_A[7] @ _exp(_log_axis(R_A[7]) * math.radians(3))
    mism = angle_mismatch_deg(R_A, R_B)
    assert mism[3] < 0.3 and 2.9 < mism[7] < 3.3
    assert np.delete(mism, [3, 7]).max() < 0.3
    fit = fit_handeye_rotation(R_A, R_B, 2.0)
    assert fit.R_X is not None and fit.note == ""
    assert rotation_angle_deg(fit.R_X.T @ R_X) < 0.1
    assert fit.consistent.tolist() == [k not in (3, 7) for k in range(10)]
    assert fit.residual_deg[3] > 2.0 and fit.residual_deg[7] >= mism[7] - 1e-9
    assert np.delete(fit.residual_deg, [3, 7]).max() < 0.4
    # The residual is at least the angle mismatch, for any R_X.
    any_RX = _random_rotation(rng)
    assert np.all(handeye_rotation_residuals_deg(R_A, R_B, any_RX) >= mism - 1e-9)


def _log_axis(R):
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w / np.linalg.norm(w)


def test_handeye_fit_only_where_justified():
    rng = np.random.default_rng(3)
    R_X, R_B, R_A = _motions(rng, M=3)
    fit = fit_handeye_rotation(R_A, R_B, 2.0)
    assert fit.R_X is None and "3 pairs" in fit.note and fit.consistent.all()
    # All robot motions about one axis: R_X is not determined by the rotations.
    R_B = np.stack([_exp([0, 0, math.radians(d)]) for d in (10, 20, 30, 40, 50)])
    R_A = np.einsum("ji,mjk,kl->mil", R_X, R_B, R_X)
    fit = fit_handeye_rotation(R_A, R_B, 2.0)
    assert fit.R_X is None and "non-parallel" in fit.note
    # A majority of inconsistent pairs: no verdict rather than dropping the majority.
    R_X, R_B, R_A = _motions(rng, M=6)
    for k in range(4):
        R_A[k] = R_A[k] @ _random_rotation(rng, 10, 20)
    fit = fit_handeye_rotation(R_A, R_B, 2.0)
    assert fit.R_X is None and "agree on no hand-eye rotation" in fit.note and fit.consistent.all()


def test_rotation_tolerance_defaults_and_validation():
    from bbhec.match import InputError

    assert MatchOptions().rotation_tolerance_deg() == 2.0
    assert MatchOptions(board="chessboard:9x6").rotation_tolerance_deg() == 5.0
    assert MatchOptions(max_rotation_mismatch_deg=3.5, board="chessboard:9x6").rotation_tolerance_deg() == 3.5
    for bad in (0.0, -1.0, float("nan"), 200.0):
        with pytest.raises(InputError, match="--max-rotation-mismatch"):
            MatchOptions(max_rotation_mismatch_deg=bad).check()


def test_inlier_threshold_bounds_the_angular_error_of_ransac_inliers(core):
    """The documented mapping: a match within Sampson distance τ (normalised) of the true
    epipolar geometry has an exact error (ALGORITHM.md §2) of at most τ radians, and about
    τ/√2 when the two points are equally far from their epipolar lines."""
    import bbhec
    from bbhec.match.features import sampson

    assert INLIER_THRESHOLD_FACTOR == 4.0 and MatchOptions().ransac_px == 2.0
    assert inlier_threshold_deg(2.0, 698.345) == pytest.approx(math.degrees(8 / 698.345), rel=1e-12)
    assert inlier_threshold_deg(0.5, 500.0) == pytest.approx(math.degrees(2 / 500.0), rel=1e-12)
    rng = np.random.default_rng(4)
    n = 400
    P = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-1.2, 1.2, n), rng.uniform(3, 8, n)])
    R = _exp([0.05, -0.3, 0.1])
    t = np.array([0.6, 0.1, -0.1])  # camera j = R · camera i + t
    Pj = P @ R.T + t
    x1, x2 = P[:, :2] / P[:, 2:], Pj[:, :2] / Pj[:, 2:]
    x1n = x1 + rng.normal(scale=1.0 / 700, size=x1.shape)
    x2n = x2 + rng.normal(scale=1.0 / 700, size=x2.shape)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    s = sampson(tx @ R, x1n, x2n)
    # camera poses as "robot" poses with X = I: T_i = I, T_j maps camera-j into camera-i
    Tj = np.eye(4)
    Tj[:3, :3], Tj[:3, 3] = R.T, -R.T @ t
    T = np.stack([np.eye(4), Tj, np.eye(4), Tj @ _T_rot([0.3, 0.2, 0.0])])
    prob = bbhec.Problem.from_arrays(T, np.array([[0, 1], [2, 3]]), np.vstack([x1n, x1n[:5]]),
                                     np.vstack([x2n, x2n[:5]]), np.r_[np.zeros(n, int), np.ones(5, int)])
    e = bbhec.evaluate(prob, np.eye(4)).errors_rad[:n]
    assert np.all(e <= s * (1 + 1e-3) + 1e-12)
    ratio = e[s > 1e-4] / s[s > 1e-4]
    assert 0.6 < np.median(ratio) < 0.8  # ≈ 1/√2 for balanced errors


def _T_rot(w):
    T = np.eye(4)
    T[:3, :3] = _exp(w)
    return T


def _poses_from_rotations(R):
    T = np.tile(np.eye(4), (len(R), 1, 1))
    T[:, :3, :3] = R
    return T


def test_reading_problem_finds_the_reading_whose_rotations_fit():
    """Views with random gripper rotations and a camera X: the pairs fit as declared (nothing
    said); with every pose inverted the other setup fits (a note); with the quaternions'
    components cycled the other order fits, and so do the inverted poses of that reading (a
    4-cycle of the components is an inversion up to fixed rotations: the check hands both to
    the translations); with each pair's robot rotation turned about a random axis (its angle
    kept) nothing fits (a refusal)."""
    from scipy.spatial.transform import Rotation

    from bbhec.match.checks import reading_problem

    rng = np.random.default_rng(4)
    V = 8
    R_X = _random_rotation(rng)
    R_g = np.stack([_random_rotation(rng, 0, 60) for _ in range(V)])
    T = _poses_from_rotations(R_g)
    pairs = [(i, j) for i in range(V) for j in range(i + 1, V) if j - i <= 2]
    R_cam = np.stack([R_X.T @ R for R in robot_rotations(T, pairs)]) @ R_X
    fit = fit_handeye_rotation(R_cam, robot_rotations(T, pairs), 2.0)
    assert fit.R_X is not None
    chk = reading_problem(R_cam, pairs, T, "eye-in-hand", "matrix", None, fit, 2.0)
    assert chk.refusal is None and chk.note is None and chk.other_format is None
    # Inverted poses: the other setup's rotations fit.
    Ti = np.linalg.inv(T)
    f = fit_handeye_rotation(R_cam, robot_rotations(Ti, pairs), 2.0)
    assert f.R_X is None
    chk = reading_problem(R_cam, pairs, Ti, "eye-in-hand", "matrix", None, f, 2.0)
    assert chk.refusal is None and "read with --setup eye-to-hand (or every pose inverted)" in chk.note
    assert f"{len(pairs)} of {len(pairs)} pairs fit" in chk.note
    # The quaternion order: x y z w read as w x y z.
    q = Rotation.from_matrix(R_g).as_quat()                           # x y z w
    T_wrong = _poses_from_rotations(Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix())  # read as w x y z
    f = fit_handeye_rotation(R_cam, robot_rotations(T_wrong, pairs), 2.0)
    assert f.R_X is None
    assert fit_handeye_rotation(R_cam, robot_rotations(T_wrong, pairs, "eye-to-hand"), 2.0).R_X is not None
    chk = reading_problem(R_cam, pairs, T_wrong, "eye-in-hand", "xyz-qwxyz", lambda fmt: T, f, 2.0)
    assert chk.other_format == "xyz-qxyzw" and chk.T_other is T and chk.refusal is None and chk.note is None
    # Angles kept, axes scrambled: no reading fits.
    R_B = robot_rotations(T, pairs)
    R_scr = np.stack([_exp(_unit(rng) * math.radians(rotation_angle_deg(R))) for R in R_B])
    R_cam2 = np.stack([R_X.T @ R @ R_X for R in R_scr])
    f = fit_handeye_rotation(R_cam2, R_B, 2.0)
    assert f.R_X is None and "median_residual_deg" in f.extra
    chk = reading_problem(R_cam2, pairs, T, "eye-in-hand", "xyz-qxyzw", lambda fmt: T_wrong, f, 2.0)
    assert chk.refusal and "no hand-eye rotation fits their rotations" in chk.refusal
    assert "--setup eye-to-hand (or every pose inverted); --pose-format xyz-qwxyz" in chk.refusal


def _unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)
