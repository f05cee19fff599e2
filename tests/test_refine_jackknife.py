"""The block jackknife that sizes the stated 1-sigma of the tracks-view-noise refinement
(bbhec.refine.jackknife): its held-sigma refits, its blocks, its factors, where it is skipped,
and how it reaches result.json, the summary and the CLI."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

import bbhec
from bbhec.board import from_views, synthetic_views
from bbhec.jackknife import JACKKNIFE_BLOCKS, inflate, offset_deg
from bbhec.refine import refine
from bbhec.refine.jackknife import tracks_jackknife
from bbhec.refine.tracksnoise import refine_tracks_view_noise
from bbhec.refine.uncertainty import MODEL_COVARIANCE_METHOD


def chain(seed: int, views: int, robot_deg: float = 0.05, robot_m: float = 0.0005,
          drift_deg: float = 0.0) -> bbhec.Problem:
    """Every view sees one set of points, consecutive pairs share views (tracks).  With
    ``drift_deg`` the robot's reported rotations also carry an error that drifts smoothly along
    the capture order (shared by neighbouring views, as on real rigs)."""
    a = from_views(synthetic_views(seed=seed, views=views, noise_px=0.3,
                                   pose_noise_deg=robot_deg, pose_noise_m=robot_m))
    T = np.array(a["T_base_gripper"], dtype=float)
    if drift_deg:
        from bbhec.geometry import R_from_rotvec

        s = np.linspace(0.0, 2.0 * np.pi, views)
        for v in range(views):
            w = np.radians(drift_deg) * np.array([np.sin(s[v]), np.cos(s[v]), 0.5])
            T[v, :3, :3] = T[v, :3, :3] @ R_from_rotvec(w)
    return bbhec.Problem.from_arrays(T, a["pairs"], a["x1"], a["x2"], a["pair_index"],
                                     K=a.get("K"), dist=a.get("dist"), X_true=a["X_true"])


def _fit(p):
    mask = np.ones(p.n_corr, dtype=bool)
    r0 = refine(p, p.X_true, loss="cauchy")
    return refine_tracks_view_noise(p, r0.X), mask


def test_held_sigmas_refit_keeps_them_and_states_no_covariance():
    p = chain(1, views=9)
    fit, mask = _fit(p)
    sig = (fit.sigma_r_rad, fit.sigma_rot_rad, fit.sigma_trans)
    r = refine_tracks_view_noise(p, fit.X, mask, sigmas=sig)
    assert (r.sigma_r_rad, r.sigma_rot_rad, r.sigma_trans) == sig
    assert r.covariance_X is None and r.unresolved == ()
    # From the fit's own answer on the same data it moves little (towards its fixed point).
    off = offset_deg(r.X, fit.X)
    assert np.all(np.abs(off[:3]) < 0.05) and np.all(np.abs(off[3:]) < 0.005), off
    for bad in [(1.0, 2.0), (1.0, -1.0, 1.0), (1.0, float("nan"), 1.0)]:
        with pytest.raises(ValueError, match="sigmas"):
            refine_tracks_view_noise(p, fit.X, mask, sigmas=bad)


def test_blocks_are_runs_of_the_views_and_threads_change_nothing():
    p = chain(2, views=14)
    fit, mask = _fit(p)
    j = tracks_jackknife(p, fit, mask, workers=2)
    assert j.skipped is None and len(j.blocks) == JACKKNIFE_BLOCKS
    assert np.array_equal(np.concatenate(j.blocks), np.arange(14))
    assert j.offsets.shape == (JACKKNIFE_BLOCKS, 6) and j.covariance.shape == (6, 6)
    assert j.k_rotation >= 1.0 and j.k_translation >= 1.0
    assert np.array_equal(tracks_jackknife(p, fit, mask, workers=1).offsets, j.offsets)
    # The factors are the refits' scatter over the model's variance: a model covariance
    # shrunk 100x is inflated back.
    shrunk = tracks_jackknife(p, replace(fit, covariance_X=fit.covariance_X / 100), mask)
    assert shrunk.ratio_rotation == pytest.approx(100 * j.ratio_rotation, rel=1e-6)
    assert shrunk.k_rotation > 20 and shrunk.k_translation > 20


def test_errors_shared_by_neighbouring_views_widen_the_sigma():
    """Independent robot errors: the model's covariance holds and the factors stay near 1.  An
    error that drifts along the capture order moves X with every run of views left out, which
    the model's covariance (independent errors) does not see: the jackknife does.  Measured,
    seeds 0-5 of 16 views: rotation factors 1.0-4.8 (median 1.1) independent, 2.4-7.0 (median
    3.4) with a 0.3° drift; the jackknife of 5 degrees of freedom scatters, so medians."""
    k = {0.0: [], 0.3: []}
    for seed in range(6):
        for drift in k:
            p = chain(seed, views=16, drift_deg=drift)
            fit, mask = _fit(p)
            k[drift].append(tracks_jackknife(p, fit, mask).k_rotation)
    ind, drift = np.median(k[0.0]), np.median(k[0.3])
    assert ind < 2.0, k
    assert drift > 2.5 and drift > 2.0 * ind, k


def test_too_few_views_or_motions_skip_it_and_say_so():
    p = chain(3, views=7)                   # 7 // 2 = 3 blocks: fewer than 4
    fit, mask = _fit(p)
    j = tracks_jackknife(p, fit, mask)
    assert j.blocks == [] and "too few" in j.skipped
    p = chain(3, views=9)
    fit, mask = _fit(p)
    j = tracks_jackknife(p, fit, mask, n_blocks=4)   # each block of 2-3 views leaves 4-5 motions
    assert j.skipped is None
    j = tracks_jackknife(p, replace(fit, covariance_X=None), mask)
    assert "no covariance" in j.skipped
    # A refit that fails is said, not averaged in.
    from bbhec.jackknife import summarize
    off = np.zeros((4, 6))
    off[2, 1] = np.nan
    j = summarize([np.array([0, 1]), np.array([2, 3]), np.array([4, 5]), np.array([6, 7])], off,
                  np.eye(6), method="m")
    assert j.skipped is not None and "[4]" in j.skipped and j.k_rotation == 1.0


def test_solve_states_the_jackknifed_sigma_and_says_how(cli, tmp_path):
    p = chain(6, views=10)
    opts = bbhec.Options(rel_tol=0.3, time_limit_s=5, board="off")
    sol = bbhec.solve(p, opts)
    r = sol.refinement
    assert r.model_choice.chosen == "tracks-view-noise"
    j = r.jackknife
    assert j is not None and j.skipped is None and len(j.blocks) == 5   # 10 views: 5 runs
    C = inflate(r.pose_noise.covariance_X, j.k_rotation, j.k_translation)
    d = sol.to_dict()
    assert np.allclose(d["uncertainty"]["rotation_deg"], np.degrees(np.sqrt(np.diag(C)[:3])))
    assert np.allclose(d["uncertainty"]["translation"], np.sqrt(np.diag(C)[3:]))
    assert d["uncertainty"]["method"].startswith(MODEL_COVARIANCE_METHOD)
    assert "block jackknife over 5 runs" in d["uncertainty"]["method"]
    assert d["refined"]["jackknife"]["k_rotation"] == j.k_rotation
    assert "block jackknife" in sol.summary()
    # Off: the model's covariance, the same X.
    off = bbhec.solve(p, replace(opts, refine_jackknife_blocks=0))
    assert off.refinement.jackknife is None
    assert np.array_equal(off.X, sol.X)
    assert off.to_dict()["uncertainty"]["method"] == MODEL_COVARIANCE_METHOD
    assert np.allclose(off.to_dict()["uncertainty"]["rotation_deg"],
                       np.degrees(np.sqrt(np.diag(r.pose_noise.covariance_X)[:3])))
    # The CLI: the flag, and a bad value named.
    path = tmp_path / "c.npz"
    np.savez(path, **p.to_arrays())
    out = tmp_path / "r.json"
    code, _, err = cli("solve", "--corr", str(path), "--tol", "0.3", "--time-limit", "5",
                       "--refine-jackknife-blocks", "4", "--out", str(out), "-q")
    assert code in (0, 4), err              # 4: the search's time limit (result still written)
    assert len(json.loads(out.read_text())["refined"]["jackknife"]["blocks"]) == 4
    code, _, err = cli("solve", "--corr", str(path), "--refine-jackknife-blocks", "-1")
    assert code == 2 and "--refine-jackknife-blocks" in err, (code, err)
    for bad in (-1, 2.5, True):
        with pytest.raises(bbhec.InputError, match="refine_jackknife_blocks"):
            bbhec.Options(refine_jackknife_blocks=bad).check()
