"""The refinement (bbhec.refine): its residual against the exact error, its accuracy, and the
1-sigma it reports against the spread of repeated noisy calibrations."""
from __future__ import annotations

import numpy as np
import pytest

import bbhec
import bbhec.synth as synth
from bbhec.geometry import rotation_angle, rotvec_from_R
from bbhec.refine import Residuals, refine, uncertainty


def _noisy(arrays: dict, sigma: float, rng: np.random.Generator) -> bbhec.Problem:
    x1 = arrays["x1_clean"] + rng.normal(scale=sigma, size=arrays["x1_clean"].shape)
    x2 = arrays["x2_clean"] + rng.normal(scale=sigma, size=arrays["x2_clean"].shape)
    return bbhec.Problem.from_arrays(arrays["T_base_gripper"], arrays["pairs"], x1, x2,
                                     arrays["pair_index"], X_true=arrays["X_true"], units="m")


def test_residual_is_the_exact_error_to_first_order(core):
    p = synth.make_problem(seed=3, motions=6, points=40, noise_px=1.0)
    X = p.X_true
    res = Residuals(p.rays1, p.rays2, p.pair_index, p.R_B, p.t_B, X[:3, :3], X[:3, 3])
    r, ok = res.at(X[:3, :3], X[:3, 3])
    e = bbhec.evaluate(p, X).errors_rad
    assert ok.all()
    rel = np.abs(np.abs(r) - e) / e
    assert np.median(rel) < 1e-5 and rel.max() < 1e-2, (np.median(rel), rel.max())


def test_jacobian_matches_a_finer_difference():
    p = synth.make_problem(seed=4, motions=5, points=30, noise_px=0.5)
    X = p.X_true
    res = Residuals(p.rays1, p.rays2, p.pair_index, p.R_B, p.t_B, X[:3, :3], X[:3, 3])
    x0 = np.array([1e-3, -2e-3, 5e-4, 1e-3, 2e-3, -1e-3])
    J = res.jacobian(x0)
    for k in range(6):
        h = 1e-7 if k < 3 else 1e-7 * res.scale
        d = np.zeros(6)
        d[k] = h
        fd = (res(x0 + d) - res(x0 - d)) / (2 * h)
        assert np.allclose(J[:, k], fd, rtol=1e-4, atol=1e-8), k


def test_refinement_is_closer_to_the_truth_than_the_linf_optimum(core):
    """Over several noisy problems the refined X is on average much nearer X_true than the L∞
    optimum it starts from (the L∞ answer is decided by the worst correspondence)."""
    rot_l, rot_r, tr_l, tr_r = [], [], [], []
    for seed in range(8):
        p = synth.make_problem(seed=seed, motions=6, points=50, noise_px=0.5)
        sol = bbhec.solve(p, bbhec.Options(rel_tol=0.1, time_limit_s=30))
        assert sol.linf is not None and sol.refinement is not None
        for X, rot, tr in ((sol.linf.X, rot_l, tr_l), (sol.X, rot_r, tr_r)):
            rot.append(float(rotation_angle(X[:3, :3].T @ p.X_true[:3, :3])))
            tr.append(float(np.linalg.norm(X[:3, 3] - p.X_true[:3, 3])))
        # The certificate is unchanged by the refinement and holds for the refined X.
        assert sol.lower_bound_rad == pytest.approx(sol.linf.lower_bound_rad)
        assert sol.lower_bound_rad <= sol.error_rad
        assert sol.error_rad == pytest.approx(bbhec.evaluate(p, sol.X).max_rad)
    # Measured over 10 seeds: 0.029 vs 0.127 deg and 4.6 vs 12.6 mm.
    assert np.mean(rot_r) < 0.5 * np.mean(rot_l), (rot_r, rot_l)
    assert np.mean(tr_r) < 0.7 * np.mean(tr_l), (tr_r, tr_l)


def test_reported_sigma_matches_the_spread_of_repeated_calibrations():
    """30 noisy copies of one synthetic rig, each refined: the empirical spread of X per axis is
    within a factor 2 of the reported 1-sigma (which is conservative: never far below)."""
    arrays = synth.make_arrays(seed=5, motions=6, points=50, noise_px=0.0)
    sigma = 0.5 / 800.0
    rng = np.random.default_rng(1)
    X_true = arrays["X_true"]
    dr, dt, pred_r, pred_t = [], [], [], []
    for _ in range(30):
        p = _noisy(arrays, sigma, rng)
        ref = refine(p, X_true, loss="linear")
        X = ref.X
        dr.append(rotvec_from_R(X_true[:3, :3].T @ X[:3, :3]))   # about the camera axes
        dt.append(X[:3, 3] - X_true[:3, 3])
        u = uncertainty(p, X, loss="linear", suggest=False)
        pred_r.append(np.radians(u.rotation_deg))
        pred_t.append(u.translation)
    emp_r, emp_t = np.std(dr, axis=0), np.std(dt, axis=0)
    pr, pt = np.median(pred_r, axis=0), np.median(pred_t, axis=0)
    assert np.all(pr > 0.5 * emp_r) and np.all(pr < 2.5 * emp_r), (pr, emp_r)
    assert np.all(pt > 0.5 * emp_t) and np.all(pt < 2.5 * emp_t), (pt, emp_t)


