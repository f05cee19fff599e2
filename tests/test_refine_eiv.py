"""The errors-in-variables refinements (bbhec.refine.posenoise, .viewnoise): on synthetic sets
whose robot poses are noisy, they are nearer the truth than the plain fit and estimate the
robot's noise; without robot noise they do not make the answer worse."""
from __future__ import annotations

import math

import numpy as np
import pytest

import bbhec
from bbhec.baselines.scoring import truth_errors
from bbhec.geometry import R_from_rotvec
from bbhec.refine import refine, refine_pose_noise, refine_view_noise
from bbhec.synth import make_arrays

ROBOT_DEG, ROBOT_M = 0.05, 0.0005


def noisy_robot_problem(seed: int, motions: int = 8, points: int = 30, robot: bool = True):
    a = make_arrays(seed=seed, motions=motions, points=points, noise_px=0.3)
    T = np.array(a["T_base_gripper"], dtype=float)
    if robot:
        rng = np.random.default_rng(1000 + seed)
        for v in range(len(T)):
            T[v, :3, :3] = T[v, :3, :3] @ R_from_rotvec(np.radians(rng.normal(scale=ROBOT_DEG,
                                                                               size=3)))
            T[v, :3, 3] += rng.normal(scale=ROBOT_M, size=3)
    return bbhec.Problem.from_arrays(T, a["pairs"], a["x1"], a["x2"], a["pair_index"],
                                     K=a.get("K"), setup="eye-in-hand", X_true=a["X_true"])


def _rms(errs) -> np.ndarray:
    return np.sqrt(np.mean(np.square(errs), axis=0))


@pytest.mark.parametrize("model", ["pose-noise", "view-noise"])
def test_eiv_refinement_is_nearer_the_truth_under_robot_noise(model):
    fit = refine_pose_noise if model == "pose-noise" else refine_view_noise
    plain, eiv, sig = [], [], []
    for seed in range(3):
        p = noisy_robot_problem(seed)
        m = np.ones(p.n_corr, dtype=bool)
        r0 = refine(p, p.X_true, m, loss="cauchy")
        r1 = fit(p, r0.X, m)
        plain.append(truth_errors(r0.X, p.X_true))
        eiv.append(truth_errors(r1.X, p.X_true))
        sig.append(math.degrees(r1.sigma_rot_rad))
    a, b = _rms(plain), _rms(eiv)
    assert b[0] < 0.8 * a[0] and b[1] < 0.8 * a[1], (model, a, b)
    # The robot's rotation noise is found: per view 0.05 deg; a motion combines two views
    # (sqrt(2) x); within a factor 2 either way.
    expect = ROBOT_DEG * (math.sqrt(2.0) if model == "pose-noise" else 1.0)
    assert expect / 2 < np.mean(sig) < 2 * expect, (model, sig)


def test_pose_noise_does_not_hurt_without_robot_noise():
    plain, eiv = [], []
    for seed in range(4):
        p = noisy_robot_problem(seed, robot=False)
        m = np.ones(p.n_corr, dtype=bool)
        r0 = refine(p, p.X_true, m, loss="cauchy")
        plain.append(truth_errors(r0.X, p.X_true))
        eiv.append(truth_errors(refine_pose_noise(p, r0.X, m).X, p.X_true))
    a, b = _rms(plain), _rms(eiv)
    assert b[0] < 1.25 * a[0] and b[1] < 1.25 * a[1], (a, b)


def test_solve_auto_model_picks_view_noise_under_robot_noise():
    assert bbhec.Options().refine_model == "auto"
    p = noisy_robot_problem(0, motions=8)
    sol = bbhec.solve(p, bbhec.Options(rel_tol=0.3, time_limit_s=5))
    mc = sol.refinement.model_choice
    assert mc is not None and mc.chosen == "view-noise", mc
    assert mc.scores["view-noise"] < mc.scores["plain"]
    assert sol.to_dict()["refined"]["model_choice"]["chosen"] == "view-noise"
    assert sol.refinement is not None and sol.refinement.pose_noise is not None
    assert np.array_equal(sol.X, sol.refinement.pose_noise.X)
    d = sol.to_dict()["refined"]
    assert d["pose_noise"]["model"].startswith("robot pose errors per view")
    assert "per view" in sol.summary()
    assert sol.refinement.pose_noise.corrections.shape == (p.n_views, 6)
    with pytest.raises(bbhec.InputError, match="refine_model"):
        bbhec.Options(refine_model="sometimes").check()


