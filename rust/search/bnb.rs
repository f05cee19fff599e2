//! The branch-and-bound over the angle-axis ball (ALGORITHM.md §4).
//!
//! * Cubes covering `[−π, π]³` (a 4×4×4 grid) that meet the ball `|r| ≤ π` start the search.
//! * `U` is the best exact `E(R, t)` found, with its `(R, t)`; it is seeded from a prior rotation
//!   or the rotation of §5, polished locally, and improved from the centres of the most
//!   promising feasible cubes of every batch.
//! * A cube is discarded when its feasibility test ([`crate::feasibility`]) at `ε = U − tol` with
//!   `α = ε + √3 σ` is infeasible: no rotation in it can reach an error below `U − tol`.
//!   Otherwise, if its half-side is at most `second_order_half_side` (a quarter of it on small
//!   problems, [`SMALL_SECOND_ORDER_DIVISOR`](super::cube_test::SMALL_SECOND_ORDER_DIVISOR)), the second-order test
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
//!   of the cubes the middle tier keeps ([`FULL_PRUNE_RATE`](super::cube_test::FULL_PRUNE_RATE)). On the small problems (at most
//!   `second_order_prefilter` correspondences) a cube's hints are first tested alone over the
//!   full problem ([`HINT_STAGE_MAX_CORRESPONDENCES`]), and the second-order test has a
//!   prefilter of its own ([`SMALL_PREFILTER`]).
//! * Cubes are processed breadth-first in batches, the batch in parallel (rayon, a thread pool
//!   per call so the library is fork-safe; the siblings of a batch in order by one task,
//!   [`SIBLING_HINTS`](super::cube_test::SIBLING_HINTS); the tasks longest predicted first).
//!   The batches are pipelined ([`super::pipeline`]): the next batch is queued before the
//!   one in flight is landed, so it prunes with the `U` (and the hints) of the batch landed
//!   before that one; `U` and everything else a batch reads are updated as each batch is
//!   landed, in order, so the result does not depend on the number of threads. A level of
//!   fewer than two batches' cubes is taken in two halves ([`level_batch`]), and once its
//!   frontier is taken, the next level starts from the children landed so far (those of the
//!   batch in flight join the level after), so the pipeline drains only at the deferred
//!   cubes, a stop and the end.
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
//! * The candidates for `U` chosen from one batch are probed with the batch queued next
//!   (they read only the `U` of when they were chosen), not in a serial section between the
//!   two; the answer stays independent of the number of threads.
//!   A search stopped by a limit then bisects the cubes that hold `L` down, lowest first,
//!   within a budget of a tenth of the time limit (at most 5 s; none after a cancel).

use super::coarse::{coarse_sizes, Coarse, CoarseSubset};
use super::cube_test::{
    cube_lower_bound, full_depths, with_scratch, SecondSiblings, Tested, Work, BOUND_ROUNDS,
    DEFER_STAGE, HINT_STAGE_MAX_CORRESPONDENCES, MID_FACTOR, SMALL_PREFILTER,
    SMALL_PREFILTER_MIN_FACTOR,
};
use super::node::{prefix_min, Node, PackedBox, Pending};
use crate::error::errors_parallel;
use crate::feasibility::{Hints, TestCounts, Tester};
use crate::options::Options;
use crate::problem::Problem;
use crate::search::pipeline::{longest_first, Job, Queue, Slots};
use crate::search::schedule::Schedule;
use crate::second_order::{SecondOrder, SecondOrderCounts};
use crate::seed::seed_rotation;
use crate::so3::initial_cubes;
use crate::solution::{Progress, Solution, Stats, Status};
use crate::upper::{best_translation, polish, polish_seed, probe, Candidate};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Instant;

