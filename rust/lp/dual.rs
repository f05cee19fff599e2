//! The dual simplex method for the small LPs of [`crate::active_set`] (minimise `c · x`
//! subject to `h_k · x ≤ g_k` and `lo ≤ x ≤ hi`), restarted from the optimal basis of an LP
//! whose rows were a prefix of these.
//!
//! Why: the cutting-plane loops ([`crate::feasibility`], [`crate::second_order`]) solve one LP
//! per round, each with the rows of the last plus a few cuts that its optimum violates. The
//! last optimal basis stays *dual* feasible (its multipliers depend on the normals and `c`
//! alone, not on the rows added), so the dual method goes from it to the new optimum in as
//! many pivots as the cuts change the basis, where the primal method of
//! [`crate::active_set`] starts again from an empty working set (four steps to the first
//! vertex in four unknowns, then its exchanges).
//!
//! Method (the dual simplex method in inequality form; Fletcher, *Practical Methods of
//! Optimization*, 2nd ed., 1987, §8.4): a basis `B` of `N` constraints with vertex `x`
//! (`A_B x = b_B`) and multipliers `λ ≥ 0` of `c + A_Bᵀ λ = 0`. The most violated constraint
//! `r` enters; with `A_Bᵀ w = a_r`, moving `λ ← λ − θ w` while `a_r` gets the multiplier `θ`
//! keeps `c + Σ λ a = 0`, and the constraint of the least `λ_i / w_i` over `w_i > 0` leaves
//! (the largest `θ` that keeps `λ ≥ 0`). The objective `c · x = −λ · b_B` (the dual objective)
//! never decreases. The method stops at a vertex that violates nothing (optimal: primal and
//! dual feasible), or once `c · x` exceeds `stop_above` (then `λ ≥ 0` certifies, by the
//! Lagrangian bound [`crate::active_set::dual_bound`], that the optimum is at least that).
//!
//! Nothing it returns is trusted unchecked: callers certify a bound only by
//! [`crate::active_set::dual_bound`] (weak duality, valid for any `λ ≥ 0`) and use `x` only as
//! a start or after re-evaluating its rows; every failure (a singular basis, a basis that is
//! not dual feasible, no leaving constraint, the pivot limit) returns `None`, and the caller
//! solves the LP afresh.

use crate::active_set::{Answer, BOX_SIDE};

/// Most pivots of [`resolve`].
const MAX_PIVOTS: usize = 60;
/// Relative tolerance of the sign tests of multipliers and of the ratio test.
const EPS: f64 = 1e-12;
/// Relative violation below which a constraint counts as satisfied.
const VIOLATION: f64 = 1e-12;

/// How [`resolve`] stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stop {
    /// The vertex violates no constraint: optimal.
    Optimal,
    /// `c · x` exceeded `stop_above` (the vertex may violate constraints).
    Above,
}

/// The answer of [`resolve`].
#[derive(Clone, Copy, Debug)]
pub struct DualAnswer<const N: usize> {
    /// How it stopped.
    pub stop: Stop,
    /// The vertex of the last basis (feasible to the tolerance when `Optimal`).
    pub x: [f64; N],
    /// The last basis: row indices, or [`BOX_SIDE`] `+ 2v` (`x_v ≥ lo_v`) / `+ 2v + 1`
    /// (`x_v ≤ hi_v`).
    pub basis: [usize; N],
    /// The rows of the basis (box sides left out), the first `n_rows` entries.
    pub rows: [usize; N],
    /// Their multipliers `λ ≥ 0`.
    pub multipliers: [f64; N],
    /// How many of `rows` are set.
    pub n_rows: usize,
}

impl<const N: usize> DualAnswer<N> {
    /// As an [`Answer`] of the primal method: `optimal` where it stopped at the optimum; the
    /// basis, its rows and their multipliers in any case (dual feasible, so
    /// [`crate::active_set::dual_bound`] of them is a valid bound either way).
    pub fn into_answer(self) -> Answer<N> {
        Answer {
            x: self.x,
            optimal: self.stop == Stop::Optimal,
            active: self.rows,
            n_active: self.n_rows,
            multipliers: self.multipliers,
            basis: Some(self.basis),
        }
    }

    /// The rows of the basis.
    pub fn active_rows(&self) -> &[usize] {
        &self.rows[..self.n_rows]
    }
    /// Their multipliers.
    pub fn row_multipliers(&self) -> &[f64] {
        &self.multipliers[..self.n_rows]
    }
}

/// The normal and right side of constraint `id` (a row, or a box side as in [`DualAnswer`]).
#[inline]
fn constraint<const N: usize>(
    rows: &[([f64; N], f64)],
    lo: &[f64; N],
    hi: &[f64; N],
    id: usize,
) -> ([f64; N], f64) {
    if id < BOX_SIDE {
        rows[id]
    } else {
        let v = (id - BOX_SIDE) / 2;
        let mut a = [0.0; N];
        if (id - BOX_SIDE).is_multiple_of(2) {
            a[v] = -1.0;
            (a, -lo[v])
        } else {
            a[v] = 1.0;
            (a, hi[v])
        }
    }
}

