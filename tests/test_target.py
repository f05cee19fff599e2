"""Target-based calibration (bbhec.target): the convex relaxation, the bundle adjustment with
robot-pose errors and estimated noise, and its use in bbhec.solve / result.json.

Synthetic boards (bbhec.board.synthetic_views) with known X, Z and noise; the shared rendered
sets (ground truth X) against OpenCV's methods on the same PnP poses."""
from __future__ import annotations

import json

import numpy as np
import pytest

import bbhec
from bbhec.baselines.scoring import truth_errors
from bbhec.board import from_views, pair_correspondences, synthetic_views
from bbhec.geometry import inv_T, make_T, R_from_rotvec, random_rotation, rotvec_from_R
from bbhec.target import TargetOptions, solve_target
from bbhec.target.relaxation import solve_relaxation

cv2 = pytest.importorskip("cv2", reason="the target-based solve needs OpenCV for PnP")


def board_problem(tmp_path, name="b", **kw) -> tuple[bbhec.Problem, dict]:
    views = synthetic_views(**kw)
    path = tmp_path / f"{name}.npz"
    np.savez(path, **from_views(views))
    return bbhec.load_corr(path), views


def exact_chain(seed: int, views: int = 8):
    """(X, Z, G, C) with ``G_v Z = X C_v`` exactly, for random rigid transforms."""
    rng = np.random.default_rng(seed)
    X = make_T(random_rotation(rng), rng.normal(size=3) * 0.1)
    Z = make_T(random_rotation(rng), rng.normal(size=3))
    G = np.array([make_T(random_rotation(rng), rng.normal(size=3)) for _ in range(views)])
    return X, Z, G, inv_T(X)[None] @ G @ Z[None]


def test_relaxation_is_tight_and_exact_without_noise():
    X, Z, G, C = exact_chain(3)
    r = solve_relaxation(G, C, np.arange(8))
    assert r.relative_gap < 1e-6 and r.eigenvalue_ratio < 1e-6, r.to_dict()
    assert np.abs(r.X - X).max() < 1e-6 and np.abs(r.Z - Z).max() < 1e-6


def test_relaxation_certificate_is_a_lower_bound_under_noise():
    rng = np.random.default_rng(4)
    X = make_T(random_rotation(rng), rng.normal(size=3) * 0.1)
    Z = make_T(random_rotation(rng), rng.normal(size=3))
    G = np.array([make_T(random_rotation(rng), rng.normal(size=3)) for _ in range(10)])
    C = inv_T(X)[None] @ G @ Z[None]
    for k in range(10):  # noisy board poses
        C[k] = C[k] @ make_T(R_from_rotvec(rng.normal(scale=0.01, size=3)),
                             rng.normal(scale=0.005, size=3))
    r = solve_relaxation(G, C, np.arange(10))
    assert r.lower <= r.upper * (1 + 1e-6)
    assert truth_errors(r.X, X)[0] < 1.0           # degrees
    assert r.eigenvalue_ratio < 1e-4                # tight here: the start is the global optimum


def test_bundle_recovers_x_and_the_noise_levels(tmp_path):
    """Pixel noise 0.3 px and robot-pose noise 0.05 deg / 0.5 mm: the estimated sigmas come
    back within 25 %, X within a few sigma, and the reported 1-sigma is not overconfident."""
    z2 = []
    for seed in range(4):
        prob, views = board_problem(tmp_path, f"s{seed}", seed=seed, views=15, noise_px=0.3,
                                    pose_noise_deg=0.05, pose_noise_m=0.0005)
        sol = solve_target(prob)
        b = sol.bundle
        assert b.sigma_px == pytest.approx(0.3, rel=0.25)
        assert b.sigma_rotation_deg == pytest.approx(0.05, rel=0.25)
        assert b.sigma_translation == pytest.approx(0.0005, rel=0.25)
        Xt = views["X_gt_gripper_cam"]
        rot, tr = truth_errors(sol.X, Xt)
        assert rot < 0.2 and tr < 0.003, (seed, rot, tr)
        dw = rotvec_from_R(Xt[:3, :3].T @ sol.X[:3, :3]) / np.radians(b.rotation_sigma_deg)
        dt = (sol.X[:3, 3] - Xt[:3, 3]) / b.translation_sigma
        z2.append(np.concatenate([dw, dt]) ** 2)
        # The intrinsics are right: the prior keeps them within a pixel.
        assert np.abs(b.K - views["K"]).max() < 1.0
    rms_z = float(np.sqrt(np.mean(z2)))
    assert 0.5 < rms_z < 2.0, rms_z