/// Cubes tested between two updates of `U` (and progress, limit and cancel checks).
const BATCH: usize = 256;
/// Feasible cubes of a batch whose centres are evaluated as candidates.
const CANDIDATES_PER_BATCH: usize = 2;
/// Most cubes left by a limit that are bounded one by one.
pub(crate) const BOUND_CUBES_MAX: usize = 4096;
/// Iterations of the local refinement of a new incumbent.
const POLISH_ITERATIONS: usize = 60;
/// No staged tests (first- or second-order) in the batches that start before this many cubes
/// have been visited. They only raise the anytime bound `L` (and order the open cubes); a
/// search that ends within these cubes certifies `L = U − tol` without them, and one stopped
/// by a limit bounds its open cubes one by one ([`Search::bound_cubes`]). They cost 9% of the
/// instructions of the golden cases (3,500-5,200 cubes, 40-75 ms), and on a longer search the
/// bound of every cube is due again at its next level, so it is lost for these cubes only.
/// The count is taken at the batch's start, so the schedule is the same for any number of
/// threads.
const STAGED_AFTER_CUBES: u64 = 8192;
/// Batches that start after this many cubes have been visited give the second-order test on
/// small problems to cubes of up to [`LONG_SECOND_ORDER_FACTOR`](super::cube_test::LONG_SECOND_ORDER_FACTOR) x `second_order_half_side`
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
/// [`SMALL_SECOND_ORDER_DIVISOR`](super::cube_test::SMALL_SECOND_ORDER_DIVISOR): there the earlier start cost +40-55% instructions for
/// 7-12% fewer cubes. Larger problems keep theirs: on kuka_1 the start at 0.06 rad cost 5.1
/// -> 9.6 s at `--tol 1e-2` (176,007 -> 137,027 cubes; each test runs three tiers of
/// correspondences). The count is taken at the batch's start, so the schedule is the same for
/// any number of threads.
pub(super) const LONG_SEARCH_CUBES: u64 = 16_384;
/// The cubes per batch of a level of `n` cubes: `BATCH`, or half the level where it holds fewer
/// than two batches' cubes, so that every level has at least two batches and the pipeline
/// queues the next level's first batch (the children of the level's first half) beside the
/// level's last ([`super::pipeline`]).
pub(super) fn level_batch(n: usize) -> usize {
    if n < 2 * BATCH {
        n.div_ceil(2).max(1)
    } else {
        BATCH
    }
}

/// `max(abs_tol, rel_tol · U)`.
fn tolerance(options: &Options, u: f64) -> f64 {
    options.abs_tol.max(options.rel_tol * u)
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
    Ok(pool.install(|| {
        let (search, state) = Search::new(problem, options, threads, &coarse);
        search.run(state)
    }))
}

pub(super) struct Search<'a> {
    pub(super) problem: &'a Problem,
    pub(super) options: &'a Options,
    pub(super) tester: Tester<'a>,
    /// The subsets' first-order tests of the cascade, smallest first (see `CoarseSubset`).
    pub(super) coarse: Vec<Coarse<'a>>,
    /// Whether the problem has more than `coarse_max_correspondences` correspondences: its
    /// cubes of more than `coarse_half_side` get the subsets' tests alone.
    pub(super) coarse_subset: bool,
    /// The tester of the staged tests (fewer cutting-plane rounds).
    pub(super) bound_tester: Tester<'a>,
    /// The second-order test of the kept cubes of at most [`Search::second_half_side`].
    pub(super) second: SecondOrder<'a>,
    /// Its first pass over a subset, on problems of more than `second_order_prefilter`, and
    /// over `SMALL_PREFILTER` on the smaller ones of at least `SMALL_PREFILTER_MIN_FACTOR`
    /// times that.
    pub(super) second_pre: Option<SecondOrder<'a>>,
    /// Whether the cubes' first-order tests start with the hint stage over the full problem
    /// (see [`HINT_STAGE_MAX_CORRESPONDENCES`]).
    pub(super) hint_stage: bool,
    /// Whether `second_pre` is the small problems' prefilter (`SMALL_PREFILTER`): where it
    /// keeps a cube, the full test forms its own translation box.
    pub(super) small_pre: bool,
    /// At most `second_order_prefilter` correspondences (see [`SMALL_SECOND_ORDER_DIVISOR`](super::cube_test::SMALL_SECOND_ORDER_DIVISOR)).
    pub(super) small_problem: bool,
    /// Its second pass, over `MID_FACTOR` times as many, on problems of at least twice that.
    pub(super) second_mid: Option<SecondOrder<'a>>,
    pub(super) start: Instant,
    /// The thread-scaling model (`BBHEC_SCHEDULE`).
    pub(super) schedule: Schedule,
}

