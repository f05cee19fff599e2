"""The track refinement (bbhec.refine.tracks): observations shared by the motions of a view are
linked into tracks, X and the scene points are bundle-adjusted over every view that sees them
(refine_model "tracks", robot poses exact; "tracks-view-noise" with each view's pose error, the
robot-noise model "auto" tests where there are tracks)."""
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


def test_track_residuals_same_on_dense_and_sparse_tracks():
    """track_residuals moves every point into every camera where the tracks are dense and
    each view's observations by one product where they are not: both give the plain formula."""
    from bbhec.geometry import inv_T
    from bbhec.refine.tracks import _tangent_basis, _triangulate, track_residuals

    p = chain_problem(2, views=8, noise_px=0.5)
    rng = np.random.default_rng(0)
    for keep in (np.ones(p.n_corr, bool), p.pair_index % 3 != 1):   # dense, then cut tracks
        tr = build_tracks(p, keep)
        W = np.asarray(p.solver_poses) @ p.X_true[None]
        pts = _triangulate(tr, W) + rng.normal(scale=1e-3, size=(tr.n_tracks, 3))
        e1, e2 = _tangent_basis(tr.ray)
        dense = W.shape[0] * tr.n_tracks <= 2 * tr.view.size
        assert dense == bool(keep.all())
        Wi = np.stack([inv_T(w) for w in W])
        q = np.einsum("nij,nj->ni", Wi[tr.view, :3, :3], pts[tr.track]) + Wi[tr.view, :3, 3]
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        want = np.column_stack([np.sum(e1 * q, 1), np.sum(e2 * q, 1)])
        got = track_residuals(tr, e1, e2, W, pts)
        assert np.abs(want).max() > 1e-5
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)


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


def test_auto_picks_tracks_with_view_noise_on_a_noisy_robot():
    """Tracks and robot noise: auto's robot-noise candidate is the tracks model with per-view
    pose errors; it is kept, estimates the robot's noise, and is nearer the truth than the
    pairwise per-view model and the tracks model that takes the poses as exact."""
    from bbhec.refine import refine_view_noise
    from bbhec.refine.tracksnoise import refine_tracks_view_noise

    p = chain_problem(6, views=10, robot_deg=0.05, robot_m=0.0005)
    sol = bbhec.solve(p, bbhec.Options(rel_tol=0.3, time_limit_s=5, board="off"))
    mc = sol.refinement.model_choice
    assert mc.chosen == "tracks-view-noise" and set(mc.scores) == {"plain", "tracks-view-noise"}
    pn = sol.refinement.pose_noise
    assert pn is not None and pn.per == "view, over tracks" and np.array_equal(sol.X, pn.X)
    assert 0.025 < np.degrees(pn.sigma_rot_rad) < 0.1 and 0.00025 < pn.sigma_trans < 0.001, pn
    assert "over tracks" in json.dumps(sol.to_dict()["refined"])
    errs = {"tvn": [], "vn": [], "tracks": []}
    for seed in range(3):
        q = chain_problem(seed, views=12, robot_deg=0.05, robot_m=0.0005)
        r0 = refine(q, q.X_true, loss="cauchy")
        errs["tvn"].append(truth_errors(refine_tracks_view_noise(q, r0.X).X, q.X_true))
        errs["vn"].append(truth_errors(refine_view_noise(q, r0.X).X, q.X_true))
        errs["tracks"].append(truth_errors(refine_tracks(q, r0.X).X, q.X_true))
    rms = {k: np.sqrt(np.mean(np.square(v), axis=0)) for k, v in errs.items()}
    for other in ("vn", "tracks"):
        assert rms["tvn"][0] < 0.7 * rms[other][0] and rms["tvn"][1] < rms[other][1], rms


def test_tracks_with_view_noise_finds_no_robot_noise_on_exact_poses():
    from bbhec.refine.tracksnoise import refine_tracks_view_noise

    p = chain_problem(2, views=12)
    r0 = refine(p, p.X_true, loss="cauchy")
    a, b = refine_tracks(p, r0.X), refine_tracks_view_noise(p, r0.X)
    assert np.degrees(b.sigma_rot_rad) < 0.005, b.sigma_rot_rad
    ea, eb = truth_errors(a.X, p.X_true), truth_errors(b.X, p.X_true)
    assert eb[0] < 1.25 * ea[0] + 1e-3 and eb[1] < 1.25 * ea[1] + 1e-4, (ea, eb)


