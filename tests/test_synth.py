"""The synthetic generator: determinism, geometry, noise, outliers, pixel output, CLI."""
from __future__ import annotations

import numpy as np
import pytest

from bbhec import load_corr
from bbhec.geometry import inv_T, rotation_angle, rotvec_from_R, axis_angle_between
from bbhec.synth import make_arrays, make_problem


def camera_motions(problem):
    """A = inv(X) B X for every motion, from the ground truth."""
    X = problem.X_true
    return inv_T(X)[None] @ problem.B @ X[None]


def triangulate_depths(r1, r2, RA, tA):
    """Depths (l1, l2) with l1 r1 = l2 RA r2 + tA (least squares), per correspondence."""
    d = []
    for a, b, R, t in zip(r1, r2, RA, tA):
        Aq = np.column_stack([a, -R @ b])
        sol, *_ = np.linalg.lstsq(Aq, t, rcond=None)
        d.append(sol)
    return np.array(d)


def test_deterministic_from_seed():
    a = make_arrays(seed=5, motions=4, points=10, noise_px=1.0, outliers=0.1)
    b = make_arrays(seed=5, motions=4, points=10, noise_px=1.0, outliers=0.1)
    c = make_arrays(seed=6, motions=4, points=10, noise_px=1.0, outliers=0.1)
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    assert not np.array_equal(a["x1"], c["x1"])
    assert not np.array_equal(a["X_true"], c["X_true"])


@pytest.mark.parametrize("setup", ["eye-in-hand", "eye-to-hand"])
def test_noise_free_geometry_is_exact(setup):
    p = make_problem(seed=2, motions=6, points=20, setup=setup)
    assert p.setup == setup and p.n_motions == 6 and p.n_views == 7 and p.n_corr == 120
    A = camera_motions(p)
    RA, tA = A[p.pair_index, :3, :3], A[p.pair_index, :3, 3]
    # Epipolar constraint x1 · (t_A × R_A x2) = 0 (FORMAT.md).
    e = np.einsum("ni,ni->n", p.rays1, np.cross(tA, np.einsum("nij,nj->ni", RA, p.rays2)))
    assert np.abs(e).max() < 1e-12
    # Points in front of both cameras, at depth 0.5-3 units.
    d = triangulate_depths(p.rays1, p.rays2, RA, tA)
    z1 = d[:, 0] * p.rays1[:, 2]
    z2 = d[:, 1] * p.rays2[:, 2]
    assert z1.min() > 0.5 and z1.max() < 3.0 and z2.min() > 0.5 and z2.max() < 3.0
    # The rays meet exactly.
    resid = d[:, :1] * p.rays1 - (d[:, 1:] * np.einsum("nij,nj->ni", RA, p.rays2) + tA)
    assert np.abs(resid).max() < 1e-10


def test_motions_well_spread():
    p = make_problem(seed=7, motions=8, points=3)
    ang = np.degrees(rotation_angle(p.R_B))
    assert ang.min() >= 20.0 - 1e-9 and ang.max() <= 60.0 + 1e-9
    axes = [rotvec_from_R(R) for R in p.R_B]
    for a, b in zip(axes, axes[1:]):
        assert np.degrees(axis_angle_between(a, b)) >= 20.0 - 1e-6


def test_pose_conventions():
    """T_base_gripper @ X is the camera pose; the camera looks at the scene (eye-in-hand)."""
    a = make_arrays(seed=1, motions=3, points=4)
    T, X = a["T_base_gripper"], a["X_true"]
    Rg = T[:, :3, :3]
    assert np.allclose(np.einsum("vji,vjk->vik", Rg, Rg), np.eye(3), atol=1e-12)
    # eye-to-hand files are the inverted formal poses: same rays, inverted T.
    b = make_arrays(seed=1, motions=3, points=4, setup="eye-to-hand")
    assert np.allclose(b["T_base_gripper"], inv_T(T), atol=1e-12)
    assert np.array_equal(a["x1"], b["x1"]) and np.array_equal(a["X_true"], b["X_true"])


