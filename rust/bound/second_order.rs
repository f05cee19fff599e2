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
use crate::lens::{Lens, LensAngle};
use crate::lp::dual;
use crate::problem::Problem;
use nalgebra::{Matrix3, Vector3};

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

/// `‖m‖_F`.
fn frobenius(m: &Matrix3<f64>) -> f64 {
    m.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// Whether the moving normal `n(ω) = n₀ + A ω` (`At = Aᵀ`) lies in both caps of the lens
/// `Λ(exp([ω]) p, exp([R_B ω]) q, ε)` for every `|ω| ≤ rho` (the conditions (2) of the module
/// comment): then row (3) holds for every rotation of the cube with error at most `ε`.
/// `p`, `q`, `n0` unit; `sin_eps = sin ε`; `rbt = R_Bᵀ`.
pub fn valid(
    n0: &Vector3<f64>,
    at: &Matrix3<f64>,
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    rbt: &Matrix3<f64>,
    sin_eps: f64,
    rho: f64,
) -> bool {
    valid_norm(n0, at, frobenius(at), p, q, rbt, sin_eps, rho)
}

/// [`valid`] with `a = ‖At‖_F` already computed.
#[allow(clippy::too_many_arguments)]
#[inline]
fn valid_norm(
    n0: &Vector3<f64>,
    at: &Matrix3<f64>,
    a: f64,
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    rbt: &Matrix3<f64>,
    sin_eps: f64,
    rho: f64,
) -> bool {
    let g1 = n0.cross(p) - at * p;
    let g2 = rbt * q.cross(n0) + at * q;
    let norm = (1.0 + 2.0 * rho * (at * n0).norm() + a * a * rho * rho).sqrt();
    let rem = rho * rho * (a + 0.5 * (1.0 + a * rho));
    let need = sin_eps * norm + SAFE + ORTHO * rho * (1.0 + a * rho);
    -n0.dot(p) - rho * g1.norm() - rem >= need && n0.dot(q) - rho * g2.norm() - rem >= need
}

/// The corner construction: `At` with `At p = n₀ × p`, `At q = R_Bᵀ (n₀ × q)`, `At n₀ = 0`, or
/// `None` where `p`, `q`, `n₀` are (nearly) dependent.
///
/// In closed form: with `d = p · (q × n₀)` the rows of `[p q n₀]⁻¹` are `(q × n₀)/d`,
/// `(n₀ × p)/d` and `(p × q)/d`, so `At = (u₁ v₁ᵀ + u₂ v₂ᵀ)/d` with `u₁ = n₀ × p`,
/// `v₁ = q × n₀`, `u₂ = R_Bᵀ (n₀ × q)`, `v₂ = n₀ × p` (two outer products; the third column
/// of `Y` is zero).
pub fn corner_at(
    n0: &Vector3<f64>,
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    rbt: &Matrix3<f64>,
) -> Option<Matrix3<f64>> {
    let (u1, v1, u2, d) = corner_factors(n0, p, q, rbt)?;
    // (One division; the matrix formed is the one `valid` then checks.)
    let at = (u1 * v1.transpose() + u2 * u1.transpose()) * (1.0 / d);
    at.iter().all(|v| v.is_finite()).then_some(at)
}

/// `(u₁, v₁, u₂, d)` of [`corner_at`].
type CornerFactors = (Vector3<f64>, Vector3<f64>, Vector3<f64>, f64);

/// The factors of [`corner_at`]: `(u₁, v₁, u₂, d)` (`v₂ = u₁`), or `None` where `d = 0`.
#[inline]
fn corner_factors(
    n0: &Vector3<f64>,
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    rbt: &Matrix3<f64>,
) -> Option<CornerFactors> {
    let v1 = q.cross(n0);
    let d = p.dot(&v1);
    if d == 0.0 || !d.is_finite() {
        return None;
    }
    let u1 = n0.cross(p);
    let u2 = rbt * n0.cross(q);
    Some((u1, v1, u2, d))
}

/// `‖At‖_F` of [`corner_at`] without forming it:
/// `‖u₁ v₁ᵀ + u₂ u₁ᵀ‖²_F = |u₁|² |v₁|² + |u₂|² |u₁|² + 2 (u₁ · u₂)(v₁ · u₁)`, over `d²`.
/// Only an estimate for choosing `α₂` ([`valid`] decides with the matrix itself).
fn corner_norm(
    n0: &Vector3<f64>,
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    rbt: &Matrix3<f64>,
) -> Option<f64> {
    let (u1, v1, u2, d) = corner_factors(n0, p, q, rbt)?;
    let uu = u1.norm_squared();
    let f2 = uu * (v1.norm_squared() + u2.norm_squared()) + 2.0 * u1.dot(&u2) * v1.dot(&u1);
    let a = f2.max(0.0).sqrt() / d.abs();
    a.is_finite().then_some(a)
}

/// The angle-independent products of a lens's rays `p`, `q` ([`lens_corners`]).
struct Chord {
    cross: Vector3<f64>,
    cross_norm: f64,
    diff: Vector3<f64>,
    d2: f64,
}

impl Chord {
    #[inline]
    fn new(p: &Vector3<f64>, q: &Vector3<f64>) -> Chord {
        let cross = p.cross(q);
        let diff = p - q;
        Chord {
            cross,
            cross_norm: cross.norm(),
            diff,
            d2: diff.norm_squared(),
        }
    }
}

/// The two corners of the lens `Λ(p, q, θ)` of the chord of `p`, `q` from `sin θ` alone (unit
/// up to rounding; the formulas of [`Lens::with_angle`] without its trigonometry), or `None`
/// where the lens has no corners (`2 sin θ ≥ |p − q|`, i.e. `γ ≤ 2θ`, or `p`, `q`
/// (anti)parallel).
#[inline]
fn lens_corners(chord: &Chord, sin_theta: f64) -> Option<[Vector3<f64>; 2]> {
    let Chord {
        cross,
        cross_norm,
        diff,
        d2,
    } = *chord;
    // (Written so that NaN gives None.)
    if cross_norm.is_nan() || cross_norm <= 1e-12 || sin_theta.is_nan() || sin_theta >= 1.0 {
        return None;
    }
    let cy = -2.0 * sin_theta / d2;
    let z2 = 1.0 - cy * cy * d2;
    if z2.is_nan() || z2 <= 0.0 {
        return None;
    }
    let cz = z2.sqrt() / cross_norm;
    let (a, b) = (diff * cy, cross * cz);
    Some([a + b, a - b])
}

/// `sin α₂` of the corner rows for a corner whose `‖At‖_F` is `a` (module comment).
fn corner_sin(sin_eps: f64, a: f64, rho: f64) -> f64 {
    let norm = (1.0 + a * a * rho * rho).sqrt();
    sin_eps * norm
        + rho * rho * (a + 0.5 * (1.0 + a * rho))
        + 2.0 * SAFE
        + 2.0 * ORTHO * rho * (1.0 + a * rho)
}

/// The valid corner rows of one correspondence: up to two `(n₀, At)` from the corners of
/// `Λ(p, q, α₂)` (two refinements of `α₂` from the corners' own `‖At‖`).
pub fn corner_rows(
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    rbt: &Matrix3<f64>,
    sin_eps: f64,
    rho: f64,
) -> Vec<(Vector3<f64>, Matrix3<f64>)> {
    let (rows, n) = corner_rows_fixed(p, q, rbt, sin_eps, rho);
    rows[..n].to_vec()
}

/// A corner row's `(n₀, At)`.
type CornerRow = (Vector3<f64>, Matrix3<f64>);

/// [`corner_rows`] without allocating: the rows and how many of them are valid (the search
/// builds them for every correspondence of every second-order test).
fn corner_rows_fixed(
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    rbt: &Matrix3<f64>,
    sin_eps: f64,
    rho: f64,
) -> ([CornerRow; 2], usize) {
    let mut out = [(Vector3::zeros(), Matrix3::zeros()); 2];
    // First the corners at ε itself, only for their ‖At‖ (they have no slack): the norm in
    // closed form, no matrix.
    let chord = Chord::new(p, q);
    let Some(corners) = lens_corners(&chord, sin_eps) else {
        return (out, 0);
    };
    let mut a_max = 0.0f64;
    for c in corners {
        // (Unit to rounding: an estimate needs no normalisation.)
        let Some(a) = corner_norm(&c, p, q, rbt) else {
            return (out, 0);
        };
        a_max = a_max.max(a);
    }
    let mut s = corner_sin(sin_eps, a_max * 1.02, rho).max(sin_eps * (1.0 + 1e-9));
    let mut n = 0;
    for _pass in 1..3 {
        let Some(corners) = lens_corners(&chord, s) else {
            return (out, 0);
        };
        n = 0;
        let mut a_max = 0.0f64;
        for c in corners {
            let n0 = c.normalize();
            let Some(at) = corner_at(&n0, p, q, rbt) else {
                return (out, 0);
            };
            let a = frobenius(&at);
            a_max = a_max.max(a);
            if valid_norm(&n0, &at, a, p, q, rbt, sin_eps, rho) {
                out[n] = (n0, at);
                n += 1;
            }
        }
        if n == 2 {
            break;
        }
        s = corner_sin(sin_eps, a_max * 1.02, rho).max(s * (1.0 + 1e-9));
    }
    (out, n)
}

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

    /// The centre rays `p`, `q` of the correspondences at `rotation`: of all of them, or where
    /// there are more than [`SecondOrder::max_correspondences`], of that many whose lenses at
    /// `alpha` are nearest to cutting `witness` (the largest residuals there, the lenses that
    /// decide the test). Leaving correspondences out only drops constraints, so every test on
    /// the subset is still valid.
    fn rays(&self, rotation: &Matrix3<f64>, alpha: f64, witness: &[f64; 3], s: &mut Scratch) {
        let rotation_bits = std::array::from_fn(|i| rotation[i].to_bits());
        let keep = self.max_correspondences;
        // A subset chosen by the caller for these tests and this rotation
        // ([`SecondOrder::choose`]): the same for every test of the cube, whatever its angle
        // and start.
        let preset = s.chosen_for == Some((self.id, rotation_bits));
        // The translation box and the test of a cube ask for the same rays: computed once.
        let key = RaysKey {
            id: self.id,
            rotation: rotation_bits,
            alpha: if preset { 0 } else { alpha.to_bits() },
            witness: if preset {
                [0; 3]
            } else {
                witness.map(f64::to_bits)
            },
            keep,
        };
        if s.rays_key == Some(key) {
            return;
        }
        s.rays_key = Some(key);
        if preset {
            s.rb_r.clear();
            s.rb_r
                .extend(self.problem.motions.iter().map(|m| m.rotation * rotation));
            s.corrs.clear();
            for &k in &s.chosen {
                let c = &self.problem.correspondences[k];
                s.corrs.push(Corr {
                    p: rotation * c.ray_i,
                    q: (s.rb_r[c.motion] * c.ray_j).normalize(),
                    motion: c.motion,
                    k: k as u32,
                    corners: [Row::default(); 2],
                    n_corners: 0,
                });
            }
            return;
        }
        s.corrs.clear();
        // q = R_B R x_j with R_B R formed once per motion.
        s.rb_r.clear();
        s.rb_r
            .extend(self.problem.motions.iter().map(|m| m.rotation * rotation));
        let corr = |k: usize, rb_r: &[Matrix3<f64>]| {
            let c = &self.problem.correspondences[k];
            Corr {
                p: rotation * c.ray_i,
                q: (rb_r[c.motion] * c.ray_j).normalize(),
                motion: c.motion,
                k: k as u32,
                corners: [Row::default(); 2],
                n_corners: 0,
            }
        };
        let n = self.problem.correspondences.len();
        let keep = self.max_correspondences;
        if n <= keep || alpha >= std::f64::consts::FRAC_PI_2 {
            s.corrs.extend((0..n).map(|k| corr(k, &s.rb_r)));
            return;
        }
        // Scored first (the rays alone), the records built for the kept ones only.
        let angle = LensAngle::new(alpha);
        let t = Vector3::from(*witness);
        self.motions.baselines_at(&t, &mut s.taus);
        s.scored.clear();
        let (taus, rb_r) = (&s.taus, &s.rb_r);
        s.scored.extend(
            self.problem
                .correspondences
                .iter()
                .enumerate()
                .map(|(k, c)| {
                    let p = rotation * c.ray_i;
                    let q = (rb_r[c.motion] * c.ray_j).normalize();
                    let v = Lens::with_angle(&p, &q, &angle)
                        .map_or(f64::NEG_INFINITY, |l| l.support_value(&taus[c.motion]));
                    (v, k)
                }),
        );
        let scored = &mut s.scored;
        scored.select_nth_unstable_by(keep, |a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        scored.truncate(keep);
        scored.sort_unstable_by_key(|&(_, k)| k);
        let (scored, rb_r) = (&s.scored, &s.rb_r);
        s.corrs.extend(scored.iter().map(|&(_, k)| corr(k, rb_r)));
    }

    /// Sets the subset of at most [`SecondOrder::max_correspondences`] correspondences that
    /// these tests use for the cube of centre `rotation`: those of the largest scores of
    /// `scored` (`(score, correspondence)`, e.g. the first-order lens residuals at the cube's
    /// witness: the lenses nearest to cutting it). Any subset keeps every test valid (fewer
    /// rows, a weaker relaxation); this one saves the tests their own scoring of every
    /// correspondence (one support value each).
    pub fn choose(
        &self,
        rotation: &Matrix3<f64>,
        scored: impl Iterator<Item = (f64, usize)>,
        s: &mut Scratch,
    ) {
        let keep = self.max_correspondences;
        let n = self.problem.correspondences.len();
        s.scored.clear();
        s.scored.extend(scored.filter(|&(_, k)| k < n));
        if s.scored.len() > keep {
            s.scored
                .select_nth_unstable_by(keep, |a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            s.scored.truncate(keep);
        }
        s.chosen.clear();
        s.chosen.extend(s.scored.iter().map(|&(_, k)| k));
        s.chosen.sort_unstable();
        s.chosen.dedup();
        s.chosen_for = Some((self.id, std::array::from_fn(|i| rotation[i].to_bits())));
        s.rays_key = None;
    }

    /// Sets the correspondences whose corner rows start the LPs of the next
    /// [`SecondOrder::translation_box`] (e.g. those whose lenses the cube's first-order test
    /// cut last, [`crate::feasibility::Scratch::hints`]): its working set begins with their
    /// rows instead of none. Any rows of the box's LP are valid, so the box stays valid; it
    /// only saves cutting-plane rounds.
    pub fn seed_box(&self, correspondences: &[u32], s: &mut Scratch) {
        s.box_seed.clear();
        s.box_seed.extend_from_slice(correspondences);
        s.box_seed.sort_unstable();
        s.box_seed.dedup();
    }

    /// A valid translation box for the cube with centre `rotation` at `alpha = ε + δ`: the
    /// extreme `t_j` over the corner rows of §3 of every correspondence (and `|t|_∞ ≤ t_max`),
    /// each certified by the dual bound of its LP; `witness`, a translation that satisfies
    /// every exact cone of the cube's first-order test within the margin, starts the LPs.
    /// Returns `None` where no row bounds anything (then the full box holds).
    pub fn translation_box(
        &self,
        rotation: &Matrix3<f64>,
        alpha: f64,
        witness: &[f64; 3],
        s: &mut Scratch,
        counts: &mut SecondOrderCounts,
    ) -> TranslationBox {
        let tm = self.t_max;
        let full = TranslationBox {
            lo: [-tm; 3],
            hi: [tm; 3],
        };
        self.rays(rotation, alpha, witness, s);
        let angle = LensAngle::new(alpha);
        s.box_rows.clear();
        s.box_work.clear();
        // The seeded correspondences' rows join the working set at once (both lists ascend).
        let mut seed = 0;
        // Scaled: t = tm u, rows relaxed by the margin (the witness is within it of every
        // exact cone, hence of every lens row).
        let start: [f64; 3] = std::array::from_fn(|i| (witness[i] / tm).clamp(-1.0, 1.0));
        for c in &s.corrs {
            let before = s.box_rows.len();
            if let Some(lens) = Lens::with_angle(&c.p, &c.q, &angle) {
                for n in lens.corner_normals() {
                    let r = self.motions.row(c.motion, &n);
                    let b = (r.b + 2.0 * self.margin) / tm;
                    let h = r.a;
                    // Keep the start feasible (a row violated by it by rounding is relaxed).
                    let at_start = h[0] * start[0] + h[1] * start[1] + h[2] * start[2];
                    s.box_rows.push((h, b.max(at_start)));
                }
            }
            while seed < s.box_seed.len() && s.box_seed[seed] < c.k {
                seed += 1;
            }
            if seed < s.box_seed.len() && s.box_seed[seed] == c.k {
                s.box_work.extend_from_slice(&s.box_rows[before..]);
            }
        }
        s.box_seed.clear();
        if s.box_rows.is_empty() {
            return full;
        }
        let (lo, hi) = ([-1.0; 3], [1.0; 3]);
        let mut out = full;
        // Cutting planes: each LP over a working set of the rows, the rows most violated at
        // its optimum added until none is (then it is the optimum over all of them). The dual
        // bound of any subset of the rows bounds the LP over all of them (fewer rows, a lower
        // minimum), so every round's bound is valid. The working set is kept from one
        // coordinate to the next (and starts with the rows of the seeded correspondences).
        for j in 0..3 {
            for sign in [1.0, -1.0] {
                let mut c = [0.0; 3];
                c[j] = sign;
                let mut bound = f64::NEG_INFINITY;
                // The dual method, first from the box's vertex that minimises `c · u` (dual
                // feasible without rows: the side of `u_j` against `c` with multiplier 1, the
                // sides nearest the start for the others), then from the last round's basis;
                // the primal method from the start where it fails.
                let mut basis = std::array::from_fn(|v| {
                    let lower = if v == j { sign > 0.0 } else { start[v] <= 0.0 };
                    active_set::BOX_SIDE + 2 * v + usize::from(!lower)
                });
                for _round in 0..BOX_ROUNDS {
                    counts.lps += 1;
                    let ans = match dual::resolve(&s.box_work, &c, &lo, &hi, &basis, f64::INFINITY)
                    {
                        Some(d) => d.into_answer(),
                        None => {
                            let Some(ans) = active_set::solve_with(
                                &s.box_work,
                                &c,
                                &lo,
                                &hi,
                                &start,
                                &mut s.buf,
                            ) else {
                                break;
                            };
                            ans
                        }
                    };
                    if !ans.optimal {
                        break;
                    }
                    if let Some(b) = ans.basis {
                        basis = b;
                    }
                    // min sign·u_j ≥ bound over the working set, hence over every row
                    // (weak duality).
                    bound = active_set::dual_bound(
                        &s.box_work,
                        &c,
                        &lo,
                        &hi,
                        ans.active_rows(),
                        ans.row_multipliers(),
                    );
                    let x = ans.x;
                    s.box_cut.clear();
                    s.box_cut
                        .extend(s.box_rows.iter().enumerate().filter_map(|(k, (h, b))| {
                            let v = h[0] * x[0] + h[1] * x[1] + h[2] * x[2] - b;
                            (v > BOX_VIOLATION).then_some((v, k))
                        }));
                    if s.box_cut.is_empty() {
                        break;
                    }
                    if s.box_cut.len() > BOX_CUTS {
                        s.box_cut
                            .select_nth_unstable_by(BOX_CUTS, |a, b| b.0.total_cmp(&a.0));
                        s.box_cut.truncate(BOX_CUTS);
                    }
                    for &(_, k) in &s.box_cut {
                        s.box_work.push(s.box_rows[k]);
                    }
                }
                if bound == f64::NEG_INFINITY {
                    continue;
                }
                let pad = 1e-9 + 1e-12 * bound.abs();
                let v = (bound - pad) * tm;
                if sign > 0.0 {
                    out.lo[j] = out.lo[j].max(v);
                } else {
                    out.hi[j] = out.hi[j].min(-v);
                }
            }
        }
        out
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

    /// The LP of rows (4) (`M = 7`: `t`, `ω`, slack; `β` in the right side) or of rows (5)
    /// (`M = 16`: `t`, `ω`, `z`, slack), by cutting planes over the corner rows of `s`.
    /// With `coord = None` the test: `true` where the LP proves the slack above the margin.
    /// With `coord = Some((j, sign))` bound tightening: returns `b` with `sign · u_j ≥ b` for
    /// every point of the rows with slack at most the margin (`t = t_ref + w ⊙ u`; every
    /// feasible `(R, t)` satisfies its rows with slack 0), from the dual bound of
    /// `min sign · u_j` over them (valid for any subset of the rows, so at every round), or
    /// `−1` (the box) where no LP certified anything; a `b > 1` proves that no point has slack
    /// within the margin.
    #[allow(clippy::too_many_arguments)]
    fn relax<const M: usize>(
        &self,
        rows: &mut Vec<([f64; M], f64)>,
        s: &mut Scratch,
        rho: f64,
        t_ref: &Vector3<f64>,
        w: &Vector3<f64>,
        start: &[f64; 3],
        counts: &mut SecondOrderCounts,
        coord: Option<(usize, f64)>,
    ) -> (bool, f64) {
        let lifted = M == 16;
        let sl = M - 1; // the slack
                        // Scaled unknowns: t = t_ref + w ⊙ u, ω = ρ v, z_ij = ρ w_j ζ_ij, s = scale · s'.
        let scale = self.t_max.max(1e-300);
        let wv = Vector3::from_fn(|i, _| w[i].max(1e-300 * scale));
        let to_lp = |r: &Row| -> ([f64; M], f64) {
            let mut h = [0.0; M];
            for i in 0..3 {
                h[i] = r.a_t[i] * wv[i] / scale;
                h[3 + i] = r.a_w[i] * rho / scale;
                if lifted {
                    for j in 0..3 {
                        h[Z + 3 * i + j] = r.c[(i, j)] * rho * wv[j] / scale;
                    }
                }
            }
            h[sl] = -1.0;
            let beta = if lifted { 0.0 } else { r.beta };
            (h, (r.b + beta - r.a_t.dot(t_ref)) / scale)
        };
        let mut lo = [-1.0; M];
        let mut hi = [1.0; M];
        lo[sl] = -(4.0 * self.t_max * 3f64.sqrt() + self.motions_scale()) / scale - 1.0;
        hi[sl] = 1e9;
        let margin = self.margin / scale;
        let mut x = [0.0; M];
        for i in 0..3 {
            x[i] = if w[i] > 0.0 {
                ((start[i] - t_ref[i]) / wv[i]).clamp(-1.0, 1.0)
            } else {
                0.0
            };
        }
        rows.clear();
        s.row_src.clear();
        if !lifted {
            s.seed_x = None;
        }
        // |ω| ≤ ρ: facets of polytopes around the ball, v = ω/ρ: |v|₁ ≤ √3 and
        // |v_i| + |v_j| ≤ √2 (both hold on the ball), which cut the box's corners.
        for signs in 0..8u32 {
            let mut h = [0.0; M];
            for i in 0..3 {
                h[3 + i] = if signs & (1 << i) == 0 { 1.0 } else { -1.0 };
            }
            rows.push((h, 3f64.sqrt()));
        }
        for (i, j) in [(0, 1), (0, 2), (1, 2)] {
            for (si, sj) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                let mut h = [0.0; M];
                h[3 + i] = si;
                h[3 + j] = sj;
                rows.push((h, 2f64.sqrt()));
            }
        }
        // (The z_ij = ω_i (t − t_ref)_j of rows (5) are kept in their boxes |ζ_ij| ≤ 1 alone:
        // McCormick's envelopes tying them to u and v made the active-set LP stop at
        // degenerate vertices in a third of the tests on CS_synthetic_1.)
        let n_fixed = rows.len();
        if lifted && coord.is_none() {
            if let Some(x6) = s.seed_x.take() {
                x[..6].copy_from_slice(&x6);
            }
            for i in 0..s.seed_src.len() {
                let (k, j) = s.seed_src[i];
                rows.push(to_lp(&s.corrs[k].corners[j]));
                s.row_src.push((k, j));
            }
        }
        if coord.is_some() {
            for i in 0..s.tight_src.len() {
                let (k, j) = s.tight_src[i];
                rows.push(to_lp(&s.corrs[k].corners[j]));
                s.row_src.push((k, j));
            }
        }
        let mut c = [0.0; M];
        c[sl] = 1.0;
        let mut best = -1.0f64;
        if let Some((j, sign)) = coord {
            c = [0.0; M];
            c[j] = sign;
            hi[sl] = margin;
        }
        let mut basis = None;
        // A tightening LP starts from the last basis of the same side's LP in the test's pass
        // before (its rows keep their indices: the fixed rows, then the test's tightening rows
        // in order), where that is still dual feasible (else from the cold basis below).
        let side = coord.map(|(j, sign)| 2 * j + usize::from(sign < 0.0));
        if let (Some(side), 7) = (side, M) {
            if let Some(b) = s.side_basis[side] {
                if b.iter()
                    .all(|&id| id >= active_set::BOX_SIDE || id < rows.len())
                {
                    let mut w = [0usize; M];
                    w.copy_from_slice(&b);
                    basis = Some(w);
                }
            }
        }
        for round in 0..self.max_rounds {
            let t = t_ref + wv.component_mul(&Vector3::new(x[0], x[1], x[2]));
            let om = Vector3::new(x[3], x[4], x[5]) * rho;
            let z = if lifted {
                Matrix3::from_fn(|i, j| x[Z + 3 * i + j] * rho * wv[j])
            } else {
                Matrix3::zeros()
            };
            self.separate(s, &t, &om, &z, lifted);
            // Rows of the LP count as met (its optimum meets them to its own tolerance, which
            // may exceed the margin): adding them again would repeat the round unchanged.
            let in_lp = &s.row_src;
            s.violated.retain(|&(_, k, j)| !in_lp.contains(&(k, j)));
            if s.violated.is_empty() && (round > 0 || s.row_src.is_empty()) {
                // A point that satisfies every row built: kept (the test), or the LP's optimum
                // over every row (tightening). In the test, its largest row value, at most
                // the LP's slack (the rows of the LP) or the margin (the others): an upper
                // bound of the LP's optimum over every row, robot units.
                if coord.is_none() {
                    if !lifted {
                        s.seed_x = Some(std::array::from_fn(|i| x[i]));
                    }
                    return (false, (x[sl] * scale).max(self.margin));
                }
                return (false, best);
            }
            if s.violated.len() > CUTS_PER_ROUND {
                s.violated
                    .select_nth_unstable_by(CUTS_PER_ROUND, |a, b| b.0.total_cmp(&a.0));
                s.violated.truncate(CUTS_PER_ROUND);
            }
            for i in 0..s.violated.len() {
                let (_, k, j) = s.violated[i];
                rows.push(to_lp(&s.corrs[k].corners[j]));
                s.row_src.push((k, j));
            }
            // A feasible start: the slack at the largest residual.
            let mut s0 = lo[sl];
            for (h, g) in &rows[n_fixed..] {
                let v: f64 = (0..sl).map(|i| h[i] * x[i]).sum::<f64>() - g;
                s0 = s0.max(v);
            }
            x[sl] = (s0 * (1.0 + 1e-12) + 1e-15).min(hi[sl]);
            counts.lps += 1;
            // The dual method from the last round's basis (still dual feasible: only rows were
            // added), the first round from a cold basis of box sides: the slack's lower side
            // (the test), or the side of `u_j` against `c` (tightening; the others' sides
            // nearest `x`, multipliers 0). Where it fails, the primal method from `x`. It stops
            // once its objective passes the margin (the test) or 1 (tightening: `u_j` cannot
            // exceed its box, so no point of the rows is within the margin): its multipliers
            // then bound the LP from below all the same (checked below).
            let stop = if coord.is_none() { margin } else { 1.0 };
            let cold = match coord {
                None => dual::slack_basis(&x, &lo, &hi),
                Some((j, sign)) => std::array::from_fn(|v| {
                    let upper = if v == j {
                        sign < 0.0
                    } else {
                        v == sl || x[v] > 0.5 * (lo[v] + hi[v])
                    };
                    active_set::BOX_SIDE + 2 * v + usize::from(upper)
                }),
            };
            let restarted = dual::resolve(rows, &c, &lo, &hi, &basis.unwrap_or(cold), stop)
                .or_else(|| {
                    basis
                        .is_some()
                        .then(|| dual::resolve(rows, &c, &lo, &hi, &cold, stop))
                        .flatten()
                });
            let above = restarted.is_some_and(|d| d.stop == dual::Stop::Above);
            let ans = match restarted {
                Some(d) => d.into_answer(),
                None => {
                    let Some(ans) = active_set::solve_with(rows, &c, &lo, &hi, &x, &mut s.buf)
                    else {
                        return (false, best);
                    };
                    ans
                }
            };
            if !ans.optimal && !above {
                return (false, best);
            }
            basis = ans.basis;
            if let (Some(side), 7, Some(b)) = (side, M, ans.basis) {
                let mut w = [0usize; 7];
                w.copy_from_slice(&b);
                s.side_basis[side] = Some(w);
            }
            let bound = active_set::dual_bound(
                rows,
                &c,
                &lo,
                &hi,
                ans.active_rows(),
                ans.row_multipliers(),
            );
            if coord.is_some() {
                best = best.max(bound);
                if above {
                    return (false, best);
                }
                x = ans.x;
                continue;
            }
            if bound > margin {
                return (true, best);
            }
            // The same multipliers on the rows (5) of these rows ([`lifted_bound`]): a valid
            // bound of the LP of rows (5) at the cost of the active rows alone.
            if !lifted && lifted_bound(bound, n_fixed, &ans, s, rho, &wv, scale) > margin {
                counts.lifted_bounds += 1;
                return (true, best);
            }
            if above {
                return (false, best); // above the margin only to rounding: kept
            }
            x = ans.x;
            if x[sl] > margin {
                return (false, best); // not proven, but above the margin: give up (kept)
            }
        }
        (false, best)
    }

    /// The corner rows (4) of every correspondence of `s` for the box of centre `t_ref` and
    /// half-widths `w`.
    fn build_rows(
        &self,
        s: &mut Scratch,
        sin_eps: f64,
        rho: f64,
        t_ref: &Vector3<f64>,
        w: &Vector3<f64>,
    ) {
        self.motions.baselines_at(t_ref, &mut s.tau_ref);
        let mut gap = 0.0f64;
        for c in s.corrs.iter_mut() {
            let rbt = &self.rbt[c.motion];
            let m = &self.motions.m[c.motion];
            let tb = &self.motions.tb[c.motion];
            let tr = &s.tau_ref[c.motion];
            let (rows, n) = corner_rows_fixed(&c.p, &c.q, rbt, sin_eps, rho);
            for (k, (n0, at)) in rows[..n].iter().enumerate() {
                c.corners[k] = make_row(n0, at, m, tb, tr, w, rho);
                gap = gap.max(c.corners[k].beta_box);
            }
            c.n_corners = n;
        }
        s.lift_gap = 2.0 * gap;
    }

    /// The rows (4) of `s` rebuilt on the box of centre `t_ref` and half-widths `w` (the same
    /// corners: only the products' bounds and `a_w` depend on the box, [`Row::rebox`]).
    fn rebox_rows(&self, s: &mut Scratch, rho: f64, t_ref: &Vector3<f64>, w: &Vector3<f64>) {
        let mut gap = 0.0f64;
        for c in s.corrs.iter_mut() {
            for r in c.corners[..c.n_corners].iter_mut() {
                r.rebox(t_ref, w, rho);
                gap = gap.max(r.beta_box);
            }
        }
        s.lift_gap = 2.0 * gap;
    }

    /// Bound tightening over the rows (4) of `s` on the box of centre `t_ref` and half-widths
    /// `w` (which holds every feasible `t`): the least and largest `t_j` over the points of the
    /// rows with slack at most the margin, each from the dual bound of its LP
    /// ([`SecondOrder::relax`]), so the box returned holds every feasible `t` too; `None`
    /// where a bound proves that no point of the rows is within the margin.
    #[allow(clippy::too_many_arguments)]
    fn tightened(
        &self,
        rows: &mut Vec<([f64; 7], f64)>,
        s: &mut Scratch,
        rho: f64,
        t_ref: &Vector3<f64>,
        w: &Vector3<f64>,
        start: &[f64; 3],
        counts: &mut SecondOrderCounts,
        sides: &mut [bool; 6],
    ) -> Option<TranslationBox> {
        let mut u_lo = [-1.0f64; 3];
        let mut u_hi = [1.0f64; 3];
        for j in 0..3 {
            if w[j] <= 0.0 {
                continue;
            }
            for sign in [1.0, -1.0] {
                let side = 2 * j + usize::from(sign < 0.0);
                if !sides[side] {
                    continue;
                }
                let (_, b) =
                    self.relax::<7>(rows, s, rho, t_ref, w, start, counts, Some((j, sign)));
                for i in 0..s.row_src.len() {
                    let r = s.row_src[i];
                    if !s.tight_src.contains(&r) {
                        s.tight_src.push(r);
                    }
                }
                if b < TIGHTEN_SIDE_GAIN - 1.0 {
                    sides[side] = false;
                }
                // (Padded for the rounding of t = t_ref + w u.)
                let b = b - 1e-9 - 1e-12 * b.abs();
                if sign > 0.0 {
                    u_lo[j] = u_lo[j].max(b);
                } else {
                    u_hi[j] = u_hi[j].min(-b);
                }
                if u_lo[j] > u_hi[j] {
                    return None;
                }
            }
        }
        Some(TranslationBox {
            lo: std::array::from_fn(|j| t_ref[j] + w[j] * u_lo[j]),
            hi: std::array::from_fn(|j| t_ref[j] + w[j] * u_hi[j]),
        })
    }

    fn motions_scale(&self) -> f64 {
        self.motions.tb.iter().map(|t| t.norm()).fold(0.0, f64::max)
    }

    /// The rows violated beyond the margin at `(t, ω, z)` (rows (5) where `lifted`, else rows
    /// (4) at `(t, ω)`): per correspondence the more violated of its corner rows.
    fn separate(
        &self,
        s: &mut Scratch,
        t: &Vector3<f64>,
        om: &Vector3<f64>,
        z: &Matrix3<f64>,
        lifted: bool,
    ) {
        s.violated.clear();
        for (k, c) in s.corrs.iter().enumerate() {
            // (The last of equal values, as `max_by`; indices, not copies of the rows.)
            let mut best = (f64::NEG_INFINITY, usize::MAX);
            for (j, r) in c.corners[..c.n_corners].iter().enumerate() {
                let v = r.value(t, om, z, lifted);
                if v > self.margin && v >= best.0 {
                    best = (v, j);
                }
            }
            if best.1 != usize::MAX {
                s.violated.push((best.0, k, best.1));
            }
        }
    }
}

/// A Lagrangian bound with the shared products, from the multipliers `λ` of an answer `ans` of
/// the LP of rows (4) (scaled as in [`SecondOrder::relax`], its dual bound `bound`): the same
/// multipliers on the exact rows (3) of the same corner rows (`s.row_src`; the fixed rows on
/// `ω` are the same). Rows (3) are rows (4) with `β` replaced by the product
/// `Σ_ij c_ij z_ij = ωᵀ c d`, `d = t − t_ref`, shared by all rows (as in rows (5)); so the
/// `λ`-weighted sum of rows (3) is the one of rows (4) plus `Σ_k λ_k β_k + ωᵀ D d` with
/// `D = Σ_k λ_k c_k`, and over `|ω| ≤ ρ` and the box `ωᵀ D d ≥ −ρ Σ_j |D_j| w_j`
/// ([`column_form`]). Hence `bound + Σ_k λ_k β_k − ρ Σ_j |D_j| w_j` (scaled) bounds the
/// slack of every `(t, ω)` of the cube and box from below (weak duality, valid for any
/// `λ ≥ 0`, [`active_set::dual_bound`]); it is at least `bound` to rounding, since
/// `|D_j| ≤ Σ_k λ_k |c_k,j|` and `β_k` is the column form `ρ Σ_j |c_k,j| w_j` (the least of
/// its three forms, [`make_row`]), and at least the bound of rows (5)
/// with these multipliers (their box of `z` contains these products). A cube is infeasible
/// where it exceeds the margin.
#[allow(clippy::too_many_arguments)]
fn lifted_bound<const M: usize>(
    bound: f64,
    n_fixed: usize,
    ans: &active_set::Answer<M>,
    s: &Scratch,
    rho: f64,
    wv: &Vector3<f64>,
    scale: f64,
) -> f64 {
    let mut gain = 0.0;
    let mut d = Matrix3::<f64>::zeros();
    for (&r, &l) in ans.active_rows().iter().zip(ans.row_multipliers()) {
        let l = l.max(0.0);
        if r < n_fixed || l == 0.0 {
            continue;
        }
        let (k, j) = s.row_src[r - n_fixed];
        let row = &s.corrs[k].corners[j];
        gain += l * row.beta / scale;
        d += row.c * (l * rho / scale);
    }
    // The products' least value over |ω| ≤ ρ and the box ([`column_form`]; `ρ` is in `d`).
    bound + gain - column_form(&d, wv)
}

/// `Σ_j |c_j| w_j` over the columns `c_j` of `c`: with `|ω| ≤ ρ` (the chart's lemma) and
/// `|d_j| ≤ w_j`, `|ωᵀ c d| = |Σ_j d_j (c_j · ω)| ≤ ρ Σ_j |c_j| w_j`, at most both
/// `ρ Σ_ij |c_ij| w_j` (`|c_j| ≤ Σ_i |c_ij|`) and `ρ ‖c‖_F |w|` (Cauchy-Schwarz).
fn column_form(c: &Matrix3<f64>, w: &Vector3<f64>) -> f64 {
    (0..3).map(|j| c.column(j).norm() * w[j]).sum()
}

/// Rows (4) and (5) of `(n₀, At)` for a correspondence of motion data `M = R_B − I`, `t_B`, at
/// the reference baseline `tau_ref = M t_ref + t_B` and box half-widths `w`: `c = At M`
/// multiplies `z = ω (t − t_ref)ᵀ`, and `β = ρ Σ_j |c_j| w_j` ([`column_form`], at most the
/// box form `ρ Σ_ij |c_ij| w_j`, kept as `beta_box`, and the Frobenius form) bounds
/// `|Σ c_ij z_ij|`.
fn make_row(
    n0: &Vector3<f64>,
    at: &Matrix3<f64>,
    m: &Matrix3<f64>,
    tb: &Vector3<f64>,
    tau_ref: &Vector3<f64>,
    w: &Vector3<f64>,
    rho: f64,
) -> Row {
    let c = at * m;
    let (beta_box, beta) = product_bounds(&c, w, rho);
    Row {
        beta_box,
        a_t: m.transpose() * n0,
        a_w: at * tau_ref,
        c,
        beta,
        b: -n0.dot(tb),
        at_tb: at * tb,
    }
}

/// The bounds of a row's products `ω · c (t − t_ref)` over `|ω| ≤ ρ` and the box of
/// half-widths `w`: `(ρ Σ_ij |c_ij| w_j, β)`, the box form (the most `Σ c_ij z_ij` reaches in
/// the box of `z`) and `β`, the column form, which is at most the box and Frobenius forms
/// (`|c_j| ≤ Σ_i |c_ij|`; Cauchy-Schwarz), so it alone is `β`.
fn product_bounds(c: &Matrix3<f64>, w: &Vector3<f64>, rho: f64) -> (f64, f64) {
    let mut beta = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            beta += c[(i, j)].abs() * w[j];
        }
    }
    (rho * beta, rho * column_form(c, w))
}

