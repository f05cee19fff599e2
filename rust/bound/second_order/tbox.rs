//! Translation boxes of the second-order test: the box of §3's rows at `α = ε + δ`
//! ([`SecondOrder::translation_box`]) and its tightening over the test's own rows (4)
//! ([`SecondOrder::tightened`]; "Bound tightening" in the module comment). Each side of a
//! box is the dual bound of an LP, so every box holds every feasible `t`.

use super::{
    Scratch, SecondOrder, SecondOrderCounts, TranslationBox, BOX_CUTS, BOX_ROUNDS, BOX_VIOLATION,
    TIGHTEN_SIDE_GAIN,
};
use crate::active_set;
use crate::lens::{Lens, LensAngle};
use crate::lp::dual;
use nalgebra::{Matrix3, Vector3};

impl<'a> SecondOrder<'a> {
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

    /// Bound tightening over the rows (4) of `s` on the box of centre `t_ref` and half-widths
    /// `w` (which holds every feasible `t`): the least and largest `t_j` over the points of the
    /// rows with slack at most the margin, each from the dual bound of its LP
    /// ([`SecondOrder::relax`]), so the box returned holds every feasible `t` too; `None`
    /// where a bound proves that no point of the rows is within the margin.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn tightened(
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

    pub(super) fn motions_scale(&self) -> f64 {
        self.motions.tb.iter().map(|t| t.norm()).fold(0.0, f64::max)
    }
}
