"""The block jackknife that sizes the target-based solve's stated 1-sigma
(bbhec.target.jackknife): its blocks, its factors, its floor at the model's covariance, where
it is skipped, and how it reaches result.json, the summary and the CLI.  The synthetic boards
are exact and their scale is kept as given (scale="fixed"), so the stated covariance is the
jackknife's alone (the scale's share is tested in test_target_scale.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest

import bbhec
from bbhec.board import from_views, synthetic_views
from bbhec.geometry import rotvec_from_R
from bbhec.target import TargetOptions, solve_target
from bbhec.target.jackknife import JACKKNIFE_BLOCKS, block_jackknife, inflate

pytest.importorskip("cv2", reason="the target-based solve needs OpenCV for PnP")

FIXED = TargetOptions(scale="fixed")


def board_problem(tmp_path, name="j", **kw):
    views = synthetic_views(**kw)
    path = tmp_path / f"{name}.npz"
    np.savez(path, **from_views(views))
    return bbhec.load_corr(path), views


def test_blocks_are_runs_of_views_and_the_stated_sigma_is_honest(tmp_path):
    """Independent robot errors (the model holds): the stated 1-sigma is never below the
    model's, is not inflated much, and its z-scores against the truth stay near 1."""
    z, ks = [], []
    for seed in range(3):
        prob, views = board_problem(tmp_path, f"s{seed}", seed=seed, views=18, noise_px=0.3,
                                    pose_noise_deg=0.05, pose_noise_m=0.0005)
        sol = solve_target(prob, FIXED)
        j = sol.jackknife
        assert j is not None and j.skipped is None
        # Runs of consecutive views, every used view in exactly one block.
        assert len(j.blocks) == JACKKNIFE_BLOCKS
        assert np.array_equal(np.concatenate(j.blocks), sol.bundle.views)
        assert all(np.all(np.diff(b) >= 1) for b in j.blocks)
        assert j.offsets.shape == (JACKKNIFE_BLOCKS, 6) and j.covariance.shape == (6, 6)
        assert j.k_rotation >= 1.0 and j.k_translation >= 1.0
        assert np.allclose(sol.covariance_X, inflate(sol.bundle.covariance_X, j.k_rotation,
                                                     j.k_translation))
        assert np.all(sol.rotation_sigma_deg >= sol.bundle.rotation_sigma_deg - 1e-15)
        assert np.all(sol.translation_sigma >= sol.bundle.translation_sigma - 1e-15)
        ks += [j.k_rotation, j.k_translation]
        Xt = views["X_gt_gripper_cam"]
        dw = np.degrees(rotvec_from_R(Xt[:3, :3].T @ sol.X[:3, :3])) / sol.rotation_sigma_deg
        dt = (sol.X[:3, 3] - Xt[:3, 3]) / sol.translation_sigma
        z.append(np.concatenate([dw, dt]) ** 2)
    # Measured (seeds 0-2, 18 views): factors 1.0-1.9, RMS z 0.77 (the model's 0.99).
    assert max(ks) < 4.0, ks
    rms_z = float(np.sqrt(np.mean(z)))
    assert 0.4 < rms_z < 2.0, rms_z


def test_the_jackknife_widens_where_the_refits_scatter(tmp_path):
    """Factors are the refits' scatter over the model's variance: a model covariance shrunk
    100x (as if the data were 100x more informative than they are) is inflated back."""
    prob, _ = board_problem(tmp_path, seed=7, views=14, noise_px=0.3, pose_noise_deg=0.05,
                            pose_noise_m=0.0005)
    sol = solve_target(prob, TargetOptions(jackknife_blocks=0, scale="fixed"))
    assert sol.jackknife is None
    assert np.array_equal(sol.covariance_X, sol.bundle.covariance_X)
    j = block_jackknife(prob, sol.bundle)
    # The refits run on threads; serially they give the same offsets bit for bit.
    assert np.array_equal(block_jackknife(prob, sol.bundle, workers=1).offsets, j.offsets)
    from dataclasses import replace
    shrunk = block_jackknife(prob, replace(sol.bundle, covariance_X=sol.bundle.covariance_X / 100))
    assert shrunk.ratio_rotation == pytest.approx(100 * j.ratio_rotation, rel=1e-6)
    assert shrunk.k_rotation > 20 and shrunk.k_translation > 20
    assert np.allclose(shrunk.offsets, j.offsets)


