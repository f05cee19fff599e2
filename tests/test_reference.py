"""The rotation-search reference on its own (no Rust needed): exact error, lens, LP, search.

Everything here is checked against something simpler: brute force over 3D points, dense
sampling of the lens, weak duality, the definitions of ALGORITHM.md.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from bbhec.reference import (BoxLP, Lens, default_t_max, dual_bound, exact_error, exact_error_bisect,
                             exact_errors, lens_normals, lens_rows, lens_support, make_small_problem,
                             optimal_translation, problem_arrays, rotation_distance,
                             rotation_from_rotvec, rotvec_from_rotation, solve_reference)
from bbhec.reference.geometry import rotations_from_rotvecs

SQRT3 = math.sqrt(3.0)


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def angle(a, b):
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.einsum("...i,...i->...", a, b))


# ----------------------------------------------------------------------------- brute force
def _min_angle_on_ray(c, tau, d):
    """min over lam in [0, inf] of angle(c, lam d - tau), for directions d (K, 3) (closed form:
    the stationary point of cos = c·x/|x| along x = a + lam d, a = -tau, is linear in lam)."""
    a = -tau
    cd, ad, ca, aa = d @ c, d @ a, c @ a, a @ a
    best = angle(c[None], d)  # lam -> inf
    if aa > 0:
        best = np.minimum(best, angle(c[None], np.broadcast_to(a, d.shape)))  # lam = 0
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (cd * aa - ca * ad) / (ca - cd * ad)
        ok = np.isfinite(lam) & (lam > 0)
        x = a + np.where(ok, lam, 0.0)[:, None] * d
        best = np.where(ok, np.minimum(best, angle(c[None], x)), best)
    return best


def _cap_directions(b, r_lo, r_hi, p_lo, p_hi, n):
    helper = np.array([1.0, 0, 0]) if abs(b[0]) < 0.9 else np.array([0, 1.0, 0])
    u = unit(np.cross(b, helper))
    v = np.cross(b, u)
    r = np.linspace(r_lo, r_hi, n)
    ph = np.linspace(p_lo, p_hi, n)
    R, PH = np.meshgrid(r, ph, indexing="ij")
    d = (np.cos(R)[..., None] * b + np.sin(R)[..., None]
         * (np.cos(PH)[..., None] * u + np.sin(PH)[..., None] * v))
    return R, PH, r, ph, d.reshape(-1, 3)


def _min_over_cap(b, c, tau, eps, n=60, zooms=6):
    """min over directions d with angle(b, d) <= eps of the best angle of ray c to the ray
    {lam d}: the sublevel sets are spherically convex, so a zooming grid finds it."""
    lo_r, hi_r, lo_p, hi_p = 0.0, eps, -np.pi, np.pi
    best = np.inf
    for _ in range(zooms):
        R, PH, r, ph, d = _cap_directions(b, lo_r, hi_r, lo_p, hi_p, n)
        val = _min_angle_on_ray(c, tau, d)
        k = int(np.argmin(val))
        best = min(best, float(val[k]))
        i, j = np.unravel_index(k, R.shape)
        dr, dp = 2 * (hi_r - lo_r) / (n - 1), 2 * (hi_p - lo_p) / (n - 1)
        lo_r, hi_r = max(0.0, r[i] - dr), min(eps, r[i] + dr)
        lo_p, hi_p = ph[j] - dp, ph[j] + dp
    return best


def brute_force_error(b, c, tau):
    """e by brute force over 3D points P = lam d: bisection on eps of "some point within eps of
    ray b (from camera i) and of ray c (from camera j at tau)"."""
    b, c = unit(b), unit(c)
    if np.linalg.norm(tau) == 0:
        return 0.0
    lo, hi = 0.0, 0.5 * float(angle(b, c))
    for _ in range(45):
        mid = 0.5 * (lo + hi)
        if _min_over_cap(b, c, tau, mid) <= mid:
            hi = mid
        else:
            lo = mid
    return hi


