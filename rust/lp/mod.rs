//! Our own small LP: is there a hand-eye translation `t` that satisfies every constraint row?
//!
//! ALGORITHM.md §3 reduces each cube to the feasibility of `a_k · t ≤ b_k` (rows
//! `n_k · tau ≤ 0`), `|t|_∞ ≤ t_max`. We solve the equivalent minimax LP in the three unknowns of
//! `t` and one slack `s`,
//!
//! ```text
//! s* = min_{t, s} s   subject to   a_k · t − b_k ≤ s  for all k,   |t|_∞ ≤ t_max,
//! ```
//!
//! so that the answer is a number rather than a yes/no: the system is feasible iff `s* ≤ 0`, and
//! §6 asks us to declare infeasibility only beyond a margin, so we answer *infeasible* iff
//! `s* > margin`. The minimiser is a well-centred witness (the deepest point), which keeps the
//! cutting-plane rounds of [`crate::feasibility`] few.
//!
//! Algorithm: Seidel's randomised incremental LP (Seidel, "Small-dimensional linear
//! programming and convex hulls made easy", DCG 1991), expected time `O(d! n)` for `d = 4`.
//! Rows are processed in a random order (seeded, per call, deterministic); when the current
//! optimum violates a row, the new optimum lies on that row's hyperplane and is found by the
//! same algorithm one dimension lower, after eliminating the coordinate of the row's largest
//! coefficient. Every variable keeps a box (`t` by `t_max`, `s` by a bound that no row can
//! reach), so every sub-problem starts bounded. Rows are scaled so that `t` lives in `[−1, 1]³`.
//! Since the optimum over a subset of rows never exceeds the optimum over all of them, the
//! search stops as soon as the running optimum exceeds the margin.
//!
//! Every answer carries its certificate (§6): the witness `t` and its residual when feasible;
//! when infeasible, a handful of row indices whose LP alone is already infeasible at the margin
//! (the optimal basis at the moment of stopping, checked, else the processed rows).
//! [`solve_warm`] answers the same question from a start point by the active-set method of
//! [`crate::active_set`] (cheaper when the start is near the optimum), keeping Seidel's method
//! as the check of its certificates and its fallback; [`solve_warm_from`] first runs the dual
//! simplex method of [`dual`], from the last LP's optimal basis where a cutting-plane loop
//! only added rows, else from a cold basis of box sides (issue 10: case 16's first-order LPs
//! went from 90 M to 52 M instructions).
//! All buffers live in a [`Workspace`] that is reused across calls: no allocation per solve once
//! the buffers have grown.

pub mod active_set;
pub mod dual;

/// One constraint row `a · t ≤ b` (for the bound: `a = (R_B − I)ᵀ n`, `b = −n · t_B`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LpRow {
    /// Coefficients of `t`.
    pub a: [f64; 3],
    /// Right-hand side, robot units.
    pub b: f64,
}

/// The answer of [`solve`].
#[derive(Clone, Debug, PartialEq)]
pub struct LpAnswer {
    /// `s* ≤ margin`.
    pub feasible: bool,
    /// The minimiser `t` (witness when feasible), robot units.
    pub t: [f64; 3],
    /// `s*`: the smallest achievable `max_k (a_k · t − b_k)` over the box, robot units. When the
    /// search stopped early (infeasible), a lower bound of it that already exceeds the margin.
    pub residual: f64,
    /// When infeasible: indices of rows whose LP with the box alone is infeasible at the margin.
    pub certificate: Vec<usize>,
    /// When feasible and proven optimal by [`solve_warm_from`]: the optimal basis
    /// ([`active_set::Answer::basis`]), from which the next LP over these rows and more
    /// restarts.
    pub basis: Option<[usize; DIM]>,
}

const DIM: usize = 4;
/// Row ids at or above this value denote the box of a variable: `BOX + 2 v` (lower), `+ 1` (upper).
const BOX: u32 = u32::MAX - 16;
/// Violation tolerance in the scaled problem (`t ∈ [−1, 1]³`).
const TOL: f64 = 1e-12;
/// Coefficients below this are treated as zero.
const TINY: f64 = 1e-13;

#[derive(Clone, Copy, Debug)]
struct Row<const N: usize> {
    h: [f64; N],
    g: f64,
    id: u32,
}

type Basis<const N: usize> = ([u32; N], usize);

fn basis_push<const N: usize>(b: &mut Basis<N>, id: u32) {
    if b.1 < N {
        b.0[b.1] = id;
        b.1 += 1;
    }
}

