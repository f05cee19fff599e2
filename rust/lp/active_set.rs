//! A small LP started from a feasible point: minimise `c · x` subject to `h_k · x ≤ g_k` and
//! `lo ≤ x ≤ hi`, in a handful of unknowns and up to a few hundred rows. It serves the local
//! polish ([`crate::upper::polish`], seven unknowns) and the warm-started cube LP
//! ([`crate::lp::solve_warm`], the minimax form in `t` and the slack).
//!
//! Method: the primal active-set method for linear programs (Fletcher, *Practical Methods of
//! Optimization*, 2nd ed., 1987, §8.3; at a vertex it is the simplex method). The working set
//! `W` holds linearly independent active constraints (rows or box sides). While `|W| < N` the
//! step direction is `−c` projected onto the null space of `W` (or, where that vanishes, a
//! coordinate direction projected likewise: a move that keeps the objective); at a vertex the
//! multipliers `λ` of `c + Σ_{i∈W} λ_i a_i = 0` decide: all `λ ≥ 0` is optimal (KKT), else the
//! constraint of the most negative `λ` leaves `W`, and the projected `−c` then moves away from
//! it (`a_j · p = λ_j |P a_j|² < 0`). Each step goes to the first blocking constraint (ratio
//! test), which joins `W`. Every iterate is feasible and the objective never increases, so
//! stopping at the iteration limit still returns a point no worse than the start.
//!
//! Seidel's recursion ([`crate::lp::minimize`]) costs `O(N! m)` and took 5-20 ms for 180 rows
//! in seven unknowns; this costs `O(m N)` per step and a few `N` steps.

use nalgebra::SVector;

/// Most steps of [`minimize`] (then the current feasible point is returned).
const MAX_STEPS: usize = 400;
/// Relative tolerance of the sign tests (of `a · p` and of multipliers).
const EPS: f64 = 1e-12;
/// Below this share of |c| the projected `−c` is projected once more (see [`solve_with`]).
const REPROJECT: f64 = 1e-6;
/// Ids of box sides in [`Answer::basis`] (and [`crate::lp::dual`]): `BOX_SIDE + 2v` is
/// `x_v ≥ lo_v`, `BOX_SIDE + 2v + 1` is `x_v ≤ hi_v`; smaller ids are rows.
pub const BOX_SIDE: usize = 1 << 40;

/// The constraint `id`: rows first, then `−x_v ≤ −lo_v` (`m + 2v`) and `x_v ≤ hi_v` (`m + 2v + 1`).
fn constraint<const N: usize>(
    rows: &[([f64; N], f64)],
    lo: &[f64; N],
    hi: &[f64; N],
    id: usize,
) -> (SVector<f64, N>, f64) {
    let m = rows.len();
    if id < m {
        (SVector::from(rows[id].0), rows[id].1)
    } else {
        let v = (id - m) / 2;
        let mut a = SVector::zeros();
        if (id - m).is_multiple_of(2) {
            a[v] = -1.0;
            (a, -lo[v])
        } else {
            a[v] = 1.0;
            (a, hi[v])
        }
    }
}