def test_noise_level_and_outliers():
    a = make_arrays(seed=3, motions=6, points=400, noise_px=2.0, outliers=0.05, focal_px=800.0)
    out = a["outlier_index"]
    assert out.size == round(0.05 * 2400)
    inl = np.setdiff1d(np.arange(2400), out)
    n1 = (a["x1"] - a["x1_clean"]) * 800.0
    n2 = (a["x2"][inl] - a["x2_clean"][inl]) * 800.0
    assert abs(n1.std() - 2.0) < 0.1 and abs(n2.std() - 2.0) < 0.1
    assert abs(n1.mean()) < 0.1
    # outliers are far from their true position
    far = np.linalg.norm(a["x2"][out] - a["x2_clean"][out], axis=1) * 800.0
    assert np.median(far) > 50.0


def test_R_cam_rel_is_the_camera_rotation():
    p = make_problem(seed=4, motions=5, points=2, with_R_cam_rel=True)
    A = camera_motions(p)
    assert np.allclose(p.R_cam_rel, A[:, :3, :3], atol=1e-12)
    assert make_problem(seed=4, motions=5, points=2).R_cam_rel is None


def test_pixel_output_undistorts_to_the_normalised_points(tmp_path):
    a = make_arrays(seed=9, motions=3, points=30, noise_px=0.5, pixels=True)
    assert a["K"][0, 0] == 800.0 and a["dist"].size == 5
    uv = a["x1"]
    assert 0 < uv[:, 0].min() and uv[:, 0].max() < 1440 and 0 < uv[:, 1].min() and uv[:, 1].max() < 1200
    with open(tmp_path / "p.npz", "wb") as f:
        np.savez(f, **a)
    p = load_corr(tmp_path / "p.npz")
    r = np.column_stack([a["x1_normalised"], np.ones(90)])
    assert np.abs(p.rays1 - r / np.linalg.norm(r, axis=1, keepdims=True)).max() < 1e-12


def test_all_pairs():
    a = make_arrays(seed=1, motions=6, points=5, pairs="all")
    assert a["pairs"].tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    assert a["T_base_gripper"].shape[0] == 4


@pytest.mark.parametrize("kw", [dict(motions=1), dict(points=0), dict(outliers=1.0),
                                dict(noise_px=-1.0), dict(setup="other"), dict(pixels=True, rays=True)])
def test_bad_parameters(kw):
    with pytest.raises(ValueError):
        make_arrays(**kw)


def test_outliers_come_with_an_inlier_threshold():
    """A file with outliers says at which angle they are told from the inliers (4 noise sigmas,
    noise-free at least 0.05 px); one without has no threshold (pure L-infinity by default)."""
    import math

    a = make_arrays(seed=2, motions=3, points=20, noise_px=0.5, outliers=0.1, focal_px=500.0)
    assert float(a["inlier_threshold_deg"]) == pytest.approx(math.degrees(4 * 0.5 / 500.0))
    clean = make_arrays(seed=2, motions=3, points=20, noise_px=0.0, outliers=0.1)
    assert float(clean["inlier_threshold_deg"]) == pytest.approx(math.degrees(4 * 0.05 / 800.0))
    assert "inlier_threshold_deg" not in make_arrays(seed=2, motions=3, points=20, noise_px=0.5)
    p = make_problem(seed=2, motions=3, points=20, noise_px=0.5, outliers=0.1, focal_px=500.0)
    assert p.inlier_threshold_deg == pytest.approx(float(a["inlier_threshold_deg"]))
    assert make_problem(seed=2, motions=3, points=20, noise_px=0.5).inlier_threshold_deg is None
    # The inliers fit X_true within it; the threshold is not so loose that it hides the outliers.
    from bbhec import evaluate

    e = np.degrees(evaluate(p, p.X_true).errors_rad)
    inlier = np.ones(e.size, dtype=bool)
    inlier[a["outlier_index"]] = False
    assert e[inlier].max() < p.inlier_threshold_deg < np.median(e[~inlier])


