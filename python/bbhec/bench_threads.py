"""``bbhec bench --threads-scaling``: the Rust search on 1 thread against N threads (issue 10
item 4: at least 1.85x on 2 cores for solves over 1 s).

A speedup measured as the ratio of two separate timings on a shared machine measures the other
jobs on it as much as the solver (README, "Threads": single pairs spread 1.5-2.0x on kuka_1).
So every problem is solved ``repeat`` times with each thread count, the two alternated (1, N,
N, 1, 1, N, ...: drifts of the machine's speed fall on both equally), each 1-thread run
paired with the N-thread run beside it; the speedup is the median of those pairs' ratios, with
their range. Beside the wall times each run records

* its process CPU time (every thread's, ``time.process_time``): ``busy`` = CPU time /
  (threads x wall) is the share of the N cores the solve kept working (below 1: idle cores,
  serial sections), and ``extra_work`` = the N-thread runs' CPU time over the 1-thread runs'
  (above 1: the same work took longer on the cores, from contention for them or their caches,
  or spinning). speedup = threads x busy / extra_work (times the 1-thread runs' wall over
  CPU time, 1 on an idle machine), so ``speedup_at_equal_work`` (threads x busy, so
  corrected) is the solver's own scaling where a machine slows its cores when all are taken;
* the machine's steal time and other load (``/proc/stat``, Linux only): a hypervisor that
  takes the cores away shows there, not in the solver.

The search's decisions change between batches only, so 1 and N threads must visit the same
cubes and end at the same E; every row says whether they did (``same_search``), and the exit
code of the command is 4 when they did not.
"""
from __future__ import annotations

import math
import os
import time
from typing import Optional, Sequence

from .bench import BenchProblem, _median, _options, _run_rust, one_blas_thread
from .reference import golden

__all__ = ["run_thread_scaling", "check_threads", "format_scaling_table", "TARGET_SPEEDUP", "LONG_SOLVE_S"]

#: The speedup issue 10 asks of 2 threads on 2 cores (for solves over LONG_SOLVE_S).
TARGET_SPEEDUP = 1.85
#: Solves shorter than this (seconds, N threads) are shown but not held to TARGET_SPEEDUP:
#: thread start-up and the short first levels weigh on them.
LONG_SOLVE_S = 1.0


def _cpu_ticks() -> Optional[tuple[int, int, int]]:
    """(total, idle + iowait, steal) clock ticks of all CPUs from ``/proc/stat``, or None."""
    try:
        with open("/proc/stat") as f:
            parts = f.readline().split()
    except OSError:
        return None
    if not parts or parts[0] != "cpu":
        return None
    v = [int(x) for x in parts[1:]]
    idle = v[3] + (v[4] if len(v) > 4 else 0)
    steal = v[7] if len(v) > 7 else 0
    return sum(v[:8]), idle, steal


def _timed(bp: BenchProblem, threads: int, rel_tol, abs_tol, t_max, time_limit_s) -> dict:
    """One Rust solve: wall and CPU seconds, the machine's ticks over it, the answer."""
    before, c0 = _cpu_ticks(), time.process_time()
    wall, res = _run_rust(bp, rel_tol, abs_tol, t_max, threads, time_limit_s)
    cpu, after = time.process_time() - c0, _cpu_ticks()
    run = dict(wall_s=wall, cpu_s=cpu, threads=res["threads"], cubes=res["cubes"],
               error_rad=res["error_rad"], lower_bound_rad=res["lower_bound_rad"],
               status=res["status"])
    if before and after and after[0] > before[0]:
        total = after[0] - before[0]
        run["steal"] = (after[2] - before[2]) / total
        # Busy share of the whole machine over the run; the solve's own CPU share is removed
        # below to give the other jobs' load (CPU time in ticks of the same clock).
        run["machine_busy"] = 1.0 - (after[1] - before[1]) / total
    return run


