"""The recorded reference answers (bbhec/reference/golden_data.py) are what the reference computes.

tests/test_vs_reference.py holds the Rust solver to the record of all 20 cases; re-solving them
all with the Python reference takes about 10 minutes, so by default two cases are re-solved
here.  ``BBHEC_REFERENCE_LIVE=all`` (or a comma-separated list of cases) re-solves more.
"""
from __future__ import annotations

import os

import numpy as np
import pytest

from bbhec.reference import exact_errors, problem_arrays
from bbhec.reference import golden

ROUND = 1e-12


def _live_cases():
    spec = os.environ.get("BBHEC_REFERENCE_LIVE", "").strip()
    if spec == "all":
        return list(range(len(golden.CASES)))
    if spec:
        return [int(c) for c in spec.split(",")]
    return [16, 17]  # the two quickest (about 7 thousand cubes each)


@pytest.fixture(scope="module")
def record():
    return golden.load_golden()


def test_record_matches_the_cases(record):
    assert len(record["cases"]) == len(golden.CASES) >= 20
    for i, rec in enumerate(record["cases"]):
        pb = golden.case_problem(i)
        assert rec["params"] == list(golden.CASES[i])
        assert (rec["N"], rec["M"]) == (pb.n_corr, pb.n_motions)
        assert np.allclose(golden.fingerprint(pb), rec["fingerprint"], rtol=1e-9, atol=1e-9), \
            f"case {i}: the generator changed; recompute with python -m bbhec.reference.golden --write"
        args = problem_arrays(pb)
        # the recorded X achieves the recorded E, and L is certified below it
        E = float(np.max(exact_errors(*args, np.array(rec["R"]), np.array(rec["t"]))))
        assert abs(E - rec["error"]) < 1e-12
        assert rec["status"] == "optimal"
        assert 0.0 <= rec["lower_bound"] <= rec["error"]
        assert rec["error"] - rec["lower_bound"] <= max(golden.ABS_TOL, golden.REL_TOL * rec["error"]) * (1 + 1e-9)
        # the ground truth never beats the certified bound
        X = pb.X_true
        assert rec["lower_bound"] <= float(np.max(exact_errors(*args, X[:3, :3], X[:3, 3])))


@pytest.mark.parametrize("i", _live_cases())
def test_live_reference_reproduces_the_record(record, i):
    rec = record["cases"][i]
    pb, sol = golden.solve_case(i)
    print(f"\n{pb.name}: live E={sol.error:.9e} L={sol.lower_bound:.9e} "
          f"cubes={sol.stats['cubes_visited']} {sol.stats['wall_time_s']:.1f}s | recorded "
          f"E={rec['error']:.9e} L={rec['lower_bound']:.9e} cubes={rec['stats']['cubes_visited']}")
    assert sol.status == "optimal"
    # both certified: each bound below the other's error, errors within the larger gap
    assert sol.lower_bound <= rec["error"] + ROUND
    assert rec["lower_bound"] <= sol.error + ROUND
    assert abs(sol.error - rec["error"]) <= max(sol.gap, rec["error"] - rec["lower_bound"]) + ROUND
