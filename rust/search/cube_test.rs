//! The tests of one cube of the search (ALGORITHM.md §3-§4, issue 10): the first-order
//! cascade (the siblings' and the parent's hints, the subsets, the full set), the second-order
//! tiers (prefilter, middle, full) with their translation boxes, and the staged tests that
//! raise a kept cube's proven bound; the constants that schedule them, each with what was
//! measured. Every test here is valid on its own (a subset of the rows, or a relaxation),
//! so the order only moves work; `bnb.rs` describes the search that calls them.

use super::bnb::Search;
use super::node::Node;
use crate::feasibility::{Hints, Scratch, TestCounts, Tester, Verdict};
use crate::second_order::{self, SecondOrder, SecondOrderCounts, SecondQuery};
use nalgebra::Matrix3;
use std::cell::RefCell;
use std::time::Instant;

/// Bisection steps per cube when bounding the cubes left by a limit or at the minimum size.
const BOUND_STEPS: usize = 12;
/// The staged level of a kept cube: `threshold − BOUND_STAGE · δ` (`δ` its uncertainty angle).
/// Its test at `α = level + δ` is infeasible iff `min_t E(R_c, t) > threshold − (BOUND_STAGE − 1)δ`
/// (the cone test is exact at the centre rotation), which holds for every cube once `U` is within
/// `tol + (BOUND_STAGE − 1)δ` of the optimum; no test of the cube can prove more than
/// `min_t E(R_c, t) − δ`, so the level is within `(BOUND_STAGE − 1)δ` of the best possible. Where it
/// fails, the centre with the test's witness beats the threshold: a candidate for `U`.
/// (Measured on the README sample and koide_calib_a: 1.25 raises `L` further than 1.5 and 2 at
/// the same cost, and no staged test failed once `U` was the seed's.)
const BOUND_STAGE: f64 = 1.25;
/// A kept cube is tested at its staged level when its bound lags the threshold by more than
/// `BOUND_LAG` times the distance of that level. Every level halves `δ`, so 1.5 tests the kept
/// cubes of every level (3 would test every other level: measured on the README sample at
/// rel_tol 0.1, +1.8% instructions for every other level, +2.8% for every level, which doubles
/// how often `L` rises).
const BOUND_LAG: f64 = 1.5;
/// On problems of at most `second_order_prefilter` correspondences (no prefilter: each
/// second-order test builds the rows of every correspondence, after the full first-order
/// test), the second-order test starts at cubes of `second_order_half_side` divided by this,
/// two levels finer (0.03 -> 0.0075 rad: depth 7 of the search instead of 5). There a test
/// costs several first-order tests and prunes few cubes of the coarser levels (case 16 at
/// depth 5: 7 of 31), fewer than it costs in first-order tests of their children. Callgrind,
/// 1 thread (golden cases at rel_tol 0.1, the README sample at 1e-2), M instructions with the
/// test from depth 5 / 6 / 7 / 8 / 9: case 16 381 / 363 / 344 / 324 / 331, case 17 386 / 375 /
/// 361 / 350 / 342, case 9 550 / 525 / 499 / 479 / 485; sample 10,390 / 8,747 / 7,497 / 7,940
/// (70,549 / 73,005 / 81,565 / 97,125 cubes). Depth 7 is the balance (depth 8: golden -4%,
/// sample +6% and +19% cubes). Larger problems keep the divisor 1 (CS_synthetic_2 at 1e-2:
/// 2,281 / 2,199 / 2,322 M from depth 5 / 6 / 7; koide_calib_a at rel_tol 0.1: 35,716 /
/// 45,028 / 59,076 cubes). Both tests are valid at any size, so this only moves work.
pub(super) const SMALL_SECOND_ORDER_DIVISOR: f64 = 4.0;
/// See [`LONG_SEARCH_CUBES`](super::bnb::LONG_SEARCH_CUBES): on small problems the test then starts at this times
/// `second_order_half_side` (0.03 rad at depth 5, i.e. 2.0: one level coarser, 56,261
/// cubes at 1.0 on the sample, 48,746 at 2.0).
pub(super) const LONG_SECOND_ORDER_FACTOR: f64 = 2.0;
/// On problems of at most this many correspondences that have a subset cascade (more than
/// `coarse_first_correspondences`), a cube's first-order test starts with the LPs over the
/// lenses of its hints alone, in the full problem's numbering ([`Tester::test_hints_only`]: a
/// subset of the lenses, so its infeasibility is valid), before the first subset's test,
/// which keeps its rows and starts from its witness. The subset's own test could use only the
/// hints in the subset (about half: every k-th correspondence), so more cubes now fall to
/// their hints before any other lens is built. Same `E` and `L` bit for bit on all 9 dumps;
/// cubes move by the witnesses (golden 16/17/9 4,200 / 3,598 / 5,483 -> 4,216 / 3,598 /
/// 5,515; sample 81,565 -> 81,621; CS_synthetic_1 14,188 -> 14,108, koide_calib_a 38,621 ->
/// 38,597, kuka_1 176,340 -> 176,499 measured with it on every size). Callgrind, 1 thread:
/// golden 304.7 / 325.5 / 447.7 -> 284.6 / 290.3 / 413.1 M, sample (1e-2) 6.30 -> 5.82 G; but
/// CS_synthetic_2 (972) 2.183 -> 2.206 G, and CS_synthetic_1, koide_calib_a and kuka_1 within
/// the timing noise, so the larger problems keep their cascade as it was. The three stages
/// (hints, subset, all) are tests of the full tester that keep the lenses built before
/// ([`Tester::test_growing`]: each lens built and evaluated at a witness once per cube, where
/// the subset's tester built its lenses again and the full test all of them): same `E` and
/// `L` on golden 16/17/9, cubes 4,216 / 3,598 / 5,515 -> 4,216 / 3,606 / 5,515, callgrind
/// 285.0 / 290.7 / 413.8 -> 267.1 / 273.1 / 389.8 M.
pub(super) const HINT_STAGE_MAX_CORRESPONDENCES: usize = 256;
/// The children of one cube (consecutive in a batch) are tested in order by one task, and each
/// one's first LPs are over the lenses of the correspondences whose rows proved the last pruned
/// siblings infeasible (their LP certificates in the full problem's numbering,
/// [`Tester::numbered`], the most recent first, at most this many), before its parent's hints
/// (the hint stage, [`HINT_STAGE_MAX_CORRESPONDENCES`]) or the subsets' tests, which keep their
/// rows: siblings are mostly pruned by the same few lenses, and an LP over their rows is
/// small. Lenses of this cube, tested first: valid, and never a verdict changed (the later
/// stages separate every lens). The schedule depends on the batch alone, so the answer is the
/// same for any number of threads. Same `E` and `L` on golden 16/17/9 and the README sample;
/// cubes 4,216 / 3,606 / 5,515 -> 4,208 / 3,590 / 5,515 (sample 81,621 both); callgrind, 1
/// thread: 267.1 / 273.1 / 389.8 -> 229.3 / 235.2 / 334.0 M, sample (1e-2) 5.42 -> 4.37 G. At
/// most 4 (the last certificate) case 16 took 235.3 M, 6 233.3 M, 8 231.6 M, 12 and 16
/// 231.6 M (measured with the count read at run time). Before the cascade of the larger
/// problems (without a hint stage): CS_synthetic_2 (972 correspondences, `--tol 1e-2`) 2.160
/// -> 1.914 G, the same 7,010 cubes, `E` and `L`.
pub(super) const SIBLING_HINTS: usize = 8;
/// On problems of at most `second_order_prefilter` correspondences (and at least
/// `SMALL_PREFILTER_MIN_FACTOR` times this), the second-order test first runs over this many,
/// those nearest to cutting the full first-order test's witness (its lens residuals,
/// [`SecondOrder::choose`]; a subset of the rows: valid, weaker), with a translation box of
/// their own; the full test runs only where that keeps the cube, in a box from all of its
/// rows (in the prefilter's box it pruned fewer cubes: golden 16/17/9 at rel_tol 0.1, 4,224 /
/// 3,622 / 5,491 cubes instead of 4,200 / 3,598 / 5,483). Both are valid, so this only moves
/// work: the full test's cost is mostly its rows of every correspondence, and the prefilter
/// prunes most cubes that it prunes. Callgrind, 1 thread, M instructions (the same cubes):
/// golden 16/17/9 337.4 / 350.9 / 490.3 without it, 307.5 / 327.8 / 447.8 with 24, 307.3 /
/// 329.9 / 450.6 with 32, 314.1 / 334.0 / 457.1 with 48; the README sample at 1e-2 7,450 ->
/// 6,315 M with 32 (6,380 M with 48, 81,557 cubes).
pub(super) const SMALL_PREFILTER: usize = 32;
/// The fewest correspondences, in multiples of [`SMALL_PREFILTER`], of a problem that gets
/// that prefilter (not measured below the golden cases' 160).
pub(super) const SMALL_PREFILTER_MIN_FACTOR: usize = 4;
/// The first level of the second-order staged test, a fraction of the threshold
/// ([`Search::second_order_level`]). Above 0.9 by more than the default tolerance, so that
/// the bound it proves, `0.92 (1 − rel_tol) U`, is at least `0.9 E` (0.9 gave 0.8991 E).
const SECOND_STAGE: f64 = 0.92;
/// Whether a cube of uncertainty angle `delta` kept at threshold `eps` gets the second-order
/// staged test: only where the remainder of its chart, `delta²/2` (module comment of
/// [`crate::second_order`]: every row of the relaxation is loosened by at least that), is at
/// most the room between the first staged level and the threshold, `(1 − SECOND_STAGE) eps`.
/// A kept cube's least error is near the threshold or below it, so with a larger remainder the
/// test almost never proves the level: on RWHE-Calib's kuka_2 (not shipped) depths 5-7 ran
/// 2,585 such tests for 18 proofs (1.7 thread-seconds), depth 8 69 for 19, depths 9-10 all
/// of theirs. Measured without them: the same cubes, `E` and `L` on the golden cases, the
/// README sample, CS_synthetic_1..3, koide_calib_a and kuka_1; callgrind, 1 thread, `--tol
/// 1e-2`: the sample 6.30 -> 5.85 G instructions, koide_calib_a 13.48 -> 12.97 G, kuka_1 37.33
/// -> 36.37 G, golden 16 / 17 / 9 and CS_synthetic_1..3 within 0.5 %; kuka_2, 2 threads,
/// alternated runs: `L = 0.92 E` at 14.5 / 13.7 s -> 12.7 / 12.2 s and certified at `--tol
/// 1e-3` in 21.6 / 21.0 s -> 19.1 / 18.1 s (a loaded machine; 424,015 cubes instead of 423,991).
fn second_stage_can_prove(eps: f64, delta: f64) -> bool {
    0.5 * delta * delta <= (1.0 - SECOND_STAGE) * eps
}
/// No second-order staged test where the bound is within this fraction of the threshold (the
/// search's own pruning closes that gap).
const SECOND_STAGE_GAP: f64 = 0.02;
/// Best-first on the proven bound, in two buckets: a kept cube whose bound is at least this
/// fraction of the threshold has its children deferred until every other open cube is done
/// (the level of the second-order staged test, so that the bound of every cube that passed
/// it defers it).
pub(super) const DEFER_STAGE: f64 = SECOND_STAGE;
/// The second-order cascade's middle tier: on problems of at least twice `MID_FACTOR` times
/// `second_order_prefilter` correspondences, a cube the prefilter keeps is tested over that
/// many (those nearest to cutting the full first-order test's witness) before the full test,
/// and the full test runs only where the middle one keeps a cube whose bound already reaches
/// `DEFER_STAGE` of the threshold (and in decision mode, and at the depths of
/// [`FULL_PRUNE_RATE`]). A test's cost is mostly building
/// the rows of every correspondence it uses (`perf` on kuka_1: 6.2 ms of rows per full test
/// of 13,804, 0.9 ms for 2048), and before that stage the full test mostly repeats the
/// middle one's verdict on the cubes that hold `L` down; after it (the deferred cubes, which
/// close the gap) it saves cubes: on kuka_1 at `--tol 1e-3`, the full test over 2048 alone
/// took 220,178 cubes to certify against 196,362.
pub(super) const MID_FACTOR: usize = 4;
/// Most cutting-plane rounds of a staged test (one that needs more proves nothing: it only
/// raises a bound).
pub(super) const BOUND_ROUNDS: usize = 8;
/// The full second-order test after the middle tier ([`MID_FACTOR`]) also on the cubes whose
/// bound is below `DEFER_STAGE`, at the depths where it pays: where, of the cubes of the
/// depth that the middle tier kept and the full test then tested, at least this fraction
/// were pruned by it. The tiers' correspondences are those nearest to cutting the cube's
/// first-order witness, which suffice near a well-determined optimum; where the `L∞` optimum
/// is flat in some direction of the rotation (a valley of near-optimal rotations), the proof
/// that a cube of the valley is above the threshold needs rows of many more, and the middle
/// tier keeps them level after level. Measured with the full test run as well on every cube
/// the middle tier kept (`--tol 1e-2`): on RWHE-Calib's kuka_2 (board corners, 11,016
/// correspondences, not shipped; `min_t E` within 0.001 % of `E` over 0.013 rad of one
/// rotation axis) it would have pruned 72-99.8 % of them at depths 8-14 (2,383 of 2,385 at
/// depth 11); on kuka_1 0-39 % (depths 6-11, 20-32 cubes each), koide_calib_a 13-34 %, and
/// kuka_3 (2,464) 0-5 % below depth 5. A pruned cube saves the tests of its 8 children and
/// of their descendants, which inside a valley go on for several levels, and a full test costs
/// a few such tests (on kuka_1 6.2 ms of rows, against the cascade's ~1 ms per cube), so a
/// rate above one half pays. The value is round, not tuned: any between 0.4 and 0.7 separates
/// the sets above (kuka_1's depth 5, 28 of 35, is decided full as well, at no measured cost:
/// 2.0-2.3 s against 2.1 s).
pub(super) const FULL_PRUNE_RATE: f64 = 0.5;
/// The cubes of a depth that the full test samples (one in this many, by the cube's own
/// hash) to measure the rate of [`FULL_PRUNE_RATE`], while the depth has fewer than
/// [`FULL_SAMPLES_ENOUGH`] measured cubes or its rate is above it.
const FULL_SAMPLE: u64 = 8;
/// The measured cubes of a depth that decide its rate; with fewer, the depth takes the
/// decision of the depth above (rates rise with depth inside a valley).
const FULL_SAMPLES_MIN: u64 = 8;
/// The measured cubes after which a depth whose rate is below [`FULL_PRUNE_RATE`] is no longer
/// sampled.
const FULL_SAMPLES_ENOUGH: u64 = 64;

