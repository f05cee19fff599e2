"""The board's scale checked against the robot's translations (bbhec.target.scale): a wrong
square size is found, reported and (where gross) corrected, never silent.

Synthetic boards (bbhec.board.synthetic_views) whose given points are the true ones times a
factor: the factor the solve should find is its inverse."""
from __future__ import annotations

import json
import re
from dataclasses import replace

import numpy as np
import pytest

import bbhec
from bbhec.baselines.scoring import truth_errors
from bbhec.board import from_views, synthetic_views
from bbhec.target import TargetOptions, solve_target
from bbhec.target.scale import linear_scale
from test_target import exact_chain

cv2 = pytest.importorskip("cv2", reason="the target-based solve needs OpenCV for PnP")

NOISE = dict(views=12, noise_px=0.2, pose_noise_deg=0.03, pose_noise_m=0.0003)


def board(tmp_path, seed=1, factor=1.0, **kw):
    """A synthetic board problem whose board points are ``factor`` times the true ones."""
    views = synthetic_views(seed=seed, **{**NOISE, **kw})
    path = tmp_path / f"b{seed}.npz"
    np.savez(path, **from_views(views))
    p = bbhec.load_corr(path)
    return replace(p, board_points=np.asarray(p.board_points) * factor), views["X_gt_gripper_cam"]


def test_linear_scale_is_exact_without_noise():
    X, Z, G, C = exact_chain(5)
    for s in (1.0, 2.0, 1e-3, 1.03):
        Cs = C.copy()
        Cs[:, :3, 3] /= s                      # a board s times too small shrinks every t_C
        est = linear_scale(G, Cs, X[:3, :3], Z[:3, :3])
        assert est["estimate"] == pytest.approx(s, rel=1e-9), (s, est)


def test_right_board_is_kept_without_a_warning(tmp_path):
    """The right board: "auto" scales it by its posterior mean, within the estimate's noise of
    1, says nothing, and lands where "fixed" does; "fixed" keeps it exactly."""
    p, Xt = board(tmp_path)
    sol = solve_target(p)
    sc = sol.scale
    assert sc["action"].startswith("estimated under the prior") and not sc["gross"]
    assert sc["prior"] == {"exact": 0.8, "sigma": 0.005} and 0 <= sc["p_off"] < 0.9
    assert abs(sc["estimate"] - 1.0) < 3 * sc["sigma"], sc
    assert abs(sc["used"] - 1.0) < 3 * sc["sigma"] and 0 < sc["sigma_used"] <= sc["sigma"], sc
    assert sc["sigma"] < 0.005 and sc["sigma"] >= sc["sigma_model"]
    assert sol.scale_warning() is None
    assert not any("scale" in line and "warning" in line for line in sol.summary_lines())
    # The stated covariance: the jackknife's, plus the scale's posterior share along ∂X/∂s.
    from bbhec.target.jackknife import inflate

    j, d = sol.jackknife, np.asarray(sc["X_per_unit"])
    assert np.allclose(sol.covariance_X, inflate(sol.bundle.covariance_X, j.k_rotation,
                                                 j.k_translation)
                       + np.outer(d, d) * (sc["sigma_used"] / sc["used"]) ** 2)
    fixed = solve_target(p, TargetOptions(scale="fixed"))
    assert fixed.scale["used"] == 1.0 and fixed.scale["action"] == "kept as given"
    assert fixed.scale["sigma_used"] == 0.0 and fixed.scale_warning() is None
    e_auto, e_fixed = truth_errors(sol.X, Xt), truth_errors(fixed.X, Xt)
    assert e_auto[0] < 1.5 * e_fixed[0] + 1e-4 and e_auto[1] < 1.5 * e_fixed[1] + 1e-5


def test_the_prior_follows_the_robot_only_where_it_shows_the_board_off():
    """posterior(): the data's estimate where they show the board off (many sigmas), the given
    size where they barely see the scale or see it at the given size; in between a weighted
    mean, whose mixture variance is checked against sampling the posterior."""
    from bbhec.target.scale import PRIOR_REL, posterior

    m, s, p = posterior(1.01, 1e-4)
    assert p > 0.999 and m == pytest.approx(1.01, abs=1e-5) and s == pytest.approx(1e-4, rel=1e-2)
    m, s, p = posterior(1.0001, 1e-3)               # the given size, well measured
    assert p < 0.2 and abs(m - 1.0) < 2e-5
    m, s, p = posterior(1.01, 1.0)                 # the robot barely sees the scale
    assert abs(m - 1.0) < 1e-4 and p == pytest.approx(0.2, abs=1e-3)
    m, s, p = posterior(1.004, 0.002)              # 2 sigmas off
    assert 0.2 < p < 0.8 and 1.0 < m < 1.004
    rng = np.random.default_rng(0)
    w = PRIOR_REL ** 2 / (PRIOR_REL ** 2 + 0.002 ** 2)
    off = rng.random(400_000) < p
    draws = np.where(off, 1 + w * 0.004 + np.sqrt(w) * 0.002 * rng.normal(size=off.size), 1.0)
    assert draws.mean() == pytest.approx(m, abs=2e-5) and draws.std() == pytest.approx(s, rel=0.02)
    assert posterior(float("nan"), 0.1) == (1.0, 0.0, 0.0)


