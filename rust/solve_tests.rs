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
    // (Three threads too: the pipelined batches interleave differently on each.)
    let a = run(1);
    for threads in [2, 3] {
        let b = run(threads);
        assert_eq!(a.rotation, b.rotation);
        assert_eq!(a.translation, b.translation);
        assert_eq!(a.error, b.error);
        assert_eq!(a.lower_bound, b.lower_bound);
        assert_eq!(a.status, b.status);
        assert_eq!(a.stats.cubes_visited, b.stats.cubes_visited);
        assert_eq!(a.stats.cubes_per_depth, b.stats.cubes_per_depth);
        assert_eq!(a.stats.lps, b.stats.lps);
        assert_eq!((a.stats.threads, b.stats.threads), (1, threads));
    }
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
            // Far below what 0.3 s reaches (at the default 1e-3 this problem certifies in
            // about 0.3 s on an idle machine, and the test then saw Optimal), also in cube
            // size (at the default 1e-9 a fast machine can reach it first) and on two threads
            // however many cores the machine has.
            rel_tol: 1e-9,
            abs_tol: 1e-12,
            min_half_side: 1e-15,
            threads: 2,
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

/// A solve whose every progress call is recorded (and handed to `on`).
fn solve_recording(
    problem: &Problem,
    options: Options,
    on: impl Fn(&crate::Progress) + Send + Sync + 'static,
) -> (Solution, Vec<crate::Progress>) {
    let calls = Arc::new(std::sync::Mutex::new(Vec::new()));
    let sink = calls.clone();
    let options = Options {
        progress: Some(Arc::new(move |p: &crate::Progress| {
            sink.lock().unwrap().push(p.clone());
            on(p);
        })),
        progress_interval_s: 1e-4,
        ..options
    };
    let sol = solve(problem, &options).unwrap();
    let calls = calls.lock().unwrap().clone();
    (sol, calls)
}

/// Every progress call's bound is at most `bound` (e.g. `E` of the true X, or the optimum),
/// never falls from one call to the next, and the answer's is the last call's.
fn check_anytime(calls: &[crate::Progress], sol: &Solution, bound: f64, what: &str) {
    assert!(!calls.is_empty(), "{what}: no progress call");
    let mut last = 0.0;
    for p in calls {
        assert!(
            p.lower_bound >= last,
            "{what}: L fell from {last} to {}",
            p.lower_bound
        );
        last = p.lower_bound;
        assert!(
            p.lower_bound <= bound,
            "{what}: L = {} > {bound}",
            p.lower_bound
        );
        assert!(p.lower_bound <= p.upper_bound);
    }
    assert_eq!(
        sol.lower_bound, last,
        "{what}: the answer's L is not the last call's"
    );
    assert!(sol.lower_bound <= bound && sol.lower_bound <= sol.error);
}