/// What the tests of one cube counted and how long they took (thread-seconds: the first-order
/// test, the second-order test, the staged test).
pub(super) struct Work {
    pub(super) counts: TestCounts,
    pub(super) second: SecondOrderCounts,
    pub(super) staged: bool,
    pub(super) times: [f64; 3],
    /// CPU seconds of the cube's whole test (for the schedule model, [`Schedule`](super::schedule::Schedule)).
    pub(super) whole_s: f64,
    /// Wall seconds of the cube's whole test (its children's predicted cost, [`Node::cost`]).
    pub(super) seconds: f64,
    /// Where the full second-order test followed the middle tier by the rule of
    /// [`FULL_PRUNE_RATE`] (not by the cube's bound): whether it pruned the cube.
    pub(super) after_mid: Option<bool>,
    /// The second-order tests of the cube's sibling tier ([`SecondSiblings`]) and those that
    /// proved their level.
    pub(super) sibling: [u64; 2],
}

/// The second-order test's sibling tier: the correspondences of the corner rows of the LP
/// that proved the last pruned sibling infeasible at the second order (a cube of the same
/// family, tested before by the same task), over which each second-order test of a cube (the
/// staged ones too) runs first: on problems of more than `second_order_prefilter`
/// correspondences in the prefilter step's translation box, before the prefilter's own test
/// (whose certificates it hands on as well as those of the later tiers); on small problems
/// before the full test, after their prefilter ([`SMALL_PREFILTER`]). Where the optimum is
/// flat (a valley of near-optimal rotations, see [`FULL_PRUNE_RATE`]) neighbouring cubes are
/// pruned by rows of the same few correspondences, which the tiers chosen from the first-order
/// witness miss: on RWHE-Calib's kuka_2 (11,016 correspondences, not shipped) the hints held 28
/// correspondences on average, a test over them cost ~20 µs against 3.5-4.4 ms for the full
/// test at depths 9-10. Any subset of the correspondences is valid (a weaker relaxation), so it
/// prunes only what a valid test proves; the schedule depends on the batch alone (one family
/// per task, in order), so the answer is the same for any number of threads. Measured, 2
/// threads, alternated runs: kuka_2 at `--tol 1e-3` certified in 30.4 / 30.8 s -> 15.5 / 17.3
/// s (424,239 -> 423,311 cubes), `L = 0.92 E` at 11.1 / 11.7 s -> 9.4 / 10.7 s. Callgrind, 1
/// thread, `--tol 1e-2`: CS_synthetic_1 / 2 / 3 17.29 / 2.00 / 2.64 -> 11.11 / 1.85 / 2.49 G
/// instructions (14,164 -> 13,780 cubes), koide_calib_a 19.55 -> 13.71 G, kuka_1 44.44 -> 39.77
/// G, the README sample 6.40 -> 6.31 G; golden 16 / 17 / 9 (`--tol 0.1`) 0.218 / 0.232 / 0.328
/// -> 0.216 / 0.229 / 0.328 G. Same `E` and `L` on all of them.
#[derive(Default)]
pub(super) struct SecondSiblings {
    /// The correspondences (problem numbering, ascending) of the last certificate.
    pub(super) hints: Vec<u32>,
    /// Tests of the sibling tier and those that proved their level, since the family's start.
    tests: u64,
    pruned: u64,
}

