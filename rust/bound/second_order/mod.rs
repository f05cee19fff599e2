//! The second-order cube test (issue 10 item 1): one rotation moves every ray.
//!
//! The test of ALGORITHM.md §3 ([`crate::feasibility`]) lets every ray of a cube move on its
//! own by `δ = √3 σ`, so its slack is first order in `σ`, and near the optimum a cluster of
//! cubes survives at every level (the cluster problem of first-order bounds, Du & Kearfott,
//! J. Global Optim. 5, 1994). Here the rotation itself is an unknown of the LP.
//!
//! **Chart.** A rotation `R` of the cube is `R = exp([ω]) R_c` with `ω = log(R R_cᵀ)`; by the
//! lemma of Hartley & Kahl (IJCV 2009) `|ω| ≤ |r − r_c| ≤ √3 σ = ρ`, so `|ω_i| ≤ ρ`. The rays
//! of a correspondence are then `b = exp([ω]) p` and `c = exp([R_B ω]) q`
//! (`p = R_c x_i`, `q = R_B R_c x_j`, `R_B exp([ω]) R_Bᵀ = exp([R_B ω])`), and with unit `v`
//!
//! ```text
//! exp([ω]) v = v + ω × v + r,   |r| ≤ |ω|²/2                                       (1)
//! ```
//!
//! (Taylor: `|r|² = ((θ − sin θ)² + (1 − cos θ)²) |k × v|² ≤ θ⁴/4`, `θ = |ω|`, `k = ω/θ`).
//!
//! **A moving lens point.** For a unit `n₀` and a matrix `Aᵀ` (written `At`) put
//! `n(ω) = n₀ + A ω`. By (1),
//!
//! ```text
//! n(ω) · (−b) ≥ −n₀ · p − ρ |g₁| − ρ² (a + (1 + a ρ)/2),   g₁ = n₀ × p − At p
//! n(ω) · c    ≥  n₀ · q − ρ |g₂| − ρ² (a + (1 + a ρ)/2),   g₂ = R_Bᵀ (q × n₀) + At q     (2)
//! |n(ω)|      ≤ N = sqrt(1 + 2ρ |At n₀| + a² ρ²)
//! ```
//!
//! with `a = ‖At‖_F ≥ ‖A‖₂` (the first-order terms are `ω · g_i`; the second-order ones are
//! `(A ω) · (ω × p)`, at most `a ρ²`, and `n(ω) · r`, at most `(1 + a ρ) ρ²/2`). When both right
//! sides are at least `sin ε · N` ([`valid`]), `n(ω)/|n(ω)|` lies in both caps of the lens
//! `Λ(b, c, ε)`, so `n(ω) · tau ≤ 0` whenever the correspondence has error at most `ε`
//! (ALGORITHM.md §3, [`crate::bound`]). With `tau = (R_B − I) t + t_B =: M t + t_B` that row is
//!
//! ```text
//! n₀ · tau(t) + ω · At tau(t) ≤ 0,                                                     (3)
//! ```
//!
//! bilinear in `(ω, t)`. Over a box `t ∈ t_ref ± w` known to hold every feasible `t`
//! ([`TranslationBox`]), `|ω · At M (t − t_ref)| ≤ ρ Σ_ij |(At M)_ij| w_j = β` (the interval
//! form of McCormick's envelopes, McCormick, Math. Program. 10, 1976), so
//!
//! ```text
//! n₀ · (M t + t_B) + ω · At (M t_ref + t_B) ≤ β                                        (4)
//! ```
//!
//! is linear in `(t, ω)` and holds for every rotation of the cube and translation of the box
//! that give error at most `ε` (proof: (2) ⇒ (3) ⇒ (4)). The rows used are the **corner
//! rows**: `At [p q n₀] = [n₀ × p, R_Bᵀ (n₀ × q), 0]`, so `g₁ = g₂ = 0` and `At n₀ = 0`, the
//! lens corner that follows both caps; with `n₀` a corner of `Λ(p, q, α₂)`,
//! `sin α₂ = sin ε · N + ρ² (a + (1 + aρ)/2)`, the slack is second order in `ρ` (`a` grows like
//! `1/∠(p, q)`), and each is kept only where [`valid`] holds, so every row of the LP is valid.
//! (Rows that follow one cap only, `At = [n₀]×` or `R_Bᵀ [n₀]×` at support points of the
//! lens arcs, are valid too by the same lemma, but measured on the sample and CS_synthetic_2/3
//! they changed the cube count by under 0.2% for 30% more time, so they are not used; on
//! CS_synthetic_1 they saved 26% of the cubes, 13,316 -> 9,788.)
//!
//! **Lifted rows.** Instead of bounding each row's `ω · At M (t − t_ref)` on its own, the
//! products can be one shared unknown `z = ω (t − t_ref)ᵀ` (nine entries, `|z_ij| ≤ ρ w_j`):
//!
//! ```text
//! n₀ · (M t + t_B) + ω · At (M t_ref + t_B) + Σ_ij (At M)_ij z_ij ≤ 0,                  (5)
//! ```
//!
//! exactly (3) at the true `z`; no row can then take its own worst sign of the products.
//! Optional ([`SecondOrder::lifted`], option `second_order_lifted`): measured on the README
//! sample at `--tol 0.01` it cuts the cubes from 75,605 to 60,125 but triples the time (a
//! sixteen-unknown LP), and changes CS_synthetic_1/2/3 by under 1%.
//!
//! **Bound tightening** ([`SecondQuery::tighten`], option `second_order_tighten`, default
//! on). The rows (4) hold for every `(R, t)` of the cube with error at most `ε` and `t` in the
//! box (with slack 0), and every such `t` is in the box; so the least and largest `t_j` over
//! the points of rows (4) with slack at most the margin (LPs in `(t, ω)`, `min ±u_j`, each
//! certified by its dual bound, valid for any subset of the rows and hence at every
//! cutting-plane round) bound every feasible `t` again: a smaller valid box, and the rows (4)
//! rebuilt on it (`Row::rebox`: smaller `β`) are valid by the same proof. The test runs
//! again on each new box, while a pass shrinks it by more than a tenth and it stays wide
//! (`TIGHTEN_WIDE`). A box valid for a cube at `ε` is valid for every cube inside it at
//! every `ε' ≤ ε`, so the search hands a kept cube's box to its children, which meet it with
//! their own. Why it pays: the first-order box is loose where the translation is weakly
//! observed (on the README sample half-widths of 0.5-5 times the largest robot translation at
//! the levels of the test, for a translation of 0.1 m), so `β ∝ ρ w` dominates the rows; the
//! box that the lifted LP of rows (5) proves was 0.2-0.4 of it there, and iterated passes of
//! rows (4) reach that at a fraction of the cost (the lifted LP is 16-dimensional).
//! An earlier form (`min ±u_j + K s`, the primal method, before the test) cost 3x the time for
//! 6% fewer cubes: its penalty bound is weak wherever the slack's optimum is well below 0.
//!
//! On large problems a test uses the [`SecondOrder::max_correspondences`] correspondences
//! whose first-order lenses are nearest to cutting the cube's witness: fewer rows can only
//! make the relaxation weaker, never invalid.
//!
//! **The test.** The LP `min s` over `(t, ω, s)` subject to rows (4) `− s`, `t` in its box and
//! `|ω_i| ≤ ρ` (seven unknowns) with rows added by cutting planes as in [`crate::feasibility`],
//! each round's LP by the dual simplex method ([`crate::lp::dual`]) from the last round's
//! basis (the first from a cold basis of box sides; the primal method of [`crate::active_set`]
//! from the last point where it fails), as are the translation box's LPs. The cube is *infeasible* only where the
//! Lagrangian bound of the LP's multipliers ([`active_set::dual_bound`], valid for any
//! non-negative multipliers) exceeds the margin; every other outcome keeps the cube. The
//! translation box comes from the rows of §3 at `α = ε + δ` ([`SecondOrder::translation_box`]):
//! the least and largest `t_j` over those rows, each certified by its dual bound, found by
//! cutting planes (each LP over the rows most violated so far: the dual bound of any subset
//! of the rows bounds the LP over all of them, so every round is valid; once none is
//! violated it is the optimum over all). The lifted LP is skipped where it provably cannot
//! prune: each row (5) exceeds its row (4) by at most `2 ρ Σ_ij |c_ij| w_j` in the box of
//! `z`, so where the optimum of rows (4) plus twice the largest such term is within the
//! margin, so is the optimum of rows (5) ([`SecondOrder::test_lifted`]).

