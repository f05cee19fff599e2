//! Developer tool for the anytime lower bound (issue 10 item 2): solves a problem dumped as for
//! `bench_case` (raw little-endian float64: `N M`, N rows `xi xj motion`, M rows `R_B t_B`, an
//! optional prior rotation) under a time limit and prints every progress call (elapsed s, U and
//! L in degrees, cubes visited, frontier) and the answer:
//! `cargo run --release --example anytime_bound -- FILE REL_TOL TIME_LIMIT_S [THREADS] [EVERY_S]`
//! (THREADS 0 = every core, the default; EVERY_S: seconds between progress calls, default 1;
//! `BBHEC_STOP_AT=f` exits once `L ≥ f·U`, for instruction counts to that point).
//!
//! A corr.npz is written (without a prior) by
//!
//! ```text
//! import numpy as np, bbhec; pb = bbhec.load_corr("kuka_1.npz")
//! x1, x2, k, RB, tB = pb.rays1, pb.rays2, pb.pair_index, pb.R_B, pb.t_B
//! v = [len(x1), len(RB)] + [a for i in range(len(x1)) for a in (*x1[i], *x2[i], k[i])]
//! v += [a for m in range(len(RB)) for a in (*RB[m].ravel(), *tB[m])]
//! np.asarray(v, "<f8").tofile("kuka_1.bin")
//! ```

#[path = "common/case_file.rs"]
mod case_file;
#[path = "common/report.rs"]
mod report;

use bbhec::{solve, Options};
use std::sync::Arc;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 4 {
        eprintln!("usage: anytime_bound FILE REL_TOL TIME_LIMIT_S [THREADS] [EVERY_S]");
        std::process::exit(2);
    }
    let problem = case_file::read_problem(&a[1]);
    let stop_at: Option<f64> = std::env::var("BBHEC_STOP_AT")
        .ok()
        .map(|v| v.parse().expect("BBHEC_STOP_AT: a fraction"));
    let every: f64 = a.get(5).map_or(1.0, |s| s.parse().expect("EVERY_S"));
    let options = report::with_env(Options {
        rel_tol: a[2].parse().expect("REL_TOL"),
        time_limit_s: Some(a[3].parse().expect("TIME_LIMIT_S")),
        threads: a.get(4).map_or(0, |s| s.parse().expect("THREADS")),
        progress_interval_s: every,
        progress: Some(Arc::new(move |p: &bbhec::Progress| {
            // `BBHEC_STOP_AT` = f: exit once L ≥ f·U (for instruction counts to that point).
            if stop_at.is_some_and(|f| p.lower_bound >= f * p.upper_bound) {
                println!(
                    "L >= {}·U at {:.2} s, cubes {}",
                    stop_at.unwrap(),
                    p.elapsed_s,
                    p.cubes_visited
                );
                std::process::exit(0);
            }
            println!(
                "{:7.2} s  U {:.6}°  L {:.6}°  cubes {}  frontier {}  depth {}",
                p.elapsed_s,
                p.upper_bound.to_degrees(),
                p.lower_bound.to_degrees(),
                p.cubes_visited,
                p.frontier,
                p.depth
            )
        })),
        ..Default::default()
    });
    let t0 = std::time::Instant::now();
    let sol = solve(&problem, &options).expect("valid options");
    println!(
        "E = {:.7}° L = {:.7}° {} cubes {} lps {} staged {} in {:.4} s",
        sol.error.to_degrees(),
        sol.lower_bound.to_degrees(),
        sol.status,
        sol.stats.cubes_visited,
        sol.stats.lps,
        sol.stats.staged_tests,
        t0.elapsed().as_secs_f64()
    );
    println!("{}", report::stats_line(&sol.stats));
}
