//! The LP of the local polish ([`crate::upper::polish`]): minimise `c · x` subject to
//! `h_k · x ≤ g_k` and `lo ≤ x ≤ hi`, in a handful of unknowns (seven there) and a few hundred
//! rows, started from a feasible point.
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
        if (id - m) % 2 == 0 {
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
    /// The rows (indices into `rows`, box sides left out) active at `x`: when optimal, the LP of
    /// these rows and the box alone has the same optimum.
    pub active_rows: Vec<usize>,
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
/// always feasible (to rounding) and never worse than `start`. No allocation but the answer's.
pub fn solve<const N: usize>(
    rows: &[([f64; N], f64)],
    c: &[f64; N],
    lo: &[f64; N],
    hi: &[f64; N],
    start: &[f64; N],
) -> Option<Answer<N>> {
    let m = rows.len();
    let total = m + 2 * N;
    let c = SVector::<f64, N>::from(*c);
    let mut x = SVector::<f64, N>::from(*start);
    for id in 0..total {
        let (a, b) = constraint(rows, lo, hi, id);
        if a.dot(&x) - b > 1e-9 * (1.0 + b.abs() + a.norm() * x.norm()) {
            return None;
        }
    }
    let mut ws = WorkingSet::<N>::new();
    let scale_c = c.norm().max(1e-300);
    let answer = |x: &SVector<f64, N>, ws: &WorkingSet<N>, optimal: bool| {
        Some(Answer {
            x: (*x).into(),
            optimal,
            active_rows: ws.ids[..ws.len]
                .iter()
                .copied()
                .filter(|&i| i < m)
                .collect(),
        })
    };
    for _ in 0..MAX_STEPS {
        if ws.len == N {
            // A vertex: the multipliers of c + A_Wᵀ λ = 0.
            let Some(lambda) = solve_transposed(&ws.normals, &(-c)) else {
                return answer(&x, &ws, false);
            };
            let (j, lj) = lambda
                .iter()
                .copied()
                .enumerate()
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .expect("N > 0");
            if lj >= -EPS * scale_c {
                return answer(&x, &ws, true); // KKT
            }
            ws.remove(j);
        }
        // The direction: −c in the null space of W, else a coordinate move that keeps c · x.
        let mut p = ws.project(&(-c));
        if p.norm() <= EPS * scale_c {
            p = (0..N)
                .map(|v| {
                    let mut e = SVector::<f64, N>::zeros();
                    e[v] = 1.0;
                    ws.project(&e)
                })
                .max_by(|a, b| a.norm().total_cmp(&b.norm()))
                .expect("N > 0");
            if p.norm() <= EPS {
                return answer(&x, &ws, false);
            }
        }
        // Ratio test: the first constraint outside W that the move reaches.
        let pn2 = p.norm_squared();
        let mut best: Option<(f64, usize)> = None;
        let mut consider = |id: usize, a: &SVector<f64, N>, b: f64, ws: &WorkingSet<N>| {
            let ap = a.dot(&p);
            if ap <= 0.0 || ap * ap <= EPS * EPS * a.norm_squared() * pn2 || ws.contains(id) {
                return;
            }
            let step = ((b - a.dot(&x)) / ap).max(0.0);
            if best.is_none_or(|(s, _)| step < s) {
                best = Some((step, id));
            }
        };
        for (id, (h, g)) in rows.iter().enumerate() {
            consider(id, &SVector::from(*h), *g, &ws);
        }
        for v in 0..N {
            let mut a = SVector::<f64, N>::zeros();
            if p[v] < 0.0 {
                a[v] = -1.0;
                consider(m + 2 * v, &a, -lo[v], &ws);
            } else if p[v] > 0.0 {
                a[v] = 1.0;
                consider(m + 2 * v + 1, &a, hi[v], &ws);
            }
        }
        let Some((step, id)) = best else {
            return answer(&x, &ws, false); // cannot happen inside a box
        };
        x += p * step;
        if !ws.push(id, constraint(rows, lo, hi, id).0) {
            // Dependent (degenerate) normals: stop at this feasible point.
            return answer(&x, &ws, false);
        }
    }
    answer(&x, &ws, false)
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

    /// Removes the `j`-th constraint and rebuilds the basis.
    fn remove(&mut self, j: usize) {
        let (ids, normals) = (self.ids, self.normals);
        let len = self.len;
        self.len = 0;
        for k in (0..len).filter(|&k| k != j) {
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
            let x = minimize(&rows, &c, &lo, &hi, &start).expect("feasible start");
            let y = crate::lp::minimize(&rows, &c, &lo, &hi, trial as u64).expect("feasible");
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