def sampled_point_errors(b, c, tau, rng, k=20000):
    """max(angle(b, P), angle(c, P - tau)) of random 3D points P (any point's error >= e)."""
    b, c = unit(b), unit(c)
    s = np.linalg.norm(tau) + 1.0
    P = rng.normal(size=(k, 3)) * s * np.exp(rng.uniform(-4, 3, size=(k, 1)))
    P[: k // 2] = (b * s * np.exp(rng.uniform(-3, 3, size=(k // 2, 1)))
                   + 0.2 * s * rng.normal(size=(k // 2, 3)))
    return np.maximum(angle(b[None], P), angle(c[None], P - tau))


def random_case(rng, kind):
    b, c = unit(rng.normal(size=3)), unit(rng.normal(size=3))
    if kind == "near":
        # nearly consistent: a baseline of a real point, then perturbed rays
        tau = rng.uniform(0.2, 2) * b - rng.uniform(0.2, 2) * c
        b, c = unit(b + 0.02 * rng.normal(size=3)), unit(c + 0.02 * rng.normal(size=3))
    else:
        tau = rng.normal(size=3)
    return b, c, tau


# ----------------------------------------------------------------------------- exact error
def test_exact_error_closed_form_matches_bisection():
    rng = np.random.default_rng(0)
    N = 20000
    b, c, tau = rng.normal(size=(N, 3)), rng.normal(size=(N, 3)), rng.normal(size=(N, 3))
    # a third nearly consistent (small errors, the regime of real data)
    k = N // 3
    bu, cu = unit(b[:k]), unit(c[:k])
    tau[:k] = rng.uniform(0.1, 3, (k, 1)) * bu - rng.uniform(0.1, 3, (k, 1)) * cu
    b[:k] = bu + 1e-3 * rng.normal(size=(k, 3))
    c[:k] = cu + 1e-3 * rng.normal(size=(k, 3))
    e1 = exact_error(b, c, tau)
    e2 = exact_error_bisect(b, c, tau)
    assert np.all(np.isfinite(e1))
    assert np.max(np.abs(e1 - e2)) < 1e-11
    assert np.all(e1 <= 0.5 * angle(unit(b), unit(c)) + 1e-15)  # e <= gamma / 2
    assert np.all(e1 >= 0)


@pytest.mark.parametrize("seed", range(24))
def test_exact_error_against_brute_force(seed):
    rng = np.random.default_rng(100 + seed)
    b, c, tau = random_case(rng, "near" if seed % 2 else "random")
    e = float(exact_error(b[None], c[None], tau[None])[0])
    # never beaten by any point ...
    pts = sampled_point_errors(b, c, tau, rng)
    assert pts.min() >= e - 1e-12
    # ... and attained (within the brute force's resolution)
    bf = brute_force_error(b, c, tau)
    assert bf >= e - 1e-12
    assert bf <= e + 1e-7, (e, bf)


def test_exact_error_degenerate_cases():
    rng = np.random.default_rng(1)
    b, c = unit(rng.normal(size=(50, 3))), unit(rng.normal(size=(50, 3)))
    # tau = 0 (rotation about the camera centre): e = 0 by definition
    assert np.all(exact_error(b, c, np.zeros((50, 3))) == 0.0)
    # a consistent point (noise-free data): e = 0
    tau = rng.uniform(0.1, 2, (50, 1)) * b - rng.uniform(0.1, 2, (50, 1)) * c
    assert np.max(exact_error(b, c, tau)) < 1e-12
    # parallel rays (gamma = 0): e <= gamma / 2 = 0
    assert np.all(exact_error(b, b, rng.normal(size=(50, 3))) == 0.0)
    # opposite rays: the two cones coincide, e = min(angle(b, tau), pi/2)
    t = rng.normal(size=(50, 3))
    e = exact_error(b, -b, t)
    assert np.allclose(e, np.minimum(angle(b, t), np.pi / 2), atol=1e-12)
    assert np.allclose(exact_error_bisect(b, -b, t), e, atol=1e-11)
    # the baseline along one ray: a point at camera j's centre is seen by ray b exactly
    assert np.max(exact_error(b, c, 2.0 * b)) < 1e-12
    # scale invariance in tau and in the ray lengths
    t = rng.normal(size=(50, 3))
    assert np.allclose(exact_error(3 * b, 0.5 * c, 7.0 * t), exact_error(b, c, t), atol=1e-14)


def test_exact_error_is_monotone_membership():
    """tau is in C(eps) = K(b, eps) + K(-c, eps) iff e <= eps: the support test agrees."""
    rng = np.random.default_rng(2)
    N = 4000
    b, c = unit(rng.normal(size=(N, 3))), unit(rng.normal(size=(N, 3)))
    tau = rng.normal(size=(N, 3))
    e = exact_error(b, c, tau)
    for eps in (0.05, 0.2, 0.5, 1.0):
        h, _, ne = lens_support(b, c, tau, eps)
        member = (~ne) | (h <= 0)
        clear = np.abs(e - eps) > 1e-9
        assert np.array_equal(member[clear], (e <= eps)[clear])


# ----------------------------------------------------------------------------- lens
def test_lens_support_is_the_maximum_over_the_lens():
    rng = np.random.default_rng(3)
    for _ in range(40):
        p, q = unit(rng.normal(size=3)), unit(rng.normal(size=3))
        g = float(angle(p, q))
        alpha = rng.uniform(0, 0.45) * g
        tau = rng.normal(size=3)
        h, n, ne = lens_support(p[None], q[None], tau[None], alpha)
        assert ne[0]
        n = n[0]
        # the maximiser is a unit lens point
        assert abs(np.linalg.norm(n) - 1) < 1e-12
        assert n @ -p >= math.sin(alpha) - 1e-12 and n @ q >= math.sin(alpha) - 1e-12
        assert abs(h[0] - n @ tau) < 1e-12
        # dense sampling of the lens never beats it, and comes close to it
        centre = unit(q - p)
        pts = unit(centre + rng.normal(size=(200000, 3)) * rng.uniform(0.05, 1.5, (200000, 1)))
        # ... and points near the maximiser (a local check; it is often a sharp corner)
        near = unit(n + rng.normal(size=(100000, 3)) * 10 ** rng.uniform(-6, -1, (100000, 1)))
        for sample in (pts, near):
            inside = (sample @ -p >= math.sin(alpha)) & (sample @ q >= math.sin(alpha))
            assert (sample[inside] @ tau).max() <= h[0] + 1e-12
        inside = (pts @ -p >= math.sin(alpha)) & (pts @ q >= math.sin(alpha))
        assert (pts[inside] @ tau).max() >= h[0] - 2e-2 * np.linalg.norm(tau)


def test_lens_support_empty_lens():
    p, q = unit(np.array([1.0, 0, 0])), unit(np.array([1.0, 0.2, 0]))
    h, n, ne = lens_support(p[None], q[None], np.ones((1, 3)), 0.2)  # gamma ~ 0.197 < 0.4
    assert not ne[0] and h[0] == -np.inf


def test_lens_normals_follow_their_definition():
    rng = np.random.default_rng(4)
    N = 500
    p, q = unit(rng.normal(size=(N, 3))), unit(rng.normal(size=(N, 3)))
    alpha = 0.3
    n4, ne = lens_normals(p, q, alpha)
    g = angle(p, q)
    assert np.array_equal(ne, g > 2 * alpha)
    sa = math.sin(alpha)
    e3 = unit(np.cross(p, q))
    for k in np.nonzero(ne)[0]:
        c0, c1, m0, m1 = n4[k]
        for n in n4[k]:
            assert abs(np.linalg.norm(n) - 1) < 1e-12
            assert n @ -p[k] >= sa - 1e-12 and n @ q[k] >= sa - 1e-12  # in the lens
        # corners: at angle pi/2 - alpha from both centres, +e3 first
        for cn in (c0, c1):
            assert abs(cn @ -p[k] - sa) < 1e-12 and abs(cn @ q[k] - sa) < 1e-12
        assert c0 @ e3[k] > 0 > c1 @ e3[k] or abs(c0 @ e3[k]) < 1e-9
        # in-plane points: -p (resp. q) moved by pi/2 - alpha along the great circle through
        # -p and q, in the direction of the other centre (u: unit tangent towards it)
        for m, start, other in ((m0, -p[k], q[k]), (m1, q[k], -p[k])):
            u = unit(other - (other @ start) * start)
            assert abs(m @ e3[k]) < 1e-12
            assert np.allclose(m, math.sin(alpha) * start + math.cos(alpha) * u, atol=1e-12)
        # the Lens class builds the same four (the search uses those)
    L = Lens(p, q, alpha)
    assert np.abs(L.normals4(L.idx) - n4[L.idx]).max() < 1e-14


def test_lens_rows_layout():
    pb = make_small_problem(seed=3, motions=3, points=6, noise_px=0.5)
    xi, xj, mi, R_B, t_B = problem_arrays(pb)
    R = rotation_from_rotvec(np.array([0.2, -0.1, 0.3])) @ pb.X_true[:3, :3]
    alpha = 0.05
    A, b, corr = lens_rows(xi, xj, mi, R_B, t_B, R, alpha)
    p = xi @ R.T
    q = np.einsum("nij,nj->ni", R_B[mi], xj @ R.T)
    n4, ne = lens_normals(p, q, alpha)
    assert np.array_equal(corr, np.repeat(np.nonzero(ne)[0], 4))
    n = n4[ne].reshape(-1, 3)
    M = R_B[mi][corr] - np.eye(3)
    assert np.allclose(A, np.einsum("kji,kj->ki", M, n), atol=1e-15)
    assert np.allclose(b, -np.einsum("kj,kj->k", n, t_B[mi][corr]), atol=1e-15)
    # the rows say n·tau <= 0: at any t, A t - b == n·tau
    t = np.array([0.1, -0.2, 0.05])
    tau = np.einsum("kij,j->ki", M, t) + t_B[mi][corr]
    assert np.allclose(A @ t - b, np.einsum("ki,ki->k", n, tau), atol=1e-14)


def test_bound_validity_inside_cubes():
    """ALGORITHM.md §7: for random cubes, rotations inside them and correspondences with known
    exact error e, every lens constraint at the cube centre with alpha = e + sqrt(3) sigma holds,
    and so does the exact relaxed cone (support <= 0)."""
    rng = np.random.default_rng(5)
    for trial in range(30):
        pb = make_small_problem(seed=trial, motions=3, points=8, noise_px=rng.uniform(0, 3))
        xi, xj, mi, R_B, t_B = problem_arrays(pb)
        sig = 10 ** rng.uniform(-4, -0.5)
        rc = rotvec_from_rotation(pb.X_true[:3, :3]) + rng.normal(size=3) * 0.1
        r = rc + rng.uniform(-sig, sig, size=3)
        R, Rc = rotation_from_rotvec(r), rotation_from_rotvec(rc)
        t = pb.X_true[:3, 3] + rng.normal(size=3) * 0.05
        e = exact_errors(xi, xj, mi, R_B, t_B, R, t)
        alpha = e + SQRT3 * sig
        p = xi @ Rc.T
        q = np.einsum("nij,nj->ni", R_B[mi], xj @ Rc.T)
        tau = np.einsum("nij,j->ni", R_B[mi] - np.eye(3), t) + t_B[mi]
        L = Lens(p, q, alpha)
        h, _ = L.support(tau)
        assert np.all(h[L.nonempty] <= 1e-12 * np.linalg.norm(tau[L.nonempty], axis=1))
        n4 = L.normals4(L.idx)
        vals = np.einsum("kmi,ki->km", n4, tau[L.idx])
        assert np.all(vals <= 1e-12 * np.linalg.norm(tau[L.idx], axis=1)[:, None])


# ----------------------------------------------------------------------------- LP
def test_box_lp_answers_carry_checkable_certificates():
    rng = np.random.default_rng(6)
    seen = {"feasible": 0, "infeasible": 0}
    for k in range(300):
        K = int(rng.integers(1, 40))
        A = rng.normal(size=(K, 3))
        b = rng.normal(size=K) + rng.uniform(-1.5, 1.5)
        lp = BoxLP(t_max=2.0, margin=1e-9)
        lp.add_rows(A[: K // 2], b[: K // 2])
        lp.add_rows(A[K // 2:], b[K // 2:])  # second batch: through addRows (warm start)
        res = lp.solve()
        assert res.status in ("feasible", "infeasible")
        seen[res.status] += 1
        if res.status == "feasible":
            assert np.all(np.abs(res.t) <= 2.0)
            assert np.max(A @ res.t - b) <= 1e-9
        else:
            assert res.bound > 1e-9
            # the certificate rows alone are infeasible (weak duality of their sub-LP)
            sub = BoxLP(t_max=2.0, margin=1e-9)
            sub.add_rows(A[res.certificate], b[res.certificate])
            assert sub.solve().status == "infeasible"
            # and no box point is feasible: random sampling never is
            T = rng.uniform(-2, 2, size=(2000, 3))
            assert np.all(np.max(T @ A.T - b, axis=1) > 1e-9)
        # HiGHS's optimum and the dual bound agree (strong duality), so the bound is tight
        if res.status == "infeasible":
            assert res.residual - res.bound < 1e-7
    assert seen["feasible"] > 20 and seen["infeasible"] > 20


def test_dual_bound_is_a_lower_bound():
    rng = np.random.default_rng(7)
    for _ in range(50):
        A = rng.normal(size=(10, 3))
        b = rng.normal(size=10)
        y = rng.uniform(0, 1, 10)
        lb = dual_bound(A, b, y, 1.5)
        T = rng.uniform(-1.5, 1.5, size=(5000, 3))
        assert np.max(T @ A.T - b, axis=1).min() >= lb - 1e-12


# ----------------------------------------------------------------------------- fixed rotation
def test_optimal_translation_is_not_beaten_locally():
    pb = make_small_problem(seed=11, motions=4, points=15, noise_px=1.0, scene_radius=1.6,
                            distance=(1.8, 2.2), rotation_deg=(90, 170))
    args = problem_arrays(pb)
    rng = np.random.default_rng(8)
    R = rotation_from_rotvec(rng.normal(size=3) * 0.01) @ pb.X_true[:3, :3]
    E, t = optimal_translation(*args, R, rel=1e-7)
    assert abs(E - exact_errors(*args, R, t).max()) < 1e-15
    for scale in (1e-4, 1e-3, 1e-2, 1e-1):
        T = t + rng.normal(size=(200, 3)) * scale
        others = [exact_errors(*args, R, tt).max() for tt in T]
        assert min(others) >= E * (1 - 1e-6)


# ----------------------------------------------------------------------------- search
def test_noise_free_problem_gives_zero_error_and_recovers_X():
    pb = make_small_problem(seed=21, motions=4, points=12, noise_px=0.0, scene_radius=1.6,
                            distance=(1.8, 2.2), rotation_deg=(90, 170))
    args = problem_arrays(pb)
    prior = rotation_from_rotvec(np.radians([1.0, -0.5, 0.7])) @ pb.X_true[:3, :3]
    sol = solve_reference(*args, prior_rotation=prior, rel_tol=1e-2, abs_tol=1e-9)
    print(f"\nnoise-free: E={sol.error:.3e} rad, rotation error "
          f"{rotation_distance(sol.R, pb.X_true[:3, :3]):.2e} rad, translation error "
          f"{np.linalg.norm(sol.t - pb.X_true[:3, 3]):.2e}")
    assert sol.status == "optimal"
    assert sol.error < 1e-9
    assert 0.0 == sol.lower_bound <= sol.error
    assert rotation_distance(sol.R, pb.X_true[:3, :3]) < 1e-6
    assert np.linalg.norm(sol.t - pb.X_true[:3, 3]) < 1e-6


def _random_rotations(rng, k):
    q = unit(rng.normal(size=(k, 4)))
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


@pytest.fixture(scope="module")
def solved_small():
    """One noisy problem solved by the reference, from an unseeded start (no prior)."""
    pb = make_small_problem(seed=16, motions=6, points=30, noise_px=1.0, scene_radius=1.6,
                            distance=(1.8, 2.2), rotation_deg=(90, 170))
    args = problem_arrays(pb)
    sol = solve_reference(*args, rel_tol=0.1)
    print(f"\nreference, unseeded, N={pb.n_corr}: E={sol.error:.6e} L={sol.lower_bound:.6e} "
          f"status={sol.status} cubes={sol.stats['cubes_visited']} lps={sol.stats['lps']} "
          f"time={sol.stats['wall_time_s']:.1f}s")
    return pb, args, sol


def test_reference_solution_is_consistent(solved_small):
    pb, args, sol = solved_small
    assert sol.status == "optimal"
    assert sol.error == float(np.max(sol.errors))
    assert np.allclose(sol.errors, exact_errors(*args, sol.R, sol.t), rtol=0, atol=1e-15)
    assert sol.lower_bound <= sol.error
    assert sol.lower_bound == pytest.approx(sol.error - sol.tolerance, rel=1e-12)
    assert sol.tolerance == pytest.approx(0.1 * sol.error, rel=1e-12)
    assert sol.t_max == pytest.approx(default_t_max(pb.t_B))
    assert np.all(np.abs(sol.t) <= sol.t_max)
    assert abs(np.linalg.det(sol.R) - 1) < 1e-12 and np.allclose(sol.R @ sol.R.T, np.eye(3), atol=1e-12)
    st = sol.stats
    assert st["cubes_visited"] >= st["cubes_pruned"] > 0 and st["lps"] > 0
    # the ground truth is a feasible point: never below the certified bound
    E_true = exact_errors(*args, pb.X_true[:3, :3], pb.X_true[:3, 3]).max()
    assert sol.lower_bound <= E_true
    assert rotation_distance(sol.R, pb.X_true[:3, :3]) < math.radians(1.0)


def test_reference_lower_bound_holds_at_sampled_rotations(solved_small):
    """No rotation (random, or near the optimum), with its best translation, goes below L."""
    pb, args, sol = solved_small
    rng = np.random.default_rng(9)
    Rs = list(_random_rotations(rng, 15))
    Rs += [rotation_from_rotvec(rng.normal(size=3) * s) @ sol.R for s in (1e-4, 1e-3, 1e-2) for _ in range(5)]
    for R in Rs:
        E, _ = optimal_translation(*args, R, rel=1e-4)
        assert E >= sol.lower_bound


def test_limits_report_honest_bounds():
    pb = make_small_problem(seed=16, motions=6, points=30, noise_px=1.0, scene_radius=1.6,
                            distance=(1.8, 2.2), rotation_deg=(90, 170))
    args = problem_arrays(pb)
    E_true = exact_errors(*args, pb.X_true[:3, :3], pb.X_true[:3, 3]).max()
    prior = rotation_from_rotvec(np.radians([0.5, 0.5, -0.5])) @ pb.X_true[:3, :3]
    sol = solve_reference(*args, prior_rotation=prior, rel_tol=0.1, max_cubes=500)
    assert sol.status == "node_limit"
    assert sol.stats["cubes_visited"] <= 500
    assert 0.0 <= sol.lower_bound <= min(sol.error, E_true)
    # cubes left at the minimum size lower L to what their own LPs certify
    sol = solve_reference(*args, prior_rotation=prior, rel_tol=0.1, min_half_side=0.02)
    assert sol.status == "resolution_limit"
    assert sol.stats["min_size_cubes"] > 0
    assert 0.0 <= sol.lower_bound < sol.error - sol.tolerance
    assert sol.lower_bound <= E_true


def test_rotation_helpers():
    rng = np.random.default_rng(10)
    r = rng.normal(size=(200, 3))
    r *= (rng.uniform(0, np.pi, 200) / np.linalg.norm(r, axis=1))[:, None]
    Rs = rotations_from_rotvecs(r)
    for k in range(200):
        R = rotation_from_rotvec(r[k])
        assert np.allclose(R, Rs[k], atol=1e-14)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-14) and abs(np.linalg.det(R) - 1) < 1e-13
        assert np.allclose(rotvec_from_rotation(R), r[k], atol=1e-9)
    # the lemma the cube bound rests on: angle(R(r1) v, R(r2) v) <= |r1 - r2|
    v = unit(rng.normal(size=(200, 3)))
    r2 = r + rng.normal(size=(200, 3)) * 0.1
    for k in range(200):
        a = angle(rotation_from_rotvec(r[k]) @ v[k], rotation_from_rotvec(r2[k]) @ v[k])
        assert a <= np.linalg.norm(r[k] - r2[k]) + 1e-12


def test_input_validation():
    pb = make_small_problem(seed=0, motions=3, points=4)
    xi, xj, mi, R_B, t_B = problem_arrays(pb)
    with pytest.raises(ValueError, match="rays_j"):
        exact_errors(xi, xj[:-1], mi, R_B, t_B, np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="motion_index"):
        exact_errors(xi, xj, mi + 5, R_B, t_B, np.eye(3), np.zeros(3))
    bad = xi.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        solve_reference(bad, xj, mi, R_B, t_B)
    with pytest.raises(ValueError, match="t_max"):
        solve_reference(xi, xj, mi, R_B, t_B, t_max=-1.0)


def test_exact_error_tiny_and_huge_baselines():
    rng = np.random.default_rng(12)
    b, c, t = unit(rng.normal(size=(100, 3))), unit(rng.normal(size=(100, 3))), rng.normal(size=(100, 3))
    e = exact_error(b, c, t)
    for s in (1e-300, 1e-200, 1e-20, 1e20, 1e200, 1e300):
        assert np.max(np.abs(exact_error(b, c, s * t) - e)) < 1e-14


def test_inexact_robot_rotations_do_not_change_the_geometry():
    """Rotations read from data are orthonormal only to ~1e-9: errors and lens geometry use the
    ray directions, so scaling R_B by 1 +- 1e-9 changes nothing (t = 0 keeps tau = t_B)."""
    from bbhec.reference.search import _Data

    pb = make_small_problem(seed=4, motions=3, points=20, noise_px=0.5)
    xi, xj, mi, R_B, t_B = problem_arrays(pb)
    R = pb.X_true[:3, :3]
    e = exact_errors(xi, xj, mi, R_B, t_B, R, np.zeros(3))
    for s in (1 + 1e-9, 1 - 1e-9, 1 + 1e-6):
        assert np.max(np.abs(exact_errors(xi, xj, mi, s * R_B, t_B, R, np.zeros(3)) - e)) < 1e-13
        d = _Data(xi, xj, mi, s * R_B, t_B, 1.0, 1e-9)
        p, q = d.rays(R)
        assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