def test_bundle_beats_opencv_under_robot_noise(tmp_path):
    """Robot-pose noise is what the classical methods do not model: the target-based rotation
    is closer to the truth than each OpenCV method's (RMS over 8 seeds).  The translation is
    limited by the robot's own translation noise, which every method sees the same way: ours is
    within 1.35x of the best method's (measured over 20 seeds with the true sigmas: 0.82 mm
    against Park's 0.81 mm; over these 8, 0.74 against 0.57).  The board is exact here, so its
    scale is kept as given ("fixed"): "auto" would follow the robot's translations where they
    show the board off, and with 1 mm of robot noise over 12 views they sometimes seem to (an
    estimate 2.4 sigmas off in one seed: 1.08 mm RMS over the 8)."""
    from bbhec.baselines import opencv

    ours, theirs = [], {m: [] for m in opencv.HAND_EYE_METHODS}
    for seed in range(8):
        prob, views = board_problem(tmp_path, f"o{seed}", seed=100 + seed, views=12,
                                    noise_px=0.2, pose_noise_deg=0.1, pose_noise_m=0.001)
        Xt = views["X_gt_gripper_cam"]
        ours.append(truth_errors(solve_target(prob, TargetOptions(scale="fixed")).X, Xt))
        poses = opencv.board_poses(prob)
        for m in theirs:
            theirs[m].append(truth_errors(opencv.hand_eye(prob, poses, m), Xt))
    mine = np.sqrt(np.mean(np.square(ours), axis=0))
    rms = {m: np.sqrt(np.mean(np.square(errs), axis=0)) for m, errs in theirs.items()}
    for m, e in rms.items():
        assert mine[0] < e[0], (m, mine, e)
    assert mine[1] < 1.35 * min(e[1] for e in rms.values()), (mine, rms)


def _eye_to_hand_problem(rng, views=10, noise_px=0.1):
    """A fixed camera (X = T_base_cam) watching a board on the gripper (Z = T_gripper_board)."""
    from bbhec.board import grid_points
    from bbhec.camera import normalised_to_pixels

    K = np.array([[800.0, 0, 640], [0, 800.0, 480], [0, 0, 1]])
    pts = grid_points(7, 5, 0.03)
    X = make_T(R_from_rotvec([np.pi, 0, 0]), [0.5, 0.0, 1.0])     # looking down at z = 0
    Z = make_T(R_from_rotvec(rng.normal(scale=0.2, size=3)), [0.0, 0.0, 0.05])
    T_bg, uv = [], []
    while len(T_bg) < views:
        T = make_T(R_from_rotvec(rng.normal(scale=0.3, size=3)),
                   [0.5, 0.0, 0.4] + rng.uniform(-0.1, 0.1, size=3))
        pc = pts @ (inv_T(X) @ T @ Z)[:3, :3].T + (inv_T(X) @ T @ Z)[:3, 3]
        if np.any(pc[:, 2] < 0.1):
            continue
        px = normalised_to_pixels(pc[:, :2] / pc[:, 2:3], K)
        if px.min() < 10 or px[:, 0].max() > 1270 or px[:, 1].max() > 950:
            continue
        T_bg.append(T)
        uv.append(px + rng.normal(scale=noise_px, size=px.shape))
    T_bg, uv = np.array(T_bg), np.array(uv)
    pairs = np.array([(v, v + 1) for v in range(views - 1)])
    pairs, x1, x2, pair_index, _ = pair_correspondences(uv, pairs)
    prob = bbhec.Problem.from_arrays(T_bg, pairs, x1, x2, pair_index, K=K, setup="eye-to-hand",
                                     board_points=pts, board_uv=uv)
    return prob, X, Z