/// `B⁻¹` of the matrix `B` whose rows are `normals` (Gauss-Jordan with partial pivoting), or
/// `None` when they are (numerically) dependent.
fn inverse<const N: usize>(normals: &[[f64; N]; N]) -> Option<[[f64; N]; N]> {
    let mut a = *normals;
    let mut inv = [[0.0; N]; N];
    for (k, row) in inv.iter_mut().enumerate() {
        row[k] = 1.0;
    }
    let scale = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    for col in 0..N {
        let piv = (col..N).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() <= 1e-13 * scale {
            return None;
        }
        a.swap(col, piv);
        inv.swap(col, piv);
        let d = 1.0 / a[col][col];
        for k in 0..N {
            a[col][k] *= d;
            inv[col][k] *= d;
        }
        for r in 0..N {
            if r != col {
                let f = a[r][col];
                if f != 0.0 {
                    for k in 0..N {
                        a[r][k] -= f * a[col][k];
                        inv[r][k] -= f * inv[col][k];
                    }
                }
            }
        }
    }
    Some(inv)
}

/// A dual feasible basis for `c = e_{N−1}` (the slack of a minimax LP) without rows: the
/// slack's lower side (multiplier 1) and, for each other unknown, the side of its box nearest
/// to `x` (multiplier 0). The dual method from it is a cold start that needs no feasible point.
pub fn slack_basis<const N: usize>(x: &[f64; N], lo: &[f64; N], hi: &[f64; N]) -> [usize; N] {
    std::array::from_fn(|v| {
        if v == N - 1 || x[v] - lo[v] <= hi[v] - x[v] {
            BOX_SIDE + 2 * v
        } else {
            BOX_SIDE + 2 * v + 1
        }
    })
}

