//! The branch-and-bound over the angle-axis ball (ALGORITHM.md §4).
//!
//! * Cubes covering `[−π, π]³` (a 4×4×4 grid) that meet the ball `|r| ≤ π` start the search.
//! * `U` is the best exact `E(R, t)` found, with its `(R, t)`; it is seeded from a prior rotation
//!   or the rotation of §5, polished locally, and improved from the centres of the most
//!   promising feasible cubes of every batch.
//! * A cube is discarded when its feasibility test ([`crate::feasibility`]) at `ε = U − tol` with
//!   `α = ε + √3 σ` is infeasible: no rotation in it can reach an error below `U − tol`.
//!   Otherwise, if its half-side is at most `second_order_half_side` (a quarter of it on small
//!   problems, [`SMALL_SECOND_ORDER_DIVISOR`]), the second-order test
//!   ([`crate::second_order`]) at the same `ε` may still discard it (both tests are valid, so
//!   either one failing discards the cube); else it is split into 8 (children outside the ball
//!   are dropped). On small problems a search that has visited [`LONG_SEARCH_CUBES`] cubes
//!   gives the second-order test to larger cubes (twice `second_order_half_side`).
//! * The translation box of a cube's second-order test (tightened where the test kept a cube
//!   whose box is wide, [`crate::second_order`]) goes to its children, which meet it with
//!   their own (`Node::tbox`): it holds every `t` of a rotation of the parent with error at
//!   most the parent's threshold, a superset of what a child's box must hold.
//! * On large problems (more than `coarse_max_correspondences`), cubes of more than
//!   `coarse_half_side` get the first-order test over a fixed subset (every k-th
//!   correspondence, [`CoarseSubset`]: a subset of the constraints, so still valid), and the
//!   second-order test first runs over the `second_order_prefilter` correspondences nearest
//!   to cutting the witness, the full one only where that keeps the cube. Measured on kuka_1
//!   (13,804 correspondences, 2 threads, `--tol 1e-2`, a loaded 2-core machine): 163 s before,
//!   87 s with the coarse test, 41 s with both (188,058 cubes); `--tol 1e-3` 476 s -> 113 s.
//!   The first-order test of a coarse cube costs O(N) once its hints no longer decide it, and
//!   at half-sides above 0.03 rad (δ ≥ 0.05 rad, far above the errors of real sets) the few
//!   lenses that discard a cube are as often in the subset.
//! * The cascade (issue 10): on those problems *every* cube gets the subsets' tests first —
//!   every k-th of at most `coarse_first_correspondences`, then of at most
//!   `coarse_max_correspondences`, each warm-started from the last one's witness — and the
//!   full first-order test only where they keep it (and it is of at most
//!   `coarse_half_side`); problems of more than `coarse_first_correspondences` but at most
//!   `coarse_max_correspondences` get the first subset's test before the full one at every
//!   level (same cubes to rounding, cheaper prunes): a subset that is infeasible proves the
//!   cube infeasible
//!   ([`CoarseSubset`]), and most cubes are pruned by a few lenses, found as well among
//!   fewer. A cube of the second-order test that the subsets keep gets the second-order
//!   prefilter next (its correspondences chosen from the largest subset's lens residuals,
//!   [`SecondOrder::choose`]), before the full first-order test, which costs more and prunes
//!   less there; where the full first-order test ran, its lens residuals choose them (no
//!   scoring of its own). Measured on kuka_1, 1 thread, `--tol 1e-3`: the 46,820 cubes of
//!   depth 5 took 36 s in full tests; with the cascade 8 s. On problems of at least
//!   `2 MID_FACTOR` times `second_order_prefilter` correspondences a middle tier of the
//!   second-order test follows the prefilter, and the full test runs only on cubes whose
//!   bound reaches `DEFER_STAGE` (see [`MID_FACTOR`]) and at the depths where it prunes most
//!   of the cubes the middle tier keeps ([`FULL_PRUNE_RATE`]). On the small problems (at most
//!   `second_order_prefilter` correspondences) a cube's hints are first tested alone over the
//!   full problem ([`HINT_STAGE_MAX_CORRESPONDENCES`]), and the second-order test has a
//!   prefilter of its own ([`SMALL_PREFILTER`]).
//! * Cubes are processed breadth-first in batches, the batch in parallel (rayon, a thread pool
//!   per call so the library is fork-safe; the siblings of a batch in order by one task,
//!   [`SIBLING_HINTS`]; the tasks by list scheduling, longest predicted first,
//!   [`pool::run_in_order`]); `U` is updated between batches, so every batch
//!   prunes with the newest `U`, and the result does not depend on the number of threads.
//!   Once more than `max_open_cubes` cubes are open, batches are taken from the newest children
//!   (depth-first) until the count falls back, which bounds the memory of any search.
//! * When no cube is left, `L = U − tol` is certified: since `U − max(abs_tol, rel_tol·U)` grows
//!   with `U`, every cube discarded earlier (at a larger `U`) was discarded at a threshold at
//!   least `L`. Cubes that reach the minimum size while feasible lower `L` to the largest `ε` at
//!   which their own test is infeasible.
//! * The bound at any moment (anytime `L`): every open cube carries the bound its ancestors
//!   proved, `lb` = the largest `ε` at which a test of the cube or of an ancestor was
//!   infeasible (a rotation of a child is a rotation of its parent, so the parent's bound holds
//!   for the child). Then `L = min(threshold, min over open cubes of lb)` is certified at every
//!   moment: a discarded cube was discarded at a threshold at least the current one, and every
//!   rotation is in a discarded or an open cube. The pruning test alone proves nothing about the
//!   cubes it keeps, so a kept cube is also tested at a staged level below the threshold, see
//!   [`Search::bound_level`]; the progress calls and every stop report the largest `L` so far.
//!   A first-order test cannot prove any positive bound for a cube whose uncertainty angle
//!   exceeds its error (on kuka_1, `E` = 0.0012 rad: until depth ~11), so a cube that the
//!   second-order test keeps is also tested by it at a staged level,
//!   [`Search::second_order_level`] (in the translation box of its pruning test, which holds
//!   every `t` of error at most the threshold, hence at any lower level). Neither staged test
//!   runs in the first [`STAGED_AFTER_CUBES`] cubes (a short search needs no anytime bound).
//! * Best-first on that bound, in two buckets ([`DEFER_STAGE`]): the children of a kept cube
//!   whose bound reaches `DEFER_STAGE` of the threshold wait until every other open cube is
//!   done, so the search spends no time refining cubes that do not hold `L` down until `L`
//!   has reached that stage. The deferred cubes are open cubes with their bounds (counted
//!   in `L`); the order depends on the cubes alone, so the answer is the same for any
//!   number of threads. Measured on kuka_1 at `--tol 1e-3`, 1 thread: `L ≥ 0.9 E` after
//!   34 s instead of 57 s (same cubes tested).
//! * The candidates for `U` chosen from one batch are probed while the next batch is tested
//!   (they read only the `U` of when they were chosen), not in a serial section between the
//!   two; the answer stays independent of the number of threads.
//!   A search stopped by a limit then bisects the cubes that hold `L` down, lowest first,
//!   within a budget of a tenth of the time limit (at most 5 s; none after a cancel).