def _other_load(run: dict) -> Optional[float]:
    """Cores kept busy by other processes during ``run`` (machine busy share x cores, less the
    solve's own CPU seconds per wall second); None without ``/proc/stat``."""
    if "machine_busy" not in run:
        return None
    cores = os.cpu_count() or 1
    return max(0.0, run["machine_busy"] * cores - run["cpu_s"] / run["wall_s"])


def _row(bp: BenchProblem, one: list[dict], many: list[dict]) -> dict:
    pairs = [a["wall_s"] / b["wall_s"] for a, b in zip(one, many) if b["wall_s"] > 0]
    threads = many[0]["threads"]
    t1, tn = _median([r["wall_s"] for r in one]), _median([r["wall_s"] for r in many])
    c1, cn = _median([r["cpu_s"] for r in one]), _median([r["cpu_s"] for r in many])
    runs = one + many
    same = (len({r["cubes"] for r in runs}) == 1 and len({r["error_rad"] for r in runs}) == 1
            and len({r["status"] for r in runs}) == 1)
    loads = [x for x in (_other_load(r) for r in runs) if x is not None]
    steals = [r["steal"] for r in runs if "steal" in r]
    return dict(
        name=bp.name, source=bp.source, N=bp.N, M=bp.M, threads=threads,
        cubes=many[0]["cubes"], status=many[0]["status"],
        error_rad=many[0]["error_rad"], lower_bound_rad=many[0]["lower_bound_rad"],
        time_1_s=t1, time_n_s=tn, cpu_1_s=c1, cpu_n_s=cn,
        speedup=_median(pairs) if pairs else math.nan,
        speedup_min=min(pairs) if pairs else math.nan,
        speedup_max=max(pairs) if pairs else math.nan,
        speedup_of_medians=t1 / tn if tn > 0 else math.nan,
        busy=cn / (threads * tn) if tn > 0 and threads > 0 else math.nan,
        extra_work=cn / c1 if c1 > 0 else math.nan,
        # speedup = threads x busy / extra_work x (time_1 / cpu_1): the speedup with the
        # cores as fast under the N-thread run as under the 1-thread one (extra_work = 1).
        speedup_at_equal_work=cn / tn * t1 / c1 if tn > 0 and c1 > 0 else math.nan,
        long=tn >= LONG_SOLVE_S,
        same_search=same,
        optimal=all(r["status"] == "optimal" for r in runs),
        steal_max=max(steals) if steals else None,
        other_load_max=max(loads) if loads else None,
        runs_1=one, runs_n=many,
    )


def check_threads(threads: int) -> None:
    """ValueError unless ``threads`` (0: every core) is more than one thread."""
    if threads < 0 or (threads or os.cpu_count() or 1) < 2:
        raise ValueError(f"the thread scaling needs more than one thread (threads {threads} on "
                         f"{os.cpu_count()} cores; give N > 1, or 0 on a machine of more than "
                         "one core)")