/// Reusable buffers of the LP (one per thread).
#[derive(Default)]
pub struct Workspace {
    top: Vec<Row<DIM>>,
    dense: Vec<([f64; DIM], f64)>,
    active: active_set::Buffers,
    levels: [Vec<Row<DIM>>; DIM - 1],
    order: Vec<u32>,
    mark: Vec<bool>,
}

impl Workspace {
    /// An empty workspace; buffers grow on first use.
    pub fn new() -> Workspace {
        Workspace::default()
    }
}

/// A small deterministic generator (SplitMix64) for the random row order.
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `0..n`.
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }
}

enum Outcome<const N: usize> {
    Optimal([f64; N], Basis<N>),
    /// Infeasible (below the top level) or stopped above the margin (top level).
    Infeasible(Basis<N>),
    Stopped([f64; N], Basis<N>),
}

fn dot<const N: usize>(h: &[f64; N], x: &[f64; N], d: usize) -> f64 {
    (0..d).map(|i| h[i] * x[i]).sum()
}

fn solve_1d<const N: usize>(
    rows: &[Row<N>],
    lo: f64,
    hi: f64,
    ids: (u32, u32),
    c: f64,
) -> Outcome<N> {
    let (mut l, mut lid, mut u, mut uid) = (lo, ids.0, hi, ids.1);
    for r in rows {
        let h = r.h[0];
        if h > TINY {
            let v = r.g / h;
            if v < u {
                u = v;
                uid = r.id;
            }
        } else if h < -TINY {
            let v = r.g / h;
            if v > l {
                l = v;
                lid = r.id;
            }
        } else if r.g < -TOL {
            return Outcome::Infeasible(basis_of(&[r.id]));
        }
    }
    if l > u + TOL {
        return Outcome::Infeasible(basis_of(&[lid, uid]));
    }
    let (x, id) = if c < 0.0 {
        (u.max(l), uid)
    } else {
        (l.min(u), lid)
    };
    let mut xs = [0.0; N];
    xs[0] = x;
    Outcome::Optimal(xs, basis_of(&[id]))
}

fn basis_of<const N: usize>(ids: &[u32]) -> Basis<N> {
    let mut b = ([0; N], 0);
    for &id in ids {
        basis_push(&mut b, id);
    }
    b
}

/// Projects `r` onto the hyperplane of `p` by eliminating coordinate `j` (dimension `d`).
fn project<const N: usize>(r: &Row<N>, p: &Row<N>, j: usize, d: usize) -> Row<N> {
    let f = r.h[j] / p.h[j];
    let mut h = [0.0; N];
    let mut m = 0;
    for i in 0..d {
        if i != j {
            h[m] = r.h[i] - f * p.h[i];
            m += 1;
        }
    }
    Row {
        h,
        g: r.g - f * p.g,
        id: r.id,
    }
}

/// Seidel's recursion in dimension `d` over `rows` (already in random order) with box
/// `lo..hi` (ids `box_ids`) and objective `c`. At the top level, `stop_above` ends the search as
/// soon as the last coordinate (the slack) exceeds it.
#[allow(clippy::too_many_arguments)]
fn seidel<const N: usize>(
    d: usize,
    rows: &[Row<N>],
    lo: &[f64; N],
    hi: &[f64; N],
    box_ids: &[(u32, u32); N],
    c: &[f64; N],
    bufs: &mut [Vec<Row<N>>],
    stop_above: f64,
) -> Outcome<N> {
    if d == 1 {
        return solve_1d(rows, lo[0], hi[0], box_ids[0], c[0]);
    }
    let mut x = [0.0; N];
    let mut basis: Basis<N> = ([0; N], 0);
    for i in 0..d {
        if c[i] < 0.0 {
            x[i] = hi[i];
            basis_push(&mut basis, box_ids[i].1);
        } else {
            x[i] = lo[i];
            basis_push(&mut basis, box_ids[i].0);
        }
    }
    let (sub_buf, lower) = bufs.split_last_mut().expect("one buffer per level");
    for k in 0..rows.len() {
        let p = rows[k];
        if dot(&p.h, &x, d) <= p.g + TOL {
            continue;
        }
        // Eliminate the coordinate of the largest coefficient.
        let mut j = 0;
        for i in 1..d {
            if p.h[i].abs() > p.h[j].abs() {
                j = i;
            }
        }
        if p.h[j].abs() < TINY {
            // A violated row without coefficients: 0 ≤ g < 0.
            return Outcome::Infeasible(basis_of(&[p.id]));
        }
        sub_buf.clear();
        // The box of the eliminated coordinate becomes two rows of the sub-problem.
        let mut lower_row = Row {
            h: [0.0; N],
            g: -lo[j],
            id: box_ids[j].0,
        };
        lower_row.h[j] = -1.0;
        let mut upper_row = Row {
            h: [0.0; N],
            g: hi[j],
            id: box_ids[j].1,
        };
        upper_row.h[j] = 1.0;
        sub_buf.push(project(&lower_row, &p, j, d));
        sub_buf.push(project(&upper_row, &p, j, d));
        for r in &rows[..k] {
            sub_buf.push(project(r, &p, j, d));
        }
        let mut sub_lo = [0.0; N];
        let mut sub_hi = [0.0; N];
        let mut sub_ids = [(0u32, 0u32); N];
        let mut sub_c = [0.0; N];
        let f = c[j] / p.h[j];
        let mut m = 0;
        for i in 0..d {
            if i != j {
                sub_lo[m] = lo[i];
                sub_hi[m] = hi[i];
                sub_ids[m] = box_ids[i];
                sub_c[m] = c[i] - f * p.h[i];
                m += 1;
            }
        }
        let (y, sub_basis) = match seidel(
            d - 1,
            sub_buf,
            &sub_lo,
            &sub_hi,
            &sub_ids,
            &sub_c,
            lower,
            f64::INFINITY,
        ) {
            Outcome::Optimal(y, b) => (y, b),
            Outcome::Infeasible(mut b) | Outcome::Stopped(_, mut b) => {
                basis_push(&mut b, p.id);
                return Outcome::Infeasible(b);
            }
        };
        let mut m = 0;
        let mut acc = p.g;
        for i in 0..d {
            if i != j {
                x[i] = y[m];
                acc -= p.h[i] * y[m];
                m += 1;
            }
        }
        x[j] = acc / p.h[j];
        basis = sub_basis;
        basis_push(&mut basis, p.id);
        if x[d - 1] > stop_above {
            return Outcome::Stopped(x, basis);
        }
    }
    Outcome::Optimal(x, basis)
}

