//! End-to-end tests of the solver on synthetic problems (ALGORITHM.md §7).

use crate::error::max_error;
use crate::options::Options;
use crate::problem::{Correspondence, Motion, Problem};
use crate::so3;
use crate::solution::{Solution, Status};
use crate::solve;
use crate::testutil::{synth, Rng, Synth};
use nalgebra::{Matrix3, Vector3};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

fn rotation_error(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    so3::angle(&(a.transpose() * b))
}

fn check_certificate(sol: &Solution) {
    assert!(
        sol.lower_bound <= sol.error,
        "L = {} > E = {}",
        sol.lower_bound,
        sol.error
    );
    assert!(
        sol.error <= sol.lower_bound + sol.tolerance * (1.0 + 1e-9),
        "gap {} > tol {}",
        sol.gap,
        sol.tolerance
    );
    assert!((sol.gap - (sol.error - sol.lower_bound)).abs() < 1e-15);
    let e = sol.errors.iter().copied().fold(0.0, f64::max);
    assert_eq!(e, sol.error);
    assert!(
        !sol.support.is_empty()
            && sol
                .support
                .iter()
                .all(|&k| sol.errors[k] >= e - (1e-6 * e).max(1e-12))
    );
}

/// A solve with a time limit: the answer is at most `e_true` and the bound is honest.
fn solve_within(problem: &Problem, e_true: f64, seconds: f64) -> Solution {
    let options = Options {
        rel_tol: 1e-2,
        time_limit_s: Some(seconds),
        ..Default::default()
    };
    let sol = solve(problem, &options).unwrap();
    assert!(
        matches!(sol.status, Status::Optimal | Status::TimeLimit),
        "{}",
        sol.status
    );
    assert!(sol.error <= e_true + 1e-12);
    assert!(sol.lower_bound <= sol.error);
    sol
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
        assert!(sol.error < 1e-9, "seed {seed}: E = {}", sol.error);
        assert_eq!(sol.status, Status::Optimal);
        check_certificate(&sol);
        assert!(rotation_error(&sol.rotation, &rx) < 1e-6);
        assert!(
            (sol.translation - tx).norm() < 1e-6,
            "{} vs {}",
            sol.translation,
            tx
        );
    }
}

