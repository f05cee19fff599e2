//! Developer tool: solves a problem dumped as raw float64 (`N M`, then N rows `xi xj motion`,
//! then M rows `R_B (9, row-major) t_B`): `cargo run --release --example bin_solve -- FILE [TIME_LIMIT_S]`.

use bbhec::{solve, Correspondence, Motion, Options, Problem};
use nalgebra::{Matrix3, Vector3};
use std::sync::Arc;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let bytes = std::fs::read(&a[1]).expect("read");
    let v: Vec<f64> = bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let (n, m) = (v[0] as usize, v[1] as usize);
    let mut corrs = Vec::new();
    for k in 0..n {
        let r = &v[2 + 7 * k..2 + 7 * k + 7];
        corrs.push(Correspondence {
            ray_i: Vector3::new(r[0], r[1], r[2]),
            ray_j: Vector3::new(r[3], r[4], r[5]),
            motion: r[6] as usize,
        });
    }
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
    let problem = Problem::new(motions, corrs, None).expect("problem");
    let options = Options {
        time_limit_s: Some(a.get(2).and_then(|s| s.parse().ok()).unwrap_or(20.0)),
        progress: Some(Arc::new(|p: &bbhec::Progress| {
            eprintln!(
                "{:7.2}s depth {:2} U {:.6}° cubes {} frontier {}",
                p.elapsed_s,
                p.depth,
                p.upper_bound.to_degrees(),
                p.cubes_visited,
                p.frontier
            )
        })),
        progress_interval_s: 2.0,
        ..Default::default()
    };
    let sol = solve(&problem, &options).unwrap();
    println!(
        "E = {:.6}° L = {:.6}° {} {:?}",
        sol.error.to_degrees(),
        sol.lower_bound.to_degrees(),
        sol.status,
        sol.stats
    );
}