use crate::active_set;
use crate::bound::MotionRows;
use crate::problem::Problem;
use nalgebra::{Matrix3, Vector3};

mod rays;
mod relax;
mod rows;
mod tbox;
#[cfg(test)]
mod tests;

pub use rows::{corner_at, corner_rows, valid};

/// Index of the first `z_ij` in the LP of rows (5) (row-major: `Z + 3i + j` for
/// `ω_i (t − t_ref)_j`).
const Z: usize = 6;
/// Absolute safety added to the cap conditions of [`valid`] (cosine units).
const SAFE: f64 = 1e-12;
/// Slack per radian of `|ω|` (times `|n(ω)| ≤ 1 + aρ`) added to the cap conditions of
/// [`valid`]: the chart takes `R_B exp([ω]) R_Bᵀ = exp([R_B ω])`, exact for an orthonormal
/// `R_B`; [`Problem::new`] admits robot rotations with `‖R_Bᵀ R_B − I‖_F < 1e-6`, so
/// `R_B = Q + D` with `Q` a rotation and `‖D‖ ≤ 5·10⁻⁷`, which moves the true ray `c` from
/// `exp([R_B ω]) q` by at most `3 ‖D‖ |ω|` (to first order in `‖D‖`).
const ORTHO: f64 = 4e-6;
/// Most cutting-plane rounds of one translation-box LP (then its last dual bound is used).
const BOX_ROUNDS: usize = 12;
/// Rows added per round of a translation-box LP.
const BOX_CUTS: usize = 8;
/// Violation (scaled units, `t = t_max u`) above which a row joins a translation-box LP.
const BOX_VIOLATION: f64 = 1e-12;
/// Most passes of bound tightening in one test ([`SecondQuery::tighten`]). Measured on the
/// README sample at `--tol 0.01` (callgrind, 1 thread; with the search's start of the test
/// in long searches, `bnb.rs`): 3 / 5 / 20 passes 48,746 / 47,202 / 46,340 cubes, 7.36 /
/// 7.27 / 7.44 G instructions (before the side skipping and warm starts of
/// [`TIGHTEN_SIDE_GAIN`]); a box that converges stops long before 20.
const TIGHTEN_PASSES: usize = 20;
/// Another pass of bound tightening follows while a pass leaves the box's half-widths
/// (summed) at most this fraction of what they were (0.95: 46,164 cubes, +2% instructions).
const TIGHTEN_CONTINUE: f64 = 0.9;
/// A kept cube's box is tightened only while some half-width exceeds this fraction of the
/// largest robot translation: there the products' bound `β ∝ ρ w` dominates its rows' slack.
/// Measured at the second-order levels (half-widths over the largest robot translation,
/// medians): README sample 0.5 at half-side 0.006 and 5.3 at 0.025, koide_calib_a 0.08 /
/// 0.11, CS_synthetic_2 0.02 / 0.08. Tightening every kept cube cost CS_synthetic_2 / 3
/// +14% / +18% instructions for 1% fewer cubes; with this gate +1.5%, while the sample keeps
/// its -10% (callgrind, `--tol 1e-2`).
const TIGHTEN_WIDE: f64 = 0.1;
/// A side of the box whose tightening LP moved it by less than this fraction of the box is
/// not tried again in the test's later passes (about half of them: 23,103 of 50,310 on the
/// README sample; -8% instructions, +0.4% cubes). The others start from the basis of their
/// side's LP in the pass before (-4%).
const TIGHTEN_SIDE_GAIN: f64 = 0.01;
/// Most correspondences cut per round.
const CUTS_PER_ROUND: usize = 6;