def test_view_noise_does_not_hurt_without_robot_noise_and_auto_keeps_it():
    """Exact robot poses: the per-view model estimates (almost) no robot noise and is as near
    the truth as the plain fit, so auto's test does not reject it.  (Where the per-view model
    does hurt, the rendered ROS bag of tests/test_import_rosbag.py, auto rejects it: that test
    asserts the 2 mm.)"""
    from bbhec.refine.select import choose_model

    plain, eiv = [], []
    for seed in range(3):
        p = noisy_robot_problem(seed, robot=False)
        m = np.ones(p.n_corr, dtype=bool)
        r0 = refine(p, p.X_true, m, loss="cauchy")
        r1 = refine_view_noise(p, r0.X, m)
        plain.append(truth_errors(r0.X, p.X_true))
        eiv.append(truth_errors(r1.X, p.X_true))
        assert math.degrees(r1.sigma_rot_rad) < 0.01
        c = choose_model(p, p.X_true, m, loss="cauchy")
        assert c.chosen == "view-noise" and abs(c.relative_difference) < 0.05, c
    a, b = _rms(plain), _rms(eiv)
    assert b[0] < 1.25 * a[0] and b[1] < 1.25 * a[1], (a, b)


def test_view_noise_on_exact_poses_reaches_the_floor_and_says_so():
    """Exact robot poses: the scales' fixed point is 0, which the variance components approach
    only geometrically.  A group the data check less than half a degree of freedom of goes to
    its floor at once and is reported unresolved: the same X as the plain update run to its
    end, in fewer rounds; a noisy robot's groups stay resolved."""
    from bbhec.refine import viewnoise

    p = noisy_robot_problem(0, robot=False)
    m = np.ones(p.n_corr, dtype=bool)
    r0 = refine(p, p.X_true, m, loss="cauchy")
    real = viewnoise.variance_components

    def run(rule: bool, rounds: int):
        calls = []

        def counted(*a, **k):
            out = real(*a, **k)
            calls.append(out)
            return out

        old = viewnoise.UNRESOLVED_REDUNDANCY
        try:
            viewnoise.variance_components = counted
            viewnoise.UNRESOLVED_REDUNDANCY = old if rule else -math.inf
            return refine_view_noise(p, r0.X, m, em_rounds=rounds), calls
        finally:
            viewnoise.variance_components = real
            viewnoise.UNRESOLVED_REDUNDANCY = old

    fit, calls = run(True, 40)
    assert calls[-1][1], "did not settle in 40 rounds"
    assert set(fit.unresolved) == {"rotation", "translation"}, fit.unresolved
    assert calls[-1][2] == fit.unresolved
    assert fit.sigma_rot_rad <= 1.02 * viewnoise.SIGMA_ROT_FLOOR
    assert fit.to_dict()["unresolved"] == ["rotation", "translation"]
    plain, plain_calls = run(False, 80)
    assert plain.unresolved == ()
    assert len(calls) < 0.75 * len(plain_calls), (len(calls), len(plain_calls))
    d = truth_errors(fit.X, plain.X)
    assert d[0] < 2e-3 and d[1] < 2e-4, d
    noisy = noisy_robot_problem(0)
    r0 = refine(noisy, noisy.X_true, m, loss="cauchy")
    assert refine_view_noise(noisy, r0.X, m).unresolved == ()


def test_model_choice_same_with_folds_in_parallel(monkeypatch):
    """The folds of the model choice run two at a time: the same scores as one at a time."""
    from bbhec.refine.select import choose_model

    from bbhec.refine import select

    p = noisy_robot_problem(1, robot=True)
    m = np.ones(p.n_corr, dtype=bool)
    assert p.n_corr < select.FOLD_THREADS_MIN_CORRESPONDENCES   # (so the test lowers it)
    monkeypatch.setattr(select, "FOLD_THREADS_MIN_CORRESPONDENCES", 0)
    one = choose_model(p, p.X_true, m, loss="cauchy", threads=1)
    two = choose_model(p, p.X_true, m, loss="cauchy", threads=2)
    assert one.folds == two.folds >= 2
    assert one.scores == two.scores and one.chosen == two.chosen


def test_auto_skips_the_cross_validation_when_the_robot_noise_fit_resolves_nothing(monkeypatch):
    """The README sample (exact robot poses): the view-noise fit on all the data takes both
    robot sigmas to their floors, so it is the plain fit and there is nothing to choose; auto
    reports that and uses that fit without running the folds."""
    from pathlib import Path

    from bbhec.refine import select

    def no_folds(*a, **k):
        raise AssertionError("the cross-validation ran")

    monkeypatch.setattr(select, "choose_model", no_folds)
    p = bbhec.load_corr(Path(__file__).resolve().parents[1] / "data" / "sample.npz")
    sol = bbhec.solve(p, bbhec.Options(rel_tol=0.01))
    mc = sol.refinement.model_choice
    assert mc.chosen == "view-noise" and mc.folds == 0 and "not resolved" in mc.note, mc
    assert set(sol.refinement.pose_noise.unresolved) == {"rotation", "translation"}
    assert np.array_equal(sol.X, sol.refinement.pose_noise.X)
    d = sol.to_dict()["refined"]["model_choice"]
    assert d["method"].startswith("no cross-validation")
    assert "not resolved" in sol.summary()
