"""The small synthetic problems on which the Rust solver is held to the reference.

A search over the whole rotation ball is slow in Python (about 1 ms per cube and 15-30 thousand
cubes on these problems, i.e. 15-40 s each), too slow to re-run all of them on every CI run.
So the reference's answers on :data:`CASES` are recorded in ``golden_data.py`` next to this
file (a Python module, so that it is installed with the package; ``python -m
bbhec.reference.golden --write`` recomputes it, about 10 minutes), the tests
compare the Rust solver with every recorded answer, and re-solve a few of the cases live to
check that the record still is what the reference computes
(``BBHEC_REFERENCE_LIVE=all`` re-solves all of them).

The problems (:func:`bbhec.reference.make_small_problem`) have a wide field of view (scene
ball of radius 1.6 seen from 1.8-2.2 units) and rotations of 90-170° between views: with the
narrow views of ``bbhec.synth`` the search needs 10^5-10^6 cubes even in Rust.
Each case gets the same prior rotation for both solvers: X_true's rotation turned by 1° about
a random axis (deterministic from the seed).
"""
from __future__ import annotations

import argparse
import json
import math
import pprint
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np

from .geometry import rotation_from_rotvec
from .problems import RawProblem, make_small_problem, problem_arrays
from .search import ReferenceSolution, solve_reference

__all__ = ["FAMILY", "CASES", "REL_TOL", "ABS_TOL", "GOLDEN_PATH", "case_problem", "case_prior",
           "solve_case", "fingerprint", "load_golden"]

#: Geometry shared by every case.
FAMILY = dict(scene_radius=1.6, distance=(1.8, 2.2), rotation_deg=(90.0, 170.0))

#: (seed, motions, points per motion, noise_px at focal 800, outlier fraction).
CASES = [
    (0, 3, 40, 1.0, 0.0),
    (1, 4, 30, 1.0, 0.0),
    (2, 4, 20, 0.5, 0.0),
    (3, 5, 20, 0.5, 0.0),
    (4, 6, 20, 0.5, 0.0),
    (5, 3, 30, 0.2, 0.0),
    (6, 4, 15, 0.2, 0.0),
    (7, 5, 10, 1.0, 0.0),
    (8, 6, 10, 1.0, 0.0),
    (9, 4, 40, 0.5, 0.0),
    (10, 3, 20, 1.0, 0.0),
    (11, 5, 30, 1.0, 0.05),
    (12, 4, 40, 1.0, 0.05),
    (13, 6, 20, 0.5, 0.05),
    (14, 4, 20, 0.0, 0.0),
    (15, 3, 15, 0.5, 0.0),
    (16, 6, 30, 1.0, 0.0),
    (17, 5, 40, 0.2, 0.0),
    (18, 4, 25, 1.0, 0.0),
    (19, 5, 25, 0.5, 0.0),
]

#: Tolerances of both solvers on these cases: tol = max(ABS_TOL, REL_TOL * E).
REL_TOL = 0.1
ABS_TOL = 1e-6

GOLDEN_PATH = Path(__file__).with_name("golden_data.py")


def case_problem(i: int) -> RawProblem:
    seed, motions, points, noise, outliers = CASES[i]
    pb = make_small_problem(seed=seed, motions=motions, points=points, noise_px=noise,
                            outliers=outliers, **FAMILY)
    pb.name = f"case{i:02d}(seed={seed},M={motions},n={points},noise={noise:g}px,out={outliers:g})"
    return pb


def case_prior(i: int, problem: Optional[RawProblem] = None) -> np.ndarray:
    """X_true's rotation turned by 1° about an axis drawn from the case's seed."""
    pb = case_problem(i) if problem is None else problem
    rng = np.random.default_rng(1000 + CASES[i][0])
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    return rotation_from_rotvec(math.radians(1.0) * a) @ pb.X_true[:3, :3]


def fingerprint(problem) -> list[float]:
    """A few sums of the input arrays, to notice a changed generator (compared to 1e-9)."""
    xi, xj, mi, R_B, t_B = problem_arrays(problem)
    return [float(xi.sum()), float((xj * xj[:, ::-1]).sum()), float(R_B.sum()),
            float(t_B.sum()), float(mi.sum())]


def solve_case(i: int, **kwargs) -> tuple[RawProblem, ReferenceSolution]:
    pb = case_problem(i)
    opts = dict(rel_tol=REL_TOL, abs_tol=ABS_TOL, prior_rotation=case_prior(i, pb))
    opts.update(kwargs)
    return pb, solve_reference(*problem_arrays(pb), **opts)


def load_golden() -> dict:
    """The recorded answers (checked to belong to the current CASES and tolerances)."""
    from .golden_data import GOLDEN as data

    path = GOLDEN_PATH
    if data.get("format") != "bbhec-reference-golden" or data.get("rel_tol") != REL_TOL \
            or data.get("abs_tol") != ABS_TOL or len(data.get("cases", [])) != len(CASES):
        raise ValueError(f"{path}: not the golden record of the current CASES/tolerances; "
                         "recompute it with python -m bbhec.reference.golden --write")
    return data


def _record(i: int, pb: RawProblem, sol: ReferenceSolution) -> dict:
    return dict(
        case=i, name=pb.name, params=list(CASES[i]), N=pb.n_corr, M=pb.n_motions,
        fingerprint=fingerprint(pb), error=sol.error, lower_bound=sol.lower_bound,
        tolerance=sol.tolerance, status=sol.status, t_max=sol.t_max,
        R=sol.R.tolist(), t=sol.t.tolist(),
        stats={k: v for k, v in sol.stats.items() if k != "levels"},
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bbhec.reference.golden", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help=f"recompute every case and write {GOLDEN_PATH.name}")
    ap.add_argument("--cases", type=str, default=None, help="comma-separated case indices (default all)")
    args = ap.parse_args(argv)
    idx = range(len(CASES)) if args.cases is None else [int(c) for c in args.cases.split(",")]
    records = []
    for i in idx:
        t0 = time.perf_counter()
        pb, sol = solve_case(i)
        rec = _record(i, pb, sol)
        records.append(rec)
        print(f"{pb.name:55s} N={pb.n_corr:4d} E={sol.error:.9g} L={sol.lower_bound:.9g} "
              f"{sol.status} cubes={sol.stats['cubes_visited']} {time.perf_counter() - t0:.1f}s",
              flush=True)
    if args.write:
        if args.cases is not None:
            print("--write needs every case (omit --cases)", file=sys.stderr)
            return 2
        data = dict(format="bbhec-reference-golden", rel_tol=REL_TOL, abs_tol=ABS_TOL,
                    family={k: list(v) if isinstance(v, tuple) else v for k, v in FAMILY.items()},
                    cases=records)
        json.dumps(data, allow_nan=False)  # finite numbers only
        GOLDEN_PATH.write_text(
            '"""The reference\'s recorded answers on bbhec.reference.golden.CASES (generated by\n'
            'python -m bbhec.reference.golden --write; do not edit)."""\n\n'
            "GOLDEN = " + pprint.pformat(data, indent=1, width=100, sort_dicts=False) + "\n")
        print(f"wrote {GOLDEN_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
