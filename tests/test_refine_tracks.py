"""The track refinement (bbhec.refine.tracks): observations shared by the motions of a view are
linked into tracks, X and the scene points are bundle-adjusted over every view that sees them
(refine_model "tracks"; "auto" never picks it)."""
from __future__ import annotations

import json

import numpy as np
import pytest

import bbhec
from bbhec.baselines.scoring import truth_errors
from bbhec.board import from_views, synthetic_views
from bbhec.refine import refine
from bbhec.refine.tracks import build_tracks, has_tracks, refine_tracks
from bbhec.synth import make_arrays


def chain_problem(seed: int, views: int = 10, noise_px: float = 0.3, robot_deg: float = 0.0,
                  robot_m: float = 0.0) -> bbhec.Problem:
    """Every view sees one set of points (a board's corners, used as natural features):
    consecutive pairs share their middle view's observations, so each point is one track."""
    a = from_views(synthetic_views(seed=seed, views=views, noise_px=noise_px,
                                   pose_noise_deg=robot_deg, pose_noise_m=robot_m))
    return bbhec.Problem.from_arrays(a["T_base_gripper"], a["pairs"], a["x1"], a["x2"],
                                     a["pair_index"], K=a.get("K"), dist=a.get("dist"),
                                     X_true=a["X_true"])


def test_tracks_link_the_shared_observations_and_nothing_else():
    p = chain_problem(0, views=8)
    tr = build_tracks(p)
    assert tr.n_tracks == 48 and np.all(tr.views_per_track == 8)      # an 8 x 6 grid
    assert tr.view.size == 48 * 8 and tr.mean_views == 8.0
    assert has_tracks(p)
    # Leaving out the motion (3, 4) splits every track in two.
    keep = p.pair_index != 3
    assert build_tracks(p, keep).n_tracks == 96
    # Independent points per motion (bbhec synth): every track is a single correspondence.
    s = make_arrays(seed=1, motions=5, points=20, noise_px=0.5)
    q = bbhec.Problem.from_arrays(s["T_base_gripper"], s["pairs"], s["x1"], s["x2"],
                                  s["pair_index"])
    tq = build_tracks(q)
    assert tq.n_tracks == q.n_corr and tq.mean_views == 2.0 and not has_tracks(q)


def test_tracks_are_nearer_the_truth_than_the_pairwise_fit():
    pair, track = [], []
    for seed in range(4):
        p = chain_problem(seed)
        r0 = refine(p, p.X_true, loss="cauchy")
        r1 = refine_tracks(p, r0.X)
        assert r1.cost <= r1.cost_start and r1.n_tracks == 48
        pair.append(truth_errors(r0.X, p.X_true))
        track.append(truth_errors(r1.X, p.X_true))
    a = np.sqrt(np.mean(np.square(pair), axis=0))
    b = np.sqrt(np.mean(np.square(track), axis=0))
    assert b[0] < 0.8 * a[0] and b[1] < 0.8 * a[1], (a, b)


def test_solve_with_tracks_reports_them():
    p = chain_problem(5, views=10)
    sol = bbhec.solve(p, bbhec.Options(rel_tol=0.3, time_limit_s=5, board="off",
                                       refine_model="tracks"))
    r = sol.refinement
    assert r.model_choice is None and r.tracks is not None and np.array_equal(sol.X, r.tracks.X)
    d = json.loads(json.dumps(sol.to_dict()))["refined"]
    assert d["tracks"]["tracks"] == 48 and d["tracks"]["median_views_per_track"] == 10
    assert "tracks" in d["method"] and "48 tracks" in sol.summary()
    assert np.allclose(d["X"], sol.X)
    rot, tr = truth_errors(sol.X, p.X_true)
    assert rot < 0.1 and tr < 0.005, (rot, tr)


def test_auto_never_picks_tracks():
    """The tracks model takes the robot's poses as exact; auto chooses between the pairwise
    models only, even where there are tracks."""
    p = chain_problem(6, views=10, robot_deg=0.05, robot_m=0.0005)
    sol = bbhec.solve(p, bbhec.Options(rel_tol=0.3, time_limit_s=5, board="off"))
    mc = sol.refinement.model_choice
    assert mc.chosen in ("plain", "view-noise") and set(mc.scores) == {"plain", "view-noise"}
    assert sol.refinement.tracks is None


def test_cli_accepts_the_tracks_model(cli, tmp_path):
    p = chain_problem(1, views=8)
    path = tmp_path / "chain.npz"
    bbhec.io.save_corr(path, **{k: v for k, v in p.to_arrays().items() if v is not None})
    out = tmp_path / "r.json"
    code, _, err = cli("solve", "--corr", path, "--refine-model", "tracks", "--tol", "0.3",
                       "--time-limit", "5", "--out", out, "-q")
    assert code in (0, 4), err          # 4: the 5 s limit stopped the search, result written
    assert json.loads(out.read_text())["refined"]["tracks"]["tracks"] == 48