/// Solves `min s` s.t. `a_k · t − b_k ≤ s`, `|t|_∞ ≤ t_max` and answers feasibility at
/// `margin` (robot units). Rows listed in `priority` are processed first (useful to re-test
/// the rows of a previous certificate); the others in a random order drawn from `seed`.
pub fn solve(
    rows: &[LpRow],
    t_max: f64,
    margin: f64,
    priority: &[usize],
    seed: u64,
    ws: &mut Workspace,
) -> LpAnswer {
    assert!(t_max > 0.0 && t_max.is_finite(), "t_max must be positive");
    assert!(rows.len() < BOX as usize, "too many rows");
    let scale = t_max;
    let bound = slack_bound(rows, scale);
    // Order: priority rows, rows without t coefficients (pure gripper translations, §3), the
    // rest in a random order.
    ws.order.clear();
    let mut rng = SplitMix64::new(seed);
    ws.mark.clear();
    ws.mark.resize(rows.len(), false);
    for &k in priority {
        if k < rows.len() && !ws.mark[k] {
            ws.order.push(k as u32);
            ws.mark[k] = true;
        }
    }
    let constant = |r: &LpRow| r.a.iter().all(|v| v.abs() < TINY);
    for (k, r) in rows.iter().enumerate() {
        if !ws.mark[k] && constant(r) {
            ws.order.push(k as u32);
        }
    }
    let start_rest = ws.order.len();
    for (k, r) in rows.iter().enumerate() {
        if !ws.mark[k] && !constant(r) {
            ws.order.push(k as u32);
        }
    }
    let n_rest = ws.order.len() - start_rest;
    for i in (1..n_rest).rev() {
        let j = rng.below(i + 1);
        ws.order.swap(start_rest + i, start_rest + j);
    }
    ws.top.clear();
    for &k in &ws.order {
        let r = &rows[k as usize];
        ws.top.push(Row {
            h: [r.a[0], r.a[1], r.a[2], -1.0],
            g: r.b / scale,
            id: k,
        });
    }
    let lo = [-1.0, -1.0, -1.0, -bound];
    let hi = [1.0, 1.0, 1.0, bound];
    let box_ids = top_box_ids();
    let c = [0.0, 0.0, 0.0, 1.0];
    let margin_scaled = margin / scale;
    let top = std::mem::take(&mut ws.top);
    let outcome = seidel(
        DIM,
        &top,
        &lo,
        &hi,
        &box_ids,
        &c,
        &mut ws.levels,
        margin_scaled,
    );
    let answer = match outcome {
        Outcome::Optimal(x, _) => LpAnswer {
            feasible: true,
            t: [x[0] * scale, x[1] * scale, x[2] * scale],
            residual: x[3] * scale,
            certificate: Vec::new(),
            basis: None,
        },
        other => {
            // Stopped above the margin (with the point reached) or infeasible outright.
            let (x, basis) = match other {
                Outcome::Stopped(x, b) => (Some(x), b),
                Outcome::Infeasible(b) => (None, b),
                Outcome::Optimal(..) => unreachable!(),
            };
            LpAnswer {
                feasible: false,
                t: x.map_or([f64::NAN; 3], |x| {
                    [x[0] * scale, x[1] * scale, x[2] * scale]
                }),
                residual: x.map_or(f64::INFINITY, |x| x[3] * scale),
                certificate: certificate(
                    &top,
                    basis,
                    &lo,
                    &hi,
                    &box_ids,
                    &mut ws.levels,
                    margin_scaled,
                ),
                basis: None,
            }
        }
    };
    ws.top = top;
    answer
}

