"""The extrapolation of the variance-component rounds (bbhec.refine.vce) on fixed-point maps
whose answer is known, and the robot-noise fits reaching their fixed point."""
from __future__ import annotations

import math

import numpy as np

from bbhec.refine.vce import MAX_JUMP, ScaleExtrapolation

FLOORS = (1e-12, 1e-9, 1e-12)


def _rounds(F, s0, extrapolate: bool, tol: float = 1e-4, most: int = 200):
    """Plain rounds s <- F(s) (through the extrapolation when asked) until no scale changes by
    more than ``tol`` (relative): (rounds, scales)."""
    ext = ScaleExtrapolation(FLOORS, extrapolated=(1, 2))
    s = np.asarray(s0, dtype=float)
    for k in range(1, most + 1):
        new = np.asarray(F(s))
        if np.all(np.abs(new / s - 1) < tol):
            return k, new
        s = np.asarray(ext.next(tuple(new))) if extrapolate else new
    return most, s


def _coupled(star, M):
    """A map that is linear in the log-scales about ``star`` with the matrix ``M``."""
    ls = np.log(star)
    return lambda s: np.exp(ls + M @ (np.log(s) - ls))


def test_extrapolation_lands_on_the_fixed_point_of_coupled_scales_in_fewer_rounds():
    star = np.array([2e-5, 7.7e-4, 4.4e-4])
    # σ_r settles at once; σ_φ and σ_β trade off along one slow mode (ratio 0.8), as on
    # kuka_1's tracks.
    M = np.array([[0.1, 0.0, 0.0], [0.0, 0.5, -0.3], [0.0, -0.3, 0.5]])
    F = _coupled(star, M)
    s0 = (3e-5, 2e-4, 2e-3)
    n_plain, s_plain = _rounds(F, s0, extrapolate=False)
    n_ext, s_ext = _rounds(F, s0, extrapolate=True)
    assert np.allclose(s_plain, star, rtol=2e-3) and np.allclose(s_ext, star, rtol=2e-3)
    assert n_ext < 0.6 * n_plain, (n_ext, n_plain)


def test_one_geometric_mode_is_extrapolated_exactly():
    star = np.array([2e-5, 7.7e-4, 4.4e-4])
    F = _coupled(star, np.diag([0.0, 0.7, 0.7]))
    ext = ScaleExtrapolation(FLOORS, extrapolated=(1, 2), skip=0)
    s = np.array([2e-5, 3e-4, 9e-4])
    for _ in range(2):
        assert ext.next(tuple(s)) == tuple(s)        # fewer than three rounds: as given
        s = F(s)
    jumped = np.asarray(ext.next(tuple(s)))
    assert ext.jumps == 1
    assert np.allclose(jumped, star, rtol=1e-9), jumped


def test_no_jump_where_the_rounds_oscillate_or_a_scale_is_at_its_floor():
    star = np.array([2e-5, 7.7e-4, 4.4e-4])
    ext = ScaleExtrapolation(FLOORS, extrapolated=(1, 2), skip=0)
    F = _coupled(star, np.diag([0.0, -0.6, -0.6]))   # overshoots by a shrinking amount
    s = np.array([2e-5, 3e-4, 9e-4])
    for _ in range(6):
        out = ext.next(tuple(s))
        assert out == tuple(s)
        s = F(s)
    assert ext.jumps == 0
    # σ_φ at its floor, σ_β converging: only σ_β moves.
    ext = ScaleExtrapolation(FLOORS, extrapolated=(1, 2), skip=0)
    F = _coupled(star, np.diag([0.0, 0.0, 0.7]))
    s = np.array([2e-5, FLOORS[1], 9e-4])
    for _ in range(2):
        ext.next(tuple(s))
        s = F(s) * np.array([1, 0, 1]) + np.array([0, FLOORS[1], 0])
    out = ext.next(tuple(s))
    assert ext.jumps == 1 and out[1] == FLOORS[1] and math.isclose(out[2], star[2], rel_tol=1e-9)


def test_a_jump_is_at_most_a_factor_and_sigma_r_is_never_extrapolated():
    ext = ScaleExtrapolation(FLOORS, extrapolated=(1, 2), skip=0)
    # σ_φ's log rises by 1, then 0.9: the series' limit is 8.1 further, the jump e^1.386 (4x).
    seq = [(1e-5, 1e-4, 1e-3), (2e-5, 1e-4 * math.e, 1e-3), (3e-5, 1e-4 * math.exp(1.9), 1e-3)]
    for s in seq[:2]:
        ext.next(s)
    out = ext.next(seq[2])
    assert ext.jumps == 1
    assert out[0] == seq[2][0] and math.isclose(out[2], seq[2][2], rel_tol=1e-12)
    assert math.isclose(out[1], seq[2][1] * MAX_JUMP, rel_tol=1e-12), out


def test_the_first_rounds_scales_are_skipped():
    """The first round's scales come from a guessed start, far from the asymptotic regime:
    by default they are not one of the three an extrapolation uses."""
    ext = ScaleExtrapolation(FLOORS, extrapolated=(1, 2))
    seq = [(2e-5, 1e-4, 1e-3), (2e-5, 2e-4, 8e-4), (2e-5, 2.5e-4, 7e-4)]
    for s in seq:
        assert ext.next(s) == s
    assert ext.jumps == 0
    ext.next((2e-5, 2.8e-4, 6.5e-4))
    assert ext.jumps == 1


def test_tracks_view_noise_fit_is_its_fixed_point_on_kuka_1(shared_data, monkeypatch):
    """The default fit lands where rounds run to a 1e-5 test of the scales with every round's
    steps converged: within 0.005° / 0.05 mm (its own 1-sigma is about 0.017°). With the damping
    restarted in each round and a 2 % test, it stopped 0.09° / 0.45 mm away."""
    from bbhec.geometry import transform_difference
    from bbhec.io import load_corr
    from bbhec.refine import refine
    from bbhec.refine import tracksnoise, viewnoise

    p = load_corr(shared_data / "kuka_1.npz")
    with np.load(shared_data / "kuka_1.npz") as z:
        start = refine(p, z["X_reference"], loss="cauchy").X
    fit = tracksnoise.refine_tracks_view_noise(p, start)
    monkeypatch.setattr(viewnoise, "SETTLED", 1e-5)
    monkeypatch.setattr(tracksnoise, "REL_TOL", 1e-13)
    deep = tracksnoise.refine_tracks_view_noise(p, start, vce_rounds=200, lm_iterations=40)
    d_rot, d_t = transform_difference(deep.X, fit.X)
    assert d_rot < 0.005 and d_t < 5e-5, (d_rot, d_t)
    assert np.isclose(fit.sigma_rot_rad, deep.sigma_rot_rad, rtol=0.02)
