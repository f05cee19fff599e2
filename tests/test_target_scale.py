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
    p, Xt = board(tmp_path)
    sol = solve_target(p)
    sc = sol.scale
    assert sc["used"] == 1.0 and sc["action"] == "kept as given" and not sc["gross"]
    assert abs(sc["estimate"] - 1.0) < 3 * sc["sigma"], sc
    assert sc["sigma"] < 0.005 and sc["sigma"] >= sc["sigma_model"]
    assert sol.scale_warning() is None
    assert not any("scale" in line and "warning" in line for line in sol.summary_lines())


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


def test_a_slightly_wrong_board_is_kept_with_a_warning_and_free_estimates_it(tmp_path):
    """3 % off (a printer's scaling): kept by "auto", with a warning that names the percentage
    and what it does to X's translation; "free" estimates it and lands near the truth, with
    the scale's uncertainty in X's covariance."""
    p, Xt = board(tmp_path, factor=1.03)
    sol = solve_target(p)
    sc = sol.scale
    assert sc["used"] == 1.0 and not sc["gross"]
    assert abs(sc["estimate"] - 1 / 1.03) < 3 * sc["sigma"], sc
    w = sol.scale_warning("m")
    assert w is not None and re.search(r"put the board -[23]\.\d % off", w), w
    assert "--board-scale free" in w
    free = solve_target(p, TargetOptions(scale="free"))
    assert free.scale["used"] == pytest.approx(1 / 1.03, abs=3 * free.scale["sigma"])
    assert truth_errors(free.X, Xt)[1] < 0.3 * truth_errors(sol.X, Xt)[1]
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
