//! The problem file of the developer examples (`bench_case`, `anytime_bound`): raw
//! little-endian float64, `N M`, then N rows `xi(3) xj(3) motion`, M rows `R_B(9, row-major)
//! t_B(3)`, and an optional prior rotation (9, row-major).

use bbhec::{Correspondence, Motion, Problem};
use nalgebra::{Matrix3, Vector3};

/// Reads and validates the problem in `path` (panics with the reason: a developer tool).
pub fn read_problem(path: &str) -> Problem {
    let bytes = std::fs::read(path).expect("read the problem file");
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
    Problem::new(motions, corrs, prior).expect("a valid problem")
}