def test_cli_accepts_the_tracks_model(cli, tmp_path):
    p = chain_problem(1, views=8)
    path = tmp_path / "chain.npz"
    bbhec.io.save_corr(path, **{k: v for k, v in p.to_arrays().items() if v is not None})
    out = tmp_path / "r.json"
    code, _, err = cli("solve", "--corr", path, "--refine-model", "tracks", "--tol", "0.3",
                       "--time-limit", "5", "--out", out, "-q")
    assert code in (0, 4), err          # 4: the 5 s limit stopped the search, result written
    assert json.loads(out.read_text())["refined"]["tracks"]["tracks"] == 48


def test_tracks_with_view_noise_reports_its_own_calibrated_uncertainty():
    """The model's covariance of X (marginalised over the corrections and the points) is what
    bbhec reports for it; over seeds its error-over-sigma RMS is near 1 per axis, where the
    pairwise covariance at the same X is several times too large."""
    from bbhec.geometry import rotvec_from_R
    from bbhec.refine.tracksnoise import refine_tracks_view_noise
    from bbhec.refine.uncertainty import MODEL_COVARIANCE_METHOD, uncertainty

    z, zp = [], []
    for seed in range(8):
        p = chain_problem(seed, views=12, robot_deg=0.05, robot_m=0.0005)
        r0 = refine(p, p.X_true, loss="cauchy")
        t = refine_tracks_view_noise(p, r0.X)
        err = np.concatenate([rotvec_from_R(p.X_true[:3, :3].T @ t.X[:3, :3]),
                              t.X[:3, 3] - p.X_true[:3, 3]])
        z.append(err / np.sqrt(np.diag(t.covariance_X)))
        u = uncertainty(p, t.X, loss="cauchy", f_scale=r0.f_scale_rad)
        zp.append(err / np.concatenate([np.radians(u.rotation_deg), u.translation]))
    rms, rms_p = np.sqrt(np.mean(np.square(z), axis=0)), np.sqrt(np.mean(np.square(zp), axis=0))
    assert np.all((rms > 0.4) & (rms < 1.8)), rms
    assert np.all(rms_p < 0.5 * rms), (rms, rms_p)
    # (The jackknife that then sizes the stated 1-sigma: tests/test_refine_jackknife.py.)
    sol = bbhec.solve(chain_problem(6, views=10, robot_deg=0.05, robot_m=0.0005),
                      bbhec.Options(rel_tol=0.3, time_limit_s=5, board="off",
                                    refine_jackknife_blocks=0))
    assert sol.refinement.model_choice.chosen == "tracks-view-noise"
    d = sol.to_dict()["uncertainty"]
    assert d["method"] == MODEL_COVARIANCE_METHOD
    C = sol.refinement.pose_noise.covariance_X
    assert np.allclose(d["rotation_deg"], np.degrees(np.sqrt(np.diag(C)[:3])))


def test_tracks_model_reports_its_own_calibrated_uncertainty():
    """``--refine-model tracks`` (poses exact) reports its own covariance of X, the points
    marginalised, not the pairwise one; on exact robot poses its error-over-sigma RMS is near 1
    per axis over seeds."""
    from bbhec.geometry import rotvec_from_R
    from bbhec.refine.uncertainty import MODEL_COVARIANCE_METHOD

    z = []
    for seed in range(8):
        p = chain_problem(seed, views=10)
        r0 = refine(p, p.X_true, loss="cauchy")
        t = refine_tracks(p, r0.X)
        assert t.covariance_X is not None and t.covariance_X.shape == (6, 6)
        err = np.concatenate([rotvec_from_R(p.X_true[:3, :3].T @ t.X[:3, :3]),
                              t.X[:3, 3] - p.X_true[:3, 3]])
        z.append(err / np.sqrt(np.diag(t.covariance_X)))
    rms = np.sqrt(np.mean(np.square(z), axis=0))
    assert np.all((rms > 0.4) & (rms < 1.8)), rms
    sol = bbhec.solve(chain_problem(3, views=10),
                      bbhec.Options(rel_tol=0.3, time_limit_s=5, board="off",
                                    refine_model="tracks"))
    d = sol.to_dict()["uncertainty"]
    assert d["method"] == MODEL_COVARIANCE_METHOD
    C = sol.refinement.tracks.covariance_X
    assert np.allclose(d["rotation_deg"], np.degrees(np.sqrt(np.diag(C)[:3])))