def run_thread_scaling(problems: Sequence[BenchProblem], *, threads: int = 0,
                       rel_tol: float = golden.REL_TOL, abs_tol: float = golden.ABS_TOL,
                       t_max: Optional[float] = None, repeat: int = 3,
                       time_limit_s: Optional[float] = None, progress=None,
                       warmup: bool = True) -> dict:
    """Each problem ``repeat`` times on 1 thread and on ``threads`` (0: every core), the two
    alternated; the JSON-ready report (format ``bbhec-bench-threads``, see the module doc).
    ``warmup``: one untimed run on the first problem first (thread start-up, page faults)."""
    if repeat < 1:
        raise ValueError("repeat must be >= 1")
    check_threads(threads)
    rows = []
    with one_blas_thread() as blas_threads:
        if warmup and problems:
            _run_rust(problems[0], rel_tol, abs_tol, t_max, threads, time_limit_s)
        for bp in problems:
            one, many = [], []
            for k in range(repeat):
                # 1, N then N, 1: each pair's two runs sit side by side, and neither count is
                # always the first after the other problem's runs.
                for count in ((1, threads) if k % 2 == 0 else (threads, 1)):
                    run = _timed(bp, count, rel_tol, abs_tol, t_max, time_limit_s)
                    (one if count == 1 else many).append(run)
                    if progress:
                        progress(f"{bp.name}: {run['threads']} thread(s) {run['wall_s']:.3f}s "
                                 f"(cpu {run['cpu_s']:.3f}s, {run['cubes']} cubes)")
            rows.append(_row(bp, one, many))
    long = [r["speedup"] for r in rows if r["long"]]
    long_equal = [r["speedup_at_equal_work"] for r in rows if r["long"]]
    return dict(
        format="bbhec-bench-threads", format_version=1,
        options=_options(rel_tol, abs_tol, t_max, repeat, threads, time_limit_s, blas_threads,
                         bool(warmup and problems)),
        cores=os.cpu_count(),
        problems=rows,
        summary=dict(
            problems=len(rows),
            threads=rows[0]["threads"] if rows else None,
            median_speedup=_median([r["speedup"] for r in rows]) if rows else None,
            long_solves=len(long),
            min_speedup_long=min(long) if long else None,
            min_speedup_at_equal_work_long=min(long_equal) if long_equal else None,
            target_speedup=TARGET_SPEEDUP, long_solve_s=LONG_SOLVE_S,
            all_same_search=all(r["same_search"] for r in rows),
            all_optimal=all(r["optimal"] for r in rows),
        ),
    )


def _pct(x) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{100 * x:.0f}%"


def format_scaling_table(report: dict) -> str:
    """The human-readable table of a :func:`run_thread_scaling` report."""
    n = report["summary"]["threads"] or "N"
    head = (f"{'problem':34s} {'N':>6s} {'M':>3s} | {'cubes':>8s} {'1 thread':>9s} "
            f"{str(n) + ' threads':>10s} | {'speedup':>7s} {'range':>11s} {'busy':>5s} "
            f"{'work':>5s} | {'steal':>5s} {'load':>5s} same")
    lines = [head, "-" * len(head)]
    for r in report["problems"]:
        load = r["other_load_max"]
        lines.append(
            f"{r['name'][-34:]:34s} {r['N']:6d} {r['M']:3d} | {r['cubes']:8d} "
            f"{r['time_1_s']:8.3f}s {r['time_n_s']:9.3f}s | {r['speedup']:6.2f}x "
            f"{r['speedup_min']:5.2f}-{r['speedup_max']:4.2f}x {_pct(r['busy']):>5s} "
            f"{r['extra_work']:5.2f} | {_pct(r['steal_max']):>5s} "
            f"{'-' if load is None else f'{load:.2f}':>5s} "
            f"{'yes' if r['same_search'] else 'NO'}{'' if r['optimal'] else ' [' + r['status'] + ']'}")
    s, o = report["summary"], report["options"]
    if s["problems"]:
        long = (f"solves over {s['long_solve_s']:g} s: min {s['min_speedup_long']:.2f}x over "
                f"{s['long_solves']} (target {s['target_speedup']:g}x; "
                f"{s['min_speedup_at_equal_work_long']:.2f}x at equal work)" if s["long_solves"]
                else f"no solve over {s['long_solve_s']:g} s")
        lines.append(
            f"speedup 1 -> {n} threads (median of {o['repeat']} alternated pairs): median "
            f"{s['median_speedup']:.2f}x; {long}; same cubes and E on every run: "
            f"{'yes' if s['all_same_search'] else 'NO'}; {report['cores']} cores, rel_tol "
            f"{o['rel_tol']:g}, time limit "
            f"{o['time_limit_s'] if o['time_limit_s'] is not None else 'none'}")
        lines.append("busy: CPU time / (threads x wall) of the many-thread runs; work: their CPU "
                     "time over the 1-thread runs' (above 1: the cores ran the same work slower "
                     "with all of them taken); speedup = threads x busy / work (x the 1-thread "
                     "runs' wall / CPU), and at equal work threads x busy; steal / load: the "
                     "hypervisor's share and other processes' cores during the runs (most of "
                     "any run)")
    return "\n".join(lines)
