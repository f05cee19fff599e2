"""Outlier removal with a guarantee (bbhec.robust) and its CLI (issue 9 item 1)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

import bbhec
import bbhec.synth as synth
from bbhec.api import _core_arrays
from bbhec.geometry import rotation_angle

THRESHOLD_DEG = 0.15  # ~6 sigma of the angular error at 0.5 px and f = 800 px


def _case(frac: float, seed: int):
    arrays = synth.make_arrays(seed, 7, 50, 0.5, frac)
    problem = synth.make_problem(seed=seed, motions=7, points=50, noise_px=0.5, outliers=frac)
    return problem, set(arrays["outlier_index"].tolist())


# Seed 7 at 10 %: ranked from the search's fit over everything (131° from the truth: random
# points set the L∞ optimum), the rounds emptied motion 4 before the robust start was added.
@pytest.mark.parametrize("frac, seed", [(0.1, 0), (0.2, 1), (0.1, 7)])
def test_gross_outliers_are_removed_with_a_proof(core, frac, seed):
    p, replaced = _case(frac, seed)
    thr = math.radians(THRESHOLD_DEG)
    e_true = bbhec.evaluate(p, p.X_true).errors_rad
    # A replaced point that still fits X_true within the threshold is no gross outlier.
    gross = {i for i in replaced if e_true[i] > thr}
    inliers_true = np.array([i not in replaced for i in range(p.n_corr)])
    sol = bbhec.solve(p, bbhec.Options(rel_tol=0.1, inlier_threshold_deg=THRESHOLD_DEG,
                                       time_limit_s=60))
    removed = set(sol.outliers.tolist())
    assert gross <= removed, f"gross outliers kept: {sorted(gross - removed)}"
    assert len(removed - replaced) < 0.02 * inliers_true.sum()
    rounds = sol.outlier_removal.rounds
    # Every round of the search is proven; only the last step (at the robust fit) is not.
    assert rounds and all(r.proven == (r.reason == "proven") for r in rounds)
    assert all(r.reason in ("proven", "robust fit") for r in rounds)
    for r in rounds:  # every round removed at least one true outlier
        assert set(r.removed.tolist()) & replaced, r
    # Certified over the kept set, and that bound never exceeds E(X_true) over the true inliers.
    assert sol.status == "optimal"
    assert sol.lower_bound_rad <= e_true[inliers_true].max()
    assert sol.linf.error_rad <= thr
    # The answer: within 0.1 deg / 10 mm of the truth.
    assert math.degrees(rotation_angle(sol.X[:3, :3].T @ p.X_true[:3, :3])) < 0.1
    assert np.linalg.norm(sol.X[:3, 3] - p.X_true[:3, 3]) < 0.010


def test_each_proof_stands_on_its_own(core):
    """Re-run the decision search on every removed set independently: no X fits it."""
    p, replaced = _case(0.1, 2)
    thr = math.radians(THRESHOLD_DEG)
    sol = bbhec.solve(p, bbhec.Options(rel_tol=0.1, inlier_threshold_deg=THRESHOLD_DEG))
    t_max = sol.max_translation
    for r in (r for r in sol.outlier_removal.rounds if r.proven):
        sub = p.select(corr=r.removed)
        raw = core.solve(*_core_arrays(sub), {"target_error": thr, "max_translation": t_max,
                                              "rel_tol": 0.1, "seed": 7})
        assert raw["status"] == "target_unreachable" and raw["lower_bound"] >= thr
        # ... while X_true fits each removed inlier: the proof is about the set, not the member.
        assert set(r.removed.tolist()) & replaced


def test_clean_data_lose_nothing(core):
    p = synth.make_problem(seed=4, motions=5, points=40, noise_px=0.5)
    sol = bbhec.solve(p, bbhec.Options(rel_tol=0.1, inlier_threshold_deg=THRESHOLD_DEG))
    assert sol.outliers.size == 0 and sol.outlier_removal.rounds == []
    assert sol.to_dict()["inlier_threshold_deg"] == pytest.approx(THRESHOLD_DEG)


def test_file_threshold_is_the_default_and_none_turns_it_off(tmp_path, cli, core):
    arrays = synth.make_arrays(3, 6, 40, 0.5, 0.1)
    arrays["inlier_threshold_deg"] = np.float64(THRESHOLD_DEG)
    path = tmp_path / "c.npz"
    bbhec.save_corr(path, **arrays)
    code, out, err = cli("solve", "--corr", path, "--tol", "0.1")
    assert code == 0, err
    assert "removed as outliers" in out and "per motion" in out
    d = json.loads((tmp_path / "c.result.json").read_text())
    assert d["inlier_threshold_deg"] == pytest.approx(THRESHOLD_DEG)
    assert len(d["outliers"]) >= 0.8 * arrays["outlier_index"].size
    rounds = d["outlier_rounds"]["rounds"]
    assert any(r["proven"] for r in rounds)
    assert all(r["proven"] == (r["reason"] == "proven") for r in rounds)
    assert set(d["outliers"]) <= {i for r in rounds for i in r["removed"]}
    assert sum(r["outliers"] for r in d["per_motion"]) == len(d["outliers"])
    code, out, err = cli("solve", "--corr", path, "--tol", "0.1", "--inlier-threshold", "none",
                         "--out", tmp_path / "pure.json", "-q")
    assert code == 0, err
    d = json.loads((tmp_path / "pure.json").read_text())
    assert d["inlier_threshold_deg"] is None and d["outliers"] == []


@pytest.mark.parametrize("value", ["0", "-0.5", "abc", "nan", "95"])
def test_bad_threshold_is_a_usage_error(tmp_path, cli, value):
    path = tmp_path / "c.npz"
    synth.write_corr(path, seed=1, motions=4, points=20, noise_px=0.5)
    code, out, err = cli("solve", "--corr", path, "--inlier-threshold", value)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "--inlier-threshold" in err
    assert not (tmp_path / "c.result.json").exists()


def test_threshold_that_empties_a_motion_is_bad_input(tmp_path, cli, core):
    """Motion 2's second points are all replaced by random ones: at 0.15 deg none of them can be
    an inlier, so the motion is emptied: exit 3 naming it, nothing written."""
    arrays = synth.make_arrays(1, 5, 25, 0.5)
    rng = np.random.default_rng(0)
    m2 = arrays["pair_index"] == 2
    arrays["x2"] = arrays["x2"].copy()
    arrays["x2"][m2] = rng.uniform(-0.35, 0.35, size=(int(m2.sum()), 2))
    path = tmp_path / "c.npz"
    bbhec.save_corr(path, **arrays)
    code, out, err = cli("solve", "--corr", path, "--tol", "0.1", "--inlier-threshold",
                         str(THRESHOLD_DEG), "-q")
    assert code == 3, err
    line = err.strip()
    assert len(line.splitlines()) == 1 and "leaves motion 2 (2, 3)" in line and "threshold" in line
    assert not (tmp_path / "c.result.json").exists()