def test_eye_to_hand_board():
    prob, X, Z = _eye_to_hand_problem(np.random.default_rng(7))
    sol = solve_target(prob, TargetOptions(robot_noise=False, intrinsics="fixed"))
    rot, tr = truth_errors(sol.X, X)
    assert rot < 0.05 and tr < 0.002, (rot, tr)
    assert truth_errors(sol.Z, Z)[0] < 0.1
    assert sol.relaxation.eigenvalue_ratio < 1e-4


def test_solve_reports_the_board_answer_and_keeps_the_2d2d_optimum(tmp_path):
    prob, views = board_problem(tmp_path, seed=2, views=10, noise_px=0.2, pose_noise_deg=0.03,
                                pose_noise_m=0.0003)
    sol = bbhec.solve(prob, bbhec.Options(rel_tol=0.3, time_limit_s=5))
    assert sol.board is not None and np.array_equal(sol.X, sol.board.X)
    assert sol.linf is not None and sol.refinement is not None
    # The reported error is the exact 2D-2D error of the reported X.
    assert sol.error_deg == pytest.approx(bbhec.evaluate(prob, sol.X).max_deg, rel=1e-9)
    assert sol.lower_bound_rad <= sol.linf.error_rad + 1e-12
    d = json.loads(sol.to_json())
    blk = d["board"]
    for key in ("X", "Z", "reprojection_rms_px", "reprojection_max_px", "uncertainty", "noise",
                "relaxation", "pnp"):
        assert key in blk, key
    assert np.allclose(blk["X"], d["X"])
    assert d["uncertainty"]["method"].startswith("board bundle adjustment")
    assert "board" in sol.summary()
    off = bbhec.solve(prob, bbhec.Options(rel_tol=0.3, time_limit_s=5, board="off"))
    assert off.board is None and "board" not in json.loads(off.to_json())
    Xt = views["X_gt_gripper_cam"]
    assert truth_errors(sol.X, Xt)[0] < truth_errors(off.X, Xt)[0]


def test_options_check_board_values():
    with pytest.raises(bbhec.InputError, match="board_intrinsics"):
        bbhec.Options(board_intrinsics="maybe").check()
    with pytest.raises(bbhec.InputError, match="'board'"):
        bbhec.Options(board="on").check()
    with pytest.raises(bbhec.InputError, match="board_robot_rotation"):
        bbhec.Options(board_robot_rotation="diagonal").check()
    from bbhec.target.bundle import BundleOptions
    with pytest.raises(ValueError, match="rotation_shape"):
        BundleOptions(rotation_shape=-np.eye(3)).check()


def test_a_wrong_k_is_freed_and_a_right_one_kept(tmp_path):
    """intrinsics="auto": K off by 6 px / 4 px in the principal point and 1 % in focal length is
    rejected by the likelihood ratio and by the held-out views (the predictive cost), and the
    free K brings X back near the truth; the right K is kept."""
    for seed in range(2):
        v = synthetic_views(seed=seed, views=14, noise_px=0.3, pose_noise_deg=0.05,
                            pose_noise_m=0.0005)
        wrong = dict(v, K=v["K"] @ np.diag([1.01, 1.01, 1.0]) + np.array(
            [[0, 0, 6.0], [0, 0, -4.0], [0, 0, 0]]))
        for views, should_free in ((wrong, True), (v, False)):
            path = tmp_path / f"k{seed}{should_free}.npz"
            np.savez(path, **from_views(views))
            sol = solve_target(bbhec.load_corr(path))
            test = sol.bundle.intrinsics_test
            assert test["freed"] is should_free, (seed, test)
            assert sol.bundle.intrinsics == ("free" if should_free else "fixed")
            rot, tr = truth_errors(sol.X, v["X_gt_gripper_cam"])
            assert rot < 0.15 and tr < 0.004, (seed, should_free, rot, tr)
            if should_free:
                assert test["cv_cost_difference"] < -2 * test["cv_cost_standard_error"], test
                # Nearer the true K than the given one (off by 9 px in focal length).
                assert (np.abs(sol.bundle.K - v["K"]).max()
                        < 0.6 * np.abs(wrong["K"] - v["K"]).max()), sol.bundle.K
                assert "refined: the data reject the given K" in "\n".join(sol.summary_lines("m"))