use crate::error::errors_parallel;
use crate::feasibility::{Hints, Scratch, TestCounts, Tester, Verdict};
use crate::options::Options;
use crate::problem::Problem;
use crate::search::pool;
use crate::search::schedule::Schedule;
use crate::second_order::{self, SecondOrder, SecondOrderCounts, SecondQuery};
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
pub(crate) const BOUND_CUBES_MAX: usize = 4096;
/// Iterations of the local refinement of a new incumbent.
const POLISH_ITERATIONS: usize = 60;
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
/// No staged tests (first- or second-order) in the batches that start before this many cubes
/// have been visited. They only raise the anytime bound `L` (and order the open cubes); a
/// search that ends within these cubes certifies `L = U − tol` without them, and one stopped
/// by a limit bounds its open cubes one by one ([`Search::bound_cubes`]). They cost 9% of the
/// instructions of the golden cases (3,500-5,200 cubes, 40-75 ms), and on a longer search the
/// bound of every cube is due again at its next level, so it is lost for these cubes only.
/// The count is taken at the batch's start, so the schedule is the same for any number of
/// threads.
const STAGED_AFTER_CUBES: u64 = 8192;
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
const SMALL_SECOND_ORDER_DIVISOR: f64 = 4.0;
/// Batches that start after this many cubes have been visited give the second-order test on
/// small problems to cubes of up to [`LONG_SECOND_ORDER_FACTOR`] x `second_order_half_side`
/// (0.06 rad by default: depth 4 instead of 7). A search that long is in a cluster that the
/// first-order test does not thin (the README sample: 17,506 / 18,835 / 12,152 / 13,304 /
/// 14,728 cubes at depths 3-7), where the test pays in cubes through its tightened
/// translation boxes, which every descendant inherits (`Node::tbox`): the sample at `--tol
/// 0.01` 80,581 -> 46,822 cubes (-42%; depths 5-7 12,152 / 13,304 / 14,728 -> 2,721 / 1,784
/// / 1,920), for 3.85 -> 6.39 G instructions (+66%, callgrind, 1 thread; 2 threads, medians
/// of 5: 0.32 -> 0.46 s), at `--tol 1e-3` 47,190 cubes (the first-order test alone, before
/// issue 10, needed 1,548,637 at 0.01). Without the tightened boxes the same start gives
/// 68,963 cubes for 9.80 G, so it comes only with them (`second_order_tighten`). The short searches (the golden cases, 3,500-5,500 cubes;
/// CS_synthetic_2 / 3, 6,300-7,100) never get there and keep the start of
/// [`SMALL_SECOND_ORDER_DIVISOR`]: there the earlier start cost +40-55% instructions for
/// 7-12% fewer cubes. Larger problems keep theirs: on kuka_1 the start at 0.06 rad cost 5.1
/// -> 9.6 s at `--tol 1e-2` (176,007 -> 137,027 cubes; each test runs three tiers of
/// correspondences). The count is taken at the batch's start, so the schedule is the same for
/// any number of threads.
const LONG_SEARCH_CUBES: u64 = 16_384;
/// See [`LONG_SEARCH_CUBES`]: on small problems the test then starts at this times
/// `second_order_half_side` (0.03 rad at depth 5, i.e. 2.0: one level coarser, 56,261
/// cubes at 1.0 on the sample, 48,746 at 2.0).
const LONG_SECOND_ORDER_FACTOR: f64 = 2.0;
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
const HINT_STAGE_MAX_CORRESPONDENCES: usize = 256;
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
const SIBLING_HINTS: usize = 8;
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
const SMALL_PREFILTER: usize = 32;
/// The fewest correspondences, in multiples of [`SMALL_PREFILTER`], of a problem that gets
/// that prefilter (not measured below the golden cases' 160).
const SMALL_PREFILTER_MIN_FACTOR: usize = 4;
/// The first level of the second-order staged test, a fraction of the threshold
/// ([`Search::second_order_level`]). Above 0.9 by more than the default tolerance, so that
/// the bound it proves, `0.92 (1 − rel_tol) U`, is at least `0.9 E` (0.9 gave 0.8991 E).
const SECOND_STAGE: f64 = 0.92;
/// No second-order staged test where the bound is within this fraction of the threshold (the
/// search's own pruning closes that gap).
const SECOND_STAGE_GAP: f64 = 0.02;
/// Best-first on the proven bound, in two buckets: a kept cube whose bound is at least this
/// fraction of the threshold has its children deferred until every other open cube is done
/// (the level of the second-order staged test, so that the bound of every cube that passed
/// it defers it).
const DEFER_STAGE: f64 = SECOND_STAGE;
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
const MID_FACTOR: usize = 4;
/// Most cutting-plane rounds of a staged test (one that needs more proves nothing: it only
/// raises a bound).
const BOUND_ROUNDS: usize = 8;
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
/// kuka_3 (2,464) 0-5 % below depth 5. A pruned cube saves its children's tests, each at
/// least a middle tier's, so a rate above one half pays.
const FULL_PRUNE_RATE: f64 = 0.5;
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

/// A candidate for `U` from a feasible cube: its centre rotation, the test's witness and the
/// step of the polish.
struct Pending {
    rotation: Matrix3<f64>,
    warm: Option<[f64; 3]>,
    step: f64,
}

