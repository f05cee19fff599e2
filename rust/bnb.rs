//! The branch-and-bound over the angle-axis ball (ALGORITHM.md §4).
//!
//! * Cubes covering `[−π, π]³` (a 4×4×4 grid) that meet the ball `|r| ≤ π` start the search.
//! * `U` is the best exact `E(R, t)` found, with its `(R, t)`; it is seeded from a prior rotation
//!   or the rotation of §5, polished locally, and improved from the centres of the most
//!   promising feasible cubes of every batch.
//! * A cube is discarded when its feasibility test ([`crate::feasibility`]) at `ε = U − tol` with
//!   `α = ε + √3 σ` is infeasible: no rotation in it can reach an error below `U − tol`.
//!   Otherwise it is split into 8 (children outside the ball are dropped).
//! * Cubes are processed breadth-first in batches, the batch in parallel (rayon, a thread pool
//!   per call so the library is fork-safe); `U` is updated between batches, so every batch
//!   prunes with the newest `U`, and the result does not depend on the number of threads.
//! * When no cube is left, `L = U − tol` is certified: since `U − max(abs_tol, rel_tol·U)` grows
//!   with `U`, every cube discarded earlier (at a larger `U`) was discarded at a threshold at
//!   least `L`. Cubes that reach the minimum size while feasible lower `L` to the largest `ε` at
//!   which their own test is infeasible. A search stopped by a limit bounds the cubes left the
//!   same way when they are few (within a budget of a tenth of the time limit, at most 5 s);
//!   a cube left unbounded counts as 0.

use crate::error::errors;
use crate::feasibility::{Hints, Scratch, TestCounts, Tester, Verdict};
use crate::options::Options;
use crate::problem::Problem;
use crate::seed::seed_rotation;
use crate::so3::{initial_cubes, Cube};
use crate::solution::{Progress, Solution, Stats, Status};
use crate::upper::{best_translation, polish, probe, Candidate};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use std::cell::RefCell;
use std::sync::atomic::Ordering;
use std::time::Instant;

/// Cubes tested between two updates of `U` (and progress, limit and cancel checks).
const BATCH: usize = 256;
/// Feasible cubes of a batch whose centres are evaluated as candidates.
const CANDIDATES_PER_BATCH: usize = 2;
/// Most cubes left by a limit that are bounded one by one.
const BOUND_CUBES_MAX: usize = 4096;
/// Iterations of the local refinement of a new incumbent.
const POLISH_ITERATIONS: usize = 60;
/// Bisection steps per cube when bounding the cubes left by a limit or at the minimum size.
const BOUND_STEPS: usize = 12;

#[derive(Clone, Copy, Debug)]
struct Node {
    cube: Cube,
    depth: u32,
    /// A translation that was feasible for the parent (tried first).
    warm: Option<[f64; 3]>,
    /// The correspondences whose lenses the parent's test cut last (separated first).
    hints: Hints,
}

impl Node {
    /// A seed for the LP's random order that depends on the cube alone (not on the schedule).
    fn lp_seed(&self, seed: u64) -> u64 {
        let mut h = seed ^ 0xD6E8_FEB8_6659_FD93;
        for v in self
            .cube
            .centre
            .iter()
            .chain(std::iter::once(&self.cube.half_side))
        {
            h = (h ^ v.to_bits())
                .wrapping_mul(0x100_0000_01B3)
                .rotate_left(29);
        }
        h
    }
}

