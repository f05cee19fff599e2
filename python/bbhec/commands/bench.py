"""``bbhec bench``: time the Rust solver against the Python reference on the same problems."""
from __future__ import annotations

import argparse
import json
import math
import re
import sys

from ..errors import UsageError

HELP = "time the Rust solver against the Python rotation-search reference (and check they agree)"


def _int_list(text: str) -> list[int]:
    """``"0,3,5-7"`` -> [0, 3, 5, 6, 7]."""
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise argparse.ArgumentTypeError(f"expected non-negative integers like 0,3,5-7, got {text!r}")
        a, b = int(m.group(1)), int(m.group(2) or m.group(1))
        if b < a:
            raise argparse.ArgumentTypeError(f"empty range {part!r}")
        out.extend(range(a, b + 1))
    return out


def add_parser(subparsers) -> argparse.ArgumentParser:
    from ..cli import add_verbosity
    from ..reference import golden
    from ..bench import DEFAULT_CASES

    p = subparsers.add_parser(
        "bench", help=HELP,
        description=HELP + ". Both solve each problem with the same tolerances, the same t_max "
        "and the same prior rotation; the table shows cubes, LPs, the median wall time of "
        "--repeat runs, the achieved max error E of each, the time ratio reference/Rust and "
        "whether the two certified answers agree (each lower bound at or below the other's E, "
        "the errors within the larger gap). The reference is slow (about 1 ms per cube, "
        "tens of seconds per small problem). Exit code 0 when every pair agrees and both "
        "solved to tolerance, 4 otherwise.")
    src = p.add_argument_group("problems (default: golden cases " + ",".join(map(str, DEFAULT_CASES)) + ")")
    src.add_argument("--cases", type=_int_list, metavar="LIST",
                     help=f"golden cases of the reference (0-{len(golden.CASES) - 1}, e.g. 0,3,5-7)")
    src.add_argument("--seeds", type=_int_list, metavar="LIST", help="synthetic problems by seed")
    src.add_argument("--generator", choices=("synth", "reference"), default="synth",
                     help="generator for --seeds: bbhec.synth.make_problem (default; its narrow "
                          "views make long searches) or the reference's wide-view one")
    src.add_argument("--motions", type=int, default=4, help="motions per synthetic problem (default 4)")
    src.add_argument("--points", type=int, default=30, help="correspondences per motion (default 30)")
    src.add_argument("--noise-px", type=float, default=1.0, help="pixel noise at focal 800 (default 1)")
    src.add_argument("--outliers", type=float, default=0.0, help="outlier fraction (default 0)")
    src.add_argument("--corr", action="extend", nargs="+", metavar="CORR.npz", default=[],
                     help="corr.npz files (--corr A B or --corr A --corr B); both solvers get "
                          "_core.seed_rotation as prior")
    p.add_argument("--tol", type=float, default=golden.REL_TOL, metavar="REL",
                   help=f"relative tolerance of both solvers (default {golden.REL_TOL:g})")
    p.add_argument("--abs-tol", type=float, default=math.degrees(golden.ABS_TOL), metavar="DEG",
                   help=f"absolute tolerance in degrees (default {math.degrees(golden.ABS_TOL):.3g})")
    p.add_argument("--max-translation", type=float, default=None, metavar="T",
                   help="t_max of both solvers (default 10 x the largest robot translation)")
    p.add_argument("--repeat", type=int, default=None, metavar="K",
                   help="runs per solver; the median time is shown (default 1; 3 pairs with "
                        "--threads-scaling)")
    p.add_argument("--threads", type=int, default=0, metavar="N", help="Rust worker threads (default 0 = all cores)")
    p.add_argument("--no-warmup", action="store_true",
                   help="skip the untimed first run of each solver (by default the first problem is "
                        "solved once before timing, so that no problem pays for process start-up)")
    p.add_argument("--time-limit", type=float, default=None, metavar="S", help="time limit of each solve")
    p.add_argument("--rust-only", action="store_true",
                   help="the Rust solver alone (for real files, e.g. --corr FILES --tol 0.01 "
                   "--time-limit 60): N, M, cubes, time, E, the certified L and L/E per problem; "
                   "exit 0 when every problem is solved to tolerance")
    p.add_argument("--threads-scaling", action="store_true",
                   help="the Rust solver alone, on 1 thread against --threads N (default every "
                   "core), --repeat K runs of each alternated (default 3 here): median speedup "
                   "of the adjacent pairs and its range, the cores kept busy, the extra CPU "
                   "work, the machine's steal time and other load; exit 0 when every problem "
                   "is solved to tolerance with the same cubes and E on every run")
    p.add_argument("--json", action="store_true", help="print the machine-readable report (JSON) instead of the table")
    add_verbosity(p)
    return p