def test_tracks_eye_to_hand():
    """Eye-to-hand (a fixed camera watching points on the gripper): the tracks are static in the
    gripper frame; both tracks models are nearer the truth than the pairwise fit (RMS, 3 seeds)."""
    from test_target import _eye_to_hand_problem

    from bbhec.refine.tracksnoise import refine_tracks_view_noise

    pair, tvn = [], []
    for seed in range(3):
        prob, X, _ = _eye_to_hand_problem(np.random.default_rng(seed), views=12, noise_px=0.3)
        assert prob.setup == "eye-to-hand" and build_tracks(prob).n_tracks == 35
        r0 = refine(prob, X, loss="cauchy")
        pair.append(truth_errors(r0.X, X))
        tvn.append(truth_errors(refine_tracks_view_noise(prob, r0.X).X, X))
    a, b = np.sqrt(np.mean(np.square(pair), axis=0)), np.sqrt(np.mean(np.square(tvn), axis=0))
    assert b[0] < 0.8 * a[0] and b[1] < a[1], (a, b)


@pytest.mark.parametrize("cut", [False, True])
def test_tracks_view_noise_jacobian_is_the_derivative(cut):
    """The exact Jacobian of the tracks-view-noise residuals (X, each view's correction, each
    point) agrees with central differences at a state away from zero (so the right Jacobians
    of the rotation vectors matter), on dense tracks and on tracks cut by a fold."""
    from bbhec.refine.tracksnoise import X_step, _Model, _triangulate

    p = chain_problem(3, views=9, noise_px=0.5, robot_deg=0.1, robot_m=0.001)
    mask = (p.pair_index % 3 != 1) if cut else None
    m = _Model(p, mask)
    rng = np.random.default_rng(5)
    X0 = p.X_true
    scale = float(np.max(np.linalg.norm(p.t_B, axis=1)))
    px = np.concatenate([rng.normal(scale=0.05, size=3), rng.normal(scale=0.01 * scale, size=3)])
    d = np.concatenate([rng.normal(scale=0.05, size=(m.V, 3)),
                        rng.normal(scale=0.01 * scale, size=(m.V, 3))], axis=1)
    pts = _triangulate(m.tr, m.W @ X0[None]) + rng.normal(scale=1e-3 * scale, size=(m.T, 3))
    Jx, Jd, Jp = m.jacobians(X0, px, d, pts)
    X = X_step(X0, px)
    for J, k_max, shift in ((Jx, 6, "x"), (Jd, 6, "d"), (Jp, 3, "p")):
        for k in range(k_max):
            h = 1e-6 if (shift != "p" and k < 3) else 1e-6 * scale
            if shift == "x":
                e = np.zeros(6)
                e[k] = h
                f = (m.residuals(X_step(X0, px + e), d, pts)
                     - m.residuals(X_step(X0, px - e), d, pts))
            elif shift == "d":
                D = np.zeros_like(d)
                D[:, k] = h
                f = m.residuals(X, d + D, pts) - m.residuals(X, d - D, pts)
            else:
                P = np.zeros_like(pts)
                P[:, k] = h
                f = m.residuals(X, d, pts + P) - m.residuals(X, d, pts - P)
            numeric = f.reshape(-1) / (2 * h)
            err = np.max(np.abs(J[:, k] - numeric))
            assert err <= 1e-6 * np.max(np.abs(numeric)) + 1e-9, (shift, k, err)