/// A valid translation box: every `t` of a rotation of the cube with error at most `ε` lies in
/// `[lo, hi]` (robot units).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TranslationBox {
    /// Least value of each coordinate of `t`.
    pub lo: [f64; 3],
    /// Largest value of each coordinate of `t`.
    pub hi: [f64; 3],
}

impl TranslationBox {
    /// The centre `t_ref`.
    pub fn centre(&self) -> Vector3<f64> {
        Vector3::from_fn(|i, _| 0.5 * (self.lo[i] + self.hi[i]))
    }
    /// Half-widths `w`.
    pub fn half_widths(&self) -> Vector3<f64> {
        Vector3::from_fn(|i, _| 0.5 * (self.hi[i] - self.lo[i]).max(0.0))
    }
    /// Whether `t` lies in the box.
    pub fn contains(&self, t: &Vector3<f64>) -> bool {
        (0..3).all(|i| t[i] >= self.lo[i] && t[i] <= self.hi[i])
    }
    /// The intersection with `o` (both valid, so it is).
    pub fn meet(&self, o: &TranslationBox) -> TranslationBox {
        TranslationBox {
            lo: std::array::from_fn(|i| self.lo[i].max(o.lo[i])),
            hi: std::array::from_fn(|i| self.hi[i].min(o.hi[i])),
        }
    }
}