def run(args) -> int:
    from ..bench import one_blas_thread

    try:
        import bbhec._core  # noqa: F401
    except ImportError as exc:
        raise UsageError(f"bbhec bench needs the compiled extension bbhec._core ({exc})") from None
    if args.repeat is None:
        args.repeat = 3 if args.threads_scaling else 1
    if args.repeat < 1:
        raise UsageError("--repeat: must be >= 1")
    if args.threads_scaling and args.rust_only:
        raise UsageError("--threads-scaling and --rust-only: choose one (both time the Rust "
                         "solver alone)")
    if args.threads_scaling:
        from ..bench_threads import check_threads

        try:
            check_threads(args.threads)
        except ValueError as exc:
            raise UsageError(f"--threads-scaling: {exc}") from None
    if not (args.tol >= 0 and args.abs_tol > 0):
        raise UsageError("--tol must be >= 0 and --abs-tol > 0")
    # One BLAS thread from the start: building the problems already calls numpy, and OpenBLAS
    # threads spinning after it would slow the first Rust solve (see bench.one_blas_thread).
    with one_blas_thread():
        return _run(args)


def _run(args) -> int:
    from ..bench import (DEFAULT_CASES, file_problems, format_rust_table, format_table, golden_problems,
                         run_bench, run_rust_only, seed_problems)
    from ..cli import EXIT_NOT_SOLVED, EXIT_OK

    problems = []
    try:
        if args.cases:
            problems += golden_problems(args.cases)
        if args.seeds:
            problems += seed_problems(args.seeds, args.generator, args.motions, args.points,
                                      args.noise_px, args.outliers)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.corr:
        problems += file_problems(args.corr)
    if not problems:
        problems = golden_problems(DEFAULT_CASES)
    quiet = bool(getattr(args, "quiet", False))
    progress = None
    if not quiet and not args.json:
        def progress(msg):
            print(msg, file=sys.stderr, flush=True)
    if args.threads_scaling:
        from ..bench_threads import format_scaling_table, run_thread_scaling

        run, table = run_thread_scaling, format_scaling_table
    elif args.rust_only:
        run, table = run_rust_only, format_rust_table
    else:
        run, table = run_bench, format_table
    report = run(problems, rel_tol=args.tol, abs_tol=math.radians(args.abs_tol),
                 t_max=args.max_translation, repeat=args.repeat, threads=args.threads,
                 time_limit_s=args.time_limit, progress=progress, warmup=not args.no_warmup)
    if args.json:
        print(json.dumps(report, indent=1, allow_nan=False))
    elif not quiet:
        print(table(report))
    if args.threads_scaling:
        s = report["summary"]
        return EXIT_OK if s["all_optimal"] and s["all_same_search"] else EXIT_NOT_SOLVED
    if args.rust_only:
        return EXIT_OK if report["summary"]["all_optimal"] else EXIT_NOT_SOLVED
    ok = report["summary"]["all_agree"] and report["summary"]["all_optimal"]
    return EXIT_OK if ok else EXIT_NOT_SOLVED
