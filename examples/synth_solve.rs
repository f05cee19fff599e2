//! Solves a synthetic problem and prints progress: `cargo run --release --example synth_solve
//! -- SEED MOTIONS POINTS NOISE_PX`.

use bbhec::testutil::{synth, Synth};
use bbhec::{solve, Options};
use std::sync::Arc;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let arg = |i: usize, d: f64| a.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    let (problem, rx, tx) = synth(&Synth {
        seed: arg(1, 0.0) as u64,
        motions: arg(2, 5.0) as usize,
        points: arg(3, 30.0) as usize,
        noise_px: arg(4, 0.5),
        ..Default::default()
    });
    let e_true = bbhec::error::max_error(&problem, &rx, &tx);
    println!("true E = {:.6}°", e_true.to_degrees());
    let options = Options {
        progress: Some(Arc::new(|p: &bbhec::Progress| {
            println!(
                "{:7.2}s depth {:2} U {:.6}° cubes {} pruned {} frontier {}",
                p.elapsed_s,
                p.depth,
                p.upper_bound.to_degrees(),
                p.cubes_visited,
                p.cubes_pruned,
                p.frontier
            )
        })),
        progress_interval_s: 1.0,
        time_limit_s: Some(arg(5, 60.0)),
        rel_tol: arg(6, 1e-3),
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
    landscape(&problem, &sol);
}

#[allow(dead_code)]
fn landscape(problem: &bbhec::Problem, sol: &bbhec::Solution) {
    use bbhec::feasibility::{Scratch, TestCounts, Tester};
    let scale = problem.translation_scale();
    let tester = Tester::new(problem, 10.0 * scale, 1e-9 * scale, 50);
    let mut s = Scratch::default();
    let mut c = TestCounts::default();
    let mut rng = bbhec::testutil::Rng::new(5);
    let mut slopes: Vec<(f64, nalgebra::Vector3<f64>)> = Vec::new();
    for _ in 0..300 {
        let d = rng.unit_vector();
        let h = 1e-4;
        let r = bbhec::so3::exp(&(d * h)) * sol.rotation;
        let cand =
            bbhec::upper::best_translation(&tester, &r, 0.1, 1e-6, 1e-12, None, 0, &mut s, &mut c)
                .unwrap();
        slopes.push(((cand.error - sol.error) / h, d));
    }
    slopes.sort_by(|a, b| a.0.total_cmp(&b.0));
    println!(
        "slopes at 1e-4: min {:.4} (dir {:?}) p10 {:.4} median {:.4} max {:.4}",
        slopes[0].0,
        slopes[0].1.as_slice(),
        slopes[30].0,
        slopes[150].0,
        slopes[299].0
    );
}