enum Tested {
    Pruned,
    Feasible {
        t: [f64; 3],
        residual: f64,
        hints: Hints,
    },
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

fn with_scratch<R>(f: impl FnOnce(&mut Scratch) -> R) -> R {
    SCRATCH.with(|s| f(&mut s.borrow_mut()))
}

/// `max(abs_tol, rel_tol · U)`.
fn tolerance(options: &Options, u: f64) -> f64 {
    options.abs_tol.max(options.rel_tol * u)
}

/// The largest `ε ≤ hi` (to a few bisection steps) at which the cube's test is infeasible:
/// a lower bound of `E` over the cube.
fn cube_lower_bound(
    tester: &Tester,
    node: &Node,
    hi: f64,
    seed: u64,
    counts: &mut TestCounts,
) -> f64 {
    let rot = node.cube.centre_rotation();
    let delta = node.cube.uncertainty_angle();
    let (mut lo, mut hi) = (0.0f64, hi);
    with_scratch(|s| {
        for k in 0..BOUND_STEPS {
            let mid = 0.5 * (lo + hi);
            match tester.test(
                &rot,
                mid + delta,
                node.warm,
                seed.wrapping_add(k as u64),
                s,
                counts,
            ) {
                Verdict::Infeasible { .. } => lo = mid,
                Verdict::Feasible { .. } => hi = mid,
            }
        }
    });
    lo
}

/// Solves `problem` to global optimality (ALGORITHM.md §4).
///
/// Returns an error message for invalid options. The answer is the same for any number of
/// threads.
pub fn solve(problem: &Problem, options: &Options) -> Result<Solution, String> {
    options.check().map_err(|e| e.0)?;
    let threads = if options.threads == 0 {
        rayon::current_num_threads().max(1)
    } else {
        options.threads
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("bbhec-{i}"))
        .build()
        .map_err(|e| format!("cannot start {threads} threads: {e}"))?;
    Ok(pool.install(|| Search::new(problem, options, threads).run()))
}

struct Search<'a> {
    problem: &'a Problem,
    options: &'a Options,
    tester: Tester<'a>,
    stats: Stats,
    counts: TestCounts,
    best: Candidate,
    start: Instant,
    last_progress: Instant,
}