def test_a_free_k_is_kept_only_where_no_held_out_measure_gets_worse():
    """The held-out decision (bbhec.target.bundle.intrinsics_cv_decision) on the measured
    figures: CS_synthetic_1 (both better: freed), a wrong synthetic K (cost better, pixels
    worse by under a standard error: freed), koide_calib_a (neither better: kept) and
    koide3's calib_b (cost better by 2.5 standard errors, pixels worse by 2.04: kept, vetoed)."""
    from bbhec.target.bundle import intrinsics_cv_decision

    assert intrinsics_cv_decision(-0.6316, 0.0401, -1.691, 0.5644) == (True, False)
    assert intrinsics_cv_decision(0.12, 0.14, -3.9, 0.9) == (True, False)
    assert intrinsics_cv_decision(0.0282, 0.0179, -0.965, 3.4295) == (False, False)
    assert intrinsics_cv_decision(0.0418, 0.0205, -19.01, 7.58) == (False, True)
    assert intrinsics_cv_decision(-0.5, 0.01, 3.0, 1.0) == (False, True)    # cost worse


def test_real_k_rejected_by_the_likelihood_ratio_alone_is_kept(tmp_path, shared_data):
    """koide_calib_a: the likelihood ratio is far past its threshold (real noise is not
    Gaussian), but a free K predicts the held-out views no better, so the given K is kept (a
    free K doubled the spread of X between halves of this set)."""
    out = tmp_path / "koide.npz"
    np.savez(out, **from_views(shared_data / "views" / "koide_calib_a.npz"))
    sol = solve_target(bbhec.load_corr(out))
    test = sol.bundle.intrinsics_test
    assert test["likelihood_ratio"] > 5 * test["threshold"], test
    assert test["freed"] is False and sol.bundle.intrinsics == "fixed", test
    assert "does not predict held-out views better" in "\n".join(sol.summary_lines("m"))


@pytest.mark.parametrize("name", ["CS_synthetic_1", "CS_synthetic_2", "CS_synthetic_3"])
def test_rendered_sets_beat_the_best_opencv_method_per_axis(tmp_path, shared_data, name):
    """Issue 11: on the rendered sets the target-based X is closer to X_true than the best of
    OpenCV's five calibrateHandEye methods, in rotation and in translation separately."""
    from bbhec.baselines import opencv

    src = shared_data / "views" / f"{name}.npz"
    out = tmp_path / f"{name}.npz"
    np.savez(out, **from_views(src))
    prob = bbhec.load_corr(out)
    Xt = prob.X_true
    sol = solve_target(prob)
    rot, tr = truth_errors(sol.X, Xt)
    poses = opencv.board_poses(prob)
    best = np.min([truth_errors(opencv.hand_eye(prob, poses, m), Xt)
                   for m in opencv.HAND_EYE_METHODS], axis=0)
    assert rot < best[0] and tr < best[1], (name, rot, tr, best)