/// The row ids of the box sides of the top-level LP: `BOX + 2 v` (lower), `+ 1` (upper).
fn top_box_ids() -> [(u32, u32); DIM] {
    std::array::from_fn(|v| (BOX + 2 * v as u32, BOX + 2 * v as u32 + 1))
}

/// The slack's box: no row's residual can leave `[−bound, bound]` inside the box of `t`
/// (rows scaled so that `t ∈ [−1, 1]³`).
fn slack_bound(rows: &[LpRow], scale: f64) -> f64 {
    rows.iter()
        .map(|r| row_slack_bound(r, scale))
        .fold(1.0, f64::max)
}

/// One row's part of [`slack_bound`]: `|b|/scale + |a|₁ + 1`.
#[inline]
fn row_slack_bound(r: &LpRow, scale: f64) -> f64 {
    r.b.abs() / scale + r.a[0].abs() + r.a[1].abs() + r.a[2].abs() + 1.0
}

/// [`solve`] warm-started from the translation `start` (robot units; clamped to the box), by the
/// primal active-set method of [`crate::active_set`]: in the minimax form every `t` is feasible
/// with `s = max_k (a_k · t − b_k)`, so `start` (the parent cube's or the previous round's
/// witness) is a feasible start, usually a few steps from the optimum.
///
/// Same answer as [`solve`], with the same guarantees: *feasible* carries a witness whose
/// residual is at most the margin; *infeasible* is declared only at a proven optimum above the
/// margin, certified by the Lagrangian bound of the active rows' multipliers
/// ([`active_set::dual_bound`]; those rows alone are then infeasible at the margin), else by
/// Seidel's method on those rows alone. Whenever the active-set method stops short of a proof
/// (step limit, degeneracy) or the re-check fails, the answer is Seidel's ([`solve`] with
/// `seed`).
pub fn solve_warm(
    rows: &[LpRow],
    t_max: f64,
    margin: f64,
    start: [f64; 3],
    seed: u64,
    ws: &mut Workspace,
) -> LpAnswer {
    solve_warm_from(rows, t_max, margin, start, None, seed, ws)
}