impl<'a> Search<'a> {
    fn new(problem: &'a Problem, options: &'a Options, threads: usize) -> Search<'a> {
        let scale = problem.translation_scale().max(1e-12);
        let t_max = options.max_translation.unwrap_or(10.0 * scale);
        let tester = Tester::new(
            problem,
            t_max,
            options.lp_margin * scale,
            options.max_cut_rounds,
        );
        let (r0, t0) = (Matrix3::identity(), Vector3::zeros());
        let e0 = crate::error::max_error(problem, &r0, &t0);
        Search {
            problem,
            options,
            tester,
            stats: Stats {
                threads,
                ..Default::default()
            },
            counts: TestCounts::default(),
            best: Candidate {
                rotation: r0,
                translation: t0,
                error: e0,
            },
            start: Instant::now(),
            last_progress: Instant::now(),
        }
    }

    fn offer(&mut self, c: Candidate) -> bool {
        if c.error < self.best.error {
            self.best = c;
            self.stats.ub_updates += 1;
            true
        } else {
            false
        }
    }

    /// The best translation at `rotation` below the current `U`, then a local polish.
    fn improve_from(&mut self, rotation: &Matrix3<f64>, warm: Option<[f64; 3]>, step: f64) {
        let u = self.best.error;
        let rel = self.options.rel_tol.max(1e-6);
        let mut counts = TestCounts::default();
        let target = u * (1.0 - rel / 2.0);
        let cand = with_scratch(|s| {
            probe(
                &self.tester,
                rotation,
                target,
                rel / 4.0,
                warm,
                self.options.seed,
                s,
                &mut counts,
            )
        });
        self.counts += counts;
        if let Some(c) = cand {
            if self.offer(c) && self.options.polish {
                let c = polish(
                    self.problem,
                    self.best,
                    step,
                    self.tester.t_max,
                    POLISH_ITERATIONS,
                    self.options.abs_tol,
                );
                self.offer(c);
            }
        }
    }

    fn seed_upper_bound(&mut self) {
        let prior = self.problem.prior_rotation.or_else(|| {
            if self.options.sfm_seed {
                seed_rotation(self.problem, None)
            } else {
                None
            }
        });
        if let Some(r) = prior {
            let mut counts = TestCounts::default();
            let rel = self.options.rel_tol.max(1e-6) / 4.0;
            let cand = with_scratch(|s| {
                best_translation(
                    &self.tester,
                    &r,
                    std::f64::consts::FRAC_PI_2,
                    rel,
                    1e-12,
                    None,
                    self.options.seed,
                    s,
                    &mut counts,
                )
            });
            self.counts += counts;
            if let Some(c) = cand {
                self.offer(c);
                if self.options.polish {
                    let c = polish(
                        self.problem,
                        self.best,
                        0.02,
                        self.tester.t_max,
                        POLISH_ITERATIONS,
                        self.options.abs_tol,
                    );
                    self.offer(c);
                }
            }
        }
    }

    /// The pruning threshold at upper bound `u`: `U − tol`, or in decision mode the target
    /// itself (the question is whether any `E < target`, so every cube is tested there, also
    /// when `U − tol` is lower: that would prove less). `U − tol` only falls as `U` falls, so the
    /// last threshold is the smallest one used.
    fn threshold(&self, u: f64) -> f64 {
        self.options
            .target_error
            .unwrap_or_else(|| u - tolerance(self.options, u))
    }

    fn elapsed(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    fn limit_reached(&self) -> Option<Status> {
        if let Some(c) = &self.options.cancel {
            if c.load(Ordering::Relaxed) {
                return Some(Status::Cancelled);
            }
        }
        if let Some(t) = self.options.time_limit_s {
            if self.elapsed() >= t {
                return Some(Status::TimeLimit);
            }
        }
        if let Some(n) = self.options.node_limit {
            if self.stats.cubes_visited >= n {
                return Some(Status::NodeLimit);
            }
        }
        None
    }

    fn report(&mut self, frontier: usize, depth: u32, force: bool) {
        let Some(cb) = &self.options.progress else {
            return;
        };
        if !force && self.last_progress.elapsed().as_secs_f64() < self.options.progress_interval_s {
            return;
        }
        self.last_progress = Instant::now();
        let u = self.best.error;
        cb(&Progress {
            upper_bound: u,
            lower_bound: if frontier == 0 {
                (u - tolerance(self.options, u)).max(0.0)
            } else {
                0.0
            },
            cubes_visited: self.stats.cubes_visited,
            cubes_pruned: self.stats.cubes_pruned,
            frontier: frontier as u64,
            depth,
            elapsed_s: self.elapsed(),
        });
    }

    fn test_batch(&self, batch: &[Node], eps: f64) -> Vec<(Tested, TestCounts)> {
        let seed = self.options.seed;
        batch
            .par_iter()
            .map(|node| {
                let mut counts = TestCounts::default();
                let alpha = eps + node.cube.uncertainty_angle();
                let tested = with_scratch(|s| {
                    let verdict = self.tester.test_with_hints(
                        &node.cube.centre_rotation(),
                        alpha,
                        node.warm,
                        &node.hints,
                        node.lp_seed(seed),
                        s,
                        &mut counts,
                    );
                    match verdict {
                        Verdict::Infeasible { .. } => Tested::Pruned,
                        Verdict::Feasible { t, residual, .. } => Tested::Feasible {
                            t,
                            residual,
                            hints: s.hints(),
                        },
                    }
                });
                (tested, counts)
            })
            .collect()
    }

    /// Lower bounds of the cubes in `nodes` (in parallel), each below `hi`; cubes not reached
    /// within `budget_s` seconds count as 0.
    fn bound_cubes(&mut self, nodes: &[Node], hi: f64, budget_s: f64) -> f64 {
        let seed = self.options.seed;
        let tester = &self.tester;
        let start = Instant::now();
        let results: Vec<(f64, TestCounts)> = nodes
            .par_iter()
            .map(|n| {
                let mut c = TestCounts::default();
                if start.elapsed().as_secs_f64() > budget_s {
                    return (0.0, c);
                }
                (cube_lower_bound(tester, n, hi, n.lp_seed(seed), &mut c), c)
            })
            .collect();
        let mut lb = hi;
        for (l, c) in results {
            lb = lb.min(l);
            self.counts += c;
        }
        lb
    }

    fn run(mut self) -> Solution {
        self.seed_upper_bound();
        let mut frontier: Vec<Node> = initial_cubes(4)
            .into_iter()
            .map(|cube| Node {
                cube,
                depth: 0,
                warm: None,
                hints: Hints::default(),
            })
            .collect();
        frontier.reverse(); // popped from the back in grid order
        let mut next: Vec<Node> = Vec::new();
        let mut min_size: Vec<Node> = Vec::new();
        let mut depth = 0u32;
        let mut stopped: Option<Status> = None;
        loop {
            if frontier.is_empty() {
                if next.is_empty() {
                    break;
                }
                next.reverse();
                if std::env::var_os("BBHEC_DEBUG").is_some() {
                    eprintln!(
                        "depth {depth} done: {} children, U = {:.6}°, visited {} t={:.4}",
                        next.len(),
                        self.best.error.to_degrees(),
                        self.stats.cubes_visited,
                        self.elapsed()
                    );
                }
                std::mem::swap(&mut frontier, &mut next);
                depth += 1;
            }
            if let Some(s) = self.limit_reached() {
                stopped = Some(s);
                break;
            }
            let u = self.best.error;
            if self.options.target_error.is_some_and(|t| u <= t) {
                stopped = Some(Status::TargetReached);
                break;
            }
            let eps = self.threshold(u);
            if eps <= 0.0 {
                // Nothing can have a negative error: every cube left is discarded.
                self.stats.cubes_pruned += (frontier.len() + next.len()) as u64;
                frontier.clear();
                next.clear();
                break;
            }
            let take = frontier.len().min(BATCH);
            let batch: Vec<Node> = frontier
                .split_off(frontier.len() - take)
                .into_iter()
                .rev()
                .collect();
            let results = self.test_batch(&batch, eps);
            let mut feasible: Vec<(f64, usize, [f64; 3])> = Vec::new();
            for (i, (tested, counts)) in results.into_iter().enumerate() {
                self.counts += counts;
                self.stats.cubes_visited += 1;
                let node = batch[i];
                self.stats.max_depth = self.stats.max_depth.max(node.depth);
                match tested {
                    Tested::Pruned => self.stats.cubes_pruned += 1,
                    Tested::Feasible { t, residual, hints } => {
                        feasible.push((residual, i, t));
                        if node.cube.half_side <= self.options.min_half_side {
                            min_size.push(Node {
                                warm: Some(t),
                                hints,
                                ..node
                            });
                        } else {
                            for cube in node.cube.children() {
                                if cube.meets_ball() {
                                    next.push(Node {
                                        cube,
                                        depth: node.depth + 1,
                                        warm: Some(t),
                                        hints,
                                    });
                                }
                            }
                        }
                    }
                }
            }
            // Candidates: the centres of the most deeply feasible cubes.
            feasible.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            for &(_, i, t) in feasible.iter().take(CANDIDATES_PER_BATCH) {
                let node = batch[i];
                self.improve_from(
                    &node.cube.centre_rotation(),
                    Some(t),
                    node.cube.half_side.min(0.05),
                );
            }
            self.report(frontier.len() + next.len(), depth, false);
        }
        let u = self.best.error;
        let tol = tolerance(self.options, u);
        // Every cube discarded was discarded at a threshold at least the final one.
        let mut lower = self.threshold(u).max(0.0);
        self.stats.min_size_cubes = min_size.len() as u64;
        if !min_size.is_empty() {
            lower = lower.min(self.bound_cubes(&min_size.clone(), lower, f64::INFINITY));
        }
        let status = match stopped {
            Some(s) => {
                let mut left: Vec<Node> = frontier;
                left.extend(next);
                // Bound the cubes left within a small budget, unless cancelled or too many.
                let budget = self
                    .options
                    .time_limit_s
                    .map_or(5.0, |t| (0.1 * t).min(5.0));
                let settle = !matches!(s, Status::Cancelled | Status::TargetReached);
                if settle && left.len() <= BOUND_CUBES_MAX {
                    lower = lower.min(self.bound_cubes(&left, lower, budget));
                } else if !left.is_empty() {
                    lower = 0.0;
                }
                s
            }
            None if self.options.target_error.is_some_and(|t| lower >= t) => {
                Status::TargetUnreachable
            }
            None if u - lower <= tol * (1.0 + 1e-12) => Status::Optimal,
            None => Status::ResolutionLimit,
        };
        self.report(0, depth, true);
        self.finish(lower, tol, status)
    }

    fn finish(mut self, lower: f64, tol: f64, status: Status) -> Solution {
        let best = self.best;
        let errs = errors(self.problem, &best.rotation, &best.translation);
        let e = errs.iter().copied().fold(0.0, f64::max);
        let support: Vec<usize> = (0..errs.len())
            .filter(|&k| errs[k] >= e - (1e-9 * e).max(1e-12))
            .collect();
        self.stats.lps = self.counts.lps;
        self.stats.cut_rounds = self.counts.cut_rounds;
        self.stats.witness_hits = self.counts.witness_hits;
        self.stats.wall_time_s = self.elapsed();
        let lower = lower.min(e);
        Solution {
            rotation: best.rotation,
            translation: best.translation,
            error: e,
            lower_bound: lower,
            gap: e - lower,
            tolerance: tol,
            status,
            errors: errs,
            support,
            max_translation: self.tester.t_max,
            stats: self.stats,
        }
    }
}
