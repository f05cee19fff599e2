"""``bbhec bench``: the report, the CLI, and the speed of the Rust solver against the reference.

One run on one of the reference's small problems (golden case 16): the reference takes
several seconds; the Rust solver must agree with it and be far faster (see MIN_SPEEDUP).
"""
from __future__ import annotations

import io
import json
import math
from contextlib import redirect_stdout

import pytest

from bbhec.reference import golden

CASE = 16


@pytest.fixture(scope="module")
def report(core):
    """One `bbhec bench --cases 16 --json` run (both solvers once)."""
    from bbhec.cli import main

    out = io.StringIO()
    with redirect_stdout(out):
        code = main(["bench", "--cases", str(CASE), "--json"])
    text = out.getvalue()
    rep = json.loads(text)  # stdout is pure JSON (HiGHS's banner must not leak into it)
    rep["_exit_code"] = code
    r = rep["problems"][0]
    print(f"\nbench {r['name']}: rust {r['rust']['time_s']:.3f}s ({r['rust']['cubes']} cubes, "
          f"{r['rust']['lps']} LPs, {r['rust']['threads']} threads), reference "
          f"{r['reference']['time_s']:.2f}s ({r['reference']['cubes']} cubes, "
          f"{r['reference']['lps']} LPs): ratio {r['ratio']:.1f}; E rust "
          f"{math.degrees(r['rust']['error_rad']):.7f} deg, reference "
          f"{math.degrees(r['reference']['error_rad']):.7f} deg; agree {r['agree']}")
    return rep


def test_bench_report_is_complete_and_consistent(report):
    assert report["format"] == "bbhec-bench" and report["format_version"] == 1
    assert report["options"]["rel_tol"] == golden.REL_TOL
    assert report["options"]["warmup"] is True  # one untimed run of each solver first
    assert report["options"]["abs_tol"] == pytest.approx(golden.ABS_TOL, rel=1e-12)
    (r,) = report["problems"]
    pb = golden.case_problem(CASE)
    assert r["name"] == pb.name and r["N"] == pb.n_corr and r["M"] == pb.n_motions
    for side in ("rust", "reference"):
        s = r[side]
        assert s["status"] == "optimal"
        assert s["cubes"] > 0 and s["lps"] > 0 and s["time_s"] > 0 and len(s["times_s"]) == 1
        assert 0 <= s["lower_bound_rad"] <= s["error_rad"]
    assert r["ratio"] == pytest.approx(r["reference"]["time_s"] / r["rust"]["time_s"])
    assert r["agree"] and all(r["checks"].values())
    assert report["summary"]["all_agree"] and report["summary"]["all_optimal"]
    assert report["_exit_code"] == 0


#: A floor against regressions, well below the measured ratio so that a loaded CI machine does
#: not turn it red: `bbhec bench --repeat 3` measured 142-151x on golden cases 16, 17 and 9 on a
#: 2-core machine (single runs 151-160x; the reference's LPs run in HiGHS, C++). Issue 4's
#: 100x is a claim of the benchmark, recorded from its output, not of this timed test.
MIN_SPEEDUP = 30.0


def test_rust_is_much_faster_than_the_reference(report):
    r = report["problems"][0]
    assert r["ratio"] >= MIN_SPEEDUP, (
        f"Rust {r['rust']['time_s']:.3f}s vs reference {r['reference']['time_s']:.2f}s: "
        f"only {r['ratio']:.1f}x faster")


def test_bench_compare_flags_disagreements():
    from bbhec.bench import compare

    a = dict(error_rad=1.0e-3, lower_bound_rad=0.9e-3, t_max=1.0)
    assert all(compare(a, dict(a)).values())
    # an error below the other's certified bound is a contradiction
    bad = dict(error_rad=0.8e-3, lower_bound_rad=0.75e-3, t_max=1.0)
    c = compare(a, bad)
    assert not c["reference_lower_bound_below_rust_error"] or not c["rust_lower_bound_below_reference_error"]
    assert not c["error_within_tolerance"]
    assert not compare(a, dict(a, t_max=2.0))["same_t_max"]