/// [`solve_warm`] that first restarts from `basis`, the optimal basis of an earlier answer
/// ([`LpAnswer::basis`]) over a prefix of `rows` with the same `t_max` (e.g. the last round's
/// LP of a cutting-plane loop, which only adds rows), by the dual simplex method
/// ([`dual::resolve`]; that basis stays dual feasible when rows are added). Same answer and
/// guarantees: *infeasible* only where the dual bound of the multipliers of the rows of the
/// basis ([`active_set::dual_bound`], weak duality: valid for any non-negative multipliers)
/// exceeds the margin, those rows the certificate; *feasible* with the witness `t` of a
/// dual optimum and its residual evaluated again over every row. Where the restart fails or
/// proves neither, the answer is [`solve_warm`]'s.
pub fn solve_warm_from(
    rows: &[LpRow],
    t_max: f64,
    margin: f64,
    start: [f64; 3],
    basis: Option<&[usize; DIM]>,
    seed: u64,
    ws: &mut Workspace,
) -> LpAnswer {
    assert!(t_max > 0.0 && t_max.is_finite(), "t_max must be positive");
    assert!(rows.len() < BOX as usize, "too many rows");
    let scale = t_max;
    let t0: [f64; 3] = std::array::from_fn(|i| (start[i] / scale).clamp(-1.0, 1.0));
    // One pass: the scaled rows and the slack's box ([`slack_bound`]).
    ws.dense.clear();
    let mut bound = 1.0f64;
    for r in rows {
        let h = [r.a[0], r.a[1], r.a[2], -1.0];
        let g = r.b / scale;
        bound = bound.max(row_slack_bound(r, scale));
        ws.dense.push((h, g));
    }
    let lo = [-1.0, -1.0, -1.0, -bound];
    let hi = [1.0, 1.0, 1.0, bound];
    let c = [0.0, 0.0, 0.0, 1.0];
    let margin_scaled = margin / scale;
    // Without a basis, the dual method's cold start: the slack's lower side and the box sides
    // nearest the start (dual feasible without rows; as [`dual::slack_basis`], ties upper).
    let cold: [usize; DIM] = std::array::from_fn(|v| {
        use active_set::BOX_SIDE;
        if v == 3 {
            BOX_SIDE + 6
        } else if t0[v] < 0.0 {
            BOX_SIDE + 2 * v
        } else {
            BOX_SIDE + 2 * v + 1
        }
    });
    if let Some(ans) = restart(
        &ws.dense,
        &c,
        &lo,
        &hi,
        basis.unwrap_or(&cold),
        margin_scaled,
        bound,
        scale,
    ) {
        return ans;
    }
    // The primal method from the start, with the slack at its largest residual.
    let s0 = ws
        .dense
        .iter()
        .map(|(h, g)| h[0] * t0[0] + h[1] * t0[1] + h[2] * t0[2] - g)
        .fold(f64::NEG_INFINITY, f64::max)
        .max(-bound);
    let x0 = [t0[0], t0[1], t0[2], s0.min(bound)];
    if let Some(ans) = active_set::solve_with(&ws.dense, &c, &lo, &hi, &x0, &mut ws.active) {
        let x = ans.x;
        let t = [x[0] * scale, x[1] * scale, x[2] * scale];
        if x[3] <= margin_scaled {
            // A witness, optimal or not: its rows hold to the margin.
            return LpAnswer {
                feasible: true,
                t,
                residual: x[3] * scale,
                certificate: Vec::new(),
                basis: ans.basis,
            };
        }
        if ans.optimal {
            // The multipliers' Lagrangian bound involves the active rows alone: above the
            // margin (with room for its own rounding), those rows are the certificate.
            let lb = active_set::dual_bound(
                &ws.dense,
                &c,
                &lo,
                &hi,
                ans.active_rows(),
                ans.row_multipliers(),
            );
            if lb > margin_scaled + 1e-12 * bound {
                return LpAnswer {
                    feasible: false,
                    t,
                    residual: lb * scale,
                    certificate: multiplier_rows(ans.active_rows(), ans.row_multipliers()),
                    basis: None,
                };
            }
            let box_ids = top_box_ids();
            let mut basis: Basis<DIM> = ([0; DIM], 0);
            for &k in ans.active_rows() {
                basis_push(&mut basis, k as u32);
            }
            // Seidel's rows (built only on this rare path).
            let mut top = std::mem::take(&mut ws.top);
            top.clear();
            top.extend(
                ws.dense
                    .iter()
                    .enumerate()
                    .map(|(k, &(h, g))| Row { h, g, id: k as u32 }),
            );
            let cert = proven_certificate(
                &top,
                basis,
                &lo,
                &hi,
                &box_ids,
                &mut ws.levels,
                margin_scaled,
            );
            ws.top = top;
            if let Some(certificate) = cert {
                return LpAnswer {
                    feasible: false,
                    t,
                    residual: x[3] * scale,
                    certificate,
                    basis: None,
                };
            }
        }
    }
    solve(rows, t_max, margin, &[], seed, ws)
}

/// The certificate of an infeasible answer proven by its multipliers' dual bound: the active
/// rows with a positive multiplier (the bound involves those alone), sorted.
fn multiplier_rows(active: &[usize], multipliers: &[f64]) -> Vec<usize> {
    let mut rows: Vec<usize> = active
        .iter()
        .zip(multipliers)
        .filter(|(_, &l)| l > 0.0)
        .map(|(&k, _)| k)
        .collect();
    rows.sort_unstable();
    rows
}

