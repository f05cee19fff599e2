//! Developer tool for repeatable cost measurements (e.g. under `valgrind --tool=callgrind`):
//! solves a problem dumped as raw little-endian float64 — `N M`, then N rows `xi xj motion`,
//! then M rows `R_B (9, row-major) t_B`, then optionally a prior rotation (9, row-major) — on one
//! thread: `cargo run --release --example bench_case -- FILE REL_TOL ABS_TOL_RAD [REPEAT]`.
//!
//! A golden case of the reference (`bbhec bench --cases I`) is written by
//!
//! ```text
//! import numpy as np; from bbhec.reference import golden, problem_arrays
//! pb = golden.case_problem(I); x1, x2, k, RB, tB = problem_arrays(pb)
//! v = [len(x1), len(RB)] + [a for i in range(len(x1)) for a in (*x1[i], *x2[i], k[i])]
//! v += [a for m in range(len(RB)) for a in (*RB[m].ravel(), *tB[m])]
//! np.asarray(v + list(golden.case_prior(I, pb).ravel()), "<f8").tofile("case.bin")
//! ```
//!
//! and solved as `bench_case case.bin 0.1 1e-6` (golden.REL_TOL, golden.ABS_TOL).

#[path = "common/case_file.rs"]
mod case_file;
#[path = "common/report.rs"]
mod report;

use bbhec::{solve, Options};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 4 {
        eprintln!("usage: bench_case FILE REL_TOL ABS_TOL_RAD [REPEAT]");
        std::process::exit(2);
    }
    let problem = case_file::read_problem(&a[1]);
    let options = report::with_env(Options {
        rel_tol: a[2].parse().expect("REL_TOL"),
        abs_tol: a[3].parse().expect("ABS_TOL_RAD"),
        threads: 1,
        ..Default::default()
    });
    let repeat: usize = a.get(4).map_or(1, |s| s.parse().expect("REPEAT"));
    for _ in 0..repeat {
        let t0 = std::time::Instant::now();
        let sol = solve(&problem, &options).expect("valid options");
        println!(
            "E = {:.7}° L = {:.7}° ({:?} / {:?} rad) {} cubes {} lps {} in {:.4} s",
            sol.error.to_degrees(),
            sol.lower_bound.to_degrees(),
            sol.error,
            sol.lower_bound,
            sol.status,
            sol.stats.cubes_visited,
            sol.stats.lps,
            t0.elapsed().as_secs_f64()
        );
        eprintln!("  {}", report::stats_line(&sol.stats));
    }
}
