"""Time the refinement's residual (``bbhec.refine.Residuals.at``) per call.

    python examples/bench_residuals.py [CORR.npz ...]

Default files: data/sample.npz and the shared real sets (../shared/data) where present.  For
each file it prints the median over 7 rounds of the time of one call of ``Residuals.at`` and of
the same residual written with ``np.cross`` and row-wise ``einsum`` / ``norm`` (its earlier form,
kept here as the baseline), measured in the same process, their ratio, and the largest
difference of the two results.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from bbhec.geometry import random_rotation
from bbhec.io import load_corr
from bbhec.refine import Residuals

ROOT = Path(__file__).resolve().parent.parent


def baseline_at(res: Residuals, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The residual of :meth:`Residuals.at` with numpy's generic row-wise products."""
    b = res.rays_i @ R.T
    c = np.einsum("nij,nj->ni", res.RB_c, res.rays_j @ R.T)
    tau = (np.einsum("mij,j->mi", res.R_B - np.eye(3), t) + res.t_B)[res.motion]
    tau_len = np.linalg.norm(tau, axis=1)
    u = tau / np.maximum(tau_len, 1e-300)[:, None]
    f = np.einsum("ni,ni->n", u, np.cross(b, c))
    gb = np.cross(c, u)
    gb -= np.einsum("ni,ni->n", gb, b)[:, None] * b
    gc = np.cross(u, b)
    gc -= np.einsum("ni,ni->n", gc, c)[:, None] * c
    den = np.linalg.norm(gb, axis=1) + np.linalg.norm(gc, axis=1)
    ok = (tau_len > 1e-12 * res.scale) & (den > 1e-9)
    return np.where(ok, f / np.where(ok, den, 1.0), 0.0)


def _median_us(fn, calls: int) -> float:
    times = []
    for _ in range(7):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - start) / calls * 1e6)
    return float(np.median(times))


def main(paths: list[str]) -> None:
    if not paths:
        shared = ROOT.parent / "shared" / "data"
        paths = [str(ROOT / "data" / "sample.npz")] + sorted(str(p) for p in shared.glob("*.npz"))
    print(f"{'file':<18} {'N':>6} {'at [us]':>9} {'baseline [us]':>14} {'ratio':>6} {'max diff':>9}")
    for path in paths:
        p = load_corr(path)
        rng = np.random.default_rng(0)
        R = random_rotation(rng)
        t = rng.normal(size=3) * 0.1
        res = Residuals(p.rays1, p.rays2, p.pair_index, p.R_B, p.t_B, R, t)
        diff = float(np.max(np.abs(res.at(R, t)[0] - baseline_at(res, R, t))))
        calls = max(20, 200_000 // p.n_corr)
        new = _median_us(lambda: res.at(R, t), calls)
        old = _median_us(lambda: baseline_at(res, R, t), calls)
        print(f"{Path(path).stem:<18} {p.n_corr:>6} {new:>9.1f} {old:>14.1f} {old / new:>6.2f} "
              f"{diff:>9.1e}")


if __name__ == "__main__":
    main(sys.argv[1:])