/// The anytime bound (issue 10 item 2): every progress call and every stop (node limit, time
/// limit, cancel) report a bound that no transform beats — neither the true X nor the
/// certified optimum — that never falls, and that is positive once one was proven, also when
/// thousands of cubes are left open (more than the stop can bisect).
#[test]
fn anytime_lower_bound_is_valid_monotone_and_reported_at_every_stop() {
    // Certified at 1e-2 in 80k / 170k cubes, a bound proven after about 30k.
    for (seed, points, noise_px) in [(4u64, 40usize, 1.0), (3, 30, 2.0)] {
        let (problem, rx, tx) = synth(&Synth {
            seed,
            motions: 6,
            points,
            noise_px,
            ..Default::default()
        });
        let e_true = max_error(&problem, &rx, &tx);
        // The plain search of §3–§4 (the second-order test certifies these in a few thousand
        // cubes, too few for the progress calls this test follows).
        let tol = |rel_tol| Options {
            rel_tol,
            second_order_half_side: 0.0,
            ..Default::default()
        };
        let (opt, calls) = solve_recording(&problem, tol(1e-2), |_| {});
        assert_eq!(opt.status, Status::Optimal, "seed {seed}");
        check_certificate(&opt);
        let bound = e_true.min(opt.error);
        check_anytime(&calls, &opt, bound, "certified solve");
        // The bound rose before the end, not only at it.
        assert!(
            calls
                .iter()
                .any(|p| p.frontier > 0 && p.lower_bound > 0.5 * opt.error),
            "seed {seed}: L stayed low until the frontier was empty"
        );
        // A node limit (deterministic): stopped with more cubes open than the stop bisects.
        let (sol, calls) = solve_recording(
            &problem,
            Options {
                node_limit: Some(45_000),
                ..tol(1e-3)
            },
            |_| {},
        );
        assert_eq!(sol.status, Status::NodeLimit, "seed {seed}");
        check_anytime(&calls, &sol, bound, "node limit");
        // The same bound on one thread without progress calls (it is raised after every batch,
        // not when a call happens to be due).
        let quiet = solve(
            &problem,
            &Options {
                node_limit: Some(45_000),
                threads: 1,
                ..tol(1e-3)
            },
        )
        .unwrap();
        assert_eq!(quiet.lower_bound, sol.lower_bound, "seed {seed}");
        assert_eq!(quiet.stats.lps, sol.stats.lps, "seed {seed}");
        let open = calls.last().unwrap().frontier;
        assert!(
            open > crate::bnb::BOUND_CUBES_MAX as u64,
            "seed {seed}: only {open} cubes open at the limit"
        );
        assert!(
            sol.lower_bound > 0.0,
            "seed {seed}: L = 0 at the node limit"
        );
        eprintln!(
            "seed {seed}: node limit L = {:.3} E, {open} open",
            sol.lower_bound / sol.error
        );
        // Cancelled once a bound is proven: it is reported (without the stop's bisection).
        let cancel = Arc::new(AtomicBool::new(false));
        let flag = cancel.clone();
        let (sol, calls) = solve_recording(
            &problem,
            Options {
                cancel: Some(cancel),
                ..tol(1e-3)
            },
            move |p| {
                if p.lower_bound > 0.0 {
                    flag.store(true, std::sync::atomic::Ordering::Relaxed);
                }
            },
        );
        assert_eq!(sol.status, Status::Cancelled, "seed {seed}");
        check_anytime(&calls, &sol, bound, "cancel");
        assert!(sol.lower_bound > 0.0);
        // At the minimum cube size (deterministic): the min-size cubes bound the answer, and
        // only the lowest of them are kept (seed 3 has about 15,600).
        let resolution = |threads| {
            solve(
                &problem,
                &Options {
                    min_half_side: 1e-5,
                    abs_tol: 0.0,
                    threads,
                    ..tol(1e-10)
                },
            )
            .unwrap()
        };
        let (sol, sol1) = (resolution(2), resolution(1));
        assert_eq!(sol.status, Status::ResolutionLimit, "seed {seed}");
        assert!(sol.stats.min_size_cubes > 0, "seed {seed}");
        assert!(
            sol.lower_bound > 0.9 * sol.error && sol.lower_bound <= bound,
            "seed {seed}: L = {} at the resolution limit, E = {}",
            sol.lower_bound,
            sol.error
        );
        assert_eq!(sol.lower_bound, sol1.lower_bound, "seed {seed}");
        assert_eq!(sol.stats.min_size_cubes, sol1.stats.min_size_cubes);
        // A time limit: long enough to prove a bound many times over (about 30k cubes), far
        // too short to certify or to reach the minimum size: a gap of 1e-10 E and cubes down to
        // 1e-15 (at 1e-9, two threads of a fast machine reached that size within 2 s, about
        // 680k cubes; 1e-15 takes about twice as many), on two threads whatever the machine.
        // The stop keeps to the limit: it bounds the cubes left within a tenth of it (it once
        // bounded every min-size cube, about 30 s after a limit of 6 s).
        let limit = 1.0;
        let (sol, calls) = solve_recording(
            &problem,
            Options {
                time_limit_s: Some(limit),
                abs_tol: 0.0,
                min_half_side: 1e-15,
                threads: 2,
                ..tol(1e-10)
            },
            |_| {},
        );
        assert_eq!(sol.status, Status::TimeLimit, "seed {seed}");
        assert!(
            sol.stats.wall_time_s < limit + 3.0,
            "seed {seed}: stopped {} s after a limit of {limit} s",
            sol.stats.wall_time_s
        );
        check_anytime(&calls, &sol, bound, "time limit");
        assert!(
            sol.lower_bound > 0.0,
            "seed {seed}: L = 0 at the time limit"
        );
        eprintln!(
            "seed {seed}: time limit L = {:.3} E, {} open",
            sol.lower_bound / sol.error,
            calls.last().unwrap().frontier
        );
    }
}

/// Issue 10 item 5: a search over its open-cube budget goes depth-first, certifies the same
/// optimum (within the tolerance) as the breadth-first one, and gives the same answer with one
/// and two threads.
#[test]
fn open_cube_budget_keeps_the_answer_and_thread_independence() {
    let (problem, _, _) = synth(&Synth {
        seed: 4,
        motions: 6,
        points: 40,
        noise_px: 1.0,
        ..Default::default()
    });
    let o = |threads, max_open_cubes| Options {
        rel_tol: 1e-2,
        threads,
        max_open_cubes,
        second_order_half_side: 0.0,
        ..Default::default()
    };
    let free = solve(&problem, &o(1, 1 << 20)).unwrap();
    let one = solve(&problem, &o(1, 500)).unwrap();
    let two = solve(&problem, &o(2, 500)).unwrap();
    assert_eq!(free.stats.depth_first_batches, 0);
    assert!(
        one.stats.depth_first_batches > 0,
        "the budget was never reached"
    );
    for s in [&free, &one, &two] {
        assert_eq!(s.status, Status::Optimal);
        check_certificate(s);
    }
    assert!((one.error - free.error).abs() <= free.tolerance + one.tolerance);
    assert!(one.lower_bound <= free.error + 1e-12 && free.lower_bound <= one.error + 1e-12);
    assert_eq!(one.error, two.error);
    assert_eq!(one.lower_bound, two.lower_bound);
    assert_eq!(one.stats.cubes_visited, two.stats.cubes_visited);
    assert_eq!(one.rotation, two.rotation);
}