impl Row {
    /// The same corner row (the same `n₀`, `At`) on the box of centre `t_ref` and half-widths
    /// `w`: the box enters only `a_w` and the products' bounds (`β`, `beta_box`), as in
    /// [`make_row`].
    fn rebox(&mut self, t_ref: &Vector3<f64>, w: &Vector3<f64>, rho: f64) {
        (self.beta_box, self.beta) = product_bounds(&self.c, w, rho);
        self.a_w = self.c * t_ref + self.at_tb;
    }

    /// The value of row (5) at `(t, ω, z)`, or of row (4) at `(t, ω)` (robot units).
    fn value(&self, t: &Vector3<f64>, om: &Vector3<f64>, z: &Matrix3<f64>, lifted: bool) -> f64 {
        let v = self.a_t.dot(t) + self.a_w.dot(om) - self.b;
        if lifted {
            v + self.c.component_mul(z).sum()
        } else {
            v - self.beta
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::{correspondence_error, max_error};
    use crate::so3::{exp, log, skew, Cube};
    use crate::testutil::Rng;

    /// A correspondence of motion `(rb, tb)` at translation `t`: rays of a point, turned a
    /// little so that the error is positive; returns `(b, c, tau, e)`.
    fn draw(
        rng: &mut Rng,
        rb: &Matrix3<f64>,
        tb: &Vector3<f64>,
        t: &Vector3<f64>,
        turn: f64,
    ) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>, f64) {
        let tau = (rb - Matrix3::identity()) * t + tb;
        let x = rng.unit_vector() * rng.uniform(0.3, 5.0);
        let b = (x.normalize() + rng.unit_vector() * rng.uniform(0.0, turn)).normalize();
        let c = ((x - tau).normalize() + rng.unit_vector() * rng.uniform(0.0, turn)).normalize();
        let e = correspondence_error(&b, &c, &tau);
        (b, c, tau, e)
    }

    /// The remainder (1) of the module comment.
    #[test]
    fn exp_remainder_is_at_most_half_the_squared_angle() {
        let mut rng = Rng::new(90);
        for _ in 0..100000 {
            let w = rng.unit_vector() * rng.uniform(0.0, 3.0);
            let v = rng.unit_vector();
            let r = exp(&w) * v - v - w.cross(&v);
            assert!(r.norm() <= 0.5 * w.norm_squared() * (1.0 + 1e-12) + 1e-15);
        }
    }

    /// Validity of the moving rows, ALGORITHM.md §7 style: for 10⁵ random correspondences with
    /// known exact error `e` at a rotation `ω` (`|ω| ≤ ρ`) away from the centre, every row that
    /// [`valid`] accepts — the corner rows of the search, and rows of the other choices
    /// `At = [n₀]×`, `R_Bᵀ [n₀]×` at support points near the arcs (the lemma holds for any
    /// `At`) — in the form (3) and in the linear form (4) over a box around the true `t`,
    /// holds at the true `(t, ω)`, and so does the lifted form (5) at `z = ω (t − t_ref)ᵀ`, whose
    /// `z` term `β` bounds.
    #[test]
    fn moving_rows_hold_for_every_rotation_of_the_ball() {
        let mut rng = Rng::new(91);
        let (mut rows, mut corner, mut arc) = (0usize, 0usize, 0usize);
        for trial in 0..100000 {
            let rho = [0.2, 0.05, 0.01, 1e-3, 1e-4][trial % 5];
            let rb = rng.rotation(0.0, 2.0);
            let tb = rng.unit_vector() * rng.uniform(0.0, 1.0);
            let t = rng.unit_vector() * rng.uniform(0.0, 0.5);
            let turn = [0.0, 1e-3, 0.02, 0.1][(trial / 5) % 4];
            let (b, c, tau, e) = draw(&mut rng, &rb, &tb, &t, turn);
            let eps = e;
            let om = rng.unit_vector()
                * if trial % 3 == 0 {
                    rho
                } else {
                    rng.uniform(0.0, rho)
                };
            let p = exp(&-om) * b;
            let q = (exp(&-(rb * om)) * c).normalize();
            let rbt = rb.transpose();
            let se = eps.sin();
            let mut cands = corner_rows(&p, &q, &rbt, se, rho);
            corner += cands.len();
            let arc_sin = corner_sin(se, 2f64.sqrt(), rho) + 1e-12;
            if arc_sin < 1.0 {
                if let Some(lens) = Lens::new(&p, &q, arc_sin.asin()) {
                    let [i1, i2] = lens.in_plane_points();
                    let vs = [
                        tau + tau.cross(&om),
                        tau + tau.cross(&(rb * om)),
                        i1 + rng.unit_vector() * 0.1,
                        i2 + rng.unit_vector() * 0.1,
                    ];
                    for v in vs {
                        let n0 = lens.support(&v).1.normalize();
                        for at in [skew(&n0), rbt * skew(&n0)] {
                            if valid(&n0, &at, &p, &q, &rbt, se, rho) {
                                cands.push((n0, at));
                                arc += 1;
                            }
                        }
                    }
                }
            }
            let m = rb - Matrix3::identity();
            let w = Vector3::from_fn(|_, _| rng.uniform(0.0, 0.2));
            let t_ref = t + Vector3::from_fn(|i, _| rng.uniform(-w[i], w[i]));
            let tau_ref = m * t_ref + tb;
            for (n0, at) in cands {
                let scale = 1e-12 * (1.0 + tau.norm());
                let v3 = n0.dot(&tau) + om.dot(&(at * tau));
                assert!(v3 <= scale, "trial {trial}: row (3) violated by {v3}");
                let r = make_row(&n0, &at, &m, &tb, &tau_ref, &w, rho);
                let v4 = r.value(&t, &om, &Matrix3::zeros(), false);
                assert!(v4 <= scale, "trial {trial}: row (4) violated by {v4}");
                let z = om * (t - t_ref).transpose();
                let v5 = r.value(&t, &om, &z, true);
                assert!(v5 <= scale, "trial {trial}: row (5) violated by {v5}");
                assert!(r.c.component_mul(&z).sum().abs() <= r.beta * (1.0 + 1e-12) + 1e-15);
                rows += 1;
            }
        }
        eprintln!("{rows} rows checked ({corner} corner, {arc} arc support)");
        assert!(corner > 50000 && arc > 20000, "{corner} corner, {arc} arc");
    }

    /// The closed forms of the corner construction: `At` maps `p`, `q`, `n₀` as stated,
    /// `‖At‖_F` matches the matrix, and the corners from `sin θ` are those of [`Lens`].
    #[test]
    fn corner_closed_forms_match_their_definitions() {
        let mut rng = Rng::new(93);
        let mut checked = 0;
        for _ in 0..20000 {
            let rb = rng.rotation(0.0, 2.0);
            let rbt = rb.transpose();
            let p = rng.unit_vector();
            let q = rng.unit_vector();
            let theta = rng.uniform(0.0, 0.3);
            let Some(lens) = Lens::new(&p, &q, theta) else {
                assert!(
                    lens_corners(&Chord::new(&p, &q), theta.sin()).is_none()
                        || angle_gap(&p, &q, theta)
                );
                continue;
            };
            let (Some(k), Some(c)) = (lens.corners, lens_corners(&Chord::new(&p, &q), theta.sin()))
            else {
                continue;
            };
            for i in 0..2 {
                assert!((k[i] - c[i]).norm() <= 1e-12, "{:?} vs {:?}", k[i], c[i]);
                let n0 = c[i].normalize();
                let Some(at) = corner_at(&n0, &p, &q, &rbt) else {
                    continue;
                };
                let a = frobenius(&at);
                let tol = 1e-9 * (1.0 + a);
                assert!((at * p - n0.cross(&p)).norm() <= tol);
                assert!((at * q - rbt * n0.cross(&q)).norm() <= tol);
                assert!((at * n0).norm() <= tol);
                let an = corner_norm(&n0, &p, &q, &rbt).unwrap();
                assert!((an - a).abs() <= tol, "{an} vs {a}");
                checked += 1;
            }
        }
        assert!(checked > 20000, "{checked}");
    }

    /// Whether the lens of `p`, `q` at `theta` is at its emptiness limit (to rounding).
    fn angle_gap(p: &Vector3<f64>, q: &Vector3<f64>, theta: f64) -> bool {
        (crate::lens::angle_between(p, q) - 2.0 * theta).abs() < 1e-9
    }

    /// A small problem whose correspondences all have error at most `e` at `(rot, t)`.
    /// With `skew`, the robot rotations are orthonormal only to about `5·10⁻⁷` (as
    /// [`Problem::new`] admits).
    fn problem_at(
        rng: &mut Rng,
        rot: &Matrix3<f64>,
        t: &Vector3<f64>,
        skew: bool,
    ) -> (Problem, f64) {
        let mut motions = Vec::new();
        let mut corrs = Vec::new();
        for k in 0..3 {
            let mut rb = rng.rotation(0.2, 1.5);
            if skew {
                rb += Matrix3::from_fn(|_, _| rng.uniform(-1e-7, 1e-7));
                assert!((rb.transpose() * rb - Matrix3::identity()).norm() < 1e-6);
            }
            let tb = rng.unit_vector() * rng.uniform(0.1, 1.0);
            motions.push(crate::problem::Motion {
                rotation: rb,
                translation: tb,
            });
            for _ in 0..6 {
                let (b, c, _, _) = draw(rng, &rb, &tb, t, 0.01);
                corrs.push(crate::problem::Correspondence {
                    ray_i: rot.transpose() * b,
                    ray_j: rot.transpose() * (rb.transpose() * c),
                    motion: k,
                });
            }
        }
        let problem = Problem {
            motions,
            correspondences: corrs,
            prior_rotation: None,
        };
        let e = max_error(&problem, rot, t);
        (problem, e)
    }

    /// The whole test is valid (with and without the lifted LP, on all correspondences and on a
    /// subset, with robot rotations orthonormal to rounding and to 10⁻⁷): for random cubes,
    /// rotations
    /// inside them and problems with every error at most `E(R, t)`, the translation box holds
    /// `t` and the test at
    /// `ε = E(R, t)` never proves the cube infeasible; at half that `ε` it does prune (the
    /// test is not vacuous).
    /// A random cube of half-side 0.02, 3e-3, 1e-3 or 1e-4 (by `trial`), a rotation inside it
    /// and a translation of at most 0.5: the half-side, the cube, the rotation and `t`.
    fn cube_holding(rng: &mut Rng, trial: usize) -> (f64, Cube, Matrix3<f64>, Vector3<f64>) {
        let sigma = [0.02, 3e-3, 1e-3, 1e-4][trial % 4];
        let cube = Cube {
            centre: std::array::from_fn(|_| rng.uniform(-1.5, 1.5)),
            half_side: sigma,
        };
        let r = Vector3::from(cube.centre) + Vector3::from_fn(|_, _| rng.uniform(-sigma, sigma));
        let rot = exp(&r);
        let t = rng.unit_vector() * rng.uniform(0.0, 0.5);
        (sigma, cube, rot, t)
    }

    #[test]
    fn second_order_test_keeps_every_cube_that_holds_a_solution() {
        let mut rng = Rng::new(92);
        let (mut kept, mut pruned_low, mut tightened) = (0usize, 0usize, 0usize);
        let mut s = Scratch::default();
        let mut counts = SecondOrderCounts::default();
        for trial in 0..3000 {
            let (sigma, cube, rot, t) = cube_holding(&mut rng, trial);
            let (problem, e) = problem_at(&mut rng, &rot, &t, (trial / 4) % 2 == 1);
            let mut so = SecondOrder::new(&problem, 10.0, 1e-9, 20);
            so.lifted = trial % 2 == 1;
            so.tighten = trial % 5 >= 3;
            if trial % 3 == 2 {
                so.max_correspondences = 8; // a subset of the 18
            }
            let rc = cube.centre_rotation();
            let rho = cube.uncertainty_angle();
            assert!(log(&(rot * rc.transpose())).norm() <= rho + 1e-12);
            let tbox = so.translation_box(&rc, e + rho, &t.into(), &mut s, &mut counts);
            assert!(
                tbox.contains(&t),
                "trial {trial}: box {tbox:?} misses t = {t:?}"
            );
            assert!(
                !so.test(&rc, rho, e, &tbox, &t.into(), &mut s, &mut counts),
                "trial {trial}: a cube holding E = {e} pruned at that ε (σ = {sigma})"
            );
            if let Some(tight) = s.tight {
                assert!(
                    tight.contains(&t),
                    "trial {trial}: tightened box {tight:?} misses t = {t:?}"
                );
                tightened += 1;
            }
            if so.max_correspondences < problem.correspondences.len() {
                // The prefilter of the search: the full test in the subset's box.
                let mut full = SecondOrder::new(&problem, 10.0, 1e-9, 20);
                full.lifted = so.lifted;
                full.tighten = so.tighten;
                assert!(
                    !full.test(&rc, rho, e, &tbox, &t.into(), &mut s, &mut counts),
                    "trial {trial}: the full test in the subset's box pruned E = {e}"
                );
            }
            kept += 1;
            pruned_low +=
                so.test(&rc, rho, 0.5 * e, &tbox, &t.into(), &mut s, &mut counts) as usize;
        }
        eprintln!("{kept} kept ({tightened} boxes tightened), {pruned_low} pruned at ε = E/2");
        assert!(pruned_low > 300, "only {pruned_low} pruned at ε = E/2");
        assert!(tightened > 100, "only {tightened} boxes tightened");
    }

    /// The tests as the search runs them since issue 10 keep every cube that holds a solution:
    /// the translation box by cutting planes, the correspondences chosen by
    /// [`SecondOrder::choose`] from any scores (here random ones, also out of range and
    /// repeated), its subset reused at a lower level, and the lifted LP behind its gate
    /// (10⁵ random cubes, rotations inside them and problems with every error at most
    /// `E(R, t)`; 0 violations). The box holds `t`, no test prunes at `ε = E`, and the lifted
    /// test prunes at least where the plain one does (the gate only skips the lifted LP).
    #[test]
    fn chosen_subsets_cutting_plane_boxes_and_the_lift_gate_keep_every_solution() {
        let mut rng = Rng::new(1093);
        let (mut pruned_low, mut lifted_more, mut tightened) = (0usize, 0usize, 0usize);
        let mut s = Scratch::default();
        let mut counts = SecondOrderCounts::default();
        let trials = 100_000;
        for trial in 0..trials {
            let (sigma, cube, rot, t) = cube_holding(&mut rng, trial);
            let (problem, e) = problem_at(&mut rng, &rot, &t, trial % 7 == 3);
            let mut so = SecondOrder::new(&problem, 10.0, 1e-9, 20);
            so.max_correspondences = 4 + trial % 15; // 4..18 of the 18
            let rc = cube.centre_rotation();
            let rho = cube.uncertainty_angle();
            let n = problem.correspondences.len();
            let scores: Vec<(f64, usize)> = (0..n + 3)
                .map(|_| {
                    (
                        rng.uniform(-1.0, 1.0),
                        (rng.uniform(0.0, (n + 2) as f64)) as usize,
                    )
                })
                .collect();
            so.choose(&rc, scores.into_iter(), &mut s);
            let tbox = so.translation_box(&rc, e + rho, &t.into(), &mut s, &mut counts);
            assert!(
                tbox.contains(&t),
                "trial {trial}: box {tbox:?} misses t = {t:?}"
            );
            let start: [f64; 3] = t.into();
            let tighten = trial % 2 == 0;
            let rot_r = log(&rot);
            let query = |eps, lifted| SecondQuery {
                rotation: &rc,
                rho,
                eps,
                tbox: &tbox,
                start: &start,
                lifted,
                tighten,
            };
            for lifted in [false, true] {
                assert!(
                    !so.test_lifted(&query(e, lifted), &mut s, &mut counts),
                    "trial {trial}: a cube holding E = {e} pruned (σ = {sigma}, lifted {lifted})"
                );
                // A tightened box holds t, and so does the box of a child cube that holds the
                // rotation (the tightened box met with the child's own), whose test keeps it.
                if let Some(tight) = s.tight {
                    assert!(
                        tight.contains(&t),
                        "trial {trial}: tightened box {tight:?} misses t = {t:?}"
                    );
                    tightened += 1;
                    let child = cube
                        .children()
                        .into_iter()
                        .find(|c| {
                            let r = Vector3::from(c.centre);
                            (0..3).all(|i| (rot_r[i] - r[i]).abs() <= c.half_side)
                        })
                        .expect("a child holds the rotation");
                    let cr = child.centre_rotation();
                    let crho = child.uncertainty_angle();
                    let own = so.translation_box(&cr, e + crho, &start, &mut s, &mut counts);
                    let inherited = own.meet(&tight);
                    assert!(inherited.contains(&t), "trial {trial}: child box misses t");
                    let q = SecondQuery {
                        rotation: &cr,
                        rho: crho,
                        eps: e,
                        tbox: &inherited,
                        start: &start,
                        lifted,
                        tighten,
                    };
                    assert!(
                        !so.test_lifted(&q, &mut s, &mut counts),
                        "trial {trial}: the child holding E = {e} pruned in its inherited box"
                    );
                    if let Some(b) = s.tight {
                        assert!(
                            b.contains(&t),
                            "trial {trial}: child's tightened box misses t"
                        );
                    }
                }
            }
            let low = 0.5 * e;
            let plain = so.test_lifted(&query(low, false), &mut s, &mut counts);
            let lifted = so.test_lifted(&query(low, true), &mut s, &mut counts);
            assert!(
                lifted || !plain,
                "trial {trial}: the lifted test kept what the plain pruned"
            );
            pruned_low += plain as usize;
            lifted_more += (lifted && !plain) as usize;
        }
        eprintln!(
            "{trials} kept; at ε = E/2 {pruned_low} pruned, {lifted_more} more lifted; {} by the \
             multipliers of rows (4) on rows (5)",
            counts.lifted_bounds
        );
        assert!(pruned_low > 10_000, "only {pruned_low} pruned at ε = E/2");
        eprintln!("{tightened} boxes tightened");
        assert!(tightened > 5_000, "only {tightened} boxes tightened");
        // The bound of rows (5) from the multipliers of rows (4) ran (and, by the asserts
        // above, never pruned a cube holding a solution).
        assert!(
            counts.lifted_bounds > 100,
            "{} lifted bounds",
            counts.lifted_bounds
        );
    }
}