/// The dual simplex method from `basis` (valid ids as in [`DualAnswer`]; dual feasible for
/// `c`, e.g. the optimal basis of an LP over a prefix of `rows` with the same box), stopping
/// at the optimum or once the objective exceeds `stop_above`; `None` where it fails (see the
/// module comment). `B⁻¹` (`binv[v][k]`, `B` the matrix of the basis normals as rows) is
/// formed once and updated by each exchange (the product-form pivot: column `i` of the
/// leaving constraint becomes `u`, the others `col_j − u w_j`, with `u` the old column `i`
/// over `w_i`).
pub fn resolve<const N: usize>(
    rows: &[([f64; N], f64)],
    c: &[f64; N],
    lo: &[f64; N],
    hi: &[f64; N],
    basis: &[usize; N],
    stop_above: f64,
) -> Option<DualAnswer<N>> {
    let m = rows.len();
    let mut basis = *basis;
    if basis.iter().any(|&id| id < BOX_SIDE && id >= m) {
        return None;
    }
    let scale_c = c.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-300);
    let mut normals = [[0.0; N]; N];
    let mut rhs = [0.0; N];
    for (k, &id) in basis.iter().enumerate() {
        (normals[k], rhs[k]) = constraint(rows, lo, hi, id);
    }
    let mut binv = inverse(&normals)?;
    for _ in 0..MAX_PIVOTS {
        // The vertex x = B⁻¹ b and the multipliers λ = −B⁻ᵀ c.
        let x: [f64; N] = std::array::from_fn(|v| (0..N).map(|k| binv[v][k] * rhs[k]).sum());
        let mut lambda: [f64; N] =
            std::array::from_fn(|k| -(0..N).map(|v| binv[v][k] * c[v]).sum::<f64>());
        for l in lambda.iter_mut() {
            if *l < -EPS * scale_c {
                return None; // not dual feasible
            }
            *l = l.max(0.0);
        }
        let answer = |stop: Stop, basis: &[usize; N], lambda: &[f64; N]| {
            let mut a = DualAnswer {
                stop,
                x,
                basis: *basis,
                rows: [0; N],
                multipliers: [0.0; N],
                n_rows: 0,
            };
            for (k, &id) in basis.iter().enumerate() {
                if id < BOX_SIDE {
                    a.rows[a.n_rows] = id;
                    a.multipliers[a.n_rows] = lambda[k];
                    a.n_rows += 1;
                }
            }
            Some(a)
        };
        if (0..N).map(|v| c[v] * x[v]).sum::<f64>() > stop_above {
            return answer(Stop::Above, &basis, &lambda);
        }
        // The most violated constraint (rows, then box sides), relative to its scale.
        let xs = 1.0 + x.iter().map(|v| v.abs()).sum::<f64>();
        let (mut worst, mut enter) = (0.0f64, usize::MAX);
        for (k, (h, g)) in rows.iter().enumerate() {
            let v = (0..N).map(|i| h[i] * x[i]).sum::<f64>() - g;
            if v > worst && v > VIOLATION * (1.0 + g.abs()) * xs && !basis.contains(&k) {
                (worst, enter) = (v, k);
            }
        }
        for v in 0..N {
            let (id, viol) = if x[v] < lo[v] {
                (BOX_SIDE + 2 * v, lo[v] - x[v])
            } else {
                (BOX_SIDE + 2 * v + 1, x[v] - hi[v])
            };
            if viol > worst
                && viol > VIOLATION * (1.0 + lo[v].abs().max(hi[v].abs())) * xs
                && !basis.contains(&id)
            {
                (worst, enter) = (viol, id);
            }
        }
        if enter == usize::MAX {
            return answer(Stop::Optimal, &basis, &lambda);
        }
        // w = B⁻ᵀ a_r; the leaving constraint: least λ_i / w_i over w_i > 0 (ties: the
        // largest w_i).
        let (a_r, g_r) = constraint(rows, lo, hi, enter);
        let w: [f64; N] = std::array::from_fn(|k| (0..N).map(|v| binv[v][k] * a_r[v]).sum());
        let wmax = w.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let mut leave = usize::MAX;
        let (mut best_num, mut best_den) = (f64::INFINITY, 1.0f64);
        for i in 0..N {
            if w[i] <= EPS * wmax {
                continue;
            }
            // λ_i / w_i < best_num / best_den, by cross-multiplication (both w positive).
            let (num, den) = (lambda[i], w[i]);
            if num * best_den < best_num * den
                || (num * best_den == best_num * den && den > best_den)
            {
                (best_num, best_den, leave) = (num, den, i);
            }
        }
        if leave == usize::MAX {
            return None; // the dual is unbounded: cannot happen inside a box
        }
        basis[leave] = enter;
        rhs[leave] = g_r;
        // The exchange in B⁻¹ (module comment of this function).
        let u: [f64; N] = std::array::from_fn(|v| binv[v][leave] / w[leave]);
        for (v, row) in binv.iter_mut().enumerate() {
            for (j, e) in row.iter_mut().enumerate() {
                if j == leave {
                    *e = u[v];
                } else {
                    *e -= u[v] * w[j];
                }
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::active_set::{dual_bound, solve};
    use crate::testutil::Rng;

    /// Random minimax LPs `e_k + g_k · y ≤ s` in a box (as the cube LPs): the dual method from
    /// the optimal basis of the first rows, and from the cold slack basis, reaches the
    /// primal method's optimum over all rows, its multipliers certify it (weak duality), and
    /// an early stop above a level certifies that level.
    #[test]
    fn restarts_reach_the_optimum_and_certify_it() {
        let mut rng = Rng::new(91);
        let (mut restarted, mut stopped) = (0, 0);
        for trial in 0..2000 {
            let m: usize = [4, 12, 40, 120][trial % 4];
            let rows: Vec<([f64; 4], f64)> = (0..m)
                .map(|_| {
                    let h = [
                        rng.uniform(-1.0, 1.0),
                        rng.uniform(-1.0, 1.0),
                        rng.uniform(-1.0, 1.0),
                        -1.0,
                    ];
                    (h, rng.uniform(-1.0, 1.0))
                })
                .collect();
            let (lo, hi) = ([-1.0, -1.0, -1.0, -10.0], [1.0, 1.0, 1.0, 10.0]);
            let c = [0.0, 0.0, 0.0, 1.0];
            let start_of = |rows: &[([f64; 4], f64)]| {
                let s0 = rows.iter().map(|(_, g)| -g).fold(lo[3], f64::max);
                [0.0, 0.0, 0.0, s0]
            };
            let full = solve(&rows, &c, &lo, &hi, &start_of(&rows)).expect("feasible start");
            assert!(full.optimal);
            let first = &rows[..m.div_ceil(2)];
            let part = solve(first, &c, &lo, &hi, &start_of(first)).expect("feasible start");
            let cold = slack_basis(&[0.0; 4], &lo, &hi);
            for basis in [part.basis, Some(cold)] {
                let Some(basis) = basis else { continue };
                let d = resolve(&rows, &c, &lo, &hi, &basis, f64::INFINITY).expect("restart");
                assert_eq!(d.stop, Stop::Optimal);
                assert!(
                    (d.x[3] - full.x[3]).abs() <= 1e-9,
                    "trial {trial}: dual {} vs primal {}",
                    d.x[3],
                    full.x[3]
                );
                let lb = dual_bound(&rows, &c, &lo, &hi, d.active_rows(), d.row_multipliers());
                assert!(lb <= full.x[3] + 1e-9 && lb >= full.x[3] - 1e-9);
                for (h, g) in &rows {
                    let v: f64 = (0..4).map(|i| h[i] * d.x[i]).sum::<f64>() - g;
                    assert!(v <= 1e-9, "trial {trial}: row violated by {v}");
                }
                restarted += 1;
                // Stopped early: its multipliers bound the optimum by at least the level.
                let level = full.x[3] - 0.1;
                let e = resolve(&rows, &c, &lo, &hi, &basis, level).expect("restart");
                if e.stop == Stop::Above {
                    let lb = dual_bound(&rows, &c, &lo, &hi, e.active_rows(), e.row_multipliers());
                    assert!(lb > level - 1e-9 && lb <= full.x[3] + 1e-9);
                    stopped += 1;
                }
            }
        }
        assert!(restarted > 3000 && stopped > 1000, "{restarted} {stopped}");
    }
}