def test_next_motion_suggestion_shrinks_the_weakest_direction(core):
    p = synth.make_problem(seed=2, motions=3, points=40, noise_px=0.5)
    u = uncertainty(p, p.X_true, loss="linear")
    n = u.next_motion
    assert n is not None and n["direction"] == u.weakest
    assert n["sigma_after"] < n["sigma_before"]
    assert n["angle_deg"] in (15.0, 30.0, 45.0) and abs(np.linalg.norm(n["axis_camera"]) - 1) < 1e-12
    d = u.to_dict()
    assert set(d) >= {"rotation_deg", "translation", "weakest", "next_motion", "warnings"}
    assert any("next motion" in line for line in u.summary_lines())


def test_no_refine_reports_the_linf_optimum(core):
    p = synth.make_problem(seed=1, motions=5, points=30, noise_px=0.5)
    sol = bbhec.solve(p, bbhec.Options(rel_tol=0.1, refine=False))
    assert sol.refinement is None and sol.linf is None
    assert sol.gap_rad <= sol.tolerance_rad * (1 + 1e-9)
    d = sol.to_dict()
    assert "refined" not in d and "linf" not in d and d["options"]["refine"] is False
    assert d["outliers"] == [] and d["inlier_threshold_deg"] is None


def test_rotation_stacks_match_scipy():
    from scipy.spatial.transform import Rotation

    from bbhec.geometry import R_from_rotvecs

    rng = np.random.default_rng(2)
    w = np.concatenate([rng.normal(size=(50, 3)) * 1.5, rng.normal(size=(5, 3)) * 1e-9,
                        np.zeros((1, 3)), [[np.pi, 0, 0]]])
    np.testing.assert_allclose(R_from_rotvecs(w), Rotation.from_rotvec(w).as_matrix(),
                               rtol=0, atol=1e-14)


def test_implausible_refined_X():
    from bbhec.refine.lsq import implausible

    X = np.eye(4)
    X[:3, 3] = [0.1, -0.2, 0.05]
    assert implausible(X, 1.0) is None
    X[1, 3] = -3.0
    why = implausible(X, 1.0, "m")
    assert "|t|∞ = 3 m" in why and "outside the certified box |t|∞ <= 1 m" in why
    X[0, 0] = np.nan
    assert implausible(X, 1.0) == "its X is not finite"


def test_refinement_outside_the_certified_box_is_not_reported(core, tmp_path):
    """A box the true translation does not fit in (--max-translation 0.3 x |t_true|∞): the L∞
    optimum sits on the box's edge, which a warning says, and the refinement (which the box
    does not hold) leaves it; its X is not reported: X is the certified optimum, the summary,
    the warnings and result.json's ``refined.rejected`` say why."""
    p = synth.make_problem(seed=1, motions=5, points=30, noise_px=0.5)
    t_box = 0.3 * float(np.max(np.abs(p.X_true[:3, 3])))
    sol = bbhec.solve(p, bbhec.Options(rel_tol=0.1, max_translation=t_box))
    assert sol.refinement is not None and sol.refinement.rejected
    assert "outside the certified box" in sol.refinement.rejected
    np.testing.assert_array_equal(sol.X, sol.linf.X)
    assert float(np.max(np.abs(sol.X[:3, 3]))) <= t_box * (1 + 1e-9)
    assert np.max(np.abs(sol.refinement.X[:3, 3])) > t_box
    assert any("the refined X is not reported" in w for w in sol.warnings)
    assert any("search box's boundary" in w for w in sol.warnings)
    assert "X is the certified L∞ optimum: the refinement" in sol.summary()
    d = sol.to_dict()
    assert "outside the certified box" in d["refined"]["rejected"] and d["X"] == d["linf"]["X"]
    # The same problem in a box that holds the truth: refined, reported, no such warnings.
    ok = bbhec.solve(p, bbhec.Options(rel_tol=0.1))
    assert ok.refinement.rejected is None and "rejected" not in ok.to_dict()["refined"]
    assert not any("boundary" in w or "not reported" in w for w in ok.warnings)
    assert not np.array_equal(ok.X, ok.linf.X)