impl SecondSiblings {
    /// A family's start: the certificate `hints` handed on from before it (or none).
    pub(super) fn new(hints: Vec<u32>) -> SecondSiblings {
        SecondSiblings {
            hints,
            ..Default::default()
        }
    }
}

// Transient (one per cube of a batch): the size of the feasible variant does not matter.
#[allow(clippy::large_enum_variant)]
pub(super) enum Tested {
    Pruned,
    Feasible {
        t: [f64; 3],
        residual: f64,
        hints: Hints,
        /// The cube's bound after its staged test (its `lb` where that was not run or failed).
        lb: f64,
        /// The witness of a staged test that was feasible: `E(R_c, t) ≤ α` is below the
        /// threshold, a candidate for `U`.
        better: Option<[f64; 3]>,
        /// The translation box of its second-order test, for its children.
        tbox: Option<second_order::TranslationBox>,
    },
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
    static SECOND: RefCell<second_order::Scratch> = RefCell::new(second_order::Scratch::default());
    /// The full second-order test's buffers where a prefilter runs (which uses `SECOND`): each
    /// keeps its own chosen correspondences and rays for the cube.
    static SECOND_FULL: RefCell<second_order::Scratch> =
        RefCell::new(second_order::Scratch::default());
    /// The middle tier's buffers ([`MID_FACTOR`]).
    static SECOND_MID: RefCell<second_order::Scratch> =
        RefCell::new(second_order::Scratch::default());
    /// The sibling tier's buffers ([`SecondSiblings`]).
    static SECOND_SIBLING: RefCell<second_order::Scratch> =
        RefCell::new(second_order::Scratch::default());
}