/// What the search changes as it goes (kept apart from [`Search`], which the workers read
/// while the search's thread updates this between batches, [`super::pipeline`]).
pub(super) struct State {
    pub(super) second_counts: SecondOrderCounts,
    pub(super) stats: Stats,
    pub(super) counts: TestCounts,
    pub(super) best: Candidate,
    pub(super) last_progress: Instant,
    /// The largest certified lower bound so far (every one is valid, so their maximum is).
    pub(super) lower: f64,
    /// Per depth: the cubes that the middle tier kept and the full second-order test then
    /// tested by the rule of [`FULL_PRUNE_RATE`](super::cube_test::FULL_PRUNE_RATE), and how many of them it pruned.
    pub(super) after_mid: Vec<[u64; 2]>,
    /// The second-order certificate that the last family of the last batch handed on (the one
    /// of the highest index that had one; see `SecondSiblings`): every family of the next batch
    /// starts from it, so that the first sibling of a family has hints too, and the schedule
    /// still depends on the batches alone. Callgrind, 1 thread, `--tol 1e-2`: kuka_1 39.77 ->
    /// 37.33 G instructions, koide_calib_a 13.71 -> 13.48 G, CS_synthetic_1 11.11 -> 10.36 G,
    /// RWHE-Calib's kuka_2 203.8 -> 198.9 G; not on small problems (the README sample 6.31 ->
    /// 6.40 G, golden 16 / 9 +0.5 / +0.3 %). (With the pipeline, the batch queued before the
    /// last one was landed starts from the certificate of the one landed before.)
    pub(super) batch_hints: Vec<u32>,
    /// Per depth, from the batches landed before this one was queued: whether the full test
    /// follows the middle tier on every cube (`FULL_PRUNE_RATE`), and whether the depth is
    /// still sampled.
    pub(super) full_depths: Vec<(bool, bool)>,
}

/// A batch queued for its tests ([`Search::launch`]) with everything they read, and its results.
pub(super) struct Flight<'s, 'a> {
    search: &'s Search<'a>,
    /// The results by item: the probes, then the families.
    slots: Slots<Done>,
    batch: Vec<Node>,
    /// The families of siblings: ranges of `batch`.
    families: Vec<std::ops::Range<usize>>,
    /// The threshold of the tests.
    eps: f64,
    /// The candidates for `U` probed beside the tests, and the `U` below which they are.
    pending: Vec<Pending>,
    u: f64,
    /// Whether the staged tests are due (see `STAGED_AFTER_CUBES`), and the second-order test
    /// from larger cubes on small problems (`LONG_SEARCH_CUBES`).
    staged_due: bool,
    long: bool,
    /// `State::batch_hints` and `State::full_depths` when the batch was queued.
    hints: Vec<u32>,
    full_depths: Vec<(bool, bool)>,
    /// The least bound of the batch's cubes (open until the batch is landed).
    lb: f64,
    /// The order in which its items were queued (probes first, then the families longest
    /// predicted first).
    order: Vec<usize>,
}

/// The result of one item of a batch.
enum Done {
    Family(Vec<(Tested, Work)>, Vec<u32>),
    Probe(Option<Candidate>, TestCounts, f64),
}

impl Job for Flight<'_, '_> {
    fn run(&self, i: usize) {
        self.slots.put_with(i, || self.search.run_item(self, i));
    }
}

impl State {
    fn offer(&mut self, c: Candidate) -> bool {
        if c.error < self.best.error {
            self.best = c;
            self.stats.ub_updates += 1;
            true
        } else {
            false
        }
    }
}

impl<'a> Search<'a> {
    fn new(
        problem: &'a Problem,
        options: &'a Options,
        threads: usize,
        coarse: &'a [CoarseSubset],
    ) -> (Search<'a>, State) {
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
        let search = Search {
            problem,
            options,
            tester,
            coarse,
            coarse_subset: super::coarse::coarse_regime(options, n),
            bound_tester,
            second,
            second_pre,
            small_pre,
            small_problem: n <= options.second_order_prefilter,
            hint_stage,
            second_mid,
            start: Instant::now(),
            schedule: Schedule::new(),
        };
        let state = State {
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
            last_progress: Instant::now(),
            lower: 0.0,
            after_mid: Vec::new(),
            batch_hints: Vec::new(),
            full_depths: Vec::new(),
        };
        (search, state)
    }

