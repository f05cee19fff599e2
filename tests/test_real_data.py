"""The real data sets (../shared/data): load, solve, and beat OpenCV's X_reference.

A globally optimal solver must reach an error at or below E(X_reference) on each file, and
its certified lower bound must not exceed the error of any transform (X_reference, X_true).
"""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

from bbhec import Options, evaluate, load_corr, solve

pytestmark = pytest.mark.usefixtures("core")

#: E(X_reference) in degrees, from ../shared/data/README.md (4 decimals).
README_E_REF_DEG = {
    "CS_synthetic_1": 0.0170,
    "CS_synthetic_2": 0.0129,
    "CS_synthetic_3": 0.0127,
    "kuka_1": 0.1042,
    "koide_calib_a": 0.8810,
}
#: Wall-clock limit per solve; the search is seeded, so a limit still yields a good upper bound.
TIME_LIMIT_S = float(os.environ.get("BBHEC_REAL_TIME_LIMIT", "60"))


def test_all_files_are_known(shared_data):
    names = {p.stem for p in shared_data.glob("*.npz")}
    assert set(README_E_REF_DEG) <= names, f"missing: {set(README_E_REF_DEG) - names}"


@pytest.mark.parametrize("name", sorted(README_E_REF_DEG))
def test_load_and_reference_error(shared_data, name):
    p = load_corr(shared_data / f"{name}.npz")
    assert p.units == "m" and p.setup == "eye-in-hand"
    ref = evaluate(p, p.extras["X_reference"])
    assert abs(ref.max_deg - README_E_REF_DEG[name]) < 6e-5, ref.max_deg


@pytest.mark.parametrize("name", sorted(README_E_REF_DEG))
def test_solve_beats_X_reference(shared_data, name):
    p = load_corr(shared_data / f"{name}.npz")
    # At --tol 1e-2 every shared set certifies inside the limit (kuka_1 in about 20 s, where
    # the default 1e-3 ran into the 60 s limit): what is checked here does not need the
    # tighter tolerance.
    sol = solve(p, Options(threads=0, rel_tol=1e-2, time_limit_s=TIME_LIMIT_S))
    e_ref = evaluate(p, p.extras["X_reference"]).max_rad
    # The certified L∞ optimum (the refinement's start) beats the reference on the L∞ error.
    linf = sol.linf
    assert linf.error_rad <= e_ref + 1e-9, (name, math.degrees(linf.error_rad),
                                            math.degrees(e_ref), sol.status)
    assert abs(evaluate(p, linf.X).max_rad - linf.error_rad) < 1e-12
    # The reported (refined) X: its error is the exact error there.  A plain refinement's RMS
    # error over all correspondences is below the reference's and the L∞ optimum's.  The
    # robot-noise model (chosen by refine_model "auto" on these sets) does not minimise that
    # RMS at the recorded poses, it lets them move; on the rendered sets its rotation is
    # nearer X_true than the L∞ optimum's instead, its translation within 1 mm of it
    # (measured, the set where auto keeps it: CS_synthetic_2 0.0078° / 3.0 mm against the
    # L∞ optimum's 0.0298° / 2.5 mm and the plain fit's 0.0227° / 2.8 mm).
    assert abs(evaluate(p, sol).max_rad - sol.error_rad) < 1e-12
    rms = lambda X: float(np.sqrt(np.mean(evaluate(p, X).errors_rad ** 2)))  # noqa: E731
    if sol.refinement.pose_noise is None:
        assert rms(sol.X) < min(rms(p.extras["X_reference"]), rms(linf.X)), name
    elif p.X_true is not None:
        from bbhec.baselines.scoring import truth_errors

        mine, theirs = truth_errors(sol.X, p.X_true), truth_errors(linf.X, p.X_true)
        assert mine[0] < theirs[0] and mine[1] < theirs[1] + 1e-3, (name, mine, theirs)
    else:
        assert rms(sol.X) < rms(linf.X), name
    # The certificate: no transform within the translation bound beats the lower bound.
    assert np.abs(p.extras["X_reference"][:3, 3]).max() <= sol.max_translation
    assert sol.lower_bound_rad <= e_ref + 1e-12
    if p.X_true is not None:
        assert sol.lower_bound_rad <= evaluate(p, p.X_true).max_rad + 1e-12
    assert sol.lower_bound_rad <= sol.error_rad