def test_bench_table_and_usage_errors(core, report):
    from bbhec.bench import format_table
    from bbhec.cli import main

    table = format_table({k: v for k, v in report.items() if k != "_exit_code"})
    lines = table.splitlines()
    assert "ratio" in lines[0] and "rust cubes" in lines[0]
    assert golden.case_problem(CASE).name[:40] in lines[2] and lines[2].rstrip().endswith("yes")
    assert "reference/rust time ratio" in lines[-1]
    assert main(["bench", "--cases", "99"]) == 2
    assert main(["bench", "--repeat", "0"]) == 2


def test_bench_reads_corr_files_into_the_same_problem(core, tmp_path):
    """`bbhec bench --corr`: the file is read by bbhec.load_corr, both solvers get the same
    arrays as the in-memory problem and the same prior (_core.seed_rotation)."""
    import numpy as np

    from bbhec.bench import file_problems
    from bbhec.io import save_corr
    from bbhec.reference import problem_arrays

    pb = golden.case_problem(CASE)
    M = pb.n_motions
    path = tmp_path / "case.npz"
    save_corr(path, T_base_gripper=pb.extras["T_base_gripper"],
              pairs=np.array([(m, m + 1) for m in range(M)], dtype=np.int64),
              x1=pb.rays1, x2=pb.rays2, pair_index=pb.pair_index, X_true=pb.X_true)
    (bp,) = file_problems([str(path)])
    assert (bp.N, bp.M, bp.source) == (pb.n_corr, M, "file")
    for a, b in zip(problem_arrays(bp.problem), problem_arrays(pb)):
        assert np.allclose(a, b, atol=1e-12)
    R0 = core.seed_rotation(*problem_arrays(pb))
    assert bp.prior is not None and np.allclose(bp.prior, R0)


def test_rust_only_bench_reports_every_file(core):
    """`bbhec bench --rust-only --corr FILE`: N, M, cubes, time, E, L and L/E per file, exit 0
    when certified (the README sample at --tol 0.1)."""
    from pathlib import Path

    from bbhec.cli import main

    sample = Path(__file__).resolve().parents[1] / "data" / "sample.npz"
    out = io.StringIO()
    with redirect_stdout(out):
        code = main(["bench", "--rust-only", "--corr", str(sample), "--tol", "0.1", "--json",
                     "--no-warmup"])
    rep = json.loads(out.getvalue())
    assert code == 0 and rep["format"] == "bbhec-bench-rust"
    (r,) = rep["problems"]
    assert r["N"] == 180 and r["M"] == 6 and r["optimal"]
    a = r["rust"]
    assert a["cubes"] == sum(a["cubes_per_depth"]) > 0 and a["time_s"] > 0
    assert 0 < a["lower_bound_rad"] <= a["error_rad"]
    assert a["lower_over_error"] == pytest.approx(a["lower_bound_rad"] / a["error_rad"])
    assert a["lower_over_error"] >= 1 - 0.1 - 1e-9


def test_rust_only_bench_takes_several_files_after_one_corr(core, tmp_path):
    """`--corr A B` and `--corr A --corr B` name the same files (README: `--corr FILES`)."""
    from pathlib import Path

    from bbhec.cli import main

    sample = str(Path(__file__).resolve().parents[1] / "data" / "sample.npz")
    other = tmp_path / "copy.npz"
    other.write_bytes(Path(sample).read_bytes())
    runs = []
    for args in (["--corr", sample, str(other)], ["--corr", sample, "--corr", str(other)]):
        out = io.StringIO()
        with redirect_stdout(out):
            code = main(["bench", "--rust-only", *args, "--tol", "0.3", "--json", "--no-warmup"])
        assert code == 0
        runs.append([r["N"] for r in json.loads(out.getvalue())["problems"]])
    assert runs == [[180, 180], [180, 180]]