def test_cli_inspect_and_solve_with_a_board(cli, tmp_path):
    prob, views = board_problem(tmp_path, "cli", seed=5, views=8, noise_px=0.2)
    code, out, err = cli("inspect", prob.path, "--no-uncertainty")
    assert code == 0, err
    assert "board: 48 points, seen by 8 of 8 views" in out, out
    res = tmp_path / "r.json"
    code, out, err = cli("solve", "--corr", prob.path, "--tol", "0.3", "--time-limit", "5",
                         "--out", res, "--no-convention-check")
    assert code in (0, 4), err
    d = json.loads(res.read_text())
    assert np.allclose(d["X"], d["board"]["X"]) and d["options"]["board"] == "auto"
    assert "X is the target-based answer" in out
    assert truth_errors(np.array(d["X"]), views["X_gt_gripper_cam"])[0] < 0.05
    code, out, err = cli("solve", "--corr", prob.path, "--tol", "0.3", "--time-limit", "5",
                         "--out", res, "--board", "off", "--no-convention-check")
    d = json.loads(res.read_text())
    assert "board" not in d and d["options"]["board"] == "off"
    code, out, err = cli("solve", "--corr", prob.path, "--board-intrinsics", "sometimes")
    assert code == 2 and "--board-intrinsics" in err


def test_cli_solve_with_a_given_rotation(cli, tmp_path):
    """--rotation R.txt: the L-inf translation for that rotation (Heller et al. 2011)."""
    path = tmp_path / "s.npz"
    code, _, err = cli("synth", "--out", path, "--seed", "3", "--motions", "5", "--points", "30",
                       "--noise-px", "0.3")
    assert code == 0, err
    X_true = np.load(path)["X_true"]
    np.savetxt(tmp_path / "R.txt", X_true[:3, :3])
    res = tmp_path / "r.json"
    code, out, err = cli("solve", "--corr", path, "--rotation", tmp_path / "R.txt", "--out", res)
    assert code == 0, err
    d = json.loads(res.read_text())
    assert np.allclose(np.array(d["X"])[:3, :3], X_true[:3, :3])
    E_true = bbhec.evaluate(bbhec.load_corr(path), X_true).max_deg
    assert d["error_deg"] <= E_true + 1e-9 and d["lower_bound_deg"] == 0.0
    assert d["stats"]["translation_lower_bound_deg"] <= d["error_deg"] + 1e-12
    assert any("rotation was given" in w for w in d["warnings"])
    (tmp_path / "bad.txt").write_text("1 0 0\n0 1 0\n0 0 2\n")
    code, out, err = cli("solve", "--corr", path, "--rotation", tmp_path / "bad.txt", "--out", res)
    assert code == 3 and "not a rotation" in err


def test_gross_robot_pose_errors_are_found_and_left_out(tmp_path):
    """Two views' robot poses are wrong (5 deg about x; 20 mm along x): both are named with
    their errors, left out, and X stays near the truth (Park's X is 0.5 deg off here)."""
    v = synthetic_views(seed=0, views=14, noise_px=0.2, pose_noise_deg=0.03, pose_noise_m=0.0003)
    T = v["robot_poses_T_base_gripper"]
    T[3, :3, :3] = T[3, :3, :3] @ R_from_rotvec(np.radians([5.0, 0.0, 0.0]))
    T[7, :3, 3] += [0.02, 0.0, 0.0]
    path = tmp_path / "gross.npz"
    np.savez(path, **from_views(v))
    sol = solve_target(bbhec.load_corr(path))
    out = {o["view"]: o for o in sol.robot_pose_outliers}
    assert set(out) == {3, 7}, sol.robot_pose_outliers
    assert out[3]["rotation_deg"] == pytest.approx(5.0, abs=0.5)
    assert out[7]["translation"] == pytest.approx(0.02, abs=0.003)
    assert 3 not in sol.bundle.views and 7 not in sol.bundle.views
    rot, tr = truth_errors(sol.X, v["X_gt_gripper_cam"])
    assert rot < 0.1 and tr < 0.001, (rot, tr)
    assert "left out" in "\n".join(sol.summary_lines("m"))
    assert sol.to_dict()["robot_pose_outliers"][0]["view"] in (3, 7)