/// One precomputed row: (4) `a_t · t + a_w · ω ≤ b + β`, and (5)
/// `a_t · t + a_w · ω + Σ_ij c_ij z_ij ≤ b` with `z_ij` for `ω_i (t − t_ref)_j` (robot units).
#[derive(Clone, Copy, Debug, Default)]
struct Row {
    a_t: Vector3<f64>,
    a_w: Vector3<f64>,
    c: Matrix3<f64>,
    beta: f64,
    /// `ρ Σ_ij |c_ij| w_j`: the most `Σ c_ij z_ij` reaches in the box of `z` (robot units).
    beta_box: f64,
    b: f64,
    /// `At t_B`: with `c = At M`, the `a_w = At τ(t_ref) = c t_ref + At t_B` of any box centre.
    at_tb: Vector3<f64>,
}

/// Per-correspondence data of one test.
#[derive(Clone, Copy, Debug)]
struct Corr {
    p: Vector3<f64>,
    q: Vector3<f64>,
    motion: usize,
    /// Its index in the problem.
    k: u32,
    /// The corner rows (4), built once per test: the first `n_corners` of them.
    corners: [Row; 2],
    n_corners: usize,
}

/// Reusable buffers of [`SecondOrder::test`].
#[derive(Default)]
pub struct Scratch {
    corrs: Vec<Corr>,
    rows7: Vec<([f64; 7], f64)>,
    rows16: Vec<([f64; 16], f64)>,
    box_rows: Vec<([f64; 3], f64)>,
    /// Violated rows: (value, correspondence in `corrs`, corner).
    violated: Vec<(f64, usize, usize)>,
    buf: active_set::Buffers,
    tau_ref: Vec<Vector3<f64>>,
    taus: Vec<Vector3<f64>>,
    scored: Vec<(f64, usize)>,
    /// `R_B R_c` per motion.
    rb_r: Vec<Matrix3<f64>>,
    /// The rows of the working set of a translation-box LP (cutting planes).
    box_work: Vec<([f64; 3], f64)>,
    /// Twice the largest `beta_box` of the rows built (robot units): how far the optimum of
    /// the LP of rows (5) can exceed that of rows (4).
    lift_gap: f64,
    /// Rows violated at a translation-box LP's optimum: (violation, row).
    box_cut: Vec<(f64, usize)>,
    /// What `corrs` holds the rays of (see [`SecondOrder::rays`]).
    rays_key: Option<RaysKey>,
    /// A subset chosen by [`SecondOrder::choose`] (correspondence indices, ascending) and the
    /// tests ([`SecondOrder::id`]) and centre rotation (bits) it is for.
    chosen: Vec<usize>,
    chosen_for: Option<(u64, [u64; 9])>,
    /// The corner row (correspondence in `corrs`, corner) of each LP row after the fixed ones
    /// of [`SecondOrder::relax`].
    row_src: Vec<(usize, usize)>,
    /// The corner rows that start the LP of rows (5): those of the LP of rows (4) before it.
    seed_src: Vec<(usize, usize)>,
    /// The point `(u, v)` of the LP of rows (4) that satisfied all its rows (where it kept the
    /// cube): with `ζ = 0` a start of the LP of rows (5) (each row (5) is at most its row (4)
    /// there).
    seed_x: Option<[f64; 6]>,
    /// The tightened translation box of the last test with [`SecondQuery::tighten`] that kept
    /// its cube (every `t` of a rotation of the cube with error at most its `ε` lies in it).
    pub tight: Option<TranslationBox>,
    /// The corner rows the tightening LPs of the current test needed (each starts with them).
    tight_src: Vec<(usize, usize)>,
    /// The last optimal basis of each side's tightening LP in the current test (side
    /// `2j + 1` for the largest `t_j`), where that side's next LP starts.
    side_basis: [Option<[usize; 7]>; 6],
    /// Correspondences (ascending) whose corner rows start the next translation box's LPs
    /// ([`SecondOrder::seed_box`]).
    box_seed: Vec<u32>,
}