#[inline]
pub(super) fn with_scratch<R>(f: impl FnOnce(&mut Scratch) -> R) -> R {
    SCRATCH.with(|s| f(&mut s.borrow_mut()))
}

/// `siblings` after a cube pruned by the lenses of `certificate`: those first, then the
/// earlier ones, at most [`SIBLING_HINTS`].
fn sibling_hints(siblings: &mut Hints, certificate: &[u32]) {
    let mut ks = [0u32; 2 * SIBLING_HINTS];
    let mut n = 0;
    for &k in certificate.iter().chain(siblings.as_slice()) {
        if n == ks.len() {
            break;
        }
        ks[n] = k;
        n += 1;
    }
    let h = Hints::from_slice(&ks[..n]);
    *siblings = Hints::from_slice(&h.as_slice()[..h.as_slice().len().min(SIBLING_HINTS)]);
}

/// Per depth, from `after_mid` (per depth: the cubes that the middle tier kept and the full
/// second-order test then tested, and how many it pruned): whether the full test follows the
/// middle tier on every cube of the depth, and whether the depth is still sampled (see
/// [`FULL_PRUNE_RATE`]). A depth of fewer than [`FULL_SAMPLES_MIN`] measured cubes takes the
/// decision of the depth above; one whose rate is below the threshold after
/// [`FULL_SAMPLES_ENOUGH`] is no longer sampled.
pub(super) fn full_depths(after_mid: &[[u64; 2]]) -> Vec<(bool, bool)> {
    let mut out: Vec<(bool, bool)> = Vec::with_capacity(after_mid.len());
    for &[n, pruned] in after_mid {
        let rate_high = pruned as f64 >= FULL_PRUNE_RATE * n as f64;
        let full = if n >= FULL_SAMPLES_MIN {
            rate_high
        } else {
            out.last().is_some_and(|f| f.0)
        };
        out.push((full, n < FULL_SAMPLES_ENOUGH || rate_high));
    }
    out
}

