"""Same-rig repeatability, measured on one set: split its views into two halves, calibrate each
half alone, and compare the two X's (rotation angle, translation distance), for bbhec's
target-based solve and OpenCV's five calibrateHandEye methods on PnP board poses.

Two calibrations of one rig should give one X; how far the halves' answers differ is a stand-in
for that, at half the data.  Splits: "alternate" (even / odd views), "halves" (first / second
half in time), "mod3" (views 3k against the rest); with ``--random N``, N random halves
instead (seeded, so reruns agree); with ``--blocks``, runs of consecutive views (first / second
half in time, then alternate blocks of 5, 4 and 3 views), the stand-in nearest to two sessions
on one rig, since neighbouring views share the robot's configuration-dependent errors (on kuka_1
the robot rotation errors the bundle adjustment estimates correlate +0.39 between views less than
0.3 m apart).  Each half is the input with the board blanked in the other half's views.

    python examples/split_halves.py [--random N | --blocks] BOARD.npz [BOARD.npz ...]

The last line checks bbhec's stated uncertainty on the same splits: the mean over the splits of
``z² = dᵀ (Σ_a + Σ_b)⁻¹ d`` for the halves' X difference ``d`` (rotation about the camera axes,
translation), 3 where the stated 1-sigma is right, with the stated covariance (the bundle
adjustment's sized by the block jackknife, :mod:`bbhec.target.jackknife`) and with the model's
alone.

Three splits give a mean with a large scatter; with ``--random N`` each method's line also says
how much larger its halves' rotation and translation differences are than bbhec's on the same
splits (mean and standard error of the paired difference), which tells a real gap from noise.

BOARD.npz: a corr.npz with board keys (e.g. from ``bbhec board-import views.npz``).  Prints the
difference per split and the mean per method; with X_true also each half's error to it.
"""
from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np

import bbhec
from bbhec.baselines import opencv
from bbhec.baselines.scoring import truth_errors
from bbhec.target import solve_target

SPLITS = {"alternate": lambda v: v % 2 == 0, "halves": lambda v: v < v.size // 2,
          "mod3": lambda v: v % 3 != 0}
#: ``--blocks``: runs of consecutive views.
BLOCK_SPLITS = {"halves": lambda v: v < v.size // 2, "blocks5": lambda v: (v // 5) % 2 == 0,
                "blocks4": lambda v: (v // 4) % 2 == 0, "blocks3": lambda v: (v // 3) % 2 == 0}


def half(problem: bbhec.Problem, keep: np.ndarray) -> bbhec.Problem:
    uv = np.array(problem.board_uv, dtype=float, copy=True)
    uv[~keep] = np.nan
    return replace(problem, board_uv=uv)


def fits(problem: bbhec.Problem, covs: list | None = None) -> dict:
    """X per method on ``problem``; appends bbhec's (X, stated covariance, model covariance) to
    ``covs`` (rotation in radians about the camera axes, translation)."""
    sol = solve_target(problem)
    out = {"bbhec": sol.X}
    if covs is not None:
        covs.append((sol.X, sol.covariance_X, sol.bundle.covariance_X))
    poses = opencv.board_poses(problem)
    for m in opencv.HAND_EYE_METHODS:
        try:
            out[f"opencv_{m.lower()}"] = opencv.hand_eye(problem, poses, m)
        except opencv.BaselineError as exc:
            print(f"  {m}: {exc}", file=sys.stderr)
    return out


def random_splits(n_views: int, n: int, seed: int = 0) -> dict:
    """``n`` random halves of ``n_views`` views (a view mask each), seeded."""
    rng = np.random.default_rng(seed)
    out = {}
    for k in range(n):
        keep = np.zeros(n_views, dtype=bool)
        keep[rng.permutation(n_views)[:n_views // 2]] = True
        out[f"random{k}"] = keep
    return out


def coverage(pairs: list) -> dict:
    """Mean z² (rotation, translation) of the halves' X difference under the sum of their
    stated and of their model covariances (see the module doc); ``pairs``: per split the two
    halves' (X, stated, model)."""
    from bbhec.geometry import rotvec_from_R

    z = {"stated": [], "model": []}
    for (Xa, Sa, Ma), (Xb, Sb, Mb) in pairs:
        d = np.concatenate([rotvec_from_R(Xa[:3, :3].T @ Xb[:3, :3]), Xb[:3, 3] - Xa[:3, 3]])
        for name, C in (("stated", Sa + Sb), ("model", Ma + Mb)):
            z[name].append([float(d[:3] @ np.linalg.solve(C[:3, :3], d[:3])),
                            float(d[3:] @ np.linalg.solve(C[3:, 3:], d[3:]))])
    return {k: np.mean(v, axis=0) for k, v in z.items()}


def paired(d: np.ndarray, ref: np.ndarray) -> str:
    """Mean ± standard error of (d - ref) per axis, over the splits."""
    x = d - ref
    se = x.std(axis=0, ddof=1) / np.sqrt(len(x)) if len(x) > 1 else np.full(2, np.nan)
    return (f"vs bbhec {x[:, 0].mean():+.4f} ± {se[0]:.4f} / "
            f"{x[:, 1].mean():+.4g} ± {se[1]:.2g}")


def main(paths: list[str], random: int = 0, blocks: bool = False) -> None:
    for path in paths:
        p = bbhec.load_corr(path)
        views = np.arange(p.board_uv.shape[0])
        rules = BLOCK_SPLITS if blocks else SPLITS
        splits = (random_splits(views.size, random) if random
                  else {name: rule(views) for name, rule in rules.items()})
        rows: dict = {}
        pairs: list = []
        for name, keep in splits.items():
            ca: list = []
            a, b = fits(half(p, keep), ca), fits(half(p, ~keep), ca)
            pairs.append(ca)
            for m in a.keys() & b.keys():
                rows.setdefault(m, {})[name] = truth_errors(a[m], b[m])
        # Keep only splits every method finished, so the paired differences are paired.
        common = set.intersection(*(set(r) for r in rows.values()))
        rows = {m: np.array([r[k] for k in splits if k in common]) for m, r in rows.items()}
        names = f"{random} random splits" if random else "splits " + ", ".join(rules)
        print(f"{path}: X of two halves differ (rotation deg / translation {p.units or 'units'};"
              f" {names}; mean)")
        for m, d in sorted(rows.items(), key=lambda kv: kv[1][:, 0].mean()):
            per = "" if random else "  ".join(f"{r:.4f}/{t:.4g}" for r, t in d) + "   "
            extra = (f"   {paired(d, rows['bbhec'])}" if (random or blocks) and m != "bbhec"
                     and "bbhec" in rows else "")
            print(f"  {m:18s} {per}mean {d[:, 0].mean():.4f} / {d[:, 1].mean():.4g}{extra}")
        z = coverage(pairs)
        print(f"  1-sigma-check of bbhec: mean z² of the halves' difference (3 if right) stated "
              f"{z['stated'][0]:.3g} rotation / {z['stated'][1]:.3g} translation; the model's "
              f"alone {z['model'][0]:.3g} / {z['model'][1]:.3g}")


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--random", type=int, default=0, metavar="N",
                    help="N random halves (seeded) instead of the three fixed splits")
    ap.add_argument("--blocks", action="store_true",
                    help="runs of consecutive views (halves in time, blocks of 5, 4, 3)")
    ap.add_argument("paths", nargs="+", metavar="BOARD.npz")
    args = ap.parse_args()
    if args.random and args.blocks:
        ap.error("--random and --blocks are alternatives")
    main(args.paths, args.random, args.blocks)
