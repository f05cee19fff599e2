//! Developer tool for the anytime lower bound (issue 10 item 2): solves a problem dumped as for
//! `bench_case` (raw little-endian float64: `N M`, N rows `xi xj motion`, M rows `R_B t_B`, an
//! optional prior rotation) under a time limit and prints every progress call (elapsed s, U and
//! L in degrees, cubes visited, frontier) and the answer:
//! `cargo run --release --example anytime_bound -- FILE REL_TOL TIME_LIMIT_S [THREADS] [EVERY_S]`
//! (THREADS 0 = every core, the default; EVERY_S: seconds between progress calls, default 1).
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

use bbhec::{solve, Correspondence, Motion, Options, Problem};
use nalgebra::{Matrix3, Vector3};
use std::sync::Arc;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 4 {
        eprintln!("usage: anytime_bound FILE REL_TOL TIME_LIMIT_S [THREADS] [EVERY_S]");
        std::process::exit(2);
    }
    let bytes = std::fs::read(&a[1]).expect("read the problem file");
    let v: Vec<f64> = bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let (n, m) = (v[0] as usize, v[1] as usize);
    let corrs = (0..n)
        .map(|k| {
            let r = &v[2 + 7 * k..2 + 7 * k + 7];
            Correspondence {
                ray_i: Vector3::new(r[0], r[1], r[2]),
                ray_j: Vector3::new(r[3], r[4], r[5]),
                motion: r[6] as usize,
            }
        })
        .collect();
    let base = 2 + 7 * n;
    let motions = (0..m)
        .map(|k| {
            let r = &v[base + 12 * k..base + 12 * k + 12];
            Motion {
                rotation: Matrix3::from_row_slice(&r[..9]),
                translation: Vector3::new(r[9], r[10], r[11]),
            }
        })
        .collect();
    let prior = v
        .get(base + 12 * m..base + 12 * m + 9)
        .map(Matrix3::from_row_slice);
    let problem = Problem::new(motions, corrs, prior).expect("a valid problem");
    let every: f64 = a.get(5).map_or(1.0, |s| s.parse().expect("EVERY_S"));
    let options = Options {
        rel_tol: a[2].parse().expect("REL_TOL"),
        time_limit_s: Some(a[3].parse().expect("TIME_LIMIT_S")),
        threads: a.get(4).map_or(0, |s| s.parse().expect("THREADS")),
        progress_interval_s: every,
        progress: Some(Arc::new(|p: &bbhec::Progress| {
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
    };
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
}