/// `λ` with `Σ_k λ_k normals[k] = rhs` (Gaussian elimination with partial pivoting), or
/// `None` when the normals are (numerically) dependent.
fn solve_transposed<const N: usize>(
    normals: &[SVector<f64, N>],
    rhs: &SVector<f64, N>,
) -> Option<SVector<f64, N>> {
    // Augmented matrix [A | rhs] with column k = normals[k].
    let mut a = [[0.0f64; N]; N];
    let mut b = [0.0f64; N];
    for r in 0..N {
        for k in 0..N {
            a[r][k] = normals[k][r];
        }
        b[r] = rhs[r];
    }
    let scale = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    for col in 0..N {
        let piv = (col..N).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() <= 1e-13 * scale {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for r in col + 1..N {
            let f = a[r][col] / a[col][col];
            for k in col..N {
                a[r][k] -= f * a[col][k];
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = SVector::<f64, N>::zeros();
    for col in (0..N).rev() {
        let mut v = b[col];
        for k in col + 1..N {
            v -= a[col][k] * x[k];
        }
        x[col] = v / a[col][col];
    }
    Some(x)
}

/// The answer of [`solve`].
#[derive(Clone, Debug)]
pub struct Answer<const N: usize> {
    /// The last iterate: feasible (to rounding) and no worse than the start.
    pub x: [f64; N],
    /// Whether `x` is proven optimal (a vertex whose multipliers are all non-negative).
    pub optimal: bool,
    /// The rows (indices into `rows`, box sides left out) active at `x`, the first
    /// `n_active` entries: when optimal, the LP of these rows and the box alone has the same
    /// optimum.
    pub active: [usize; N],
    /// How many of `active` (and of `multipliers`) are set.
    pub n_active: usize,
    /// When optimal: the multiplier `λ ≥ 0` of each active row in `c + Σ λ_i a_i = 0` (with
    /// the box sides' multipliers), a dual certificate of the optimum; else zeros.
    pub multipliers: [f64; N],
    /// When optimal: the vertex's working set (rows, and box sides as [`BOX_SIDE`]), a dual
    /// feasible basis from which [`crate::lp::dual::resolve`] restarts after rows are added.
    pub basis: Option<[usize; N]>,
}

impl<const N: usize> Answer<N> {
    /// The active rows.
    pub fn active_rows(&self) -> &[usize] {
        &self.active[..self.n_active]
    }
    /// Their multipliers (zeros unless optimal).
    pub fn row_multipliers(&self) -> &[f64] {
        &self.multipliers[..self.n_active]
    }
}

/// Reusable buffers of [`solve_with`] (slacks and step products of the rows).
#[derive(Default)]
pub struct Buffers {
    slack: Vec<f64>,
    ap: Vec<f64>,
}

/// [`solve`]'s minimiser alone.
pub fn minimize<const N: usize>(
    rows: &[([f64; N], f64)],
    c: &[f64; N],
    lo: &[f64; N],
    hi: &[f64; N],
    start: &[f64; N],
) -> Option<[f64; N]> {
    solve(rows, c, lo, hi, start).map(|a| a.x)
}

/// Minimises `c · x` subject to `rows` (`h · x ≤ g`) and `lo ≤ x ≤ hi`, from the feasible
/// point `start` (returns `None` when `start` violates a constraint by more than `1e-9` of its
/// scale). The answer is optimal unless the step limit or a degeneracy stopped the method; it is
/// always feasible (to rounding) and never worse than `start`.
pub fn solve<const N: usize>(
    rows: &[([f64; N], f64)],
    c: &[f64; N],
    lo: &[f64; N],
    hi: &[f64; N],
    start: &[f64; N],
) -> Option<Answer<N>> {
    solve_with(rows, c, lo, hi, start, &mut Buffers::default())
}

/// [`solve`] with reusable buffers (no allocation once they have grown).
pub fn solve_with<const N: usize>(
    rows: &[([f64; N], f64)],
    c: &[f64; N],
    lo: &[f64; N],
    hi: &[f64; N],
    start: &[f64; N],
    buf: &mut Buffers,
) -> Option<Answer<N>> {
    let m = rows.len();
    let c = SVector::<f64, N>::from(*c);
    let mut x = SVector::<f64, N>::from(*start);
    let xn1: f64 = x.iter().map(|v| v.abs()).sum();
    // Slacks g − h · x of the rows (kept up to date along the steps).
    buf.slack.clear();
    for (h, g) in rows {
        let h = SVector::from(*h);
        let sl = g - h.dot(&x);
        if sl < 0.0 {
            let hn1: f64 = h.iter().map(|v| v.abs()).sum();
            if sl < -1e-9 * (1.0 + g.abs() + hn1 * xn1) {
                return None;
            }
        }
        buf.slack.push(sl);
    }
    for v in 0..N {
        let tol = 1e-9 * (1.0 + x[v].abs());
        if x[v] < lo[v] - tol || x[v] > hi[v] + tol {
            return None;
        }
    }
    buf.ap.clear();
    buf.ap.resize(m, 0.0);
    let mut ws = WorkingSet::<N>::new();
    let scale_c = c.norm().max(1e-300);
    let answer = |x: &SVector<f64, N>, ws: &WorkingSet<N>, lambda: Option<SVector<f64, N>>| {
        let mut a = Answer {
            x: (*x).into(),
            optimal: lambda.is_some(),
            active: [0; N],
            n_active: 0,
            multipliers: [0.0; N],
            basis: (lambda.is_some() && ws.len == N).then(|| {
                std::array::from_fn(|k| {
                    let id = ws.ids[k];
                    if id < m {
                        id
                    } else {
                        BOX_SIDE + (id - m)
                    }
                })
            }),
        };
        for k in 0..ws.len {
            if ws.ids[k] < m {
                a.active[a.n_active] = ws.ids[k];
                a.multipliers[a.n_active] = lambda.as_ref().map_or(0.0, |l| l[k].max(0.0));
                a.n_active += 1;
            }
        }
        Some(a)
    };
    for _ in 0..MAX_STEPS {
        if ws.len == N {
            // A vertex: the multipliers of c + A_Wᵀ λ = 0.
            let Some(lambda) = solve_transposed(&ws.normals, &(-c)) else {
                return answer(&x, &ws, None);
            };
            let (j, lj) = lambda
                .iter()
                .copied()
                .enumerate()
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .expect("N > 0");
            if lj >= -EPS * scale_c {
                return answer(&x, &ws, Some(lambda)); // KKT
            }
            ws.remove(j);
        }
        // The direction: −c in the null space of W, else a coordinate move that keeps c · x.
        // In exact arithmetic c · P(−c) = −|P(−c)|². Projected once, P(−c) carries rounding
        // of the order of |c|, which is all of it where c is in the span of W to rounding
        // (measured in the polish of kuka_1's seed: a |P(−c)| of 2e-12 with c · p = +3e-16,
        // whose ratio test took a step of 2e10 and raised the objective by 6e-6 of 1.5e-2).
        // Projected twice ("twice is enough"), the rounding left is of the order of |P(−c)|
        // itself, and a direction whose computed descent is not at least half of |P(−c)|² is
        // taken for rounding: the point is a minimiser on W. (The second pass only where
        // |P(−c)| is below `REPROJECT` |c|: above it the first pass's rounding is far below
        // |P(−c)|, and every step would pay for it: callgrind, golden 16 / 17 218.6 / 234.6 M
        // instructions with the second pass on every step, 217.1 / 232.8 M with it only here,
        // the same cubes.)
        let mut p = ws.project(&(-c));
        if p.norm() < REPROJECT * scale_c {
            p = ws.project(&p);
        }
        if p.norm() <= EPS * scale_c || c.dot(&p) > -0.5 * p.norm_squared() {
            // The coordinate direction whose projection is longest, `|P e_v|² = 1 − Σ_b b_v²`
            // over the orthonormal basis (one pass instead of N projections).
            let v = (0..N)
                .map(|v| {
                    let along: f64 = ws.basis[..ws.len].iter().map(|b| b[v] * b[v]).sum();
                    (v, 1.0 - along)
                })
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .expect("N > 0")
                .0;
            let mut e = SVector::<f64, N>::zeros();
            e[v] = 1.0;
            p = ws.project(&e);
            if p.norm() <= EPS {
                return answer(&x, &ws, None);
            }
            // The move keeps W either way; of the two senses, the one that does not raise c · x
            // (c is in the span of W only to rounding).
            if c.dot(&p) > 0.0 {
                p = -p;
            }
        }
        // Ratio test: the first constraint outside W that the move reaches.
        let pn2 = p.norm_squared();
        let eps2 = EPS * EPS * pn2;
        // The smallest slack / (h · p) over rows moving towards their bound, compared by
        // cross-multiplication (both denominators positive): no division per row.
        let (mut best_num, mut best_den, mut best_id) = (f64::INFINITY, 1.0f64, usize::MAX);
        for (id, (h, _)) in rows.iter().enumerate() {
            let h = SVector::from(*h);
            let ap = h.dot(&p);
            buf.ap[id] = ap;
            if ap <= 0.0 {
                continue;
            }
            let num = buf.slack[id].max(0.0);
            if num * best_den < best_num * ap
                && ap * ap > eps2 * h.norm_squared()
                && !ws.contains(id)
            {
                (best_num, best_den, best_id) = (num, ap, id);
            }
        }
        let mut best: Option<(f64, usize)> =
            (best_id != usize::MAX).then(|| (best_num / best_den, best_id));
        for v in 0..N {
            let (id, step) = if p[v] < 0.0 {
                (m + 2 * v, ((x[v] - lo[v]).max(0.0)) / -p[v])
            } else if p[v] > 0.0 {
                (m + 2 * v + 1, ((hi[v] - x[v]).max(0.0)) / p[v])
            } else {
                continue;
            };
            if p[v] * p[v] <= eps2 {
                continue;
            }
            if best.is_none_or(|(s, _)| step < s) && !ws.contains(id) {
                best = Some((step, id));
            }
        }
        let Some((step, id)) = best else {
            return answer(&x, &ws, None); // cannot happen inside a box
        };
        x += p * step;
        for (sl, ap) in buf.slack.iter_mut().zip(&buf.ap) {
            *sl -= step * ap;
        }
        if id < m {
            buf.slack[id] = 0.0;
        }
        if !ws.push(id, constraint(rows, lo, hi, id).0) {
            // Dependent (degenerate) normals: stop at this feasible point.
            return answer(&x, &ws, None);
        }
    }
    answer(&x, &ws, None)
}

/// The Lagrangian lower bound of the LP's optimum from multipliers `λ ≥ 0` of some rows (the
/// box kept as is): `min_{lo ≤ x ≤ hi} c · x + Σ λ_i (h_i · x − g_i)`, i.e.
/// `−Σ λ_i g_i + Σ_v min(lo_v d_v, hi_v d_v)` with `d = c + Σ λ_i h_i`. Valid for any
/// non-negative multipliers (weak duality), and equal to the optimum for the multipliers of an
/// optimal [`Answer`]; it involves only the rows given, so those rows alone certify it.
pub fn dual_bound<const N: usize>(
    rows: &[([f64; N], f64)],
    c: &[f64; N],
    lo: &[f64; N],
    hi: &[f64; N],
    active_rows: &[usize],
    multipliers: &[f64],
) -> f64 {
    let mut d = *c;
    let mut value = 0.0;
    for (&k, &l) in active_rows.iter().zip(multipliers) {
        let l = l.max(0.0);
        for v in 0..N {
            d[v] += l * rows[k].0[v];
        }
        value -= l * rows[k].1;
    }
    for v in 0..N {
        value += (lo[v] * d[v]).min(hi[v] * d[v]);
    }
    value
}

/// The working set: constraint ids, their normals, and an orthonormal basis of their span.
struct WorkingSet<const N: usize> {
    ids: [usize; N],
    normals: [SVector<f64, N>; N],
    basis: [SVector<f64, N>; N],
    len: usize,
}

impl<const N: usize> WorkingSet<N> {
    fn new() -> Self {
        WorkingSet {
            ids: [usize::MAX; N],
            normals: [SVector::zeros(); N],
            basis: [SVector::zeros(); N],
            len: 0,
        }
    }

    fn contains(&self, id: usize) -> bool {
        self.ids[..self.len].contains(&id)
    }

    /// `v` projected onto the null space of the normals.
    fn project(&self, v: &SVector<f64, N>) -> SVector<f64, N> {
        let mut p = *v;
        for b in &self.basis[..self.len] {
            p -= b * b.dot(&p);
        }
        p
    }

    /// Adds a constraint; `false` (and nothing added) when its normal is in the span.
    fn push(&mut self, id: usize, a: SVector<f64, N>) -> bool {
        let mut v = a;
        for _ in 0..2 {
            v = self.project(&v);
        }
        let n = v.norm();
        if self.len == N || n <= EPS * a.norm().max(1e-300) {
            return false;
        }
        self.ids[self.len] = id;
        self.normals[self.len] = a;
        self.basis[self.len] = v / n;
        self.len += 1;
        true
    }

    /// Removes the `j`-th constraint and rebuilds the basis from it on: the basis vectors
    /// before `j` depend on the normals before it alone (Gram-Schmidt in order), so they are
    /// the ones a rebuild from scratch would compute (bit for bit), and only the normals after
    /// `j` are orthogonalised again.
    fn remove(&mut self, j: usize) {
        let (ids, normals) = (self.ids, self.normals);
        let len = self.len;
        self.len = j;
        for k in j + 1..len {
            let pushed = self.push(ids[k], normals[k]);
            debug_assert!(pushed, "a subset of independent normals is independent");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::Rng;

    /// The minimax LPs of the polish (`e_k + g_k · y ≤ s`, box on `y`): the active-set optimum
    /// equals Seidel's ([`crate::lp::minimize`]) on random instances, from a feasible start.
    #[test]
    fn agrees_with_seidel_on_minimax_lps() {
        let mut rng = Rng::new(77);
        for trial in 0..300 {
            let m = [3, 10, 40, 150][trial % 4];
            let rows: Vec<([f64; 7], f64)> = (0..m)
                .map(|_| {
                    let mut h = [0.0; 7];
                    for v in h.iter_mut().take(6) {
                        *v = rng.uniform(-1.0, 1.0);
                    }
                    h[6] = -1.0;
                    (h, -rng.uniform(0.0, 1.0))
                })
                .collect();
            let rho = [1e-3, 0.1, 1.0][trial % 3];
            let mut lo = [-rho; 7];
            let mut hi = [rho; 7];
            lo[6] = -1.0;
            hi[6] = 10.0;
            let mut c = [0.0; 7];
            c[6] = 1.0;
            let s0 = rows.iter().map(|r| -r.1).fold(f64::NEG_INFINITY, f64::max);
            let mut start = [0.0; 7];
            start[6] = s0;
            let ans = solve(&rows, &c, &lo, &hi, &start).expect("feasible start");
            let x = ans.x;
            let y = crate::lp::minimize(&rows, &c, &lo, &hi, trial as u64).expect("feasible");
            assert!(ans.optimal, "trial {trial}: not proven optimal");
            // The multipliers certify the optimum (weak duality, tight at the optimum).
            let lb = dual_bound(
                &rows,
                &c,
                &lo,
                &hi,
                ans.active_rows(),
                ans.row_multipliers(),
            );
            assert!(
                lb <= y[6] + 1e-9 && lb >= y[6] - 1e-9,
                "trial {trial}: dual bound {lb} vs optimum {}",
                y[6]
            );
            assert!(
                (x[6] - y[6]).abs() <= 1e-9,
                "trial {trial} (m = {m}): active set {} vs Seidel {}",
                x[6],
                y[6]
            );
            // Feasible.
            for (h, g) in &rows {
                let v: f64 = h.iter().zip(&x).map(|(a, b)| a * b).sum();
                assert!(v <= g + 1e-9);
            }
            assert!(x.iter().zip(&lo).all(|(a, b)| a >= &(b - 1e-12)));
            assert!(x.iter().zip(&hi).all(|(a, b)| a <= &(b + 1e-12)));
        }
    }

    /// A row whose normal is −c to within 1e-6 (a correspondence of the polish whose error
    /// barely moves with the step) at the start: `P(−c)` is rounding once a few rows join
    /// it, and must not be taken for a descent direction. Recorded in the polish of kuka_1's
    /// seed, where the method returned s = 0.0146734 from a start of 0.0146609 and called it
    /// optimal (a step of 2e10 along a `P(−c)` of norm 2e-12 whose c · p was +3e-16); then
    /// random instances with such a row.
    #[test]
    fn a_row_along_the_objective_does_not_raise_it() {
        let recorded: Vec<([f64; 7], f64)> = vec![
            (
                [
                    9.218060342819356e-7,
                    7.598088824778415e-9,
                    -6.774095173689432e-9,
                    0.0,
                    0.0,
                    0.0,
                    -1.0,
                ],
                -0.014660873056633888,
            ),
            (
                [
                    -0.12840154078874733,
                    0.07380793002817465,
                    -0.054990402951690665,
                    0.003318538039850938,
                    -0.08090667677485008,
                    -0.021678973234628973,
                    -1.0,
                ],
                -0.014601880712913046,
            ),
            (
                [
                    -0.11615823355265453,
                    0.05886686475949088,
                    -0.005060624194003216,
                    0.0009248900950664662,
                    -0.02254479774740914,
                    -0.00604088676650627,
                    -1.0,
                ],
                -0.014299071659347278,
            ),
        ];
        let mut rng = Rng::new(79);
        let mut c = [0.0; 7];
        c[6] = 1.0;
        for trial in 0..400 {
            let (rows, rho) = if trial == 0 {
                (recorded.clone(), 0.04)
            } else {
                let m = [3, 5, 20, 100][trial % 4];
                let flat = 10f64.powi(-[4, 6, 7, 9][(trial / 4) % 4]);
                let rows: Vec<([f64; 7], f64)> = (0..m)
                    .map(|k| {
                        let scale = if k == 0 {
                            flat
                        } else {
                            rng.uniform(0.001, 0.2)
                        };
                        let mut h = [0.0; 7];
                        for v in h.iter_mut().take(6) {
                            *v = scale * rng.uniform(-1.0, 1.0);
                        }
                        h[6] = -1.0;
                        // The flat row is the largest error: it decides the start.
                        let e = if k == 0 {
                            0.0147
                        } else {
                            0.0147 * rng.uniform(0.95, 1.0)
                        };
                        (h, -e)
                    })
                    .collect();
                (rows, [0.04, 0.3][trial % 2])
            };
            let mut lo = [-rho; 7];
            let mut hi = [rho; 7];
            lo[6] = -1.0;
            hi[6] = 10.0;
            let mut start = [0.0; 7];
            start[6] = rows.iter().map(|r| -r.1).fold(f64::NEG_INFINITY, f64::max);
            let x = solve(&rows, &c, &lo, &hi, &start)
                .expect("feasible start")
                .x;
            let y = crate::lp::minimize(&rows, &c, &lo, &hi, trial as u64).expect("feasible");
            assert!(
                x[6] <= start[6] + 1e-15,
                "trial {trial}: {} above the start {}",
                x[6],
                start[6]
            );
            assert!(
                x[6] - y[6] <= 1e-9,
                "trial {trial}: active set {} vs Seidel {} (start {})",
                x[6],
                y[6],
                start[6]
            );
        }
    }

    /// General objectives in three unknowns, with redundant and parallel rows.
    #[test]
    fn agrees_with_seidel_on_general_lps() {
        let mut rng = Rng::new(78);
        for trial in 0..300 {
            let m = [2, 6, 30][trial % 3];
            let mut rows: Vec<([f64; 3], f64)> = (0..m)
                .map(|_| {
                    (
                        [
                            rng.uniform(-1.0, 1.0),
                            rng.uniform(-1.0, 1.0),
                            rng.uniform(-1.0, 1.0),
                        ],
                        rng.uniform(0.1, 1.0),
                    )
                })
                .collect();
            if trial % 5 == 0 {
                let r = rows[0];
                rows.push(([2.0 * r.0[0], 2.0 * r.0[1], 2.0 * r.0[2]], 2.0 * r.1));
            }
            let c = [
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
            ];
            let (lo, hi) = ([-2.0; 3], [2.0; 3]);
            let x = minimize(&rows, &c, &lo, &hi, &[0.0; 3]).expect("0 is feasible");
            let y = crate::lp::minimize(&rows, &c, &lo, &hi, trial as u64).expect("feasible");
            let f = |z: &[f64; 3]| c.iter().zip(z).map(|(a, b)| a * b).sum::<f64>();
            assert!(
                (f(&x) - f(&y)).abs() <= 1e-9,
                "trial {trial}: {} vs {}",
                f(&x),
                f(&y)
            );
        }
    }

    #[test]
    fn infeasible_start_is_refused() {
        let rows = [([1.0, 0.0], 1.0)];
        assert!(minimize(&rows, &[1.0, 0.0], &[-2.0; 2], &[2.0; 2], &[1.5, 0.0]).is_none());
    }
}