def test_too_few_views_skip_the_jackknife_and_say_so(tmp_path):
    prob, _ = board_problem(tmp_path, seed=3, views=7, noise_px=0.3, pose_noise_deg=0.05,
                            pose_noise_m=0.0005)
    sol = solve_target(prob, FIXED)
    assert sol.jackknife.skipped is not None and "7 views" in sol.jackknife.skipped
    assert np.array_equal(sol.covariance_X, sol.bundle.covariance_X)
    assert any("block jackknife skipped: 7 views" in ln for ln in sol.summary_lines("m"))
    d = sol.to_dict()
    assert d["jackknife"]["skipped"] == sol.jackknife.skipped
    assert "skipped" in d["uncertainty"]["method"]


def test_result_json_summary_and_cli(cli, tmp_path):
    prob, _ = board_problem(tmp_path, "cli", seed=4, views=12, noise_px=0.3,
                            pose_noise_deg=0.05, pose_noise_m=0.0005)
    res = tmp_path / "r.json"
    code, out, err = cli("solve", "--corr", prob.path, "--tol", "0.3", "--time-limit", "5",
                         "--out", res, "--no-convention-check", "--board-scale", "fixed")
    assert code in (0, 4), err
    d = json.loads(res.read_text())
    b = d["board"]
    j = b["jackknife"]
    assert len(j["blocks"]) == JACKKNIFE_BLOCKS and j["skipped"] is None
    u = b["uncertainty"]
    # The stated 1-sigma is the model's times the square root of the factors.
    assert np.allclose(u["rotation_deg"],
                       np.array(u["model"]["rotation_deg"]) * np.sqrt(j["k_rotation"]))
    assert np.allclose(u["translation"],
                       np.array(u["model"]["translation"]) * np.sqrt(j["k_translation"]))
    # The top-level uncertainty is the stated one and says how it was sized.
    assert np.allclose(d["uncertainty"]["rotation_deg"], u["rotation_deg"])
    assert "block jackknife" in d["uncertainty"]["method"]
    assert "sized by a block jackknife over 6 runs of consecutive views" in out
    big = j["largest_shift"]
    off = np.array(j["offsets"])
    assert big["rotation_deg"] == pytest.approx(np.linalg.norm(off[:, :3], axis=1).max())
    assert big["views"] in j["blocks"]
    assert f"leaving out views {big['views'][0]}-{big['views'][-1]} moves X most" in out
    code, out, err = cli("solve", "--corr", prob.path, "--tol", "0.3", "--time-limit", "5",
                         "--out", res, "--no-convention-check", "--board-jackknife-blocks", "0",
                         "--board-scale", "fixed")
    assert code in (0, 4), err
    d = json.loads(res.read_text())
    assert d["board"]["jackknife"] is None and d["board"]["options"]["jackknife_blocks"] == 0
    assert np.allclose(d["board"]["uncertainty"]["rotation_deg"],
                       d["board"]["uncertainty"]["model"]["rotation_deg"])
    code, out, err = cli("solve", "--corr", prob.path, "--board-jackknife-blocks", "-2")
    assert code == 2 and "board_jackknife_blocks" in err, (code, err)


def test_options_reject_a_bad_block_count():
    with pytest.raises(bbhec.InputError, match="board_jackknife_blocks"):
        bbhec.Options(board_jackknife_blocks=-1).check()
    with pytest.raises(bbhec.InputError, match="board_jackknife_blocks"):
        bbhec.Options(board_jackknife_blocks=2.5).check()
    with pytest.raises(ValueError, match="jackknife_blocks"):
        TargetOptions(jackknife_blocks=True).check()