def test_cli_synth_then_solve_removes_the_outliers(tmp_path, cli):
    """bbhec synth --outliers, then bbhec solve with its defaults: the file's threshold removes
    every outlier and keeps the inliers, as the README's outlier section promises."""
    import json

    out = tmp_path / "o.npz"
    code, stdout, stderr = cli("synth", "--out", out, "--seed", 3, "--motions", 6, "--points", 40,
                               "--noise-px", 0.5, "--outliers", 0.1)
    assert code == 0, stderr
    assert "inlier_threshold_deg 0.143" in stdout
    code, stdout, stderr = cli("inspect", "--no-uncertainty", out)
    assert code == 0 and "inlier_threshold_deg (0.1432°" in stdout, stderr
    code, stdout, stderr = cli("solve", "--corr", out, "--tol", "0.1", "--no-refine", "-q")
    assert code == 0, stderr
    d = json.loads((tmp_path / "o.result.json").read_text())
    truth = set(np.load(out)["outlier_index"].tolist())
    removed = set(d["outliers"])
    assert d["inlier_threshold_deg"] == pytest.approx(0.1432394, rel=1e-6)
    assert truth <= removed and len(removed - truth) <= 0.02 * (240 - len(truth)), (
        sorted(removed - truth), sorted(truth - removed))


def test_cli_synth_writes_valid_file(tmp_path, cli):
    out = tmp_path / "s.npz"
    code, stdout, stderr = cli("synth", "--out", out, "--seed", 3, "--motions", 4, "--points", 7,
                               "--noise-px", 0.5, "--outliers", 0.1, "--setup", "eye-to-hand",
                               "--with-R-cam-rel")
    assert code == 0, stderr
    assert "4 motions" in stdout and "28 correspondences" in stdout
    p = load_corr(out)
    assert p.setup == "eye-to-hand" and p.R_cam_rel is not None and p.X_true is not None
    ref = make_arrays(seed=3, motions=4, points=7, noise_px=0.5, outliers=0.1, setup="eye-to-hand",
                      with_R_cam_rel=True)
    assert np.array_equal(p.T_base_gripper, ref["T_base_gripper"])
    code, _, stderr = cli("synth", "--out", out, "--outliers", 2)
    assert code == 2 and "outliers" in stderr
    code, _, stderr = cli("synth", "--out", tmp_path / "no" / "s.npz")
    assert code == 2 and "does not exist" in stderr


def test_sample_file_matches_documented_command(tmp_path, cli):
    """data/sample.npz is exactly what data/README.md's command produces."""
    from conftest import REPO

    sample = REPO / "data" / "sample.npz"
    readme = (REPO / "data" / "README.md").read_text()
    line = next(l for l in readme.splitlines() if l.strip().startswith("bbhec synth"))
    argv = line.strip().split()[1:]
    i = argv.index("--out")
    argv[i + 1] = str(tmp_path / "again.npz")
    code, _, err = cli(*argv)
    assert code == 0, err
    a = np.load(sample, allow_pickle=False)
    b = np.load(tmp_path / "again.npz", allow_pickle=False)
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        if a[k].dtype.kind == "f":  # last-bit BLAS differences between machines are fine
            assert np.allclose(a[k], b[k], rtol=1e-12, atol=1e-14), k
        else:
            assert np.array_equal(a[k], b[k]), k
    p = load_corr(sample)
    assert p.n_motions == 6 and p.n_corr == 180


@pytest.mark.parametrize("setup", ["eye-in-hand", "eye-to-hand"])
def test_exact_error_at_X_true_is_zero(setup):
    """ALGORITHM.md §2 error (numpy reference implementation): 0 at X_true on noise-free data,
    clearly positive for a perturbed X and for noisy data — the Problem conventions
    (rays, R_B/t_B, eye-to-hand inversion) are those of the solver."""
    from bbhec.reference import exact_errors

    p = make_problem(seed=2, motions=6, points=20, setup=setup)
    X = p.X_true
    args = (p.rays1, p.rays2, p.pair_index, p.R_B, p.t_B)
    assert exact_errors(*args, X[:3, :3], X[:3, 3]).max() < 1e-12
    assert exact_errors(*args, X[:3, :3], X[:3, 3] + 0.01).max() > 1e-4
    noisy = make_problem(seed=2, motions=6, points=20, setup=setup, noise_px=1.0)
    e = exact_errors(noisy.rays1, noisy.rays2, noisy.pair_index, noisy.R_B, noisy.t_B, X[:3, :3], X[:3, 3])
    assert 1e-4 < e.max() < np.radians(1.0)