impl Scratch {
    /// The correspondences (problem numbering, ascending, distinct) of the corner rows of the
    /// last LP of the last test ([`SecondOrder::test_lifted`]): after a test that proved its
    /// cube infeasible, those whose rows proved it (none where its box was empty).
    pub fn lp_correspondences(&self, out: &mut Vec<u32>) {
        out.clear();
        out.extend(self.row_src.iter().map(|&(k, _)| self.corrs[k].k));
        out.sort_unstable();
        out.dedup();
    }
}

/// The rays of one test: the tests' instance ([`SecondOrder::id`]), centre rotation, lens
/// angle, witness and subset size, bit for bit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct RaysKey {
    id: u64,
    rotation: [u64; 9],
    alpha: u64,
    witness: [u64; 3],
    keep: usize,
}

/// The next [`SecondOrder::id`].
static NEXT_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Counters of the second-order tests.
#[derive(Clone, Copy, Debug, Default)]
pub struct SecondOrderCounts {
    /// Tests run (counted by the caller).
    pub tests: u64,
    /// Tests that proved the cube infeasible (counted by the caller).
    pub pruned: u64,
    /// LPs solved (both the tests' and the translation boxes').
    pub lps: u64,
    /// LPs of rows (4) whose multipliers proved the cube infeasible on rows (5) alone
    /// ([`lifted_bound`]).
    pub lifted_bounds: u64,
}

impl std::ops::AddAssign for SecondOrderCounts {
    fn add_assign(&mut self, o: SecondOrderCounts) {
        self.tests += o.tests;
        self.pruned += o.pruned;
        self.lps += o.lps;
        self.lifted_bounds += o.lifted_bounds;
    }
}

/// One second-order test ([`SecondOrder::test_lifted`]): the cube of centre `rotation` and
/// uncertainty angle `rho = √3 σ`, the level `eps`, a valid translation box `tbox` (holding
/// every `t` of error at most `eps` of a rotation of the cube), the translation `start` to try
/// first (e.g. the first-order witness), and whether the LP of rows (5) follows where that of
/// rows (4) keeps the cube.
#[derive(Clone, Copy, Debug)]
pub struct SecondQuery<'q> {
    pub rotation: &'q Matrix3<f64>,
    pub rho: f64,
    pub eps: f64,
    pub tbox: &'q TranslationBox,
    pub start: &'q [f64; 3],
    pub lifted: bool,
    /// Whether a kept cube's translation box is tightened (left in [`Scratch::tight`]).
    pub tighten: bool,
}

/// Second-order tests of one problem.
pub struct SecondOrder<'a> {
    problem: &'a Problem,
    motions: MotionRows,
    rbt: Vec<Matrix3<f64>>,
    /// `t_max`, robot units.
    pub t_max: f64,
    /// The margin of §6, robot units.
    pub margin: f64,
    /// Most LP rounds per test.
    pub max_rounds: usize,
    /// Whether a cube that the LP of rows (4) keeps is also tested by the LP of rows (5).
    pub lifted: bool,
    /// Most correspondences a test uses (those nearest to cutting the first-order witness).
    pub max_correspondences: usize,
    /// Whether a test first tightens its translation box over its own rows (4).
    pub tighten: bool,
    /// Unique per instance: a [`Scratch`] reuses rays of the same instance only (whose
    /// problem does not change).
    id: u64,
}

