"""Time the refinement after the certified search, stage by stage, and record its answers.

    python examples/bench_refine.py [CORR.npz ...] [--repeat K] [--json OUT] [--compare OTHER]

Default files: data/sample.npz and the shared real sets (../shared/data) where present.  For each
file: the L∞ X of a certified search (``--tol``, default 1e-2, ``--time-limit`` 60 s; run once,
not timed; a search stopped by the limit gives its best X), then K times in this process (one
BLAS thread, folds one at a time): the plain refinement from it, the robot-noise candidate's fit
on all correspondences (``bbhec.refine.select.robot_noise_candidate``), and the model choice's
cross-validation (its 5 folds; skipped, as in ``bbhec solve``, where that fit resolves none of
the robot's errors).  It prints the median seconds of each stage, the fit's iterations, and the
choice; ``--json`` writes the X of every stage (4x4, row-major) and the choice, ``--compare``
prints how far each X is from the same stage's in an earlier ``--json`` (degrees, robot units).

To compare two versions of the code, alternate runs of this script with each on ``PYTHONPATH``
(``PYTHONPATH=/other/tree/python python examples/bench_refine.py ... --json a.json``, then this
tree with ``--compare a.json``): the machines here are shared and noisy, so alternate at least
twice and report medians and ratios.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from bbhec import Options, solve
from bbhec.geometry import transform_difference
from bbhec.io import load_corr
from bbhec.refine.lsq import refine
from bbhec.refine.select import choose_model, robot_noise_candidate, unresolved_choice

ROOT = Path(__file__).resolve().parent.parent


def _linf_X(problem, tol: float, time_limit: float) -> np.ndarray:
    sol = solve(problem, Options(rel_tol=tol, time_limit_s=time_limit, refine=False,
                                 board="off"))
    return np.asarray(sol.X, dtype=float)


def bench_file(path: str, repeat: int, tol: float = 1e-2, time_limit: float = 60.0) -> dict:
    from threadpoolctl import threadpool_limits

    p = load_corr(path)
    mask = np.ones(p.n_corr, dtype=bool)
    X0 = _linf_X(p, tol, time_limit)
    name, fit = robot_noise_candidate(p, mask)
    times: dict = {"plain": [], name: [], "choice": []}
    out: dict = {}
    with threadpool_limits(limits=1, user_api="blas"):
        for _ in range(repeat):
            t = time.perf_counter()
            plain = refine(p, X0, mask, loss="cauchy")
            times["plain"].append(time.perf_counter() - t)
            t = time.perf_counter()
            eiv = fit(p, plain.X, mask)
            times[name].append(time.perf_counter() - t)
            t = time.perf_counter()
            if set(eiv.unresolved) == {"rotation", "translation"}:
                choice = unresolved_choice(name)     # as bbhec.solve: nothing to choose
            else:
                choice = choose_model(p, plain.X, mask, loss="cauchy", threads=1, base=plain)
            times["choice"].append(time.perf_counter() - t)
    out = {"N": int(p.n_corr), "candidate": name, "chosen": choice.chosen,
           "iterations": int(eiv.iterations),
           "median_s": {k: statistics.median(v) for k, v in times.items()},
           "X": {"plain": plain.X.tolist(), name: np.asarray(eiv.X).tolist()},
           "relative_difference": choice.relative_difference}
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", nargs="*")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--tol", type=float, default=1e-2, help="the search's (default 1e-2)")
    ap.add_argument("--time-limit", type=float, default=60.0, help="the search's, s")
    ap.add_argument("--json", help="write the stages' X and times here")
    ap.add_argument("--compare", help="an earlier --json to compare the X with")
    args = ap.parse_args(argv)
    paths = args.paths
    if not paths:
        shared = ROOT.parent / "shared" / "data"
        paths = [str(ROOT / "data" / "sample.npz")] + sorted(str(p) for p in shared.glob("*.npz"))
    other = json.loads(Path(args.compare).read_text()) if args.compare else {}
    report = {}
    print(f"{'file':<22} {'N':>6} {'plain [s]':>10} {'fit [s]':>8} {'choice [s]':>11} "
          f"{'iter':>5} {'chosen':<18} {'vs --compare (deg, units)':<28}")
    for path in paths:
        r = report[path] = bench_file(path, args.repeat, args.tol, args.time_limit)
        m = r["median_s"]
        diff = ""
        if path in other:
            d = [transform_difference(np.array(other[path]["X"][k]), np.array(v))
                 for k, v in r["X"].items() if k in other[path]["X"]]
            diff = (f"{max(a for a, _ in d):.1e} / {max(b for _, b in d):.1e}" if d else "")
        print(f"{Path(path).stem:<22} {r['N']:>6} {m['plain']:>10.3f} {m[r['candidate']]:>8.3f} "
              f"{m['choice']:>11.3f} {r['iterations']:>5} {r['chosen']:<18} {diff:<28}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