/// The dual restart of [`solve_warm_from`] over the scaled rows `dense` (`[a, −1] · (u, s) ≤
/// g`, box `lo..hi`): `Some` answer only where it proves one. *Infeasible* where the dual
/// bound of its multipliers exceeds the margin (with room for its rounding, as
/// [`solve_warm`]); *feasible* at a dual optimum whose `u` has the largest row residual
/// `max_k (a_k · u − g_k)` (evaluated again, so exact to rounding) within the margin.
#[allow(clippy::too_many_arguments)]
fn restart(
    dense: &[([f64; DIM], f64)],
    c: &[f64; DIM],
    lo: &[f64; DIM],
    hi: &[f64; DIM],
    basis: &[usize; DIM],
    margin_scaled: f64,
    bound: f64,
    scale: f64,
) -> Option<LpAnswer> {
    let tol = 1e-12 * bound;
    let ans = dual::resolve(dense, c, lo, hi, basis, margin_scaled + 2.0 * tol)?;
    let x = ans.x;
    let t = [x[0] * scale, x[1] * scale, x[2] * scale];
    let lb = active_set::dual_bound(dense, c, lo, hi, ans.active_rows(), ans.row_multipliers());
    if lb > margin_scaled + tol {
        return Some(LpAnswer {
            feasible: false,
            t,
            residual: lb * scale,
            certificate: multiplier_rows(ans.active_rows(), ans.row_multipliers()),
            basis: None,
        });
    }
    if ans.stop != dual::Stop::Optimal {
        return None;
    }
    // In the box (a vertex is, to rounding).
    let x: [f64; DIM] = std::array::from_fn(|v| x[v].clamp(lo[v], hi[v]));
    let t = [x[0] * scale, x[1] * scale, x[2] * scale];
    let s = dense
        .iter()
        .map(|(h, g)| h[0] * x[0] + h[1] * x[1] + h[2] * x[2] - g)
        .fold(lo[3], f64::max);
    (s <= margin_scaled).then(|| LpAnswer {
        feasible: true,
        t,
        residual: s * scale,
        certificate: Vec::new(),
        basis: Some(ans.basis),
    })
}

/// The rows of `basis` if their LP alone (with the box) is infeasible at the margin, else every
/// row (always a valid certificate, since the whole LP is).
fn certificate(
    top: &[Row<DIM>],
    basis: Basis<DIM>,
    lo: &[f64; DIM],
    hi: &[f64; DIM],
    box_ids: &[(u32, u32); DIM],
    levels: &mut [Vec<Row<DIM>>],
    margin_scaled: f64,
) -> Vec<usize> {
    proven_certificate(top, basis, lo, hi, box_ids, levels, margin_scaled).unwrap_or_else(|| {
        let mut ids: Vec<usize> = top.iter().map(|r| r.id as usize).collect();
        ids.sort_unstable();
        ids
    })
}

/// The rows of `basis` (sorted) when Seidel's method finds their LP alone (with the box)
/// infeasible at the margin; `None` when it does not.
fn proven_certificate(
    top: &[Row<DIM>],
    basis: Basis<DIM>,
    lo: &[f64; DIM],
    hi: &[f64; DIM],
    box_ids: &[(u32, u32); DIM],
    levels: &mut [Vec<Row<DIM>>],
    margin_scaled: f64,
) -> Option<Vec<usize>> {
    let mut small = [Row {
        h: [0.0; DIM],
        g: 0.0,
        id: 0,
    }; DIM];
    let mut n = 0;
    for &id in &basis.0[..basis.1] {
        if id < BOX {
            if let Some(r) = top.iter().find(|r| r.id == id) {
                if !small[..n].iter().any(|s| s.id == id) {
                    small[n] = *r;
                    n += 1;
                }
            }
        }
    }
    let c = [0.0, 0.0, 0.0, 1.0];
    let proves = match seidel(DIM, &small[..n], lo, hi, box_ids, &c, levels, margin_scaled) {
        Outcome::Optimal(x, _) => x[3] > margin_scaled,
        Outcome::Stopped(..) | Outcome::Infeasible(_) => true,
    };
    proves.then(|| {
        let mut ids: Vec<usize> = small[..n].iter().map(|r| r.id as usize).collect();
        ids.sort_unstable();
        ids
    })
}

