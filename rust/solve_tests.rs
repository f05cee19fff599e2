//! End-to-end tests of the solver on synthetic problems (ALGORITHM.md §7).

use crate::error::max_error;
use crate::options::Options;
use crate::so3;
use crate::solution::Status;
use crate::solve;
use crate::testutil::{synth, Synth};

fn rotation_error_deg(a: &nalgebra::Matrix3<f64>, b: &nalgebra::Matrix3<f64>) -> f64 {
    so3::angle(&(a.transpose() * b)).to_degrees()
}

#[test]
fn noise_free_problems_are_solved_exactly() {
    for seed in 0..4 {
        let (problem, rx, tx) = synth(&Synth {
            seed,
            motions: 4 + seed as usize,
            points: 25,
            ..Default::default()
        });
        let sol = solve(&problem, &Options::default()).unwrap();
        eprintln!(
            "seed {seed}: E = {:.3e} L = {:.3e} {} {:?}",
            sol.error, sol.lower_bound, sol.status, sol.stats
        );
        assert!(sol.error < 1e-9, "E = {}", sol.error);
        assert_eq!(sol.status, Status::Optimal);
        assert!(rotation_error_deg(&sol.rotation, &rx).to_radians() < 1e-6);
        assert!(
            (sol.translation - tx).norm() < 1e-6,
            "{} vs {}",
            sol.translation,
            tx
        );
    }
}

#[test]
fn noisy_problems_are_certified() {
    for seed in 0..6u64 {
        let motions = 4 + (seed as usize % 7);
        let points = [20, 60, 200][seed as usize % 3];
        let (problem, rx, tx) = synth(&Synth {
            seed: 100 + seed,
            motions,
            points,
            noise_px: 0.5,
            ..Default::default()
        });
        let e_true = max_error(&problem, &rx, &tx);
        let sol = solve(&problem, &Options::default()).unwrap();
        eprintln!(
            "seed {seed} ({motions}x{points}): E = {:.6}° (true X {:.6}°) L = {:.6}° {} rot err {:.4}° t err {:.2e} {:?}",
            sol.error.to_degrees(),
            e_true.to_degrees(),
            sol.lower_bound.to_degrees(),
            sol.status,
            rotation_error_deg(&sol.rotation, &rx),
            (sol.translation - tx).norm(),
            sol.stats
        );
        assert_eq!(sol.status, Status::Optimal);
        assert!(sol.error <= e_true + 1e-12);
        assert!(
            sol.lower_bound <= sol.error
                && sol.error <= sol.lower_bound + sol.tolerance * (1.0 + 1e-9)
        );
    }
}