#[derive(Clone, Copy, Debug)]
struct Node {
    cube: Cube,
    depth: u32,
    /// A translation that was feasible for the parent (tried first).
    warm: Option<[f64; 3]>,
    /// The correspondences whose lenses the parent's test cut last (separated first).
    hints: Hints,
    /// The bound proven for the cube, radians: the largest `ε` at which the test of the cube or
    /// of an ancestor was infeasible (0 if none was): no rotation of the cube has `E < lb`.
    lb: f64,
    /// Its parent's number (the count of cubes visited before it; an initial cube: its own
    /// grid index from `u32::MAX` down): siblings share it ([`SIBLING_HINTS`]).
    family: u32,
    /// The translation box of the parent's second-order test (tightened where it kept the
    /// parent): it holds every `t` of a rotation of the parent, a superset of this cube, with
    /// error at most the parent's threshold, at least this cube's, so it is valid here.
    tbox: PackedBox,
    /// Wall seconds of the parent's test (0 for an initial cube): the predicted cost of this
    /// one's, which orders the batch's work ([`pool::longest_first`]) and nothing else.
    cost: f32,
}

/// A [`second_order::TranslationBox`] in single precision, rounded outwards (so it holds
/// whatever the box held), for the open-cube records; NaN sides for none.
#[derive(Clone, Copy, Debug)]
struct PackedBox {
    lo: [f32; 3],
    hi: [f32; 3],
}

impl PackedBox {
    const NONE: PackedBox = PackedBox {
        lo: [f32::NAN; 3],
        hi: [f32::NAN; 3],
    };

    fn pack(b: Option<&second_order::TranslationBox>) -> PackedBox {
        let Some(b) = b else {
            return PackedBox::NONE;
        };
        let down = |x: f64| {
            let f = x as f32;
            if f as f64 > x {
                f.next_down()
            } else {
                f
            }
        };
        let up = |x: f64| {
            let f = x as f32;
            if (f as f64) < x {
                f.next_up()
            } else {
                f
            }
        };
        PackedBox {
            lo: b.lo.map(down),
            hi: b.hi.map(up),
        }
    }

