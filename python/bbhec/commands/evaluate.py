"""``bbhec evaluate``: the exact L∞ error of a given X (e.g. another tool's answer)."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..errors import InputError

HELP = "score a hand-eye transform X on a corr.npz (max angular error, per-motion table)"


def add_parser(subparsers) -> argparse.ArgumentParser:
    from ..cli import add_verbosity

    p = subparsers.add_parser("evaluate", help=HELP, description=HELP + ". X is read from a "
                              "result.json (its 'X'), a .npy (4x4) or a text file (4x4 or 3x4, "
                              "np.loadtxt).")
    p.add_argument("--corr", required=True, metavar="CORR.npz", help="input correspondences")
    p.add_argument("--X", required=True, metavar="FILE", dest="X",
                   help="result.json, X.npy or X.txt holding the 4x4 transform")
    p.add_argument("--json", action="store_true", help="print the evaluation as JSON")
    add_verbosity(p)
    return p


def read_transform(path: str) -> np.ndarray:
    """A 4x4 transform from a result.json / .json 4x4 list, a .npy, or a text file."""
    from ..api import as_transform

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: 'X': no such file", key="X")
    suffix = p.suffix.lower()
    try:
        if suffix == ".json":
            obj = json.loads(p.read_text(encoding="utf-8"))
            if isinstance(obj, dict):
                if "X" not in obj:
                    raise InputError(f"{p}: 'X': the JSON object has no key 'X'", key="X")
                obj = obj["X"]
            arr = obj
        elif suffix == ".npy":
            arr = np.load(p, allow_pickle=False)
        else:
            arr = np.loadtxt(p, ndmin=2)
    except InputError:
        raise
    except (ValueError, OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: 'X': cannot read a transform ({exc})", key="X")
    try:
        return as_transform(arr, key="X")
    except InputError as exc:
        raise InputError(f"{p}: {exc}", key="X") from exc


def run(args) -> int:
    from ..api import evaluate
    from ..io import load_corr
    from ..solution import jsonable

    X = read_transform(args.X)
    problem = load_corr(args.corr)
    ev = evaluate(problem, X)
    if args.json:
        print(json.dumps(jsonable(ev.to_dict()), indent=2, allow_nan=False))
    elif not getattr(args, "quiet", False):
        print(f"{problem.path}: X from {args.X}")
        print(ev.summary())
    return 0
