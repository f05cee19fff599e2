"""The Rust core (``bbhec._core``) held to the Python reference (``bbhec.reference``).

(a) global optimality on the reference's 20 recorded small problems (golden_data.py; a few are
    re-solved live by tests/test_reference_golden.py), (b) lens rows and the LP, (c) the exact
    error, (d) the real data sets in ../shared/data.  ``pytest -s`` prints the numbers.

Skipped with a reason when the extension (or the data) is missing, except under CI=true,
where that is a failure.
"""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

from bbhec.reference import (BoxLP, exact_errors, lens_rows, load_corr_arrays, make_small_problem,
                             problem_arrays, rotation_distance, rotation_from_rotvec)
from bbhec.reference import golden

from conftest import _missing  # the skip-or-fail-under-CI policy (conftest also gives `core`)

ROUND = 1e-12  # rounding slack of the cross-checks (rad)


@pytest.fixture(scope="module")
def golden_record():
    return golden.load_golden()


def _margin(t_B, rel=1e-9):
    return rel * float(np.max(np.linalg.norm(t_B, axis=1)))


# ----------------------------------------------------------------------------- (a)
@pytest.mark.parametrize("i", range(len(golden.CASES)))
def test_rust_agrees_with_reference_on_small_problems(core, golden_record, i):
    rec = golden_record["cases"][i]
    pb = golden.case_problem(i)
    assert np.allclose(golden.fingerprint(pb), rec["fingerprint"], rtol=1e-9, atol=1e-9), \
        "the generator changed: recompute bbhec/reference/golden_data.py (python -m bbhec.reference.golden --write)"
    args = problem_arrays(pb)
    prior = golden.case_prior(i, pb)
    res = core.solve(*args, dict(rel_tol=golden.REL_TOL, abs_tol=golden.ABS_TOL, threads=0),
                     prior_rotation=prior)
    Er, Lr = float(res["error"]), float(res["lower_bound"])
    Ef, Lf = rec["error"], rec["lower_bound"]
    st = res["stats"]
    print(f"\n{pb.name:52s} N={pb.n_corr:3d} rust E={Er:.9e} L={Lr:.9e} {res['status']} "
          f"cubes={st['cubes_visited']} {st['wall_time_s']:.2f}s | ref E={Ef:.9e} L={Lf:.9e} "
          f"cubes={rec['stats']['cubes_visited']} {rec['stats']['wall_time_s']:.1f}s")
    assert res["status"] == "optimal"
    assert res["max_translation"] == pytest.approx(rec["t_max"], rel=1e-12)
    # the reported E is the exact E at the reported X, by both evaluations
    assert Er == pytest.approx(float(np.max(res["errors"])), abs=1e-15)
    assert abs(Er - float(np.max(exact_errors(*args, res["R"], res["t"])))) < 1e-10
    # both are certified: each lower bound is below the other's achieved error ...
    assert Lr <= Ef + ROUND, "Rust's lower bound is above an error the reference achieved"
    assert Lf <= Er + ROUND, "Rust's error is above the reference's certified lower bound"
    # ... and the two errors agree within the larger gap
    assert abs(Er - Ef) <= max(Er - Lr, Ef - Lf) + ROUND
    assert Er - Lr <= max(golden.ABS_TOL, golden.REL_TOL * Er) * (1 + 1e-9) + ROUND


# ----------------------------------------------------------------------------- (b)
def _random_geometry(seed):
    rng = np.random.default_rng(seed)
    pb = make_small_problem(seed=seed, motions=int(rng.integers(2, 6)), points=int(rng.integers(3, 12)),
                            noise_px=float(rng.uniform(0, 5)), pure_translations=int(seed % 3 == 0))
    args = problem_arrays(pb)
    R = rotation_from_rotvec(rng.normal(size=3) * rng.choice([0.01, 0.3, 2.0])) @ pb.X_true[:3, :3]
    return rng, pb, args, R


@pytest.mark.parametrize("seed", range(12))
def test_lens_rows_match(core, seed):
    rng, pb, args, R = _random_geometry(seed)
    for alpha in (0.0, 1e-4, 0.01, 0.1, float(rng.uniform(0, 0.8))):
        A1, b1, c1 = core.lens_rows(*args, R, alpha)
        A2, b2, c2 = lens_rows(*args, R, alpha)
        assert np.array_equal(np.asarray(c1), c2), f"alpha={alpha}: different correspondences"
        assert A1.shape == A2.shape and b1.shape == b2.shape
        if A2.size:
            assert np.max(np.abs(A1 - A2)) <= 1e-12
            assert np.max(np.abs(b1 - b2)) <= 1e-12