@pytest.mark.parametrize("factor", [2.0, 1000.0, 0.9])
def test_a_grossly_wrong_board_is_found_and_corrected(tmp_path, factor):
    """A factor 2, a unit mix-up (mm for m: 1000) or a 10 % wrong square size: the bundle
    adjustment alone absorbs it into the robot's errors with a perfect reprojection; "auto"
    finds it from the robot's translations, scales the board and lands as near the truth as
    with the right board; "fixed" keeps it and says X is likely wrong."""
    right, Xt = board(tmp_path)
    ref = truth_errors(solve_target(right, TargetOptions(jackknife_blocks=0)).X, Xt)
    p, _ = board(tmp_path, factor=factor)
    sol = solve_target(p, TargetOptions(jackknife_blocks=0))
    sc = sol.scale
    assert sc["gross"] and sc["action"].startswith("estimated")
    assert sc["used"] == pytest.approx(1.0 / factor, rel=1e-3), sc
    err = truth_errors(sol.X, Xt)
    assert err[0] < 2 * ref[0] + 1e-3 and err[1] < 2 * ref[1] + 1e-4, (err, ref)
    w = sol.scale_warning("m")
    assert w is not None and "factor" in w and "square size" in w
    fixed = solve_target(p, TargetOptions(jackknife_blocks=0, scale="fixed"))
    assert fixed.scale["used"] == 1.0
    assert "likely wrong" in fixed.scale_warning("m")
    assert truth_errors(fixed.X, Xt)[1] > 10 * err[1]


def test_a_slightly_wrong_board_is_corrected_with_a_warning(tmp_path):
    """3 % off (a printer's scaling), well seen by the robot's translations: "auto" scales it
    by the posterior mean, near the truth, with a warning that names the percentage and how far
    X moved; "fixed" keeps it with a warning of what it does to X; "free" estimates it and lands
    near the truth, with the scale's uncertainty in X's covariance."""
    p, Xt = board(tmp_path, factor=1.03)
    fixed = solve_target(p, TargetOptions(scale="fixed"))
    sc = fixed.scale
    assert sc["used"] == 1.0 and not sc["gross"]
    assert abs(sc["estimate"] - 1 / 1.03) < 3 * sc["sigma"], sc
    w = fixed.scale_warning("m")
    assert w is not None and re.search(r"put the board -[23]\.\d % off", w), w
    assert "--board-scale free" in w
    sol = solve_target(p)
    sc = sol.scale
    assert not sc["gross"] and sc["used"] == pytest.approx(1 / 1.03, abs=3 * sc["sigma"]), sc
    assert truth_errors(sol.X, Xt)[1] < 0.3 * truth_errors(fixed.X, Xt)[1]
    w = sol.scale_warning("m")
    assert w is not None and re.search(r"put the board -[23]\.\d % off", w), w
    assert "were scaled by 0.97" in w and "--board-scale fixed" in w
    free = solve_target(p, TargetOptions(scale="free"))
    assert free.scale["used"] == pytest.approx(1 / 1.03, abs=3 * free.scale["sigma"])
    assert truth_errors(free.X, Xt)[1] < 0.3 * truth_errors(fixed.X, Xt)[1]
    assert free.scale_warning() is None
    # X's stated covariance grows by the scale's share.
    assert np.all(np.diag(free.covariance_X)[3:] >= np.diag(
        free.bundle.covariance_X)[3:] * 0.999)


def test_options_cli_and_result_json(cli, tmp_path):
    with pytest.raises(bbhec.InputError, match="board_scale"):
        bbhec.Options(board_scale="sometimes").check()
    with pytest.raises(ValueError, match="scale"):
        TargetOptions(scale="on").check()
    p, _ = board(tmp_path, factor=2.0, views=8)
    path = tmp_path / "wrong.npz"
    bbhec.io.save_corr(path, **{k: v for k, v in p.to_arrays().items() if v is not None})
    out = tmp_path / "r.json"
    code, text, err = cli("solve", "--corr", path, "--tol", "0.3", "--time-limit", "5",
                          "--board-jackknife-blocks", "0", "--out", out)
    assert code in (0, 4), err
    d = json.loads(out.read_text())
    sc = d["board"]["scale"]
    assert sc["used"] == pytest.approx(0.5, rel=1e-3) and sc["gross"]
    assert d["board"]["options"]["scale"] == "auto"
    assert any("factor" in w for w in d["warnings"]), d["warnings"]
    assert "board scale from the robot's translations" in text + err
    code, _, err = cli("solve", "--corr", path, "--board-scale", "sometimes", "--out", out)
    assert code == 2 and "--board-scale" in err


def test_inspect_reports_the_board_scale(cli, tmp_path):
    for factor, gross in ((1.0, False), (2.0, True)):
        p, _ = board(tmp_path, factor=factor, views=8)
        path = tmp_path / f"f{factor}.npz"
        bbhec.io.save_corr(path, **{k: v for k, v in p.to_arrays().items() if v is not None})
        code, out, err = cli("inspect", path, "--no-uncertainty")
        assert code == 0, err
        m = re.search(r"board scale from the robot's translations \(linear estimate\): (\S+)", out)
        assert m and float(m.group(1)) == pytest.approx(1.0 / factor, rel=0.01), out
        assert ("disagrees with the robot's translations" in out) == gross, out


def test_compare_says_when_the_board_was_rescaled(tmp_path):
    from bbhec.baselines.compare import compare

    p, Xt = board(tmp_path, factor=2.0, views=8)
    res = compare(p, bbhec.Options(rel_tol=0.3, time_limit_s=5, board_jackknife_blocks=0))
    assert any("scaled its points" in n for n in res.notes), res.notes
    ours = next(m for m in res.methods if m.name == "bbhec")
    cv = [m for m in res.methods if m.name.startswith("opencv_")]
    # The OpenCV methods take the board as given: most of them are far off in translation
    # (measured: Tsai, Park, Horaud, Daniilidis, Shah 0.61-0.62 m against bbhec's 0.2 mm).
    far = [m.name for m in cv if truth_errors(m.X, Xt)[1] > 100 * truth_errors(ours.X, Xt)[1]]
    assert len(far) >= 4, far