    fn unpack(&self) -> Option<second_order::TranslationBox> {
        (!self.lo[0].is_nan()).then(|| second_order::TranslationBox {
            lo: self.lo.map(f64::from),
            hi: self.hi.map(f64::from),
        })
    }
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

/// What the tests of one cube counted and how long they took (thread-seconds: the first-order
/// test, the second-order test, the staged test).
struct Work {
    counts: TestCounts,
    second: SecondOrderCounts,
    staged: bool,
    times: [f64; 3],
    /// CPU seconds of the cube's whole test (for the schedule model, [`Schedule`]).
    whole_s: f64,
    /// Wall seconds of the cube's whole test (its children's predicted cost, [`Node::cost`]).
    seconds: f64,
    /// Where the full second-order test followed the middle tier by the rule of
    /// [`FULL_PRUNE_RATE`] (not by the cube's bound): whether it pruned the cube.
    after_mid: Option<bool>,
}

// Transient (one per cube of a batch): the size of the feasible variant does not matter.
#[allow(clippy::large_enum_variant)]
enum Tested {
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
}

fn with_scratch<R>(f: impl FnOnce(&mut Scratch) -> R) -> R {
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
fn full_depths(after_mid: &[[u64; 2]]) -> Vec<(bool, bool)> {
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

/// `m[i]` = the least bound of `nodes[..=i]`.
fn prefix_min(nodes: &[Node]) -> Vec<f64> {
    nodes
        .iter()
        .scan(f64::INFINITY, |m, n| {
            *m = m.min(n.lb);
            Some(*m)
        })
        .collect()
}

/// `max(abs_tol, rel_tol · U)`.
fn tolerance(options: &Options, u: f64) -> f64 {
    options.abs_tol.max(options.rel_tol * u)
}

/// The largest `ε` in `[node.lb, hi]` (to a few bisection steps) at which the cube's test is
/// infeasible, or `node.lb`: a lower bound of `E` over the cube.
fn cube_lower_bound(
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
    let coarse: Vec<CoarseSubset> = coarse_sizes(options, problem.correspondences.len())
        .into_iter()
        .filter_map(|keep| CoarseSubset::new(problem, keep))
        .collect();
    Ok(pool.install(|| Search::new(problem, options, threads, &coarse).run()))
}

/// The sizes of the subsets of the cascade for a problem of `n` correspondences, ascending:
/// `coarse_first_correspondences` where fewer than `n` and than `coarse_max_correspondences`,
/// and `coarse_max_correspondences` where fewer than `n` (the coarse subset).
fn coarse_sizes(options: &Options, n: usize) -> Vec<usize> {
    let keep = options.coarse_max_correspondences;
    let first = options.coarse_first_correspondences;
    let mut sizes = Vec::new();
    if first < keep && first < n {
        sizes.push(first);
    }
    if keep < n {
        sizes.push(keep);
    }
    sizes
}

/// The correspondences of the coarse first-order test (option `coarse_half_side`): every
/// `k`-th, at most `coarse_max_correspondences`, as a problem of their own.
///
/// **Validity.** The test over a subset has a subset of the constraints of the full test: if
/// some `(R, t)` of the cube has error at most `ε` on every correspondence it has on those of
/// the subset too, so a cube the subset test discards holds no transform with `E ≤ ε`, the
/// same certificate as the full test's. A cube it keeps is only kept (split or tested again at
/// the next levels): keeping is always valid. Its witness is a start (for the children's
/// tests, the candidates for `U`, whose `E` is evaluated exactly), never a claim.
struct CoarseSubset {
    problem: Problem,
    /// Index in the full problem of each correspondence of the subset.
    full_of: Vec<u32>,
    /// Index in the subset of each correspondence of the full problem (`u32::MAX`: not in it).
    sub_of: Vec<u32>,
}

impl CoarseSubset {
    fn new(problem: &Problem, keep: usize) -> Option<CoarseSubset> {
        let n = problem.correspondences.len();
        if n <= keep {
            return None;
        }
        let stride = n.div_ceil(keep);
        let full_of: Vec<u32> = (0..n).step_by(stride).map(|k| k as u32).collect();
        let mut sub_of = vec![u32::MAX; n];
        for (i, &k) in full_of.iter().enumerate() {
            sub_of[k as usize] = i as u32;
        }
        let problem = Problem {
            motions: problem.motions.clone(),
            correspondences: full_of
                .iter()
                .map(|&k| problem.correspondences[k as usize])
                .collect(),
            prior_rotation: problem.prior_rotation,
        };
        Some(CoarseSubset {
            problem,
            full_of,
            sub_of,
        })
    }
}

/// The coarse test of a search: [`CoarseSubset`]'s tester and its renumbering.
struct Coarse<'a> {
    tester: Tester<'a>,
    full_of: &'a [u32],
    sub_of: &'a [u32],
}

struct Search<'a> {
    problem: &'a Problem,
    options: &'a Options,
    tester: Tester<'a>,
    /// The subsets' first-order tests of the cascade, smallest first (see `CoarseSubset`).
    coarse: Vec<Coarse<'a>>,
    /// Whether the problem has more than `coarse_max_correspondences` correspondences: its
    /// cubes of more than `coarse_half_side` get the subsets' tests alone.
    coarse_subset: bool,
    /// The tester of the staged tests (fewer cutting-plane rounds).
    bound_tester: Tester<'a>,
    /// The second-order test of the kept cubes of at most [`Search::second_half_side`].
    second: SecondOrder<'a>,
    /// Its first pass over a subset, on problems of more than `second_order_prefilter`, and
    /// over `SMALL_PREFILTER` on the smaller ones of at least `SMALL_PREFILTER_MIN_FACTOR`
    /// times that.
    second_pre: Option<SecondOrder<'a>>,
    /// Whether the cubes' first-order tests start with the hint stage over the full problem
    /// (see [`HINT_STAGE_MAX_CORRESPONDENCES`]).
    hint_stage: bool,
    /// Whether `second_pre` is the small problems' prefilter (`SMALL_PREFILTER`): where it
    /// keeps a cube, the full test forms its own translation box.
    small_pre: bool,
    /// At most `second_order_prefilter` correspondences (see [`SMALL_SECOND_ORDER_DIVISOR`]).
    small_problem: bool,
    /// Its second pass, over `MID_FACTOR` times as many, on problems of at least twice that.
    second_mid: Option<SecondOrder<'a>>,
    second_counts: SecondOrderCounts,
    stats: Stats,
    counts: TestCounts,
    best: Candidate,
    start: Instant,
    last_progress: Instant,
    /// The largest certified lower bound so far (every one is valid, so their maximum is).
    lower: f64,
    /// The thread-scaling model (`BBHEC_SCHEDULE`).
    schedule: Schedule,
    /// Per depth: the cubes that the middle tier kept and the full second-order test then
    /// tested by the rule of [`FULL_PRUNE_RATE`], and how many of them it pruned.
    after_mid: Vec<[u64; 2]>,
    /// Per depth, from the batches before this one: whether the full test follows the middle
    /// tier on every cube (`FULL_PRUNE_RATE`), and whether the depth is still sampled.
    full_depths: Vec<(bool, bool)>,
}

impl<'a> Search<'a> {
    fn new(
        problem: &'a Problem,
        options: &'a Options,
        threads: usize,
        coarse: &'a [CoarseSubset],
    ) -> Search<'a> {
        let scale = problem.translation_scale().max(1e-12);
        let t_max = options.max_translation.unwrap_or(10.0 * scale);
        let tester = Tester::new(
            problem,
            t_max,
            options.lp_margin * scale,
            options.max_cut_rounds,
        );
        let bound_tester = Tester::new(
            problem,
            t_max,
            options.lp_margin * scale,
            options.max_cut_rounds.min(BOUND_ROUNDS),
        );
        // The second-order test on at most `max_correspondences` correspondences.
        let second_order = |max_correspondences| {
            let mut so = SecondOrder::new(
                problem,
                t_max,
                options.lp_margin * scale,
                options.max_cut_rounds,
            );
            so.lifted = options.second_order_lifted;
            so.max_correspondences = max_correspondences;
            so.tighten = options.second_order_tighten;
            so
        };
        let second = second_order(options.second_order_max_correspondences);
        let n = problem.correspondences.len();
        // The small problems' prefilter (see `SMALL_PREFILTER`) where the other is not used.
        let small_pre = n <= options.second_order_prefilter
            && n >= SMALL_PREFILTER_MIN_FACTOR * SMALL_PREFILTER
            && SMALL_PREFILTER < options.second_order_max_correspondences;
        let second_pre = if small_pre {
            Some(second_order(SMALL_PREFILTER))
        } else {
            (n > options.second_order_prefilter
                && options.second_order_prefilter < options.second_order_max_correspondences)
                .then(|| second_order(options.second_order_prefilter))
        };
        let mid = options.second_order_prefilter.saturating_mul(MID_FACTOR);
        let second_mid = (second_pre.is_some()
            && n >= mid.saturating_mul(2)
            && mid < options.second_order_max_correspondences)
            .then(|| second_order(mid));
        let (r0, t0) = (Matrix3::identity(), Vector3::zeros());
        let e0 = crate::error::max_error(problem, &r0, &t0);
        let hint_stage = !coarse.is_empty() && n <= HINT_STAGE_MAX_CORRESPONDENCES;
        let coarse = coarse
            .iter()
            .map(|c| Coarse {
                tester: Tester::new(
                    &c.problem,
                    t_max,
                    options.lp_margin * scale,
                    options.max_cut_rounds,
                )
                .numbered(&c.full_of),
                full_of: &c.full_of,
                sub_of: &c.sub_of,
            })
            .collect();
        Search {
            problem,
            options,
            tester,
            coarse,
            coarse_subset: n > options.coarse_max_correspondences,
            bound_tester,
            second,
            second_pre,
            small_pre,
            small_problem: n <= options.second_order_prefilter,
            hint_stage,
            second_mid,
            second_counts: SecondOrderCounts::default(),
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
            lower: 0.0,
            schedule: Schedule::new(),
            after_mid: Vec::new(),
            full_depths: Vec::new(),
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

    /// The best translation at `rotation` below `u`, or `None` (the probe of a candidate; it
    /// reads nothing that changes during a batch, so it runs beside one).
    fn probe_candidate(&self, c: &Pending, u: f64) -> (Option<Candidate>, TestCounts) {
        let rel = self.options.rel_tol.max(1e-6);
        let mut counts = TestCounts::default();
        let target = u * (1.0 - rel / 2.0);
        let cand = with_scratch(|s| {
            probe(
                &self.tester,
                &c.rotation,
                target,
                rel / 4.0,
                c.warm,
                self.options.seed,
                s,
                &mut counts,
            )
        });
        (cand, counts)
    }

    /// Offers a probed candidate for `U`, and polishes it locally where it is the new best.
    fn accept(&mut self, cand: Option<Candidate>, step: f64) {
        if let Some(c) = cand {
            if self.offer(c) && self.options.polish {
                let cpu = self.schedule.now();
                let c = polish(
                    self.problem,
                    self.best,
                    step,
                    self.tester.t_max,
                    POLISH_ITERATIONS,
                    self.options.abs_tol,
                );
                self.schedule.polish(self.schedule.now() - cpu);
                self.offer(c);
            }
        }
    }

    /// Tests `batch` at `eps` (each cube by [`Search::test_node`]) and, beside it, probes the
    /// candidates `pending` below `u` (the `U` when they were chosen); offers those, then
    /// returns the batch's results. The probes of one batch's candidates run during the next batch instead of between the two, where
    /// they were a serial section (two probes per 256 cubes): every schedule probes the same
    /// candidates at the same `u`, so the answer still does not depend on the thread count.
    ///
    /// The items (each probe, and each family of siblings, tested in order by one task) are
    /// run by [`pool::run_in_order`]: probes first, then the families by their predicted cost
    /// (the seconds of their parent's test times their size), longest first.
    fn test_batch_probing(
        &mut self,
        batch: &[Node],
        eps: f64,
        pending: &[Pending],
        u: f64,
    ) -> Vec<(Tested, Work)> {
        // The staged tests only for batches after the first `STAGED_AFTER_CUBES` cubes.
        let staged_due = self.stats.cubes_visited >= STAGED_AFTER_CUBES;
        // Likewise the second-order test from larger cubes on small problems.
        let long = self.stats.cubes_visited >= LONG_SEARCH_CUBES;
        // Siblings (the children of one cube, consecutive in a batch) are tested in order by
        // one task, each hinted by the lenses that pruned the last one; families in parallel.
        let families: Vec<&[Node]> = batch.chunk_by(|a, b| a.family == b.family).collect();
        let np = pending.len();
        let costs: Vec<f64> = (0..np)
            .map(|_| f64::MAX)
            .chain(
                families
                    .iter()
                    .map(|f| f.iter().map(|n| n.cost as f64).sum()),
            )
            .collect();
        enum Done {
            Family(Vec<(Tested, Work)>),
            Probe(Option<Candidate>, TestCounts, f64),
        }
        let done = {
            let this = &*self;
            pool::run_in_order(&pool::longest_first(&costs), |i| {
                if i < np {
                    let cpu = this.schedule.now();
                    let (cand, counts) = this.probe_candidate(&pending[i], u);
                    Done::Probe(cand, counts, this.schedule.now() - cpu)
                } else {
                    let mut siblings = Hints::default();
                    Done::Family(
                        families[i - np]
                            .iter()
                            .map(|node| this.test_node(node, eps, staged_due, long, &mut siblings))
                            .collect(),
                    )
                }
            })
        };
        let mut probed = Vec::with_capacity(np);
        let mut results = Vec::with_capacity(batch.len());
        for d in done {
            match d {
                Done::Probe(cand, counts, s) => probed.push((cand, counts, s)),
                Done::Family(r) => results.extend(r),
            }
        }
        if self.schedule.on {
            // One item per family: its cubes are tested in order by one task.
            let mut items: Vec<f64> = Vec::new();
            for (i, (_, w)) in results.iter().enumerate() {
                match items.last_mut() {
                    Some(last) if i > 0 && batch[i].family == batch[i - 1].family => {
                        *last += w.whole_s
                    }
                    _ => items.push(w.whole_s),
                }
            }
            items.extend(probed.iter().map(|p| p.2));
            self.schedule.batch(&items);
        }
        for (c, (cand, counts, _)) in pending.iter().zip(probed) {
            self.counts += counts;
            self.accept(cand, c.step);
        }
        results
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
                    let cpu = self.schedule.now();
                    let c = polish(
                        self.problem,
                        self.best,
                        0.02,
                        self.tester.t_max,
                        POLISH_ITERATIONS,
                        self.options.abs_tol,
                    );
                    self.schedule.polish(self.schedule.now() - cpu);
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

    /// Raises the running bound to the one certified now: the threshold (every cube discarded
    /// so far was discarded at one at least as large), lowered to `open`, the least bound of
    /// the cubes open (and of the min-size ones). Called after every batch, so the bound is
    /// the same for any number of threads.
    fn raise_lower(&mut self, open: f64) {
        let l = self.threshold(self.best.error).max(0.0).min(open);
        self.lower = self.lower.max(l);
    }

    fn report(&mut self, frontier: usize, depth: u32) {
        if self.options.progress.is_none()
            || self.last_progress.elapsed().as_secs_f64() < self.options.progress_interval_s
        {
            return;
        }
        self.send(self.lower, frontier as u64, depth);
    }

    /// A progress call with bound `lower` and `frontier` cubes open.
    fn send(&mut self, lower: f64, frontier: u64, depth: u32) {
        let Some(cb) = &self.options.progress else {
            return;
        };
        self.last_progress = Instant::now();
        cb(&Progress {
            upper_bound: self.best.error,
            lower_bound: lower,
            cubes_visited: self.stats.cubes_visited,
            cubes_pruned: self.stats.cubes_pruned,
            frontier,
            depth,
            elapsed_s: self.elapsed(),
        });
    }

    /// The tests of one cube of a batch at threshold `eps` (see [`Search::test_batch_probing`]),
    /// and of a kept cube at its staged level ([`Search::bound_level`]) where that is due:
    /// `siblings` holds the correspondences whose lenses proved the last pruned sibling
    /// infeasible ([`SIBLING_HINTS`]), and is updated where this cube's first-order test
    /// prunes it.
    fn test_node(
        &self,
        node: &Node,
        eps: f64,
        staged_due: bool,
        long: bool,
        siblings: &mut Hints,
    ) -> (Tested, Work) {
        let seed = self.options.seed;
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
        let adaptive =
            !by_bound && second_order && self.second_mid.is_some() && self.full_after_mid(node);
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
                let scored = s.lens_values().map(|(v, k)| (v, c.full_of[k] as usize));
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
                (None, Some(tbox)) if staged_due => {
                    Self::second_order_level(eps, lb).map(|l| (l, tbox))
                }
                _ => None,
            };
            if let Some((level, tbox)) = level2 {
                staged = true;
                let before = clock.elapsed().as_secs_f64();
                let mut c = SecondOrderCounts::default();
                if self.second_order_infeasible(
                    &rotation, delta, level, &tbox, &t, false, full, true, &mut c, &mut None,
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
            test, rotation, delta, eps, t, scored, seed, inherited, counts,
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
            let pruned = test.test_lifted(&query, s, counts);
            // The tightened box where the test kept the cube: the later tiers' box and the
            // children's.
            if let (false, Some(b)) = (pruned, s.tight) {
                tbox = b;
            }
            (tbox, pruned)
        })
    }

    /// Whether the second-order test at `eps` in the valid translation box `tbox` proves the
    /// cube infeasible: on a large problem first (where `prefilter`) the test over the
    /// `second_order_prefilter` correspondences nearest to cutting the witness `t` (a subset:
    /// valid, weaker), then the middle tier's ([`MID_FACTOR`]), the full test only where those
    /// keep the cube, and where there is a middle tier only where `full` (any valid box is
    /// valid for each: all hold every feasible `t`).  Each tier uses its own buffers.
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
        let mut tier =
            |test: &SecondOrder, s: &mut second_order::Scratch| test.test_lifted(&query, s, counts);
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
    /// search with `second_order_tighten` (see [`LONG_SEARCH_CUBES`]; without the tightened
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

    /// Whether the full second-order test follows the middle tier on `node` by the rule of
    /// [`FULL_PRUNE_RATE`]: at a depth decided for it, or a sampled cube of a depth still
    /// sampled. A depth not measured yet takes the decision of the deepest one above it. The
    /// decisions change between batches only, so the answer is the same for any number of
    /// threads.
    fn full_after_mid(&self, node: &Node) -> bool {
        let d = node.depth as usize;
        let (full, sampled) = match self.full_depths.get(d) {
            Some(&f) => f,
            None => (self.full_depths.last().is_some_and(|f| f.0), true),
        };
        full || (sampled && (node.lp_seed(self.options.seed) >> 20).is_multiple_of(FULL_SAMPLE))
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

    /// Lower bounds of the cubes in `nodes` (in parallel), each below `hi`; cubes not reached
    /// within `budget_s` seconds keep the bound they carry.
    fn bound_cubes(&mut self, nodes: &[Node], hi: f64, budget_s: f64) -> f64 {
        let seed = self.options.seed;
        let tester = &self.tester;
        let start = Instant::now();
        let results: Vec<(f64, TestCounts)> = nodes
            .par_iter()
            .map(|n| {
                let mut c = TestCounts::default();
                if n.lb >= hi || start.elapsed().as_secs_f64() > budget_s {
                    return (n.lb.min(hi), c);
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
            .enumerate()
            .map(|(i, cube)| Node {
                cube,
                depth: 0,
                warm: None,
                hints: Hints::default(),
                lb: 0.0,
                family: u32::MAX - i as u32,
                tbox: PackedBox::NONE,
                cost: 0.0,
            })
            .collect();
        frontier.reverse(); // popped from the back in grid order

        // The least bound of frontier[..=i] (the frontier is consumed from the back), of the
        // children made at this level, and of the min-size cubes: the anytime bound in O(1).
        let mut frontier_min = prefix_min(&frontier);
        let mut next_min = f64::INFINITY;
        let mut min_size_min = f64::INFINITY;
        let mut next: Vec<Node> = Vec::new();
        // Kept cubes whose bound already reaches `DEFER_STAGE` of the threshold: tested after
        // every other cube (see `DEFER_STAGE`), with their least bound.
        let mut deferred: Vec<Node> = Vec::new();
        let mut deferred_min = f64::INFINITY;
        let mut defer = self.options.target_error.is_none();
        let mut min_size: Vec<Node> = Vec::new();
        // Min-size cubes found (all of them) and the least bound of those not kept.
        let mut min_size_count = 0u64;
        let mut min_size_cap = f64::INFINITY;
        let mut depth = 0u32;
        let mut stopped: Option<Status> = None;
        // The candidates for `U` chosen from the last batch, and the `U` they are probed below.
        let mut pending: Vec<Pending> = Vec::new();
        let mut pending_u = self.best.error;
        loop {
            if frontier.is_empty() && next.is_empty() && !deferred.is_empty() {
                // Every other cube is done: the deferred ones now, shallowest first and in
                // the order they were made (the frontier is taken from the back).
                defer = false;
                frontier = std::mem::take(&mut deferred);
                frontier.reverse();
                frontier.sort_by_key(|n| std::cmp::Reverse(n.depth));
                depth = frontier.last().map_or(depth, |n| n.depth);
                frontier_min = prefix_min(&frontier);
                deferred_min = f64::INFINITY;
            }
            if frontier.is_empty() {
                if next.is_empty() {
                    break;
                }
                next.reverse();
                if std::env::var_os("BBHEC_DEBUG").is_some() {
                    eprintln!(
                        "depth {depth} done: {} children, U = {:.6}°, visited {} t={:.4} full after mid {:?}",
                        next.len(),
                        self.best.error.to_degrees(),
                        self.stats.cubes_visited,
                        self.elapsed(),
                        self.after_mid
                    );
                }
                std::mem::swap(&mut frontier, &mut next);
                frontier_min = prefix_min(&frontier);
                next_min = f64::INFINITY;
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
                self.stats.cubes_pruned += (frontier.len() + next.len() + deferred.len()) as u64;
                frontier.clear();
                next.clear();
                deferred.clear();
                break;
            }
            // Breadth-first while the open cubes fit the budget; beyond it the newest children
            // are taken first (depth-first), which prunes or splits them before more of the
            // level is opened, so the open cubes stay near the budget.
            // (Issue 10 item 5: the default budget keeps a search of any length under 1 GB; the
            // schedule depends on the cubes alone, so the answer is the same for any number of
            // threads.)
            let budget = self.options.max_open_cubes;
            let source =
                if frontier.len() + next.len() + deferred.len() > budget && !next.is_empty() {
                    self.stats.depth_first_batches += 1;
                    &mut next
                } else {
                    &mut frontier
                };
            let take = source.len().min(BATCH);
            let batch: Vec<Node> = source
                .split_off(source.len() - take)
                .into_iter()
                .rev()
                .collect();
            let results = self.test_batch_probing(&batch, eps, &pending, pending_u);
            // (key, index, witness): the cubes whose centres are candidates for `U`.
            let mut feasible: Vec<(f64, usize, [f64; 3])> = Vec::new();
            for (i, (tested, work)) in results.into_iter().enumerate() {
                self.counts += work.counts;
                self.second_counts += work.second;
                self.stats.cubes_visited += 1;
                self.stats.staged_tests += work.staged as u64;
                self.stats.first_order_s += work.times[0];
                self.stats.second_order_s += work.times[1];
                self.stats.staged_s += work.times[2];
                let node = batch[i];
                if let Some(pruned) = work.after_mid {
                    let d = node.depth as usize;
                    if self.after_mid.len() <= d {
                        self.after_mid.resize(d + 1, [0, 0]);
                    }
                    self.after_mid[d][0] += 1;
                    self.after_mid[d][1] += pruned as u64;
                }
                // (Truncated: only consecutive siblings are compared.)
                let number = self.stats.cubes_visited as u32;
                self.stats.max_depth = self.stats.max_depth.max(node.depth);
                let d = node.depth as usize;
                if self.stats.cubes_per_depth.len() <= d {
                    self.stats.cubes_per_depth.resize(d + 1, 0);
                }
                self.stats.cubes_per_depth[d] += 1;
                match tested {
                    Tested::Pruned => self.stats.cubes_pruned += 1,
                    Tested::Feasible {
                        t,
                        residual,
                        hints,
                        lb,
                        better,
                        tbox,
                    } => {
                        // A centre whose staged test was feasible fits below the threshold:
                        // those come first.
                        match better {
                            Some(tb) => feasible.push((f64::NEG_INFINITY, i, tb)),
                            None => feasible.push((residual, i, t)),
                        }
                        if node.cube.half_side <= self.options.min_half_side {
                            min_size_min = min_size_min.min(lb);
                            min_size_count += 1;
                            min_size.push(Node {
                                warm: Some(t),
                                hints,
                                lb,
                                ..node
                            });
                            if min_size.len() >= 2 * BOUND_CUBES_MAX {
                                // Only the lowest are bounded at the end: the others cap the
                                // bound at theirs (memory stays bounded on a long search).
                                min_size.sort_by(|a, b| a.lb.total_cmp(&b.lb));
                                let dropped = min_size.split_off(BOUND_CUBES_MAX);
                                min_size_cap = min_size_cap.min(dropped[0].lb);
                            }
                        } else {
                            let late = defer && lb >= DEFER_STAGE * eps;
                            let (dest, dest_min) = if late {
                                (&mut deferred, &mut deferred_min)
                            } else {
                                (&mut next, &mut next_min)
                            };
                            *dest_min = dest_min.min(lb);
                            for cube in node.cube.children() {
                                if cube.meets_ball() {
                                    dest.push(Node {
                                        cube,
                                        depth: node.depth + 1,
                                        warm: Some(t),
                                        hints,
                                        lb,
                                        family: number,
                                        tbox: PackedBox::pack(tbox.as_ref()),
                                        cost: work.seconds as f32,
                                    });
                                }
                            }
                        }
                    }
                }
            }
            self.full_depths = full_depths(&self.after_mid);
            // Candidates: the centres of the most deeply feasible cubes.
            // (Probed during the next batch, below the `U` of now.)
            feasible.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            pending.clear();
            pending.extend(
                feasible
                    .iter()
                    .take(CANDIDATES_PER_BATCH)
                    .map(|&(_, i, t)| Pending {
                        rotation: batch[i].cube.centre_rotation(),
                        warm: Some(t),
                        step: batch[i].cube.half_side.min(0.05),
                    }),
            );
            pending_u = self.best.error;
            // (`next_min` is the least bound of every child pushed this level, also of those
            // already taken depth-first: a lower bound of those left, so still certified.)
            let open = frontier
                .len()
                .checked_sub(1)
                .map_or(f64::INFINITY, |i| frontier_min[i]);
            self.raise_lower(open.min(next_min).min(min_size_min).min(deferred_min));
            self.report(frontier.len() + next.len() + deferred.len(), depth);
        }
        // The last batch's candidates (unless cancelled: that returns at once).
        if !matches!(stopped, Some(Status::Cancelled)) {
            for c in std::mem::take(&mut pending) {
                let (cand, counts) = self.probe_candidate(&c, pending_u);
                self.counts += counts;
                self.accept(cand, c.step);
            }
        }
        let u = self.best.error;
        let tol = tolerance(self.options, u);
        // Every cube discarded was discarded at a threshold at least the final one; the cubes
        // left open (a stop) and those of the minimum size lower it to their bounds.
        let mut left: Vec<Node> = frontier;
        left.extend(next);
        left.extend(deferred);
        let mut lower = self.threshold(u).max(0.0);
        self.stats.min_size_cubes = min_size_count;
        // The cubes that hold the bound down: the min-size ones and, after a stop (not a
        // cancel, which returns at once, nor a reached target), the open ones below it. The
        // lowest (at most `BOUND_CUBES_MAX`) are bounded one by one within a time budget (a
        // tenth of the time limit, at most 5 s); the others keep the bound they inherited and
        // cap the result.
        let settle = !matches!(stopped, Some(Status::Cancelled | Status::TargetReached));
        let mut low: Vec<Node> = min_size;
        if stopped.is_some() {
            low.extend(left.iter().filter(|n| n.lb < lower).copied());
        }
        let mut cap = lower.min(min_size_cap);
        if settle && !low.is_empty() {
            let budget = self
                .options
                .time_limit_s
                .map_or(5.0, |t| (0.1 * t).min(5.0));
            low.sort_by(|a, b| a.lb.total_cmp(&b.lb));
            let (head, tail) = low.split_at(low.len().min(BOUND_CUBES_MAX));
            // The cubes not bounded cap the bound: bound only where that can raise it.
            cap = tail.first().map_or(cap, |n| n.lb.min(cap));
            lower = if cap > head[0].lb {
                self.bound_cubes(head, cap, budget)
            } else {
                head[0].lb
            };
        } else {
            lower = low.iter().fold(cap, |l, n| l.min(n.lb));
        }
        // Earlier bounds stay valid: never report less than one already reported.
        lower = lower.max(self.lower);
        self.lower = lower;
        let status = match stopped {
            Some(s) => s,
            None if self.options.target_error.is_some_and(|t| lower >= t) => {
                Status::TargetUnreachable
            }
            None if u - lower <= tol * (1.0 + 1e-12) => Status::Optimal,
            None => Status::ResolutionLimit,
        };
        self.send(lower.min(self.best.error), left.len() as u64, depth);
        self.finish(lower, tol, status)
    }

    fn finish(mut self, lower: f64, tol: f64, status: Status) -> Solution {
        let best = self.best;
        let errs = errors_parallel(self.problem, &best.rotation, &best.translation);
        let e = errs.iter().copied().fold(0.0, f64::max);
        let support: Vec<usize> = (0..errs.len())
            .filter(|&k| errs[k] >= e - (1e-9 * e).max(1e-12))
            .collect();
        self.stats.lps = self.counts.lps;
        self.stats.cut_rounds = self.counts.cut_rounds;
        self.stats.witness_hits = self.counts.witness_hits;
        self.stats.second_order_tests = self.second_counts.tests;
        self.stats.second_order_pruned = self.second_counts.pruned;
        self.stats.second_order_lps = self.second_counts.lps;
        self.stats.wall_time_s = self.elapsed();
        self.schedule.print();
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::max_error;
    use crate::feasibility::Scratch;
    use crate::testutil::{synth, Rng, Synth};

    /// The coarse test (a fixed subset of the correspondences) and the smaller first subset of
    /// the cascade keep every cube that holds a transform of error at most `ε` (10⁵ random
    /// cubes around the true rotation of random problems, at `ε = E(X_true)`, each tested by
    /// both, the second warm-started from the first's witness), and the renumbering is
    /// consistent.
    #[test]
    fn coarse_subset_test_keeps_every_cube_that_holds_a_solution() {
        let mut rng = Rng::new(31);
        let (mut tested, mut pruned_low) = (0usize, 0usize);
        let mut s = Scratch::default();
        let mut counts = TestCounts::default();
        for seed in 0..20u64 {
            let (problem, rx, tx) = synth(&Synth {
                seed,
                motions: 3 + (seed as usize % 5),
                points: 40,
                noise_px: 0.5 + (seed % 3) as f64,
                outliers: if seed % 4 == 3 { 0.05 } else { 0.0 },
                ..Default::default()
            });
            let e = max_error(&problem, &rx, &tx);
            let options = Options {
                coarse_max_correspondences: 5 + seed as usize,
                ..Default::default()
            };
            let c =
                CoarseSubset::new(&problem, options.coarse_max_correspondences).expect("a subset");
            assert!(c.problem.correspondences.len() <= options.coarse_max_correspondences);
            for (i, &k) in c.full_of.iter().enumerate() {
                assert_eq!(c.sub_of[k as usize], i as u32);
                assert_eq!(
                    c.problem.correspondences[i].ray_i,
                    problem.correspondences[k as usize].ray_i
                );
            }
            let scale = problem.translation_scale();
            let tester = Tester::new(&c.problem, 10.0 * scale, 1e-9 * scale, 50);
            let first = CoarseSubset::new(&problem, 2 + seed as usize % 4).expect("a subset");
            let first_tester = Tester::new(&first.problem, 10.0 * scale, 1e-9 * scale, 50);
            let r = crate::so3::log(&rx);
            for trial in 0..5000 {
                let sigma = [0.5, 0.1, 0.03, 3e-3, 1e-4][trial % 5];
                let cube = Cube {
                    centre: std::array::from_fn(|i| r[i] + rng.uniform(-sigma, sigma)),
                    half_side: sigma,
                };
                let rc = cube.centre_rotation();
                let delta = cube.uncertainty_angle();
                let v = first_tester.test(&rc, e + delta, None, trial as u64, &mut s, &mut counts);
                let Verdict::Feasible { t: warm, .. } = v else {
                    panic!("seed {seed} trial {trial}: the first subset pruned E = {e}");
                };
                let v = tester.test(
                    &rc,
                    e + delta,
                    Some(warm),
                    trial as u64,
                    &mut s,
                    &mut counts,
                );
                assert!(
                    v.is_feasible(),
                    "seed {seed} trial {trial}: a cube holding E = {e} pruned (σ = {sigma})"
                );
                tested += 1;
                pruned_low += !tester
                    .test(&rc, 0.2 * e, None, 1, &mut s, &mut counts)
                    .is_feasible() as usize;
            }
        }
        eprintln!("{tested} kept, {pruned_low} centres pruned at ε = E/5 (no δ)");
        assert!(tested >= 100_000);
        assert!(pruned_low > 1000, "only {pruned_low} pruned at E/5");
    }

    /// A search with the coarse subset test and the second-order prefilter certifies the same
    /// optimum (within the tolerances) as one without, and gives the same answer with one and
    /// two threads.
    #[test]
    fn coarse_test_and_prefilter_keep_the_certificate() {
        let (problem, rx, tx) = synth(&Synth {
            seed: 12,
            motions: 6,
            points: 60,
            noise_px: 1.0,
            ..Default::default()
        });
        let e_true = max_error(&problem, &rx, &tx);
        let o = |threads, on: bool| Options {
            rel_tol: 1e-2,
            threads,
            coarse_half_side: if on { 0.05 } else { 0.03 },
            coarse_max_correspondences: if on { 40 } else { 1 << 20 },
            coarse_first_correspondences: 12,
            second_order_prefilter: if on { 24 } else { 1 << 20 },
            ..Default::default()
        };
        let plain = solve(&problem, &o(1, false)).unwrap();
        let one = solve(&problem, &o(1, true)).unwrap();
        let two = solve(&problem, &o(2, true)).unwrap();
        for s in [&plain, &one, &two] {
            assert_eq!(s.status, Status::Optimal);
            assert!(s.lower_bound <= s.error && s.error <= s.lower_bound + s.tolerance * 1.000001);
            assert!(s.lower_bound <= e_true + 1e-12);
        }
        assert!(one.lower_bound <= plain.error + 1e-12 && plain.lower_bound <= one.error + 1e-12);
        assert_eq!(one.error, two.error);
        assert_eq!(one.lower_bound, two.lower_bound);
        assert_eq!(one.stats.cubes_visited, two.stats.cubes_visited);
        assert_eq!(one.rotation, two.rotation);
    }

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

    /// The memory budget of [`crate::Options::max_open_cubes`] assumes 240 bytes per open cube
    /// (its record).
    #[test]
    fn open_cube_record_fits_the_budget() {
        let size = std::mem::size_of::<Node>();
        eprintln!("open cube record: {size} bytes");
        assert!(size <= 240, "{size} bytes");
    }

    /// A packed translation box holds whatever the box held (rounded outwards to single
    /// precision), and no box packs to none.
    #[test]
    fn packed_boxes_round_outwards() {
        let mut rng = crate::testutil::Rng::new(7);
        assert!(PackedBox::pack(None).unpack().is_none());
        for trial in 0..20_000 {
            let scale = [1e-9, 1e-3, 1.0, 37.0, 1e4][trial % 5];
            let a: [f64; 3] = std::array::from_fn(|_| rng.uniform(-1.0, 1.0) * scale);
            let b: [f64; 3] = std::array::from_fn(|i| a[i] + rng.uniform(0.0, 1.0) * scale);
            let exact = second_order::TranslationBox { lo: a, hi: b };
            let packed = PackedBox::pack(Some(&exact)).unpack().expect("a box");
            for i in 0..3 {
                assert!(
                    packed.lo[i] <= a[i] && packed.hi[i] >= b[i],
                    "trial {trial}"
                );
                assert!(packed.lo[i] >= a[i] - 1e-6 * scale.max(a[i].abs()));
            }
        }
    }
}
