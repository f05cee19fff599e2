//! The LPs of the second-order test: rows (4) (seven unknowns) or (5) (sixteen) by cutting
//! planes over the corner rows ([`SecondOrder::relax`]), each round's LP by the dual simplex
//! method from the last round's basis; a cube is infeasible only where a Lagrangian bound
//! of the multipliers exceeds the margin (weak duality), including the bound with the shared
//! products of rows (3) ([`lifted_bound`]).

use super::rows::{column_form, corner_rows_fixed, make_row};
use super::{Row, Scratch, SecondOrder, SecondOrderCounts, CUTS_PER_ROUND, Z};
use crate::active_set;
use crate::lp::dual;
use nalgebra::{Matrix3, Vector3};

impl<'a> SecondOrder<'a> {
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
    pub(super) fn relax<const M: usize>(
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
    pub(super) fn build_rows(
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
    pub(super) fn rebox_rows(
        &self,
        s: &mut Scratch,
        rho: f64,
        t_ref: &Vector3<f64>,
        w: &Vector3<f64>,
    ) {
        let mut gap = 0.0f64;
        for c in s.corrs.iter_mut() {
            for r in c.corners[..c.n_corners].iter_mut() {
                r.rebox(t_ref, w, rho);
                gap = gap.max(r.beta_box);
            }
        }
        s.lift_gap = 2.0 * gap;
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