def test_lp_matches_highs(core):
    """``_core.lp_feasible`` against HiGHS on lens rows at random rotations: the verdicts agree
    wherever HiGHS's optimum is clear of the margin; every Rust witness satisfies all rows within
    the margin; every Rust certificate is infeasible by itself according to HiGHS."""
    counts = dict(feasible=0, infeasible=0, unclear=0)
    worst_resid = 0.0
    for seed in range(40):
        rng, pb, args, R = _random_geometry(seed)
        t_max = 10.0 * float(np.max(np.linalg.norm(pb.t_B, axis=1)))
        margin = _margin(pb.t_B)
        for alpha in (0.0005, 0.002, 0.01, 0.05):
            A, b, _ = lens_rows(*args, R, alpha)
            if A.shape[0] == 0:
                continue
            lp = BoxLP(t_max, margin)
            lp.add_rows(A, b)
            h = lp.solve()
            # HiGHS's s* (the min over the box of the max row violation); the early "feasible"
            # answer of BoxLP also carries it
            s_star = h.residual
            r = core.lp_feasible(A, b, t_max, margin)
            s_rust = float(r["residual"])
            if r["feasible"]:
                t = np.asarray(r["t"])
                assert np.all(np.abs(t) <= t_max * (1 + 1e-12))
                assert np.max(A @ t - b) <= margin * (1 + 1e-9)
                if np.isfinite(s_star):
                    worst_resid = max(worst_resid, abs(s_rust - s_star) / max(1.0, abs(s_star)))
            else:
                cert = np.asarray(r["certificate"], dtype=np.int64)
                assert cert.size > 0
                sub = BoxLP(t_max, margin)
                sub.add_rows(A[cert], b[cert])
                hs = sub.solve()
                assert hs.status == "infeasible", "a Rust certificate HiGHS finds feasible"
                # the reported residual is the certificate's own optimum (a lower bound of the
                # full LP's): _core.pyi promises the full optimum; both are sound for pruning
                assert abs(s_rust - hs.residual) <= 1e-9 * max(1.0, abs(hs.residual))
                assert margin < s_rust <= s_star + 1e-9 * max(1.0, abs(s_star))
            if not np.isfinite(s_star) or abs(s_star) <= 100 * margin:
                counts["unclear"] += 1
                continue
            highs_feasible = s_star <= margin
            assert r["feasible"] == highs_feasible, (seed, alpha, s_star, s_rust)
            counts["feasible" if highs_feasible else "infeasible"] += 1
    print(f"\nLP verdicts compared: {counts}; feasible answers: largest |s*_rust - s*_highs| "
          f"(relative) {worst_resid:.2e}")
    assert counts["feasible"] >= 10 and counts["infeasible"] >= 10
    assert worst_resid < 1e-9


# ----------------------------------------------------------------------------- (c)
def test_exact_error_matches_on_random_data(core):
    rng = np.random.default_rng(0)
    worst = 0.0
    for seed in range(30):
        _, pb, args, R = _random_geometry(seed)
        for t in (pb.X_true[:3, 3], rng.normal(size=3) * 0.3, np.zeros(3)):
            e1 = np.asarray(core.evaluate(*args, R, t))
            e2 = exact_errors(*args, R, t)
            worst = max(worst, float(np.max(np.abs(e1 - e2))))
    # consistent (noise-free) data: zero at the truth
    pb = make_small_problem(seed=5, motions=4, points=10)
    args = problem_arrays(pb)
    assert np.max(np.asarray(core.evaluate(*args, pb.X_true[:3, :3], pb.X_true[:3, 3]))) < 1e-10
    print(f"\nexact error, random data: largest |e_rust - e_reference| = {worst:.2e} rad")
    assert worst <= 1e-10


def _degenerate(name):
    rng = np.random.default_rng(11)
    N = 60
    xi = rng.normal(size=(N, 3))
    xi /= np.linalg.norm(xi, axis=1, keepdims=True)
    R = rotation_from_rotvec(rng.normal(size=3))
    R_B = np.stack([rotation_from_rotvec(rng.normal(size=3)) for _ in range(4)] + [np.eye(3)])
    mi = np.arange(N, dtype=np.int64) % 5
    t = rng.normal(size=3) * 0.2
    back = np.einsum("nji,nj->ni", R_B[mi], xi @ R.T) @ R   # x_j with R_B R x_j = R x_i
    xj, t_B = {
        # t = 0 and t_B = 0 make tau = 0 exactly (a rounded zero would be a random direction)
        "tau=0": (rng.normal(size=(N, 3)), np.zeros((5, 3))),
        # a tiny baseline with the same bits in both (t = 0): e depends on its direction only
        "tiny tau": (rng.normal(size=(N, 3)), 1e-140 * rng.normal(size=(5, 3))),
        "parallel rays": (back, rng.normal(size=(5, 3))),
        "opposite rays": (-back, rng.normal(size=(5, 3))),
    }[name]
    xj = xj / np.linalg.norm(xj, axis=1, keepdims=True)
    return xi, xj, mi, R_B, t_B, R, (np.zeros(3) if "tau" in name else t)