@pytest.mark.parametrize("cut", [False, True, "twice"])
@pytest.mark.parametrize("dense_b", [True, False])
def test_tracks_view_noise_normal_equations_are_jtwj(cut, dense_b, monkeypatch):
    """The blocks of the tracks-view-noise normal equations, formed by per-view and per-point
    sums, equal JᵀWJ and JᵀWr of the full Jacobian (X, every view's correction, every point)
    written out densely, with B dense or sparse; and the Schur product, B C⁻¹ and Bᵀ included,
    is B C⁻¹ Bᵀ. ``"twice"``: cut tracks merged in pairs, so that some points are seen twice in
    one view (B's sparse pattern then sums their blocks)."""
    import dataclasses

    import bbhec.refine.tracksnoise as tn

    monkeypatch.setattr(tn, "DENSE_B_MIN_FILL", 0.0 if dense_b else 2.0)
    p = chain_problem(4, views=7, noise_px=0.5)
    m = tn._Model(p, (p.pair_index % 3 != 1) if cut else None)
    if cut == "twice":
        m.tr = dataclasses.replace(m.tr, track=m.tr.track // 2, n_tracks=(m.T + 1) // 2)
        m.T = m.tr.n_tracks
    normal = tn._Normal(m.tr, m.V)
    assert normal.one_sight == (cut != "twice")
    assert normal.dense_B == dense_b
    rng = np.random.default_rng(2)
    n, V, T = m.n, m.V, m.T
    Jx, Jd, Jp = (rng.normal(size=(2 * n, k)) for k in (6, 6, 3))
    w, r = rng.uniform(0.1, 2.0, size=2 * n), rng.normal(size=2 * n)
    J = np.zeros((2 * n, 6 + 6 * V + 3 * T))
    rows = np.arange(2 * n)
    view, track = np.repeat(m.tr.view, 2), np.repeat(m.tr.track, 2)
    J[:, :6] = Jx
    for k in range(6):
        J[rows, 6 + 6 * view + k] = Jd[:, k]
    for k in range(3):
        J[rows, 6 + 6 * V + 3 * track + k] = Jp[:, k]
    H, g = J.T @ (w[:, None] * J), J.T @ (w * r)
    A, C, B, gc, gp = normal.blocks(Jx, Jd, Jp, w, r)
    c = 6 + 6 * V
    Bd = B if dense_b else B.toarray()
    np.testing.assert_allclose(A, H[:c, :c], rtol=0, atol=1e-9)
    np.testing.assert_allclose(Bd, H[:c, c:], rtol=0, atol=1e-9)
    for t in range(T):
        np.testing.assert_allclose(C[t], H[c + 3 * t:c + 3 * t + 3, c + 3 * t:c + 3 * t + 3],
                                   rtol=0, atol=1e-9)
    np.testing.assert_allclose(gc, g[:c], rtol=0, atol=1e-9)
    np.testing.assert_allclose(gp.reshape(-1), g[c:], rtol=0, atol=1e-9)
    Ci = np.linalg.inv(C + np.eye(3)[None])
    BCi, BCiBt = normal.schur_product(B, Ci)
    Cbig = np.zeros((3 * T, 3 * T))
    for t in range(T):
        Cbig[3 * t:3 * t + 3, 3 * t:3 * t + 3] = Ci[t]
    np.testing.assert_allclose(np.asarray(BCiBt), Bd @ Cbig @ Bd.T, rtol=1e-9, atol=1e-9)
    y, dc = rng.normal(size=3 * T), rng.normal(size=c)
    np.testing.assert_allclose(BCi @ y, Bd @ Cbig @ y, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(B.T @ dc, Bd.T @ dc, rtol=1e-9, atol=1e-9)


def test_state_memo_recomputes_only_for_other_arrays():
    from bbhec.refine.lm import StateMemo

    calls = []
    memo = StateMemo(lambda st: calls.append(st) or float(np.sum(st[0]) + np.sum(st[1])))
    a, b = np.ones(3), np.zeros(2)
    assert memo((a, b)) == 3.0 and memo((a, b)) == 3.0 and len(calls) == 1
    assert memo((a.copy(), b)) == 3.0 and len(calls) == 2       # equal values, other array
    assert memo((a, b + 1)) == 5.0 and len(calls) == 3


def test_tracks_view_noise_rounds_reuse_the_jacobian(monkeypatch):
    """The variance components and the next round's first step are at one state, and share
    one Jacobian: fewer are formed than with every one formed afresh, and X is the same."""
    import bbhec.refine.tracksnoise as tn

    p = chain_problem(5, views=10, robot_deg=0.05, robot_m=0.0005)
    r0 = refine(p, p.X_true, loss="cauchy")
    calls = {"n": 0}
    real = tn._Model.jacobians

    def counted(self, *a):
        calls["n"] += 1
        return real(self, *a)

    monkeypatch.setattr(tn._Model, "jacobians", counted)
    fit = tn.refine_tracks_view_noise(p, r0.X)
    reused = calls["n"]

    class NoMemo:
        def __init__(self, f):
            self.f = f

        def __call__(self, state):
            return self.f(state)

    monkeypatch.setattr(tn, "StateMemo", NoMemo)
    calls["n"] = 0
    fresh = tn.refine_tracks_view_noise(p, r0.X)
    assert reused < calls["n"], (reused, calls["n"])
    assert np.array_equal(fit.X, fresh.X)