/// A general small LP: minimise `c · x` subject to `rows` (`h · x ≤ g`, the first `d`
/// coefficients used) and `lo ≤ x ≤ hi`, in dimension `d ≤ N`, by the same Seidel recursion
/// (random order from `seed`). Returns the minimiser, or `None` when infeasible. Used by the
/// local refinement of [`crate::upper`] (7 unknowns); allocates its buffers.
pub fn minimize<const N: usize>(
    rows: &[([f64; N], f64)],
    c: &[f64; N],
    lo: &[f64; N],
    hi: &[f64; N],
    seed: u64,
) -> Option<[f64; N]> {
    let mut order: Vec<usize> = (0..rows.len()).collect();
    let mut rng = SplitMix64::new(seed);
    for i in (1..order.len()).rev() {
        order.swap(i, rng.below(i + 1));
    }
    let top: Vec<Row<N>> = order
        .iter()
        .map(|&k| Row {
            h: rows[k].0,
            g: rows[k].1,
            id: k as u32,
        })
        .collect();
    let box_ids: [(u32, u32); N] = std::array::from_fn(|v| {
        (
            BOX - 2 * N as u32 + 2 * v as u32,
            BOX - 2 * N as u32 + 2 * v as u32 + 1,
        )
    });
    let mut bufs: Vec<Vec<Row<N>>> = (0..N.saturating_sub(1))
        .map(|_| Vec::with_capacity(rows.len() + 2 * N))
        .collect();
    match seidel(N, &top, lo, hi, &box_ids, c, &mut bufs, f64::INFINITY) {
        Outcome::Optimal(x, _) => Some(x),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::Rng;
    use nalgebra::{Matrix4, Vector4};

    /// `s*` by enumerating every vertex of `{(t, s) : a_k·t − s ≤ b_k, |t|_∞ ≤ t_max}`.
    fn brute_force(rows: &[LpRow], t_max: f64) -> f64 {
        // Constraints as (h, g): h·(t, s) ≤ g.
        let mut cons: Vec<([f64; 4], f64)> = rows
            .iter()
            .map(|r| ([r.a[0], r.a[1], r.a[2], -1.0], r.b))
            .collect();
        for v in 0..3 {
            let mut h = [0.0; 4];
            h[v] = 1.0;
            cons.push((h, t_max));
            h[v] = -1.0;
            cons.push((h, t_max));
        }
        let n = cons.len();
        let mut best = f64::INFINITY;
        for i in 0..n {
            for j in i + 1..n {
                for k in j + 1..n {
                    for l in k + 1..n {
                        let idx = [i, j, k, l];
                        let m = Matrix4::from_fn(|r, c| cons[idx[r]].0[c]);
                        let g = Vector4::from_fn(|r, _| cons[idx[r]].1);
                        let Some(inv) = m.try_inverse() else { continue };
                        let x = inv * g;
                        if !x.iter().all(|v| v.is_finite()) || (m * x - g).norm() > 1e-9 {
                            continue;
                        }
                        let ok = cons.iter().all(|(h, g)| {
                            h[0] * x[0] + h[1] * x[1] + h[2] * x[2] + h[3] * x[3] <= g + 1e-9
                        });
                        if ok {
                            best = best.min(x[3]);
                        }
                    }
                }
            }
        }
        best
    }

    fn random_rows(rng: &mut Rng, n: usize) -> Vec<LpRow> {
        let mut rows = Vec::new();
        for _ in 0..n {
            let kind = rng.below(10);
            let a = rng.unit_vector() * rng.uniform(0.1, 2.0);
            let row = match kind {
                // A row without t coefficients (a pure gripper translation).
                0 => LpRow {
                    a: [0.0; 3],
                    b: rng.uniform(-0.5, 1.0),
                },
                // A duplicate or a parallel copy of an earlier row.
                1 if !rows.is_empty() => {
                    let r: LpRow = rows[rng.below(rows.len())];
                    let f = rng.uniform(0.5, 2.0);
                    LpRow {
                        a: [r.a[0] * f, r.a[1] * f, r.a[2] * f],
                        b: r.b * f + rng.uniform(-0.1, 0.1) * (kind as f64 - 1.0),
                    }
                }
                // A row in one coordinate only: its direction is unbounded but for the box.
                2 => {
                    let mut a0 = [0.0; 3];
                    a0[rng.below(3)] = if rng.uniform(0.0, 1.0) < 0.5 {
                        -1.0
                    } else {
                        1.0
                    };
                    LpRow {
                        a: a0,
                        b: rng.uniform(-2.0, 2.0),
                    }
                }
                _ => LpRow {
                    a: [a.x, a.y, a.z],
                    b: rng.uniform(-1.0, 1.5),
                },
            };
            rows.push(row);
        }
        rows
    }

    #[test]
    fn agrees_with_vertex_enumeration() {
        // Both solvers: Seidel's (`solve`) and the warm-started active-set method (`solve_warm`).
        let mut rng = Rng::new(21);
        let mut ws = Workspace::new();
        let (mut feasible, mut infeasible) = (0, 0);
        for trial in 0..3000 {
            let n = 1 + rng.below(9);
            let rows = random_rows(&mut rng, n);
            let t_max = rng.uniform(0.5, 3.0);
            let margin = 1e-9;
            let exact = brute_force(&rows, t_max);
            // Seidel's method, and the warm-started active-set method from a random start.
            let start = [
                rng.uniform(-2.0, 2.0) * t_max,
                rng.uniform(-1.0, 1.0) * t_max,
                rng.uniform(-0.5, 0.5) * t_max,
            ];
            for ans in [
                solve(&rows, t_max, margin, &[], trial, &mut ws),
                solve_warm(&rows, t_max, margin, start, trial, &mut ws),
            ] {
                if exact > margin + 1e-7 {
                    assert!(
                        !ans.feasible,
                        "trial {trial}: s* = {exact} but LP says feasible ({})",
                        ans.residual
                    );
                }
                if exact < margin - 1e-7 {
                    assert!(
                        ans.feasible,
                        "trial {trial}: s* = {exact} but LP says infeasible"
                    );
                }
                if ans.feasible {
                    feasible += 1;
                    assert!(
                        (ans.residual - exact).abs() < 1e-8,
                        "trial {trial}: {} vs {exact}",
                        ans.residual
                    );
                    let t = ans.t;
                    assert!(t.iter().all(|v| v.abs() <= t_max * (1.0 + 1e-12)));
                    for r in &rows {
                        let res = r.a[0] * t[0] + r.a[1] * t[1] + r.a[2] * t[2] - r.b;
                        assert!(res <= ans.residual + 1e-9, "witness violates a row");
                        assert!(res <= margin + 1e-9);
                    }
                } else {
                    infeasible += 1;
                    assert!(ans.residual > margin && ans.residual <= exact + 1e-8);
                    assert!(
                        !ans.certificate.is_empty() && ans.certificate.len() <= 4,
                        "{:?}",
                        ans.certificate
                    );
                    let sub: Vec<LpRow> = ans.certificate.iter().map(|&k| rows[k]).collect();
                    assert!(
                        brute_force(&sub, t_max) > margin,
                        "trial {trial}: certificate rows are feasible"
                    );
                }
            }
        }
        assert!(
            feasible > 1000 && infeasible > 1000,
            "{feasible} feasible, {infeasible} infeasible"
        );
    }

    #[test]
    fn large_random_lps_match_a_direct_check() {
        // Many rows through a known interior point: feasible, and infeasible once one row
        // excludes a ball around everything else.
        let mut rng = Rng::new(5);
        let mut ws = Workspace::new();
        for trial in 0..50 {
            let p = rng.unit_vector() * 0.3;
            let mut rows: Vec<LpRow> = (0..2000)
                .map(|_| {
                    let a = rng.unit_vector();
                    LpRow {
                        a: [a.x, a.y, a.z],
                        b: a.dot(&p) + rng.uniform(0.01, 1.0),
                    }
                })
                .collect();
            let ans = solve(&rows, 1.0, 1e-9, &[], trial, &mut ws);
            assert!(ans.feasible && ans.residual < -0.009);
            let warm = solve_warm(&rows, 1.0, 1e-9, [0.9, -0.9, 0.9], trial, &mut ws);
            assert!(warm.feasible && (warm.residual - ans.residual).abs() < 1e-9);
            // t_x ≤ −2 is outside the box |t| ≤ 1.
            rows.push(LpRow {
                a: [1.0, 0.0, 0.0],
                b: -2.0,
            });
            for ans in [
                solve(&rows, 1.0, 1e-9, &[], trial, &mut ws),
                solve_warm(&rows, 1.0, 1e-9, p.into(), trial, &mut ws),
            ] {
                assert!(!ans.feasible);
                assert!(ans.certificate.contains(&2000), "{:?}", ans.certificate);
            }
        }
    }

    #[test]
    fn general_minimize_matches_the_minimax_solver() {
        // The 4-unknown minimax LP written as a general LP in 7 unknowns (3 of them idle).
        let mut rng = Rng::new(13);
        let mut ws = Workspace::new();
        for trial in 0..300 {
            let n = 1 + rng.below(8);
            let rows = random_rows(&mut rng, n);
            let ans = solve(&rows, 1.0, 1e-9, &[], trial, &mut ws);
            let bound = 100.0;
            let general: Vec<([f64; 7], f64)> = rows
                .iter()
                .map(|r| ([r.a[0], r.a[1], r.a[2], -1.0, 0.0, 0.0, 0.0], r.b))
                .collect();
            let mut c = [0.0; 7];
            c[3] = 1.0;
            let lo = [-1.0, -1.0, -1.0, -bound, -1.0, -1.0, -1.0];
            let hi = [1.0, 1.0, 1.0, bound, 1.0, 1.0, 1.0];
            let x = minimize(&general, &c, &lo, &hi, trial).unwrap();
            assert!(
                (x[3] - brute_force(&rows, 1.0)).abs() < 1e-8,
                "trial {trial}"
            );
            if ans.feasible {
                assert!((x[3] - ans.residual).abs() < 1e-8);
            }
        }
    }

    #[test]
    fn priority_rows_do_not_change_the_answer() {
        let mut rng = Rng::new(9);
        let mut ws = Workspace::new();
        for trial in 0..500 {
            let rows = random_rows(&mut rng, 8);
            let a = solve(&rows, 1.0, 1e-9, &[], trial, &mut ws);
            let b = solve(&rows, 1.0, 1e-9, &[3, 1, 3, 99], trial, &mut ws);
            assert_eq!(a.feasible, b.feasible);
            if a.feasible {
                assert!((a.residual - b.residual).abs() < 1e-9);
            }
        }
    }
}