@pytest.mark.parametrize("name", ["tau=0", "tiny tau", "parallel rays", "opposite rays"])
@pytest.mark.parametrize("pure", [False, True], ids=["rotations", "pure-translations"])
def test_exact_error_matches_on_degenerate_data(core, name, pure):
    xi, xj, mi, R_B, t_B, R, t = _degenerate(name)
    if pure:
        R_B = np.repeat(np.eye(3)[None], 5, axis=0)
    e1 = np.asarray(core.evaluate(xi, xj, mi, R_B, t_B, R, t))
    e2 = exact_errors(xi, xj, mi, R_B, t_B, R, t)
    d = float(np.max(np.abs(e1 - e2)))
    k = int(np.argmax(np.abs(e1 - e2)))
    print(f"\nexact error, {name}, {'R_B = I' if pure else 'rotations'}: largest difference {d:.2e} rad "
          f"(rust {e1[k]:.12f}, reference {e2[k]:.12f})")
    if name == "tau=0":
        assert np.all(e1 == 0.0) and np.all(e2 == 0.0)
    if name == "tiny tau":
        assert np.max(np.abs(e2 - exact_errors(xi, xj, mi, R_B, 1e140 * t_B, R, t))) <= 1e-14
    if name == "parallel rays" and not pure:
        assert np.max(e2) < 1e-7  # gamma ~ 0 (up to rounding of the construction)
    assert d <= 1e-10


# ----------------------------------------------------------------------------- (d)
REAL = ["CS_synthetic_1", "CS_synthetic_2", "CS_synthetic_3", "kuka_1", "koide_calib_a"]
#: Wall-clock limit of each real-data solve (s).  On 2 cores CS_synthetic_1..3 certify to
#: rel_tol 1e-2 within it (3.3 s, 0.9 s, 8.0 s); kuka_1 and koide_calib_a do not (kuka_1 took
#: 28 min with an earlier core); the search is seeded and polished, so a time limit still gives
#: the upper bound asked for, and an honest (lower) certified bound.
#: BBHEC_REAL_DATA_TIME_LIMIT=0 removes the limit.
REAL_TIME_LIMIT_S = float(os.environ.get("BBHEC_REAL_DATA_TIME_LIMIT", "45")) or None


@pytest.mark.parametrize("name", REAL)
def test_real_data(core, shared_data, name):
    path = shared_data / f"{name}.npz"
    if not path.exists():
        _missing(f"real data {path} not found (it lives in the shared folder next to the repo)")
    pb = load_corr_arrays(path)
    args = problem_arrays(pb)
    Xr = pb.extras["X_reference"]
    opts = dict(rel_tol=1e-2, threads=0)
    if REAL_TIME_LIMIT_S:
        opts["time_limit_s"] = REAL_TIME_LIMIT_S
    res = core.solve(*args, opts)
    R, t = np.asarray(res["R"]), np.asarray(res["t"])
    E_ref_py = float(np.max(exact_errors(*args, Xr[:3, :3], Xr[:3, 3])))
    E_ref_rs = float(np.max(core.evaluate(*args, Xr[:3, :3], Xr[:3, 3])))
    E_py = float(np.max(exact_errors(*args, R, t)))
    E_rs = float(np.max(core.evaluate(*args, R, t)))
    L = float(res["lower_bound"])
    msg = (f"\n{name}: N={pb.n_corr} M={pb.n_motions} rust E={math.degrees(E_rs):.6f} deg "
           f"(reference evaluation {math.degrees(E_py):.6f}) L={math.degrees(L):.6f} deg "
           f"{res['status']} cubes={res['stats']['cubes_visited']} {res['stats']['wall_time_s']:.1f}s; "
           f"E(X_reference)={math.degrees(E_ref_py):.6f} deg (rust evaluation {math.degrees(E_ref_rs):.6f})")
    if pb.X_true is not None:
        dR = math.degrees(rotation_distance(R, pb.X_true[:3, :3]))
        dt = float(np.linalg.norm(t - pb.X_true[:3, 3]))
        msg += f"; vs X_true {dR:.4f} deg, {1000 * dt:.2f} mm"
    print(msg)
    assert res["status"] in ("optimal", "time_limit")
    # the lower bound is certified whatever the status; E must beat OpenCV's X_reference
    for E_X in (E_ref_py, E_ref_rs):
        assert E_rs <= E_X + 1e-9 and E_py <= E_X + 1e-9
        assert L <= E_X
    if name.startswith("CS_synthetic"):
        assert str(np.asarray(pb.extras.get("units", "m"))) == "m"
        assert dR <= 0.1
        assert dt <= 0.030
    # the two evaluations of the exact error agree
    assert float(res["error"]) == pytest.approx(E_rs, abs=1e-15)
    assert abs(E_ref_py - E_ref_rs) <= 1e-10
    assert abs(E_py - E_rs) <= 1e-10, "Rust's exact error at its own X differs from the reference's"