def test_pose_outlier_threshold_holds_its_level_on_gaussian_robot_errors():
    """The worst of n views' statistics exceeds the threshold in at most alpha of the sets
    whose robot errors are all Gaussian (the noise estimated from the other views, the worst
    view picked): the chi2(6) quantile it replaced fails that with few views."""
    from scipy import stats

    from bbhec.target import pose_outlier_threshold, pose_statistics

    rng = np.random.default_rng(0)
    alpha, sets = 0.05, 40000
    for n in (8, 11, 21):
        thr = pose_outlier_threshold(n, alpha)
        assert thr > stats.chi2(6).isf(alpha / n)
        d = rng.normal(size=(sets, n, 6)) * np.array([0.01] * 3 + [0.002] * 3)
        worst = pose_statistics(d).max(axis=-1)
        rate = float(np.mean(worst > thr))
        # Bonferroni is conservative only by the overlap of the views' tails (small here);
        # 40000 sets put the rate within about 0.0011 (one standard error).
        assert 0.04 < rate <= alpha + 0.004, (n, rate)
        # The per-view chi2(6) quantile at alpha / n, the F tails ignored, is too eager.
        assert np.mean(worst > stats.chi2(6).isf(alpha / n)) > rate + 0.02, n
    # The default family-wise level, as the solve uses it.
    assert pose_outlier_threshold(11) == pytest.approx(38.2, abs=0.1)
    assert pose_outlier_threshold(22) == pytest.approx(34.4, abs=0.1)


def test_anisotropic_robot_rotation_error_is_estimated_and_falls_back_when_unresolved(tmp_path):
    """A robot whose rotation error is 7.5x larger about the gripper's z axis than about x and
    y (0.02, 0.02, 0.15 deg): the anisotropic model finds the noisy axis in every seed (4.5x
    or more), its per-axis sigmas come back within a factor 2 (median over the seeds; measured
    0.64x on x, 1.2x on y, 1.0x on z), and X's reported 1-sigma stays calibrated (RMS z
    measured 1.3).  Where the views
    cannot resolve the robot's errors (0.001 deg under 0.3 px corners) the shape would follow
    the images' information, not the robot's, so the model stays isotropic."""
    sig = np.array([0.02, 0.02, 0.15])
    est, z2 = [], []
    for seed in range(4):
        prob, views = board_problem(tmp_path, f"a{seed}", seed=seed, views=20, noise_px=0.3,
                                    pose_noise_deg=sig, pose_noise_m=0.0005)
        b = solve_target(prob).bundle
        assert b.robot_rotation == "anisotropic", b.redundancy
        a = b.robot_rotation_sigma_deg
        assert a[2] > 2.0 * max(a[0], a[1]), (seed, a)
        est.append(a)
        Xt = views["X_gt_gripper_cam"]
        z2.append((rotvec_from_R(Xt[:3, :3].T @ b.X[:3, :3]) / np.radians(b.rotation_sigma_deg)) ** 2)
        assert np.trace(b.rotation_shape) == pytest.approx(3.0)
        assert b.to_dict()["noise"]["robot_rotation_model"] == "anisotropic"
    ratio = np.median(est, axis=0) / sig
    assert np.all(ratio < 2.0) and np.all(ratio > 0.5), ratio
    assert 0.5 < float(np.sqrt(np.mean(z2))) < 2.0
    prob, _ = board_problem(tmp_path, "exact", seed=0, views=20, noise_px=0.3,
                            pose_noise_deg=0.001, pose_noise_m=1e-6)
    b = solve_target(prob).bundle
    assert b.robot_rotation == "isotropic", b.redundancy
    assert np.allclose(b.rotation_shape, np.eye(3))
    iso = solve_target(prob, TargetOptions(robot_rotation="isotropic")).bundle
    assert np.allclose(b.X, iso.X)