/// The largest `ε` in `[node.lb, hi]` (to a few bisection steps) at which the cube's test is
/// infeasible, or `node.lb`: a lower bound of `E` over the cube.
pub(super) fn cube_lower_bound(
    tester: &Tester,
    node: &Node,
    hi: f64,
    seed: u64,
    counts: &mut TestCounts,
) -> f64 {
    let rot = node.cube.centre_rotation();
    let delta = node.cube.uncertainty_angle();
    let (mut lo, mut hi) = (node.lb.min(hi), hi);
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

impl<'a> Search<'a> {
    /// The staged level at which a cube kept at threshold `eps` is also tested, or `None`
    /// where its bound `lb` is close enough to the threshold (or the level is not above it).
    ///
    /// The test of a cube of uncertainty angle `δ` at `ε` is infeasible iff
    /// `min_t E(R_c, t) > ε + δ`, so no cube proves more than `E_c − δ`; the level
    /// `eps − BOUND_STAGE·δ` is one that every cube proves once `U` is near the optimum. The
    /// children inherit the bound and retest at their own level (half as far below the
    /// threshold) once it lags by more than `BOUND_LAG` of their stage; a cube without a bound
    /// retests at every level. So after each completed level the bound of every open cube is
    /// within `2·BOUND_STAGE·δ` of the threshold (`δ` of the cubes open), at the cost of a second,
    /// mostly infeasible and cheap, test of the kept cubes (about an eighth of those tested).
    fn bound_level(eps: f64, node: &Node) -> Option<f64> {
        let stage = BOUND_STAGE * node.cube.uncertainty_angle();
        let level = eps - stage;
        let due = node.lb <= 0.0 || eps - node.lb > BOUND_LAG * stage;
        (level > node.lb && due).then_some(level)
    }

    /// The tests of one cube of a batch at threshold `eps` (see [`Search::test_batch_probing`]),
    /// and of a kept cube at its staged level ([`Search::bound_level`]) where that is due:
    /// `siblings` holds the correspondences whose lenses proved the last pruned sibling
    /// infeasible ([`SIBLING_HINTS`]), and is updated where this cube's first-order test
    /// prunes it.
    pub(super) fn test_node(
        &self,
        node: &Node,
        eps: f64,
        staged_due: bool,
        long: bool,
        full_depths: &[(bool, bool)],
        siblings: &mut Hints,
        second_siblings: &mut SecondSiblings,
    ) -> (Tested, Work) {
        let seed = self.options.seed;
        let sibling_before = [second_siblings.tests, second_siblings.pruned];
        let inherited = node.tbox.unpack();
        let mut counts = TestCounts::default();
        let mut second = SecondOrderCounts::default();
        let mut times = [0.0; 3];
        let clock = Instant::now();
        let cpu = self.schedule.now();
        let delta = node.cube.uncertainty_angle();
        let rotation = node.cube.centre_rotation();
        let lp_seed = node.lp_seed(seed);
        let mut staged = false;
        // Coarse cubes get the subsets' tests alone; the others get them first and the
        // full test only where they keep the cube (see `CoarseSubset`).
        let only_subset = self.coarse_subset && node.cube.half_side > self.options.coarse_half_side;
        let second_order = node.cube.half_side <= self.second_half_side(long);
        // The full second-order test after the middle tier only where it pays: once the
        // cube's bound reaches `DEFER_STAGE` (see `MID_FACTOR`), in decision mode, and at the
        // depths where it prunes most of the cubes the middle tier keeps (`FULL_PRUNE_RATE`).
        let by_bound = self.options.target_error.is_some() || node.lb >= DEFER_STAGE * eps;
        let adaptive = !by_bound
            && second_order
            && self.second_mid.is_some()
            && Self::full_after_mid(full_depths, node, lp_seed);
        let full = by_bound || adaptive;
        // Whether the full test ran after the middle tier kept the cube, and pruned it.
        let mut after_mid = None;
        let tested = with_scratch(|s| {
            let mut warm = node.warm;
            let mut subset = None;
            // The hint stage (see `HINT_STAGE_MAX_CORRESPONDENCES`): its rows and
            // witness start the subset's test, which then needs no hints of its own
            // (the witness satisfies their lenses).
            let mut hint_rows = false;
            if self.hint_stage {
                // First the lenses that pruned the last sibling alone (few: a small LP), then
                // the parent's hints (see `SIBLING_HINTS`), keeping the lenses and rows.
                let stages = [(*siblings, true), (node.hints, false)];
                for (hints, first) in stages {
                    // (The parent's, even none, at least clear the last cube's lenses.)
                    if hints.as_slice().is_empty() && (first || hint_rows) {
                        continue;
                    }
                    let test = if hint_rows {
                        Tester::test_more_hints
                    } else {
                        Tester::test_hints_only
                    };
                    let staged = test(
                        &self.tester,
                        &rotation,
                        eps + delta,
                        warm,
                        &hints,
                        lp_seed,
                        s,
                        &mut counts,
                    );
                    hint_rows = true;
                    match staged {
                        Err(_) => {
                            sibling_hints(siblings, s.certificate_correspondences());
                            times[0] = clock.elapsed().as_secs_f64();
                            return Tested::Pruned;
                        }
                        Ok(t) => warm = Some(t),
                    }
                }
            }
            // Without the hint stage, the siblings' lenses alone first all the same (see
            // `SIBLING_HINTS`), by the full tester; the subset's test keeps its rows (points of
            // this cube's lenses: valid for any tester of the same motions, box and margin).
            let mut sib_rows = false;
            if !self.hint_stage && !siblings.as_slice().is_empty() {
                match self.tester.test_hints_only(
                    &rotation,
                    eps + delta,
                    warm,
                    siblings,
                    lp_seed,
                    s,
                    &mut counts,
                ) {
                    Err(_) => {
                        sibling_hints(siblings, s.certificate_correspondences());
                        times[0] = clock.elapsed().as_secs_f64();
                        return Tested::Pruned;
                    }
                    Ok(t) => {
                        warm = Some(t);
                        sib_rows = true;
                    }
                }
            }
            for c in &self.coarse {
                // After the hint stage, the subset's test is the full tester's over
                // the subset's correspondences, keeping the lenses, rows and basis of
                // the stages before (`Tester::test_growing`; lenses of a subset of the
                // correspondences: valid, see `CoarseSubset`).
                if hint_rows {
                    let verdict = self.tester.test_growing(
                        &rotation,
                        eps + delta,
                        warm,
                        Some(c.full_of),
                        lp_seed,
                        s,
                        &mut counts,
                    );
                    let Verdict::Feasible { t, .. } = verdict else {
                        sibling_hints(siblings, s.certificate_correspondences());
                        times[0] = clock.elapsed().as_secs_f64();
                        return Tested::Pruned;
                    };
                    warm = Some(t);
                    subset = Some((verdict, Hints::default(), c));
                    continue;
                }
                // The subset's test (valid: see `CoarseSubset`), its hints renumbered;
                // after a smaller subset's test of this cube it keeps that test's rows.
                let test = if subset.is_some() || sib_rows {
                    Tester::test_keeping_rows
                } else {
                    Tester::test_with_hints
                };
                let sub_hints = node
                    .hints
                    .map(|k| Some(c.sub_of[k as usize]).filter(|&i| i != u32::MAX));
                let verdict = test(
                    &c.tester,
                    &rotation,
                    eps + delta,
                    warm,
                    &sub_hints,
                    lp_seed,
                    s,
                    &mut counts,
                );
                let Verdict::Feasible { t, .. } = verdict else {
                    sibling_hints(siblings, s.certificate_correspondences());
                    times[0] = clock.elapsed().as_secs_f64();
                    return Tested::Pruned;
                };
                warm = Some(t);
                // Hints in the full problem's numbering: the cube's own where the
                // subsets' tests are its last (`only_subset`), and the second-order
                // box's seed; both only on problems of `coarse_subset` (elsewhere
                // the full test's hints are the cube's, and these are not formed).
                let hints = if self.coarse_subset {
                    s.hints().map(|i| Some(c.full_of[i as usize]))
                } else {
                    Hints::default()
                };
                subset = Some((verdict, hints, c));
            }
            times[0] = clock.elapsed().as_secs_f64();
            // A cube of the second-order test that the subsets keep gets its prefilter
            // next, before the full first-order test (its box and correspondences from
            // the largest subset's lenses), which costs more and prunes less there.
            let mut early_box = None;
            if let (true, false, true, Some((_, seed, c)), Some(pre), Some(t)) = (
                self.coarse_subset,
                only_subset,
                second_order,
                &subset,
                &self.second_pre,
                warm,
            ) {
                // (After the hint stage the subset's lenses are the full tester's, numbered
                // in the full problem already.)
                let scored = s
                    .lens_values()
                    .map(|(v, k)| (v, if hint_rows { k } else { c.full_of[k] as usize }));
                let (tbox, pruned) = self.prefilter_step(
                    pre,
                    &rotation,
                    delta,
                    eps,
                    &t,
                    Some(scored),
                    seed.as_slice(),
                    inherited.as_ref(),
                    &mut second,
                    second_siblings,
                );
                early_box = Some(tbox);
                times[1] = clock.elapsed().as_secs_f64() - times[0];
                if pruned {
                    second.tests += 1;
                    second.pruned += 1;
                    return Tested::Pruned;
                }
            }
            let (verdict, hints) = match subset {
                Some((v, hints, _)) if only_subset => (v, Some(hints)),
                _ => {
                    let before = clock.elapsed().as_secs_f64();
                    // After a subset's test (same cube, same alpha) its rows are kept.
                    // Its hints in the subset are left out: the subset's witness
                    // `warm` satisfies their lenses (the same lenses) when proven, so they cut
                    // nothing before the full separation (hints never change a verdict).
                    let hints = match &subset {
                        Some((_, _, c)) => node
                            .hints
                            .map(|k| (c.sub_of[k as usize] == u32::MAX).then_some(k)),
                        None => node.hints,
                    };
                    let v = if hint_rows {
                        // The last stage over the lenses of the stages before and
                        // all the others.
                        self.tester.test_growing(
                            &rotation,
                            eps + delta,
                            warm,
                            None,
                            lp_seed,
                            s,
                            &mut counts,
                        )
                    } else {
                        let test = if subset.is_some() || sib_rows {
                            Tester::test_keeping_rows
                        } else {
                            Tester::test_with_hints
                        };
                        test(
                            &self.tester,
                            &rotation,
                            eps + delta,
                            warm,
                            &hints,
                            lp_seed,
                            s,
                            &mut counts,
                        )
                    };
                    times[0] += clock.elapsed().as_secs_f64() - before;
                    if !v.is_feasible() {
                        sibling_hints(siblings, s.certificate_correspondences());
                    }
                    (v, None)
                }
            };
            let Verdict::Feasible { t, residual, .. } = verdict else {
                return Tested::Pruned;
            };
            // The full test's hints for the children, formed only for a cube it kept
            // (from its cut lenses, still in `s`).
            let hints = hints.unwrap_or_else(|| s.hints());
            // The translation box of a second-order test that kept the cube.
            let mut kept_box = None;
            if second_order {
                let before = clock.elapsed().as_secs_f64();
                let kept = match early_box {
                    // The prefilter kept it: the middle tier and the full second-order
                    // test in its box.
                    Some(tbox) => {
                        self.choose_after_prefilter(&rotation, s, full);
                        // (The prefilter already ran in `early_box`'s test.)
                        let pruned = self.second_order_infeasible(
                            &rotation,
                            delta,
                            eps,
                            &tbox,
                            &t,
                            self.options.second_order_lifted,
                            full,
                            false,
                            &mut second,
                            &mut after_mid,
                            second_siblings,
                        );
                        second.tests += 1;
                        second.pruned += pruned as u64;
                        (!pruned).then_some(tbox)
                    }
                    // (The full first-order test's lenses choose the prefilter's
                    // correspondences.)
                    None => self.second_order_prunes(
                        &rotation,
                        delta,
                        eps,
                        &t,
                        (!only_subset || self.coarse.is_empty()).then_some(&*s),
                        hints.as_slice(),
                        inherited.as_ref(),
                        full,
                        &mut second,
                        &mut after_mid,
                        second_siblings,
                    ),
                };
                times[1] += clock.elapsed().as_secs_f64() - before;
                match kept {
                    None => return Tested::Pruned,
                    Some(tbox) => kept_box = Some(tbox),
                }
            }
            let (mut lb, mut better) = (node.lb, None);
            // Decision mode needs no bound below its target (its answer is the target
            // reached or refuted), so the staged tests are skipped there.
            let staged_level = match self.options.target_error {
                None if staged_due => Self::bound_level(eps, node),
                _ => None,
            };
            if let Some(level) = staged_level {
                staged = true;
                let before = clock.elapsed().as_secs_f64();
                // Hinted by the lenses this test just cut: they decide most staged tests.
                match self.bound_tester.test_with_hints(
                    &rotation,
                    level + delta,
                    Some(t),
                    &hints,
                    lp_seed ^ 0x5DEE_CE66_D1CE_4E5B,
                    s,
                    &mut counts,
                ) {
                    Verdict::Infeasible { .. } => lb = level,
                    Verdict::Feasible { t, proven, .. } => {
                        if proven {
                            better = Some(t);
                        }
                    }
                }
                times[2] = clock.elapsed().as_secs_f64() - before;
            }
            // The second-order test proves bounds long before the first-order one can
            // (its slack is second order in the cube's size): a kept cube it applies
            // to is also tested at its second-order stage.
            let level2 = match (self.options.target_error, kept_box) {
                (None, Some(tbox)) if staged_due => Self::second_order_level(eps, lb)
                    .filter(|_| second_stage_can_prove(eps, delta))
                    .map(|l| (l, tbox)),
                _ => None,
            };
            if let Some((level, tbox)) = level2 {
                staged = true;
                let before = clock.elapsed().as_secs_f64();
                let mut c = SecondOrderCounts::default();
                if self.second_order_infeasible(
                    &rotation,
                    delta,
                    level,
                    &tbox,
                    &t,
                    false,
                    full,
                    true,
                    &mut c,
                    &mut None,
                    second_siblings,
                ) {
                    lb = level;
                }
                second.lps += c.lps;
                times[2] += clock.elapsed().as_secs_f64() - before;
            }
            Tested::Feasible {
                t,
                residual,
                hints,
                lb,
                better,
                tbox: kept_box,
            }
        });
        let work = Work {
            counts,
            second,
            staged,
            times,
            whole_s: self.schedule.now() - cpu,
            seconds: clock.elapsed().as_secs_f64(),
            after_mid: after_mid.filter(|_| adaptive),
            sibling: [
                second_siblings.tests - sibling_before[0],
                second_siblings.pruned - sibling_before[1],
            ],
        };
        (tested, work)
    }

    /// The second-order test ([`crate::second_order`]) of a cube whose first-order test at
    /// `eps` was feasible with witness `t`: its translation box from the rows of §3 at
    /// `eps + delta`, then the test at `eps`. `None` where it proves the cube infeasible, else
    /// the box (every `t` of a rotation of the cube with error at most `eps` lies in it, so it
    /// holds for any level below `eps` too).
    #[allow(clippy::too_many_arguments)]
    fn second_order_prunes(
        &self,
        rotation: &Matrix3<f64>,
        delta: f64,
        eps: f64,
        t: &[f64; 3],
        first: Option<&Scratch>,
        seed: &[u32],
        inherited: Option<&second_order::TranslationBox>,
        full: bool,
        counts: &mut SecondOrderCounts,
        after_mid: &mut Option<bool>,
        siblings: &mut SecondSiblings,
    ) -> Option<second_order::TranslationBox> {
        // On a large problem, the box of the test over the `second_order_prefilter`
        // correspondences nearest to cutting the witness (a subset: valid, weaker), chosen
        // from the residuals of the first-order test's lenses where `first` holds them.
        if let (Some(fs), Some(_)) = (first, &self.second_pre) {
            self.choose_after_prefilter(rotation, fs, full);
        }
        // Without a prefilter, the full test itself (in `SECOND`, as `with_full_scratch`).
        let test = self.second_pre.as_ref().unwrap_or(&self.second);
        let scored = first
            .filter(|_| self.second_pre.is_some())
            .map(|fs| fs.lens_values());
        let (mut tbox, pre_pruned) = self.prefilter_step(
            test, rotation, delta, eps, t, scored, seed, inherited, counts, siblings,
        );
        // The small problems' full test in its own box (see `SMALL_PREFILTER`).
        if !pre_pruned && self.small_pre {
            tbox = self.with_full_scratch(|s| {
                self.second.seed_box(seed, s);
                self.second
                    .translation_box(rotation, eps + delta, t, s, counts)
                    .meet(&tbox)
            });
        }
        let pruned = pre_pruned
            || (self.second_pre.is_some()
                && self.second_order_infeasible(
                    rotation,
                    delta,
                    eps,
                    &tbox,
                    t,
                    self.options.second_order_lifted,
                    full,
                    false,
                    counts,
                    after_mid,
                    siblings,
                ));
        counts.tests += 1;
        counts.pruned += pruned as u64;
        (!pruned).then_some(tbox)
    }

    /// The prefilter step of the second-order cascade, in `SECOND`: `test`'s correspondences
    /// chosen from `scored` where given ([`SecondOrder::choose`], e.g. the lens residuals of
    /// the largest first-order test that ran; any subset is valid), its translation box at
    /// `eps + delta` from the first-order witness `t` (valid: it holds every `t` of error at
    /// most `eps` of a rotation of the cube), then its test at `eps` in that box. Returns the
    /// box and whether the test proved the cube infeasible.
    #[allow(clippy::too_many_arguments)]
    fn prefilter_step(
        &self,
        test: &SecondOrder,
        rotation: &Matrix3<f64>,
        delta: f64,
        eps: f64,
        t: &[f64; 3],
        scored: Option<impl Iterator<Item = (f64, usize)>>,
        seed: &[u32],
        inherited: Option<&second_order::TranslationBox>,
        counts: &mut SecondOrderCounts,
        siblings: &mut SecondSiblings,
    ) -> (second_order::TranslationBox, bool) {
        SECOND.with(|s| {
            let s = &mut s.borrow_mut();
            if let Some(scored) = scored {
                test.choose(rotation, scored, s);
            }
            test.seed_box(seed, s);
            let mut tbox = test.translation_box(rotation, eps + delta, t, s, counts);
            if let Some(b) = inherited {
                tbox = tbox.meet(b);
            }
            let query = SecondQuery {
                rotation,
                rho: delta,
                eps,
                tbox: &tbox,
                start: t,
                lifted: self.options.second_order_lifted,
                tighten: self.options.second_order_tighten,
            };
            // The sibling tier in this box first, and this step's certificate for the next
            // sibling (see `SecondSiblings`); not on small problems, whose prefilter
            // (`SMALL_PREFILTER`) is hardly larger than the hints and whose certificates make
            // worse hints than those of their full test (callgrind, golden 16 / 17: +1.4 / +3.1 %
            // instructions with both).
            let hand_on = !self.small_problem;
            let sibling = SecondQuery {
                tighten: false,
                ..query
            };
            if hand_on && self.sibling_tier(&sibling, siblings, counts) {
                return (tbox, true);
            }
            let pruned = test.test_lifted(&query, s, counts);
            if pruned && hand_on {
                s.lp_correspondences(&mut siblings.hints);
            }
            // The tightened box where the test kept the cube: the later tiers' box and the
            // children's.
            if let (false, Some(b)) = (pruned, s.tight) {
                tbox = b;
            }
            (tbox, pruned)
        })
    }

    /// The sibling tier ([`SecondSiblings`]): whether the second-order test of `query` over
    /// the correspondences of `siblings` (where it holds any) proves the cube infeasible; its
    /// certificate's correspondences replace them where it does.
    fn sibling_tier(
        &self,
        query: &SecondQuery,
        siblings: &mut SecondSiblings,
        counts: &mut SecondOrderCounts,
    ) -> bool {
        if siblings.hints.is_empty() {
            return false;
        }
        let pruned = SECOND_SIBLING.with(|s| {
            let s = &mut s.borrow_mut();
            let hints = siblings.hints.iter().map(|&k| (0.0, k as usize));
            self.second.choose(query.rotation, hints, s);
            let pruned = self.second.test_lifted(query, s, counts);
            if pruned {
                s.lp_correspondences(&mut siblings.hints);
            }
            pruned
        });
        siblings.tests += 1;
        siblings.pruned += pruned as u64;
        pruned
    }

    /// Whether the second-order test at `eps` in the valid translation box `tbox` proves the
    /// cube infeasible: first the sibling tier over `siblings` ([`SecondSiblings`]; where
    /// `prefilter`, or on a small problem: elsewhere the prefilter step ran it), on a large
    /// problem then (where `prefilter`) the test over the `second_order_prefilter`
    /// correspondences nearest to cutting the witness `t` (a subset: valid, weaker), then the
    /// middle tier's ([`MID_FACTOR`]), the full test only where those keep the cube, and where
    /// there is a middle tier only where `full` (any valid box is valid for each: all hold every
    /// feasible `t`). Each tier uses its own buffers; the certificate of the one that prunes
    /// goes to `siblings`.
    #[allow(clippy::too_many_arguments)]
    fn second_order_infeasible(
        &self,
        rotation: &Matrix3<f64>,
        delta: f64,
        eps: f64,
        tbox: &second_order::TranslationBox,
        t: &[f64; 3],
        lifted: bool,
        full: bool,
        prefilter: bool,
        counts: &mut SecondOrderCounts,
        after_mid: &mut Option<bool>,
        siblings: &mut SecondSiblings,
    ) -> bool {
        let query = SecondQuery {
            rotation,
            rho: delta,
            eps,
            tbox,
            start: t,
            lifted,
            tighten: false,
        };
        // The sibling tier first (unless the prefilter step before ran it: see
        // `prefilter_step`), then each tier that prunes hands its certificate's
        // correspondences to the next sibling (see `SecondSiblings`).
        if (prefilter || self.small_problem) && self.sibling_tier(&query, siblings, counts) {
            return true;
        }
        let mut tier = |test: &SecondOrder, s: &mut second_order::Scratch| {
            let pruned = test.test_lifted(&query, s, counts);
            if pruned {
                s.lp_correspondences(&mut siblings.hints);
            }
            pruned
        };
        if let (true, Some(pre)) = (prefilter, &self.second_pre) {
            if SECOND.with(|s| tier(pre, &mut s.borrow_mut())) {
                return true;
            }
        }
        if let Some(mid) = &self.second_mid {
            let pruned = SECOND_MID.with(|s| tier(mid, &mut s.borrow_mut()));
            if pruned || !full {
                return pruned;
            }
            let pruned = self.with_full_scratch(|s| tier(&self.second, s));
            *after_mid = Some(pruned);
            return pruned;
        }
        self.with_full_scratch(|s| tier(&self.second, s))
    }

    /// The largest cubes that get the second-order test: `second_order_half_side`, on small
    /// problems a [`SMALL_SECOND_ORDER_DIVISOR`]th of it, and there twice it in a `long`
    /// search with `second_order_tighten` (see [`LONG_SEARCH_CUBES`](super::bnb::LONG_SEARCH_CUBES); without the tightened
    /// boxes the earlier start costs more than it saves).
    fn second_half_side(&self, long: bool) -> f64 {
        let h = self.options.second_order_half_side;
        match (
            self.small_problem,
            long && self.options.second_order_tighten,
        ) {
            (true, true) => LONG_SECOND_ORDER_FACTOR * h,
            (true, false) => h / SMALL_SECOND_ORDER_DIVISOR,
            (false, _) => h,
        }
    }

    /// `f` with the buffers of the full second-order test: `SECOND_FULL` where a prefilter
    /// runs (in `SECOND`: each keeps its own chosen correspondences and rays), else `SECOND`.
    fn with_full_scratch<R>(&self, f: impl FnOnce(&mut second_order::Scratch) -> R) -> R {
        if self.second_pre.is_some() {
            SECOND_FULL.with(|s| f(&mut s.borrow_mut()))
        } else {
            SECOND.with(|s| f(&mut s.borrow_mut()))
        }
    }

    /// Chooses the correspondences of the tests after the prefilter from the lens residuals
    /// of the cube's full first-order test (`first`, at its witness: the lenses nearest to
    /// cutting it) instead of scoring every one again ([`SecondOrder::choose`]; any subset is
    /// valid, only weaker): the middle tier's, and the full test's where it runs (`full`, see
    /// `second_order_infeasible`) and uses fewer than all (`second_order_max_correspondences`).
    fn choose_after_prefilter(&self, rotation: &Matrix3<f64>, first: &Scratch, full: bool) {
        if let Some(mid) = &self.second_mid {
            SECOND_MID.with(|s| mid.choose(rotation, first.lens_values(), &mut s.borrow_mut()));
        }
        if (full || self.second_mid.is_none())
            && self.second.max_correspondences < self.problem.correspondences.len()
        {
            self.with_full_scratch(|s| self.second.choose(rotation, first.lens_values(), s));
        }
    }

    /// Whether the full second-order test follows the middle tier on `node` (whose
    /// [`Node::lp_seed`] is `hash`; `full_depths` as
    /// [`State::full_depths`](super::bnb::State::full_depths)) by the rule of
    /// [`FULL_PRUNE_RATE`]: at a depth decided for it, or a sampled cube of a depth still
    /// sampled. A depth not measured yet takes the decision of the deepest one above it. The
    /// decisions change between batches only, so the answer is the same for any number of
    /// threads.
    fn full_after_mid(full_depths: &[(bool, bool)], node: &Node, hash: u64) -> bool {
        let d = node.depth as usize;
        let (full, sampled) = match full_depths.get(d) {
            Some(&f) => f,
            None => (full_depths.last().is_some_and(|f| f.0), true),
        };
        full || (sampled && (hash >> 20).is_multiple_of(FULL_SAMPLE))
    }

    /// The level at which a cube kept at threshold `eps` with bound `lb` gets the second-order
    /// staged test, or `None` where its bound is within `SECOND_STAGE_GAP · eps` of `eps`:
    /// first `SECOND_STAGE · eps` (where `L ≥ 0.9 E` is reached first), then halfway from its
    /// bound to the threshold (bisection, one step per level).
    fn second_order_level(eps: f64, lb: f64) -> Option<f64> {
        let first = SECOND_STAGE * eps;
        if lb < first {
            Some(first)
        } else {
            (eps - lb > SECOND_STAGE_GAP * eps).then_some(0.5 * (lb + eps))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rule of [`FULL_PRUNE_RATE`]: a depth is decided by its own rate once measured on
    /// [`FULL_SAMPLES_MIN`] cubes, by the depth above before that (none above: not full), and
    /// is sampled until [`FULL_SAMPLES_ENOUGH`] cubes show a low rate.
    #[test]
    fn full_test_depths_follow_the_measured_prune_rate() {
        let d = full_depths(&[[0, 0], [10, 5], [3, 0], [10, 4], [64, 31], [70, 40], [2, 0]]);
        assert_eq!(
            d,
            vec![
                (false, true),  // nothing measured, none above
                (true, true),   // 5 of 10: at the rate
                (true, true),   // too few: the depth above's
                (false, true),  // 4 of 10: below
                (false, false), // 31 of 64: below, enough measured
                (true, true),   // 40 of 70
                (true, true),   // too few: the depth above's
            ]
        );
        assert!(full_depths(&[]).is_empty());
    }
}
