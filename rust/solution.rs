//! The result of a solve: the transform, its exact error, the certified bound and statistics.

use nalgebra::{Matrix3, Vector3};
use std::fmt;

/// How the search ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// `U − L ≤ tolerance`: the answer is certified optimal.
    Optimal,
    /// The time limit was reached; `lower_bound` is what was certified by then (the bound of
    /// every cube left open, after a short bisection of those that hold it down).
    TimeLimit,
    /// The node limit was reached; `lower_bound` as for [`Status::TimeLimit`].
    NodeLimit,
    /// The search was cancelled through the cancel flag; `lower_bound` is what was certified
    /// by then (without the bisection of [`Status::TimeLimit`]).
    Cancelled,
    /// Cubes reached the minimum size while still feasible; they lowered the bound (§4).
    ResolutionLimit,
    /// Decision mode ([`crate::Options::target_error`]): a transform with `E ≤ target` was
    /// found; the search stopped there, and `lower_bound` is what was certified by then.
    TargetReached,
    /// Decision mode: every cube was discarded at `ε ≤ target`, so no transform (with
    /// `|t|_∞ ≤ max_translation`) has `E < lower_bound`, and `lower_bound` is the target
    /// (or less, where cubes reached the minimum size).
    TargetUnreachable,
}

impl Status {
    /// The name used in result.json (FORMAT.md).
    pub fn as_str(&self) -> &'static str {
        match self {
            Status::Optimal => "optimal",
            Status::TimeLimit => "time_limit",
            Status::NodeLimit => "node_limit",
            Status::Cancelled => "cancelled",
            Status::ResolutionLimit => "resolution_limit",
            Status::TargetReached => "target_reached",
            Status::TargetUnreachable => "target_unreachable",
        }
    }
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Counters of the search.
#[derive(Clone, Debug, Default)]
pub struct Stats {
    /// Cubes whose feasibility was tested.
    pub cubes_visited: u64,
    /// Cubes discarded because their LP was infeasible.
    pub cubes_pruned: u64,
    /// Linear programs solved (every cutting-plane round counts).
    pub lps: u64,
    /// Cutting-plane rounds that added rows.
    pub cut_rounds: u64,
    /// Feasibility tests answered by an earlier witness without an LP.
    pub witness_hits: u64,
    /// Deepest subdivision level reached (initial cubes are level 0).
    pub max_depth: u32,
    /// Cubes that reached the minimum size while feasible.
    pub min_size_cubes: u64,
    /// Times the upper bound improved.
    pub ub_updates: u64,
    /// Kept cubes also tested at a staged level below the threshold, for the anytime bound.
    pub staged_tests: u64,
    /// Second-order tests run ([`crate::second_order`], on kept cubes of at most
    /// `second_order_half_side`).
    pub second_order_tests: u64,
    /// Cubes pruned by the second-order test (counted in `cubes_pruned` too).
    pub second_order_pruned: u64,
    /// LPs of the second-order tests and their translation boxes.
    pub second_order_lps: u64,
    /// Cubes on which the full second-order test followed its middle tier (problems of at
    /// least 8 times `second_order_prefilter` correspondences) by the measured prune rate of
    /// their depth, not by their bound (`FULL_PRUNE_RATE` in `search/cube_test.rs`).
    pub full_after_mid_tests: u64,
    /// Of those, the cubes it pruned (counted in `second_order_pruned` too).
    pub full_after_mid_pruned: u64,
    /// Second-order tests over the correspondences whose rows proved the last pruned sibling
    /// infeasible, run before the other tiers of each second-order test, the staged ones too
    /// (`SecondSiblings` in `search/cube_test.rs`).
    pub second_order_sibling_tests: u64,
    /// Of those, the tests that proved their cube infeasible (at the threshold: counted in
    /// `second_order_pruned` too; at a staged level: raised its bound).
    pub second_order_sibling_pruned: u64,
    /// Cubes tested at each depth (index = level; the initial cubes are level 0).
    pub cubes_per_depth: Vec<u64>,
    /// Time in the first-order (pruning) tests, seconds summed over the threads.
    pub first_order_s: f64,
    /// Time in the second-order tests and their translation boxes, seconds summed over the
    /// threads.
    pub second_order_s: f64,
    /// Time in the staged tests of the anytime bound, seconds summed over the threads.
    pub staged_s: f64,
    /// Batches taken depth-first because the open cubes passed the memory budget.
    pub depth_first_batches: u64,
    /// Wall-clock time, seconds.
    pub wall_time_s: f64,
    /// Worker threads used.
    pub threads: usize,
}

/// A snapshot passed to the progress callback. Angles in radians.
#[derive(Clone, Debug, Default)]
pub struct Progress {
    /// Best exact error found so far (`U`).
    pub upper_bound: f64,
    /// Certified lower bound so far: no transform (with `|t|_∞ ≤ max_translation`) has `E`
    /// below it. The threshold of the discarded cubes lowered to the bound of every open cube
    /// (0 until one is proven for each); it never decreases from one call to the next.
    pub lower_bound: f64,
    /// Cubes tested so far.
    pub cubes_visited: u64,
    /// Cubes discarded so far.
    pub cubes_pruned: u64,
    /// Cubes waiting to be tested (after the last call of a stopped search: those left open).
    pub frontier: u64,
    /// Subdivision level being processed.
    pub depth: u32,
    /// Seconds since the start.
    pub elapsed_s: f64,
}

/// The answer of [`crate::solve`].
#[derive(Clone, Debug)]
pub struct Solution {
    /// `R` of `gripper_from_camera` (or `base_from_camera` for eye-to-hand problems).
    pub rotation: Matrix3<f64>,
    /// `t` of `gripper_from_camera`, in the robot's units.
    pub translation: Vector3<f64>,
    /// `E(R, t)`: the exact largest error of §2, radians (evaluated independently of the search).
    pub error: f64,
    /// Certified: no transform with `|t|_∞ ≤ max_translation` has `E` below this, radians.
    pub lower_bound: f64,
    /// `error − lower_bound`, radians.
    pub gap: f64,
    /// The tolerance the search stopped at, `max(abs_tol, rel_tol · error)`, radians.
    pub tolerance: f64,
    /// How the search ended.
    pub status: Status,
    /// Exact error of every correspondence, radians, in input order.
    pub errors: Vec<f64>,
    /// Indices of the correspondences at the maximum (the L∞ support set).
    pub support: Vec<usize>,
    /// The `t_max` the bound is certified for, robot units.
    pub max_translation: f64,
    /// Search statistics.
    pub stats: Stats,
}