    /// The best translation at `rotation` below `u`, or `None` (the probe of a candidate; it
    /// reads nothing that changes during a batch, so it runs beside one).
    fn probe_candidate(&self, c: &Pending, u: f64) -> (Option<Candidate>, TestCounts) {
        let rel = self.options.rel_tol.max(1e-6);
        let mut counts = TestCounts::default();
        let target = u * (1.0 - rel / 2.0);
        // The cascade's subsets first: most candidates fail, and a subset tells it for a
        // fraction of the full test (see `probe`).
        let subsets: Vec<&Tester> = self.coarse.iter().map(|c| &c.tester).collect();
        let cand = with_scratch(|s| {
            probe(
                &self.tester,
                &subsets,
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
    fn accept(&self, st: &mut State, cand: Option<Candidate>, step: f64) {
        if let Some(c) = cand {
            if st.offer(c) && self.options.polish {
                let cpu = self.schedule.now();
                let c = polish(
                    self.problem,
                    st.best,
                    step,
                    self.tester.t_max,
                    POLISH_ITERATIONS,
                    self.options.abs_tol,
                );
                self.schedule.polish(self.schedule.now() - cpu);
                st.offer(c);
            }
        }
    }

    /// Queues `batch` for its tests at `eps` (each cube by [`Search::test_node`]) and, beside
    /// them, the probes of the candidates `pending` below `u` (the `U` when they were chosen);
    /// [`Search::land`] reads the results. The probes of one batch's candidates run with a
    /// later batch instead of between the two, where they were a serial section (two probes
    /// per 256 cubes): every schedule probes the same candidates at the same `u`, so the answer
    /// still does not depend on the thread count. Everything the tests read of the search's
    /// state (`batch_hints`, `full_depths`, the cubes visited) is taken now, so the batch may
    /// run while the one queued before it is landed ([`super::pipeline`]).
    ///
    /// The items (each probe, and each family of siblings, tested in order by one task) are
    /// queued probes first, then the families by their predicted cost (the seconds of their
    /// parent's test times their size), longest first.
    fn launch<'s>(
        &'s self,
        st: &State,
        (source, take): (&mut Vec<Node>, usize),
        eps: f64,
        pending: Vec<Pending>,
        u: f64,
        (queue, scope): (&'s Queue<Flight<'s, 'a>>, &rayon::Scope<'s>),
    ) -> Arc<Flight<'s, 'a>> {
        // The last `take` cubes of `source`, newest first (it is consumed from the back).
        let batch: Vec<Node> = source
            .split_off(source.len() - take)
            .into_iter()
            .rev()
            .collect();
        // Siblings (the children of one cube, consecutive in a batch) are tested in order by
        // one task, each hinted by the lenses that pruned the last one; families in parallel.
        let mut families: Vec<std::ops::Range<usize>> = Vec::new();
        for (i, n) in batch.iter().enumerate() {
            match families.last_mut() {
                Some(f) if batch[f.start].family == n.family => f.end = i + 1,
                _ => families.push(i..i + 1),
            }
        }
        let np = pending.len();
        let costs: Vec<f64> = (0..np)
            .map(|_| f64::MAX)
            .chain(
                families
                    .iter()
                    .map(|f| batch[f.clone()].iter().map(|n| n.cost as f64).sum()),
            )
            .collect();
        let lb = batch.iter().fold(f64::INFINITY, |m, n| m.min(n.lb));
        let order = longest_first(&costs);
        let flight = Arc::new(Flight {
            search: self,
            slots: Slots::new(np + families.len()),
            batch,
            families,
            eps,
            pending,
            u,
            // The staged tests only for batches after the first `STAGED_AFTER_CUBES` cubes.
            staged_due: st.stats.cubes_visited >= STAGED_AFTER_CUBES,
            // Likewise the second-order test from larger cubes on small problems.
            long: st.stats.cubes_visited >= LONG_SEARCH_CUBES,
            // (Each family starts from the last certificate of the batch landed last, except
            // on small problems: see `State::batch_hints`.)
            hints: if self.small_problem {
                Vec::new()
            } else {
                st.batch_hints.clone()
            },
            full_depths: st.full_depths.clone(),
            lb,
            order,
        });
        queue.push(&flight, &flight.order);
        // Every worker but this thread runs the queue until it is empty (this one runs items
        // while it waits for a batch, `Queue::help_until`).
        for _ in 1..st.stats.threads {
            scope.spawn(move |_| queue.work());
        }
        flight
    }

    /// Runs item `i` of `f`: a probe, or the tests of a family of siblings in order.
    fn run_item(&self, f: &Flight<'_, 'a>, i: usize) -> Done {
        let np = f.pending.len();
        if i < np {
            let cpu = self.schedule.now();
            let (cand, counts) = self.probe_candidate(&f.pending[i], f.u);
            return Done::Probe(cand, counts, self.schedule.now() - cpu);
        }
        let mut siblings = Hints::default();
        let mut second = SecondSiblings::new(f.hints.clone());
        let r = f.batch[f.families[i - np].clone()]
            .iter()
            .map(|node| {
                self.test_node(
                    node,
                    f.eps,
                    f.staged_due,
                    f.long,
                    &f.full_depths,
                    &mut siblings,
                    &mut second,
                )
            })
            .collect();
        Done::Family(r, second.hints)
    }

    /// The results of `f` (once all are in): offers its probes' candidates and takes the
    /// certificate its last family handed on. `drained`: nothing was queued after it (for the
    /// schedule model).
    fn land(&self, st: &mut State, f: &Flight<'_, 'a>, drained: bool) -> Vec<(Tested, Work)> {
        let np = f.pending.len();
        let mut probed = Vec::with_capacity(np);
        let mut results = Vec::with_capacity(f.batch.len());
        for d in f.slots.take() {
            match d {
                Done::Probe(cand, counts, s) => probed.push((cand, counts, s)),
                Done::Family(r, h) => {
                    results.extend(r);
                    if !h.is_empty() {
                        st.batch_hints = h;
                    }
                }
            }
        }
        if self.schedule.on {
            // One item per probe and per family (its cubes are tested in order by one task),
            // in the order they were queued.
            let seconds = |i: usize| match i.checked_sub(np) {
                None => probed[i].2,
                Some(k) => results[f.families[k].clone()]
                    .iter()
                    .map(|(_, w)| w.whole_s)
                    .sum(),
            };
            let items: Vec<f64> = f.order.iter().map(|&i| seconds(i)).collect();
            self.schedule.batch(&items, drained);
        }
        for (c, (cand, counts, _)) in f.pending.iter().zip(probed) {
            st.counts += counts;
            self.accept(st, cand, c.step);
        }
        results
    }

    fn seed_upper_bound(&self, st: &mut State) {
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
            st.counts += counts;
            if let Some(c) = cand {
                st.offer(c);
                if self.options.polish {
                    let cpu = self.schedule.now();
                    let c = polish_seed(
                        self.problem,
                        st.best,
                        0.02,
                        self.tester.t_max,
                        POLISH_ITERATIONS,
                        self.options.abs_tol,
                    );
                    self.schedule.polish(self.schedule.now() - cpu);
                    st.offer(c);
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

    fn limit_reached(&self, st: &State) -> Option<Status> {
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
            if st.stats.cubes_visited >= n {
                return Some(Status::NodeLimit);
            }
        }
        None
    }

    /// Raises the running bound to the one certified now: the threshold (every cube discarded
    /// so far was discarded at one at least as large), lowered to `open`, the least bound of
    /// the cubes open (and of the min-size ones). Called after every batch, so the bound is
    /// the same for any number of threads.
    fn raise_lower(&self, st: &mut State, open: f64) {
        let l = self.threshold(st.best.error).max(0.0).min(open);
        st.lower = st.lower.max(l);
    }

    fn report(&self, st: &mut State, frontier: usize, depth: u32) {
        if self.options.progress.is_none()
            || st.last_progress.elapsed().as_secs_f64() < self.options.progress_interval_s
        {
            return;
        }
        self.send(st, st.lower, frontier as u64, depth);
    }

    /// A progress call with bound `lower` and `frontier` cubes open.
    fn send(&self, st: &mut State, lower: f64, frontier: u64, depth: u32) {
        let Some(cb) = &self.options.progress else {
            return;
        };
        st.last_progress = Instant::now();
        cb(&Progress {
            upper_bound: st.best.error,
            lower_bound: lower,
            cubes_visited: st.stats.cubes_visited,
            cubes_pruned: st.stats.cubes_pruned,
            frontier,
            depth,
            elapsed_s: self.elapsed(),
        });
    }

    /// Lower bounds of the cubes in `nodes` (in parallel), each below `hi`; cubes not reached
    /// within `budget_s` seconds keep the bound they carry.
    fn bound_cubes(&self, st: &mut State, nodes: &[Node], hi: f64, budget_s: f64) -> f64 {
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
            st.counts += c;
        }
        lb
    }

    fn run(&self, mut st: State) -> Solution {
        self.seed_upper_bound(&mut st);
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
        let mut pending_u = st.best.error;
        // The batches of this level (see `level_batch`).
        let mut level_take = level_batch(frontier.len());
        // The batches in flight ([`super::pipeline`]): one is queued beside the one before it
        // when it can be taken from the frontier open now (breadth-first, no stop due; a level
        // whose frontier is taken starts the next one from the children landed so far), so
        // that no worker waits at the end of a batch; else the one in flight is landed first. Which of the two happens depends on the landed batches alone, so the
        // answer does not depend on the number of threads.
        let queue: &Queue<Flight<'_, 'a>> = &Queue::new();
        rayon::scope(|s| {
            let mut flight: Option<Arc<Flight<'_, 'a>>> = None;
            'search: loop {
                let mut queued: Option<Arc<Flight<'_, 'a>>> = None;
                let budget = self.options.max_open_cubes;
                if flight.is_none() && frontier.is_empty() && next.is_empty() {
                    if deferred.is_empty() {
                        break 'search;
                    }
                    // Every other cube is done: the deferred ones now, shallowest first and
                    // in the order they were made (the frontier is taken from the back).
                    defer = false;
                    frontier = std::mem::take(&mut deferred);
                    frontier.reverse();
                    frontier.sort_by_key(|n| std::cmp::Reverse(n.depth));
                    depth = frontier.last().map_or(depth, |n| n.depth);
                    frontier_min = prefix_min(&frontier);
                    deferred_min = f64::INFINITY;
                    level_take = level_batch(frontier.len());
                }
                if frontier.is_empty() && !next.is_empty() {
                    // The next level: the children landed so far (with a batch in flight, its
                    // children come with the level after).
                    next.reverse();
                    if std::env::var_os("BBHEC_DEBUG").is_some() {
                        eprintln!(
                            "depth {depth} done: {} children, U = {:.6}°, visited {} t={:.4} \
                             full after mid {:?}",
                            next.len(),
                            st.best.error.to_degrees(),
                            st.stats.cubes_visited,
                            self.elapsed(),
                            st.after_mid
                        );
                    }
                    std::mem::swap(&mut frontier, &mut next);
                    frontier_min = prefix_min(&frontier);
                    next_min = f64::INFINITY;
                    depth += 1;
                    level_take = level_batch(frontier.len());
                }
                // (Breadth-first while the open cubes fit the budget, see below.)
                let depth_first =
                    frontier.len() + next.len() + deferred.len() > budget && !next.is_empty();
                if flight.is_some() {
                    let u = st.best.error;
                    let eps = self.threshold(u);
                    let beside = !frontier.is_empty()
                        && !depth_first
                        && self.limit_reached(&st).is_none()
                        && !self.options.target_error.is_some_and(|t| u <= t)
                        && eps > 0.0;
                    if beside {
                        let take = frontier.len().min(level_take);
                        queued = Some(self.launch(
                            &st,
                            (&mut frontier, take),
                            eps,
                            std::mem::take(&mut pending),
                            pending_u,
                            (queue, s),
                        ));
                    }
                } else {
                    if let Some(status) = self.limit_reached(&st) {
                        stopped = Some(status);
                        break 'search;
                    }
                    let u = st.best.error;
                    if self.options.target_error.is_some_and(|t| u <= t) {
                        stopped = Some(Status::TargetReached);
                        break 'search;
                    }
                    let eps = self.threshold(u);
                    if eps <= 0.0 {
                        // Nothing can have a negative error: every cube left is discarded.
                        st.stats.cubes_pruned +=
                            (frontier.len() + next.len() + deferred.len()) as u64;
                        frontier.clear();
                        next.clear();
                        deferred.clear();
                        break 'search;
                    }
                    // Breadth-first while the open cubes fit the budget; beyond it the newest
                    // children are taken first (depth-first), which prunes or splits them before
                    // more of the level is opened, so the open cubes stay near the budget.
                    // (Issue 10 item 5: the default budget keeps a search of any length under 1
                    // GB; the schedule depends on the cubes alone, so the answer is the same for
                    // any number of threads.)
                    let source = if depth_first {
                        st.stats.depth_first_batches += 1;
                        &mut next
                    } else {
                        &mut frontier
                    };
                    let take = source
                        .len()
                        .min(if depth_first { BATCH } else { level_take });
                    flight = Some(self.launch(
                        &st,
                        (source, take),
                        eps,
                        std::mem::take(&mut pending),
                        pending_u,
                        (queue, s),
                    ));
                    continue;
                }
                // Land the batch in flight (running queued items meanwhile).
                let Some(f) = flight.take() else { break };
                queue.help_until(&f.slots);
                let results = self.land(&mut st, &f, queued.is_none());
                // (key, index, witness): the cubes whose centres are candidates for `U`.
                let mut feasible: Vec<(f64, usize, [f64; 3])> = Vec::new();
                for (i, (tested, work)) in results.into_iter().enumerate() {
                    st.counts += work.counts;
                    st.second_counts += work.second;
                    st.stats.cubes_visited += 1;
                    st.stats.staged_tests += work.staged as u64;
                    st.stats.first_order_s += work.times[0];
                    st.stats.second_order_s += work.times[1];
                    st.stats.staged_s += work.times[2];
                    st.stats.second_order_sibling_tests += work.sibling[0];
                    st.stats.second_order_sibling_pruned += work.sibling[1];
                    let node = f.batch[i];
                    if let Some(pruned) = work.after_mid {
                        let d = node.depth as usize;
                        if st.after_mid.len() <= d {
                            st.after_mid.resize(d + 1, [0, 0]);
                        }
                        st.after_mid[d][0] += 1;
                        st.after_mid[d][1] += pruned as u64;
                    }
                    // (Truncated: only consecutive siblings are compared.)
                    let number = st.stats.cubes_visited as u32;
                    st.stats.max_depth = st.stats.max_depth.max(node.depth);
                    let d = node.depth as usize;
                    if st.stats.cubes_per_depth.len() <= d {
                        st.stats.cubes_per_depth.resize(d + 1, 0);
                    }
                    st.stats.cubes_per_depth[d] += 1;
                    match tested {
                        Tested::Pruned => st.stats.cubes_pruned += 1,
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
                                let late = defer && lb >= DEFER_STAGE * f.eps;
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
                st.full_depths = full_depths(&st.after_mid);
                // Candidates: the centres of the most deeply feasible cubes.
                // (Probed during the next batch, below the `U` of now.)
                feasible.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                pending.clear();
                pending.extend(
                    feasible
                        .iter()
                        .take(CANDIDATES_PER_BATCH)
                        .map(|&(_, i, t)| Pending {
                            rotation: f.batch[i].cube.centre_rotation(),
                            warm: Some(t),
                            step: f.batch[i].cube.half_side.min(0.05),
                        }),
                );
                pending_u = st.best.error;
                // (`next_min` is the least bound of every child pushed this level, also of those
                // already taken depth-first: a lower bound of those left, so still certified.)
                let open = frontier
                    .len()
                    .checked_sub(1)
                    .map_or(f64::INFINITY, |i| frontier_min[i]);
                // (The batch queued beside this one is open too.)
                let queued_lb = queued.as_ref().map_or(f64::INFINITY, |q| q.lb);
                let queued_n = queued.as_ref().map_or(0, |q| q.batch.len());
                self.raise_lower(
                    &mut st,
                    open.min(next_min)
                        .min(min_size_min)
                        .min(deferred_min)
                        .min(queued_lb),
                );
                self.report(
                    &mut st,
                    frontier.len() + next.len() + deferred.len() + queued_n,
                    depth,
                );
                flight = queued;
            }
        });
        // The last batch's candidates (unless cancelled: that returns at once).
        if !matches!(stopped, Some(Status::Cancelled)) {
            for c in std::mem::take(&mut pending) {
                let (cand, counts) = self.probe_candidate(&c, pending_u);
                st.counts += counts;
                self.accept(&mut st, cand, c.step);
            }
        }
        let u = st.best.error;
        let tol = tolerance(self.options, u);
        // Every cube discarded was discarded at a threshold at least the final one; the cubes
        // left open (a stop) and those of the minimum size lower it to their bounds.
        let mut left: Vec<Node> = frontier;
        left.extend(next);
        left.extend(deferred);
        let mut lower = self.threshold(u).max(0.0);
        st.stats.min_size_cubes = min_size_count;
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
                self.bound_cubes(&mut st, head, cap, budget)
            } else {
                head[0].lb
            };
        } else {
            lower = low.iter().fold(cap, |l, n| l.min(n.lb));
        }
        // Earlier bounds stay valid: never report less than one already reported.
        lower = lower.max(st.lower);
        st.lower = lower;
        let status = match stopped {
            Some(s) => s,
            None if self.options.target_error.is_some_and(|t| lower >= t) => {
                Status::TargetUnreachable
            }
            None if u - lower <= tol * (1.0 + 1e-12) => Status::Optimal,
            None => Status::ResolutionLimit,
        };
        let best = st.best.error;
        self.send(&mut st, lower.min(best), left.len() as u64, depth);
        self.finish(st, lower, tol, status)
    }

    fn finish(&self, mut st: State, lower: f64, tol: f64, status: Status) -> Solution {
        let best = st.best;
        let errs = errors_parallel(self.problem, &best.rotation, &best.translation);
        let e = errs.iter().copied().fold(0.0, f64::max);
        let support: Vec<usize> = (0..errs.len())
            .filter(|&k| errs[k] >= e - (1e-9 * e).max(1e-12))
            .collect();
        st.stats.lps = st.counts.lps;
        st.stats.cut_rounds = st.counts.cut_rounds;
        st.stats.witness_hits = st.counts.witness_hits;
        st.stats.second_order_tests = st.second_counts.tests;
        st.stats.second_order_pruned = st.second_counts.pruned;
        st.stats.second_order_lps = st.second_counts.lps;
        st.stats.full_after_mid_tests = st.after_mid.iter().map(|d| d[0]).sum();
        st.stats.full_after_mid_pruned = st.after_mid.iter().map(|d| d[1]).sum();
        st.stats.wall_time_s = self.elapsed();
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
            stats: st.stats,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A level of fewer than two batches' cubes is taken in two halves, a larger one in
    /// batches of `BATCH`.
    #[test]
    fn small_levels_are_taken_in_two_halves() {
        assert_eq!(level_batch(1), 1);
        assert_eq!(level_batch(24), 12);
        assert_eq!(level_batch(25), 13);
        assert_eq!(level_batch(2 * BATCH - 1), BATCH);
        assert_eq!(level_batch(2 * BATCH), BATCH);
        assert_eq!(level_batch(10_000), BATCH);
    }
    use crate::error::max_error;
    use crate::testutil::{synth, Synth};

    /// A small problem (the hint stage, at most `HINT_STAGE_MAX_CORRESPONDENCES`) with a coarse
    /// subset below its size (`coarse_max_correspondences` set low: both the hint stage and the
    /// subsets' prefilter run) certifies the plain search's optimum; the prefilter's scores
    /// were once renumbered twice there (an index out of bounds).
    #[test]
    fn hint_stage_with_a_coarse_subset_keeps_the_certificate() {
        let (problem, _, _) = synth(&Synth {
            seed: 5,
            motions: 4,
            points: 45,
            noise_px: 1.0,
            ..Default::default()
        });
        let n = problem.correspondences.len();
        assert!(
            n > 3 * 32 && n <= crate::search::cube_test::HINT_STAGE_MAX_CORRESPONDENCES,
            "{n}"
        );
        let plain = solve(
            &problem,
            &Options {
                rel_tol: 1e-2,
                threads: 1,
                ..Default::default()
            },
        )
        .unwrap();
        let low = Options {
            rel_tol: 1e-2,
            threads: 1,
            coarse_max_correspondences: 32,
            coarse_first_correspondences: 16,
            second_order_prefilter: 24,
            ..Default::default()
        };
        let s = solve(&problem, &low).unwrap();
        assert_eq!(s.status, Status::Optimal);
        assert!(s.lower_bound <= plain.error + 1e-12 && plain.lower_bound <= s.error + 1e-12);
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
        // The full second-order test after the middle tier by the measured prune rate
        // (`FULL_PRUNE_RATE`): it ran here, and on the same cubes with one and two threads.
        assert!(one.stats.full_after_mid_tests > 0);
        assert!(one.stats.full_after_mid_pruned <= one.stats.full_after_mid_tests);
        assert_eq!(
            one.stats.full_after_mid_tests,
            two.stats.full_after_mid_tests
        );
        assert_eq!(
            one.stats.full_after_mid_pruned,
            two.stats.full_after_mid_pruned
        );
        assert_eq!(plain.stats.full_after_mid_tests, 0);
        // The second-order sibling tier (`SecondSiblings`): it ran and pruned, alike on one
        // and two threads.
        assert!(one.stats.second_order_sibling_pruned > 0);
        assert!(one.stats.second_order_sibling_pruned <= one.stats.second_order_sibling_tests);
        assert_eq!(
            (
                one.stats.second_order_sibling_tests,
                one.stats.second_order_sibling_pruned
            ),
            (
                two.stats.second_order_sibling_tests,
                two.stats.second_order_sibling_pruned
            )
        );
    }
}