/// Noisy problems (0.5 px at f = 800): the certified optimum is at most the error of the true X,
/// and `L ≤ E ≤ L + tol`. Tolerance 1e-2 keeps the suite quick; the search is the same.
#[test]
fn noisy_problems_are_certified() {
    for (seed, motions, points) in [(5u64, 4usize, 30usize), (2, 6, 60), (6, 10, 200)] {
        let (problem, rx, tx) = synth(&Synth {
            seed,
            motions,
            points,
            noise_px: 0.5,
            ..Default::default()
        });
        let e_true = max_error(&problem, &rx, &tx);
        let sol = solve(
            &problem,
            &Options {
                rel_tol: 1e-2,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(sol.status, Status::Optimal, "seed {seed}");
        assert!(
            sol.error <= e_true + 1e-12,
            "seed {seed}: E = {} > E(true X) = {}",
            sol.error,
            e_true
        );
        check_certificate(&sol);
        assert!(rotation_error(&sol.rotation, &rx) < 1f64.to_radians());
    }
}

#[test]
fn outliers_are_handled_and_the_minimax_is_certified() {
    let (problem, rx, tx) = synth(&Synth {
        seed: 7,
        motions: 4,
        points: 20,
        noise_px: 0.5,
        outliers: 0.05,
        ..Default::default()
    });
    let e_true = max_error(&problem, &rx, &tx);
    // Outliers flatten the minimax landscape; certifying takes minutes, so this checks the
    // answer and the honesty of the bound within a time limit.
    let sol = solve_within(&problem, e_true, 8.0);
    assert!(
        e_true > 1f64.to_radians(),
        "outliers should dominate the error"
    );
    // An optimal status is only claimed with the gap within the tolerance.
    assert!(sol.status != Status::Optimal || sol.gap <= sol.tolerance * (1.0 + 1e-9));
}

#[test]
fn same_seed_same_answer_with_one_and_two_threads() {
    let (problem, _, _) = synth(&Synth {
        seed: 3,
        motions: 5,
        points: 30,
        noise_px: 0.5,
        ..Default::default()
    });
    let run = |threads| {
        solve(
            &problem,
            &Options {
                threads,
                seed: 9,
                node_limit: Some(3000),
                ..Default::default()
            },
        )
        .unwrap()
    };
    let (a, b) = (run(1), run(2));
    assert_eq!(a.rotation, b.rotation);
    assert_eq!(a.translation, b.translation);
    assert_eq!(a.error, b.error);
    assert_eq!(a.lower_bound, b.lower_bound);
    assert_eq!(a.status, b.status);
    assert_eq!(a.stats.cubes_visited, b.stats.cubes_visited);
    assert_eq!(a.stats.lps, b.stats.lps);
    assert_eq!((a.stats.threads, b.stats.threads), (1, 2));
}

#[test]
fn limits_and_cancel_return_the_best_answer_with_an_honest_bound() {
    let (problem, rx, tx) = synth(&Synth {
        seed: 5,
        motions: 6,
        points: 40,
        noise_px: 1.0,
        ..Default::default()
    });
    let e_true = max_error(&problem, &rx, &tx);
    let sol = solve(
        &problem,
        &Options {
            node_limit: Some(500),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(sol.status, Status::NodeLimit);
    assert!(sol.lower_bound <= sol.error && sol.error <= e_true + 1e-12);
    let sol = solve(
        &problem,
        &Options {
            time_limit_s: Some(0.3),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(sol.status, Status::TimeLimit);
    assert!(sol.lower_bound <= sol.error);
    let cancel = Arc::new(AtomicBool::new(true));
    let sol = solve(
        &problem,
        &Options {
            cancel: Some(cancel),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(sol.status, Status::Cancelled);
    assert_eq!(sol.lower_bound, 0.0);
    assert!(sol.error.is_finite());
}

/// Motions whose camera only rotates about its centre (`tau = 0` at the true X, §2) and pure
/// gripper translations (`R_B = I`, rows constant in t, §3) are solved, not crashed on.
#[test]
fn zero_baseline_and_pure_translation_motions() {
    let (base, rx, tx) = synth(&Synth {
        seed: 11,
        motions: 4,
        points: 25,
        noise_px: 0.3,
        ..Default::default()
    });
    let mut motions = base.motions.clone();
    let mut corrs = base.correspondences.clone();
    let mut rng = Rng::new(12);
    // A zero-baseline motion: t_B = −(R_B − I) t, so the camera centre does not move.
    let rb = rng.rotation(0.3, 0.6);
    motions.push(Motion {
        rotation: rb,
        translation: -(rb - Matrix3::identity()) * tx,
    });
    // A pure translation of the gripper.
    motions.push(Motion {
        rotation: Matrix3::identity(),
        translation: Vector3::new(0.2, -0.1, 0.05),
    });
    for k in [motions.len() - 2, motions.len() - 1] {
        let m = motions[k];
        let ra = rx.transpose() * m.rotation * rx;
        let ta = rx.transpose() * ((m.rotation - Matrix3::identity()) * tx + m.translation);
        for _ in 0..20 {
            // A point in camera j; its ray in camera i is R_A x_j + t_A.
            let pj = Vector3::new(rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), 1.0)
                * rng.uniform(1.0, 3.0);
            let pi = ra * pj + ta;
            corrs.push(Correspondence {
                ray_i: pi.normalize(),
                ray_j: pj.normalize(),
                motion: k,
            });
        }
    }
    let problem = Problem::new(motions, corrs, None).unwrap();
    // At the true X the zero-baseline motion has error 0 by definition (§2).
    let errs = crate::error::errors(&problem, &rx, &tx);
    let zero_motion = problem.motions.len() - 2;
    for (c, e) in problem.correspondences.iter().zip(&errs) {
        if c.motion == zero_motion {
            assert_eq!(*e, 0.0);
        }
    }
    let e_true = errs.iter().copied().fold(0.0, f64::max);
    let sol = solve_within(&problem, e_true, 8.0);
    assert!(rotation_error(&sol.rotation, &rx) < 1f64.to_radians());
}

#[test]
fn unobservable_and_invalid_problems_are_rejected() {
    let m = Motion {
        rotation: so3::exp(&Vector3::new(0.0, 0.0, 0.5)),
        translation: Vector3::new(0.1, 0.0, 0.0),
    };
    let m2 = Motion {
        rotation: so3::exp(&Vector3::new(0.0, 0.0, -0.3)),
        translation: Vector3::new(0.0, 0.1, 0.0),
    };
    let c = |motion| Correspondence {
        ray_i: Vector3::z(),
        ray_j: Vector3::z(),
        motion,
    };
    let err = Problem::new(vec![m, m2], vec![c(0), c(1)], None).unwrap_err();
    assert!(err.0.contains("unobservable"), "{}", err.0);
    let err = Problem::new(vec![m], vec![c(3)], None).unwrap_err();
    assert!(err.0.contains("out of range"));
    let bad = Motion {
        rotation: Matrix3::identity() * 2.0,
        translation: Vector3::zeros(),
    };
    assert!(Problem::new(vec![bad], vec![c(0)], None)
        .unwrap_err()
        .0
        .contains("not a rotation"));
    let err = solve(
        &synth(&Synth::default()).0,
        &Options {
            rel_tol: -1.0,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(err.contains("rel_tol"));
}

#[test]
fn decision_mode_reaches_or_refutes_the_target() {
    let (problem, rx, tx) = synth(&Synth {
        seed: 11,
        motions: 4,
        points: 25,
        noise_px: 0.5,
        ..Default::default()
    });
    let e_true = max_error(&problem, &rx, &tx);
    // Reachable: X_true itself fits within e_true, so the search stops at some E <= target.
    let reach = solve(
        &problem,
        &Options {
            target_error: Some(e_true),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(reach.status, Status::TargetReached);
    assert!(reach.error <= e_true);
    assert!(reach.lower_bound <= reach.error);
    // Unreachable: below the certified optimum the search refutes the target, and its bound
    // is the target itself, never above the optimum.
    let opt = solve(
        &problem,
        &Options {
            rel_tol: 1e-2,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(opt.status, Status::Optimal);
    let target = 0.5 * opt.lower_bound;
    let refute = solve(
        &problem,
        &Options {
            target_error: Some(target),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(refute.status, Status::TargetUnreachable);
    assert!((refute.lower_bound - target).abs() <= 1e-15);
    assert!(refute.lower_bound <= opt.error);
    assert!(refute.stats.cubes_visited < opt.stats.cubes_visited);
}