impl<'a> SecondOrder<'a> {
    /// Tests of `problem` with box `t_max`, absolute margin `margin` (robot units) and at most
    /// `max_rounds` LPs per test.
    pub fn new(
        problem: &'a Problem,
        t_max: f64,
        margin: f64,
        max_rounds: usize,
    ) -> SecondOrder<'a> {
        SecondOrder {
            problem,
            motions: MotionRows::new(problem),
            rbt: problem
                .motions
                .iter()
                .map(|m| m.rotation.transpose())
                .collect(),
            t_max,
            margin,
            max_rounds,
            lifted: false,
            max_correspondences: usize::MAX,
            tighten: false,
            id: NEXT_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
        }
    }

    /// Whether the second-order relaxation proves that no rotation of the cube with centre
    /// `rotation` and uncertainty angle `rho = √3 σ`, with a translation in `tbox`, has error at
    /// most `eps`: `true` only with a certified LP (module comment); `false` keeps the cube.
    /// The LP of rows (4) (seven unknowns); where it keeps the cube and [`SecondOrder::lifted`]
    /// is set, the LP of rows (5) (sixteen). `start` is a translation to try first (e.g. the first-order witness);
    /// `counts.lps` counts their LPs.
    #[allow(clippy::too_many_arguments)]
    pub fn test(
        &self,
        rotation: &Matrix3<f64>,
        rho: f64,
        eps: f64,
        tbox: &TranslationBox,
        start: &[f64; 3],
        s: &mut Scratch,
        counts: &mut SecondOrderCounts,
    ) -> bool {
        let q = SecondQuery {
            rotation,
            rho,
            eps,
            tbox,
            start,
            lifted: self.lifted,
            tighten: self.tighten,
        };
        self.test_lifted(&q, s, counts)
    }

    /// [`SecondOrder::test`] of the query `q`, with the LP of rows (5) where `q.lifted`
    /// (instead of [`SecondOrder::lifted`]): the search's staged tests of the anytime bound go
    /// without it.
    pub fn test_lifted(
        &self,
        q: &SecondQuery,
        s: &mut Scratch,
        counts: &mut SecondOrderCounts,
    ) -> bool {
        let SecondQuery {
            rotation,
            rho,
            eps,
            tbox,
            start,
            lifted,
            ..
        } = *q;
        s.tight = None;
        // (No LP yet: `Scratch::lp_correspondences` names none, not a test before.)
        s.row_src.clear();
        if tbox.lo.iter().zip(&tbox.hi).any(|(l, h)| l > h) {
            return true; // an empty (valid) box: no translation at all
        }
        if eps >= std::f64::consts::FRAC_PI_2 {
            return false; // every lens is empty
        }
        let sin_eps = eps.sin();
        let t_ref = tbox.centre();
        let w = tbox.half_widths();
        self.rays(rotation, eps + rho, start, s);
        self.build_rows(s, sin_eps, rho, &t_ref, &w);
        let (mut t_ref, mut w) = (t_ref, w);
        let mut rows = std::mem::take(&mut s.rows7);
        let (mut pruned, mut above) =
            self.relax::<7>(&mut rows, s, rho, &t_ref, &w, start, counts, None);
        let wide = TIGHTEN_WIDE * self.motions_scale();
        if !pruned && q.tighten && w.max() > wide {
            // Bound tightening of a kept cube (module comment): the box of the extreme t_j over
            // its rows (4), those rows rebuilt on it (smaller products), the test again, while
            // a pass shrinks the box by more than a tenth.
            let mut tight = *tbox;
            let mut sides = [true; 6];
            s.tight_src.clear();
            s.side_basis = [None; 6];
            for _pass in 0..TIGHTEN_PASSES {
                let Some(b) =
                    self.tightened(&mut rows, s, rho, &t_ref, &w, start, counts, &mut sides)
                else {
                    pruned = true; // no translation has slack within the margin
                    break;
                };
                let before = w.sum();
                tight = b.meet(&tight);
                (t_ref, w) = (tight.centre(), tight.half_widths());
                self.rebox_rows(s, rho, &t_ref, &w);
                (pruned, above) =
                    self.relax::<7>(&mut rows, s, rho, &t_ref, &w, start, counts, None);
                if pruned || w.sum() > TIGHTEN_CONTINUE * before || w.max() <= wide {
                    break;
                }
            }
            if !pruned {
                s.tight = Some(tight);
            }
        }
        s.rows7 = rows;
        if pruned || !lifted {
            return pruned;
        }
        // The LP of rows (5) cannot prove what that of rows (4) missed by more than the
        // products can add: each row (5) exceeds its row (4) by `Σ c_ij z_ij + β` at most,
        // under `2 ρ Σ_ij |c_ij| w_j` in the box of `z` (`β` is at most its first term), so the
        // lifted optimum is at most `above` + `s.lift_gap`; where that is within the margin it
        // cannot discard the cube and is skipped (`above = −1`, from the round limit or a
        // failed LP, never skips).
        if above >= 0.0 && above + s.lift_gap <= self.margin {
            return false;
        }
        // The LP of rows (5) starts from the corner rows that the LP of rows (4) needed (any
        // subset of the rows is valid).
        std::mem::swap(&mut s.seed_src, &mut s.row_src);
        let mut rows = std::mem::take(&mut s.rows16);
        let (pruned, _) = self.relax::<16>(&mut rows, s, rho, &t_ref, &w, start, counts, None);
        s.rows16 = rows;
        pruned
    }
}