def test_threads_scaling_bench_alternates_and_checks_the_same_search(core):
    """`bbhec bench --threads-scaling`: each problem on 1 and 2 threads, alternated; the same
    cubes and E on every run (the search's decisions change between batches only), the
    speedup the median of the adjacent pairs' ratios, CPU times beside the wall times."""
    from pathlib import Path

    from bbhec.cli import main

    sample = Path(__file__).resolve().parents[1] / "data" / "sample.npz"
    out = io.StringIO()
    with redirect_stdout(out):
        code = main(["bench", "--threads-scaling", "--threads", "2", "--repeat", "2", "--corr",
                     str(sample), "--tol", "0.3", "--json", "--no-warmup"])
    rep = json.loads(out.getvalue())
    assert code == 0 and rep["format"] == "bbhec-bench-threads"
    (r,) = rep["problems"]
    assert r["threads"] == 2 and r["same_search"] and r["optimal"]
    assert len(r["runs_1"]) == len(r["runs_n"]) == 2
    assert {x["threads"] for x in r["runs_1"]} == {1} and {x["threads"] for x in r["runs_n"]} == {2}
    assert {x["cubes"] for x in r["runs_1"] + r["runs_n"]} == {r["cubes"]}
    pairs = sorted(a["wall_s"] / b["wall_s"] for a, b in zip(r["runs_1"], r["runs_n"]))
    assert r["speedup"] == pytest.approx(sum(pairs) / 2)
    assert r["speedup_min"] == pytest.approx(pairs[0]) and r["speedup_max"] == pytest.approx(pairs[1])
    assert all(x["cpu_s"] > 0 for x in r["runs_1"] + r["runs_n"])
    assert r["busy"] == pytest.approx(r["cpu_n_s"] / (2 * r["time_n_s"]))
    # speedup = threads x busy / work, each from the medians (the speedup of the medians).
    assert r["speedup_of_medians"] == pytest.approx(
        2 * r["busy"] / r["extra_work"] * r["time_1_s"] / r["cpu_1_s"])
    assert r["speedup_at_equal_work"] == pytest.approx(2 * r["busy"] * r["time_1_s"] / r["cpu_1_s"])
    assert r["long"] == (r["time_n_s"] >= 1.0)
    s = rep["summary"]
    assert s["threads"] == 2 and s["all_same_search"] and s["median_speedup"] == r["speedup"]


def test_threads_scaling_flags_a_search_that_differs_between_thread_counts():
    """A row whose runs visited different cubes (or ended at a different E) is not the same
    search: the command's exit code is 4 then."""
    from types import SimpleNamespace

    import numpy as np

    from bbhec.bench import BenchProblem
    from bbhec.bench_threads import _row

    bp = BenchProblem("p", SimpleNamespace(rays1=np.zeros((3, 3)), R_B=np.zeros((2, 3, 3))), None)

    def run(threads, wall, cubes=100, E=0.01):
        return dict(wall_s=wall, cpu_s=wall * threads * 0.9, threads=threads, cubes=cubes,
                    error_rad=E, lower_bound_rad=E * 0.99, status="optimal")

    same = _row(bp, [run(1, 2.0), run(1, 2.2), run(1, 1.8)], [run(2, 1.0), run(2, 1.0), run(2, 1.2)])
    assert same["same_search"] and same["speedup"] == pytest.approx(2.0)
    assert same["speedup_min"] == pytest.approx(1.5) and same["speedup_max"] == pytest.approx(2.2)
    assert same["busy"] == pytest.approx(0.9) and same["long"]
    assert not _row(bp, [run(1, 2.0)], [run(2, 1.0, cubes=101)])["same_search"]
    assert not _row(bp, [run(1, 2.0)], [run(2, 1.0, E=0.011)])["same_search"]


def test_threads_scaling_usage_errors(core):
    from bbhec.cli import main

    assert main(["bench", "--threads-scaling", "--threads", "1"]) == 2
    assert main(["bench", "--threads-scaling", "--rust-only"]) == 2
