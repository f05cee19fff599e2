"""Same-rig repeatability, measured on one set: split its views into two halves, calibrate each
half alone, and compare the two X's (rotation angle, translation distance), for bbhec's
target-based solve and OpenCV's five calibrateHandEye methods on PnP board poses.

Two calibrations of one rig should give one X; how far the halves' answers differ is a stand-in
for that, at half the data.  Splits: "alternate" (even / odd views), "halves" (first / second
half in time), "mod3" (views 3k against the rest).  Each half is the input with the board
blanked in the other half's views.

    python examples/split_halves.py BOARD.npz [BOARD.npz ...]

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


def half(problem: bbhec.Problem, keep: np.ndarray) -> bbhec.Problem:
    uv = np.array(problem.board_uv, dtype=float, copy=True)
    uv[~keep] = np.nan
    return replace(problem, board_uv=uv)


def fits(problem: bbhec.Problem) -> dict:
    out = {"bbhec": solve_target(problem).X}
    poses = opencv.board_poses(problem)
    for m in opencv.HAND_EYE_METHODS:
        try:
            out[f"opencv_{m.lower()}"] = opencv.hand_eye(problem, poses, m)
        except opencv.BaselineError as exc:
            print(f"  {m}: {exc}", file=sys.stderr)
    return out


def main(paths: list[str]) -> None:
    for path in paths:
        p = bbhec.load_corr(path)
        views = np.arange(p.board_uv.shape[0])
        rows: dict = {}
        for name, rule in SPLITS.items():
            a, b = fits(half(p, rule(views))), fits(half(p, ~rule(views)))
            for m in a.keys() & b.keys():
                rows.setdefault(m, []).append(truth_errors(a[m], b[m]))
        print(f"{path}: X of two halves differ (rotation deg / translation {p.units or 'units'};"
              f" splits {', '.join(SPLITS)}; mean)")
        for m, d in sorted(rows.items(), key=lambda kv: np.mean([x[0] for x in kv[1]])):
            d = np.array(d)
            per = "  ".join(f"{r:.4f}/{t:.4g}" for r, t in d)
            print(f"  {m:18s} {per}   mean {d[:, 0].mean():.4f} / {d[:, 1].mean():.4g}")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
