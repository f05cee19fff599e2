//! Developer tool: times the lens construction of the first-order test on a real problem, the
//! current [`Lens::with_angle`] with [`normalize_near_unit`] against the construction as first
//! written ([`Lens::with_angle_direct`] with `normalize`), in alternated blocks of one process
//! (so both see the same machine load), and checks that they agree.
//! `cargo run --release --example bench_lens -- FILE [BLOCKS]` (FILE as for `bench_case`).
//!
//! Each block builds the lenses of every correspondence at 64 centre rotations near the
//! problem's identity-free start (random, fixed seed) and lens angles of the search's levels;
//! prints the median nanoseconds per lens of each form and the ratio of the medians.

#[path = "common/case_file.rs"]
mod case_file;

use bbhec::geometry::lens::{Lens, LensAngle};
use bbhec::geometry::so3::{exp, normalize_near_unit};
use nalgebra::{Matrix3, Vector3};
use std::hint::black_box;
use std::time::Instant;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 2 {
        eprintln!("usage: bench_lens FILE [BLOCKS]");
        std::process::exit(2);
    }
    let problem = case_file::read_problem(&a[1]);
    let blocks: usize = a.get(2).map_or(21, |s| s.parse().expect("BLOCKS"));
    // Centre rotations and angles (a cube of half-side σ has δ = √3 σ; levels 3-9).
    let mut seed = 0x9e3779b97f4a7c15u64;
    let mut uniform = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let cases: Vec<(Matrix3<f64>, LensAngle)> = (0..64)
        .map(|i| {
            let r = Vector3::new(uniform() - 0.5, uniform() - 0.5, uniform() - 0.5) * 4.0;
            let sigma = std::f64::consts::PI / 4.0 / f64::from(1u32 << (3 + i % 7));
            (exp(&r), LensAngle::new(0.003 + 3f64.sqrt() * sigma))
        })
        .collect();
    let rb: Vec<Matrix3<f64>> = problem.motions.iter().map(|m| m.rotation).collect();
    let n = problem.correspondences.len();

    // Agreement: the same emptiness verdicts (to rounding at the boundary) and corners.
    let (mut worst, mut flips, mut lenses) = (0.0f64, 0usize, 0usize);
    for (r, angle) in &cases {
        let rb_r: Vec<Matrix3<f64>> = rb.iter().map(|m| m * r).collect();
        for c in &problem.correspondences {
            let p = r * c.ray_i;
            let q0 = (rb_r[c.motion] * c.ray_j).normalize();
            let q1 = normalize_near_unit(&(rb_r[c.motion] * c.ray_j));
            worst = worst.max((q0 - q1).norm());
            match (
                Lens::with_angle_direct(&p, &q0, angle),
                Lens::with_angle(&p, &q1, angle),
            ) {
                (Some(l0), Some(l1)) => {
                    lenses += 1;
                    if let (Some(k0), Some(k1)) = (l0.corners, l1.corners) {
                        worst = worst
                            .max((k0[0] - k1[0]).norm())
                            .max((k0[1] - k1[1]).norm());
                    }
                }
                (None, None) => {}
                _ => flips += 1,
            }
        }
    }
    println!(
        "{n} correspondences x {} rotations: {lenses} lenses, {flips} emptiness verdicts differ, \
         largest difference of q or a corner {worst:.2e}",
        cases.len()
    );

    let run = |fast: bool| -> f64 {
        let t = Instant::now();
        let mut built = 0usize;
        for (r, angle) in &cases {
            let rb_r: Vec<Matrix3<f64>> = rb.iter().map(|m| m * r).collect();
            for c in &problem.correspondences {
                let p = r * c.ray_i;
                let v = rb_r[c.motion] * c.ray_j;
                let lens = if fast {
                    Lens::with_angle(&p, &normalize_near_unit(&v), angle)
                } else {
                    Lens::with_angle_direct(&p, &v.normalize(), angle)
                };
                if let Some(l) = black_box(lens) {
                    built += usize::from(l.corners.is_some());
                }
            }
        }
        black_box(built);
        t.elapsed().as_secs_f64() * 1e9 / (n * cases.len()) as f64
    };
    let (mut direct, mut fast) = (Vec::new(), Vec::new());
    for b in 0..blocks {
        // Alternate which goes first.
        if b % 2 == 0 {
            direct.push(run(false));
            fast.push(run(true));
        } else {
            fast.push(run(true));
            direct.push(run(false));
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (d, f) = (median(&mut direct), median(&mut fast));
    println!(
        "ns per lens, median of {blocks} alternated blocks: first form {d:.2}, now {f:.2}; \
         ratio {:.3}",
        d / f
    );
}
