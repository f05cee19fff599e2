//! The feasibility test of a cube (ALGORITHM.md §3, "Feasibility test"), made exact for the
//! cone relaxation by cutting planes.
//!
//! Question: is there `t` with `|t|_∞ ≤ t_max` and `tau_k(t) ∈ K(p_k, α) + K(−q_k, α)` for every
//! correspondence `k` (within the margin of §6)? The four lens rows per correspondence are only
//! an outer polyhedral bound of each cone (loose by up to a factor √2 in the angle between the
//! sampled lens points), which would stop the search short of the optimum. So after each LP we
//! compute, for the witness `t`, the exact maximiser `n*` of `n · tau_k` over every lens in
//! closed form ([`Lens::support`]); where `n* · tau_k` exceeds the margin, `n*` (a point of the
//! lens, hence a valid row by §3) is added, with the lens's two corners, and the LP solved
//! again (from the last LP's basis, [`lp::solve_warm_from`]). The loop ends with a witness
//! that satisfies every exact cone — *feasible* — or with an infeasible LP whose rows all come
//! from lenses — *infeasible*, with the LP's certificate. Rows are only ever added from lenses,
//! so an infeasible answer is always valid; a test that runs out of rounds answers feasible,
//! which only costs time (§6).
//!
//! Costs saved without changing a verdict: the parent cube's last cut lenses ([`Hints`]) are
//! separated first, so that many cubes are pruned before their other lenses are built (and a
//! lens is built once per test, also across the stages of [`Tester::test_growing`]); a lens
//! whose residual bound plus the witness's move stays within the margin is not re-evaluated
//! (the residual is 1-Lipschitz in `tau`); the separation uses the scalar
//! [`Lens::support_value`] and forms maximisers only for the lenses cut, each for the candidate
//! that attains its value alone ([`Lens::maximiser_at`]).

use crate::bound::MotionRows;
use crate::lens::{Lens, LensAngle};
use crate::lp::{self, LpRow, Workspace};
use crate::problem::Problem;
use crate::so3::normalize_near_unit;
use nalgebra::{Matrix3, Vector3};

/// The answer of a feasibility test.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    /// A witness `t` (robot units) whose every exact cone residual is at most the margin;
    /// `proven = false` when the cutting planes ran out of rounds first.
    Feasible {
        /// The witness translation.
        t: [f64; 3],
        /// Largest residual `max_k max_{n ∈ Λ_k} n · tau_k(t)` (robot units): exact, or an
        /// upper bound for lenses that the Lipschitz bound of [`Tester::test`] skipped.
        residual: f64,
        /// Whether every exact cone holds (else the round limit was hit).
        proven: bool,
    },
    /// No `t` in the box: the LP over rows from the lenses is infeasible beyond the margin.
    Infeasible {
        /// The LP's lower bound of the residual (robot units, above the margin).
        residual: f64,
        /// Rows (lens normals and the motion of each) that alone are infeasible.
        certificate: Vec<(usize, Vector3<f64>)>,
    },
}

impl Verdict {
    /// Whether the verdict is feasible.
    pub fn is_feasible(&self) -> bool {
        matches!(self, Verdict::Feasible { .. })
    }
}

/// Counters of feasibility tests.
#[derive(Clone, Copy, Debug, Default)]
pub struct TestCounts {
    /// LPs solved.
    pub lps: u64,
    /// Rounds that added cutting planes.
    pub cut_rounds: u64,
    /// Tests answered by the warm witness alone.
    pub witness_hits: u64,
}

impl std::ops::AddAssign for TestCounts {
    fn add_assign(&mut self, o: TestCounts) {
        self.lps += o.lps;
        self.cut_rounds += o.cut_rounds;
        self.witness_hits += o.witness_hits;
    }
}

/// Reusable per-thread buffers of [`Tester::test`].
#[derive(Default)]
pub struct Scratch {
    lp: Workspace,
    rb_r: Vec<Matrix3<f64>>,
    /// The lenses built: (correspondence, its motion, lens).
    lenses: Vec<(u32, u32, Lens)>,
    /// Per correspondence: the `epoch` in which its lens was last built (or found empty).
    built: Vec<u32>,
    /// The lens set's generation: bumped whenever the lenses are cleared, so that `built`
    /// needs no reset (its entries of earlier sets, or of another tester's problem, differ).
    epoch: u32,
    rows: Vec<LpRow>,
    /// Per row: its motion, correspondence (in the full problem's numbering) and lens point.
    row_source: Vec<(u32, u32, Vector3<f64>)>,
    /// The correspondences of the last infeasible LP's certificate, in the full problem's
    /// numbering (sorted, distinct).
    certificate: Vec<u32>,
    taus: Vec<Vector3<f64>>,
    /// Violated lenses: (residual, correspondence, lens index).
    violated: Vec<(f64, u32, u32)>,
    drift: Vec<f64>,
    /// Per lens: its residual at `values_at`, exact or an upper bound (`+∞`: not known).
    values: Vec<f64>,
    values_at: [f64; 3],
    /// Correspondences whose lenses were cut in the last test, in order.
    cut: Vec<u32>,
    /// The optimal basis of the last LP over a prefix of `rows` (its dual restart, see
    /// [`lp::solve_warm_from`]); `None` once `rows` are cleared.
    basis: Option<[usize; 4]>,
}

impl Scratch {
    /// `(residual, correspondence)` of every non-empty lens of the last test at its last
    /// witness: exact, or an upper bound within the margin (where the Lipschitz bound of the
    /// separation skipped the lens); `+∞` for lenses not evaluated.
    pub fn lens_values(&self) -> impl Iterator<Item = (f64, usize)> + '_ {
        self.lenses
            .iter()
            .zip(&self.values)
            .map(|(&(k, _, _), &v)| (v, k as usize))
    }

    /// The correspondences of the lenses whose rows prove the last infeasible verdict (the
    /// rows of its LP's certificate), in the full problem's numbering ([`Tester::numbered`]).
    pub fn certificate_correspondences(&self) -> &[u32] {
        &self.certificate
    }

    /// The correspondences whose lenses the last [`Tester::test_with_hints`] cut most recently
    /// (at most [`HINTS`]): hints for the tests of the cube's children.
    pub fn hints(&self) -> Hints {
        let mut h = Hints::default();
        for &k in self.cut.iter().rev() {
            if h.len() == HINTS {
                break;
            }
            if !h.as_slice().contains(&k) {
                h.push(k);
            }
        }
        // Too few cut (e.g. a witness hit): the lenses nearest to cutting the witness.
        if h.len() < RESIDUAL_HINTS {
            let mut top = [(f64::NEG_INFINITY, 0u32); RESIDUAL_HINTS];
            for (&(k, _, _), &v) in self.lenses.iter().zip(&self.values) {
                if v > top[RESIDUAL_HINTS - 1].0 && v.is_finite() {
                    let mut i = RESIDUAL_HINTS - 1;
                    while i > 0 && top[i - 1].0 < v {
                        top[i] = top[i - 1];
                        i -= 1;
                    }
                    top[i] = (v, k);
                }
            }
            for &(v, k) in &top {
                if h.len() == RESIDUAL_HINTS || v == f64::NEG_INFINITY {
                    break;
                }
                if !h.as_slice().contains(&k) {
                    h.push(k);
                }
            }
        }
        h
    }
}

/// Most correspondences handed from a cube's test to its children's.
pub const HINTS: usize = 32;

/// Hints are topped up to this many with the lenses of the largest residuals at the witness.
const RESIDUAL_HINTS: usize = 16;

/// Correspondences whose lenses are likely to decide a test: those cut last in the parent
/// cube's test. The child's test first separates over these alone, and goes straight to an LP
/// when one is violated (its full separation then follows any feasible LP, so hints never change
/// a verdict, only its cost).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Hints {
    k: [u32; HINTS],
    /// How many of `k` are hints (`u32`: the open-cube record holds one, see
    /// `open_cube_record_fits_the_budget`).
    n: u32,
}

impl Default for Hints {
    fn default() -> Self {
        Hints {
            k: [0; HINTS],
            n: 0,
        }
    }
}

impl Hints {
    /// The correspondence indices.
    pub fn as_slice(&self) -> &[u32] {
        &self.k[..self.n as usize]
    }

    /// How many hints.
    pub fn len(&self) -> usize {
        self.n as usize
    }

    /// Whether there is none.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Appends `k` (the caller keeps the count below [`HINTS`] and the indices distinct).
    fn push(&mut self, k: u32) {
        self.k[self.n as usize] = k;
        self.n += 1;
    }

    /// The first [`HINTS`] distinct correspondences of `ks`.
    pub fn from_slice(ks: &[u32]) -> Hints {
        let mut h = Hints::default();
        for &k in ks {
            if h.len() == HINTS {
                break;
            }
            if !h.as_slice().contains(&k) {
                h.push(k);
            }
        }
        h
    }

    /// The hints renumbered by `f` (for a test over a subset of the correspondences), those
    /// it maps to `None` dropped.
    pub fn map(&self, f: impl Fn(u32) -> Option<u32>) -> Hints {
        let mut h = Hints::default();
        for k in self.as_slice().iter().filter_map(|&k| f(k)) {
            h.push(k);
        }
        h
    }
}

/// Lenses whose rows are added per round (the most violated first).
const CUTS_PER_ROUND: usize = 4;

/// Feasibility tests of one problem.
pub struct Tester<'a> {
    problem: &'a Problem,
    motions: MotionRows,
    /// `t_max`, robot units.
    pub t_max: f64,
    /// The margin of §6 in robot units (`lp_margin × scale`).
    pub margin: f64,
    /// Most LP rounds per test.
    pub max_rounds: usize,
    /// Index in the full problem of each correspondence of `problem` (the tester of a subset of
    /// it); `None`: `problem` is the full one. Certificates name correspondences by it.
    numbering: Option<&'a [u32]>,
}

impl<'a> Tester<'a> {
    /// A tester for `problem` with box `t_max` and absolute margin `margin` (robot units).
    pub fn new(problem: &'a Problem, t_max: f64, margin: f64, max_rounds: usize) -> Tester<'a> {
        Tester {
            problem,
            motions: MotionRows::new(problem),
            t_max,
            margin,
            max_rounds,
            numbering: None,
        }
    }

    /// This tester of a subset of a problem, whose correspondence `i` is `full_of[i]` there:
    /// [`Scratch::certificate_correspondences`] then names them in that numbering.
    pub fn numbered(self, full_of: &'a [u32]) -> Tester<'a> {
        Tester {
            numbering: Some(full_of),
            ..self
        }
    }

    /// The problem tested.
    pub fn problem(&self) -> &Problem {
        self.problem
    }

    /// Clears the lenses (a new cube, `alpha` or tester) and forms `R_B R` per motion for
    /// [`Tester::add_lenses`] at the centre rotation `rotation`.
    fn clear_lenses(&self, s: &mut Scratch, rotation: &Matrix3<f64>) {
        // q = R_B R x_j with R_B R formed once per motion.
        s.rb_r.clear();
        s.rb_r
            .extend(self.problem.motions.iter().map(|m| m.rotation * rotation));
        s.lenses.clear();
        s.values.clear();
        s.epoch = s.epoch.wrapping_add(1);
        if s.epoch == 0 {
            s.built.iter_mut().for_each(|e| *e = 0);
            s.epoch = 1;
        }
        if s.built.len() < self.problem.correspondences.len() {
            s.built.resize(self.problem.correspondences.len(), 0);
        }
    }

    /// Adds the non-empty lenses at `rotation` and `angle` (those of [`Tester::clear_lenses`])
    /// of the correspondences of `only` (every one where `None`) that are not built yet; their
    /// residuals are unknown, those of the lenses built before are kept.
    fn add_lenses(
        &self,
        s: &mut Scratch,
        rotation: &Matrix3<f64>,
        angle: &LensAngle,
        only: Option<&[u32]>,
    ) {
        let problem = self.problem;
        let add = |k: usize, s: &mut Scratch| {
            if s.built[k] == s.epoch {
                return;
            }
            s.built[k] = s.epoch;
            let c = &problem.correspondences[k];
            let p = rotation * c.ray_i;
            // Normalised: robot rotations are orthonormal only to rounding (~1e-9 in real data)
            // (`normalize_near_unit`: without the square root and division of `normalize`).
            let q = normalize_near_unit(&(s.rb_r[c.motion] * c.ray_j));
            if let Some(lens) = Lens::with_angle(&p, &q, angle) {
                s.lenses.push((k as u32, c.motion as u32, lens));
                s.values.push(f64::INFINITY);
            }
        };
        match only {
            Some(ks) => ks.iter().for_each(|&k| add(k as usize, s)),
            None => (0..problem.correspondences.len()).for_each(|k| add(k, s)),
        }
    }

    /// Largest residual at `t` over the current lenses; fills `violated` with the lenses whose
    /// residual exceeds the margin.
    ///
    /// A lens whose residual `v` is known at `t₀` is skipped when `v + |(R_B − I)(t − t₀)|`
    /// is within the margin: its residual `max_{n ∈ Λ} n · tau` is 1-Lipschitz in `tau`
    /// (`|n| = 1`), so that sum bounds it at `t` (and is kept as its value). Every other lens is
    /// evaluated exactly ([`Lens::support_value`]; [`Lens::maximiser_at`] gives the maximiser
    /// of the lenses cut).
    fn separate(&self, s: &mut Scratch, t: &[f64; 3]) -> f64 {
        self.motions.baselines(t, &mut s.taus);
        let dt = Vector3::from(*t) - Vector3::from(s.values_at);
        s.drift.clear();
        s.drift
            .extend(self.motions.m.iter().map(|m| (m * dt).norm()));
        s.values_at = *t;
        s.violated.clear();
        let mut worst = f64::NEG_INFINITY;
        for (l, &(k, motion, ref lens)) in s.lenses.iter().enumerate() {
            let motion = motion as usize;
            let bound = s.values[l] + s.drift[motion];
            if bound <= self.margin {
                s.values[l] = bound;
                worst = worst.max(bound);
                continue;
            }
            let tau = &s.taus[motion];
            let v = lens.support_value(tau);
            s.values[l] = v;
            worst = worst.max(v);
            if v > self.margin {
                s.violated.push((v, k, l as u32));
            }
        }
        worst
    }

    /// Adds, for the `limit` lenses most violated by the last witness, their exact maximiser
    /// and their two corners as rows (all points of the lens, hence valid rows).
    ///
    /// ALGORITHM.md §3 asks for at least the four rows of the corners and in-plane points of
    /// every lens. The test's verdict is at least that strong without them: *feasible* means
    /// the witness satisfies every exact cone, hence every row of every lens point; *infeasible*
    /// comes from valid rows. Measured on golden case 16: corners alone with the maximiser
    /// take 7% fewer instructions than all four rows with it (more rows, no fewer rounds).
    fn add_cuts(&self, s: &mut Scratch, limit: usize) {
        if s.violated.len() > limit {
            s.violated
                .select_nth_unstable_by(limit, |a, b| b.0.total_cmp(&a.0));
            s.violated.truncate(limit);
        }
        for i in 0..s.violated.len() {
            let (_, k, l) = s.violated[i];
            let (_, motion, lens) = &s.lenses[l as usize];
            let motion = *motion as usize;
            // The maximiser, only for the lenses cut (formed for the candidate that attains the
            // support value alone).
            let tau = &s.taus[motion];
            let n = lens.maximiser_at(tau, lens.support_value_at(tau).1);
            // The maximiser and the two corners (the corners stand for the whole lens boundary
            // in the LP; the in-plane points of §3 cost more rows than they save rounds here).
            let [c0, c1] = lens.corner_normals();
            for m in [n, c0, c1] {
                s.rows.push(self.motions.row(motion, &m));
                let full = self.numbering.map_or(k, |f| f[k as usize]);
                s.row_source.push((motion as u32, full, m));
            }
            s.cut.push(k);
        }
    }

    /// Tests the cube with centre rotation `rotation` at angle `alpha = ε + δ` (radians).
    /// `warm` is a translation to try first (e.g. the parent cube's witness); `seed` drives the
    /// LP's random order where Seidel's method is used.
    ///
    /// Rows are generated lazily: each round takes the lenses most violated by the current
    /// witness and adds their exact maximiser and two corners; correspondences whose cones the
    /// witness already satisfies need no row. The answer equals that of the LP over
    /// all rows refined to the exact cones: *feasible* is proven by the exact separation over
    /// every lens, *infeasible* by an LP over a subset of valid rows.
    pub fn test(
        &self,
        rotation: &Matrix3<f64>,
        alpha: f64,
        warm: Option<[f64; 3]>,
        seed: u64,
        s: &mut Scratch,
        counts: &mut TestCounts,
    ) -> Verdict {
        self.test_with_hints(rotation, alpha, warm, &Hints::default(), seed, s, counts)
    }

    /// [`Tester::test`] that first separates over the lenses of `hints` alone (see [`Hints`]);
    /// afterwards [`Scratch::hints`] holds the hints for the children.
    #[allow(clippy::too_many_arguments)]
    pub fn test_with_hints(
        &self,
        rotation: &Matrix3<f64>,
        alpha: f64,
        warm: Option<[f64; 3]>,
        hints: &Hints,
        seed: u64,
        s: &mut Scratch,
        counts: &mut TestCounts,
    ) -> Verdict {
        s.rows.clear();
        s.row_source.clear();
        s.basis = None;
        self.test_keeping_rows(rotation, alpha, warm, hints, seed, s, counts)
    }

    /// The first stage of [`Tester::test_with_hints`] alone: LPs over the rows of the lenses
    /// of `hints` (their most violated points, as there) until the LP is infeasible — then
    /// so is the cube (rows of a subset of the lenses: valid, see [`Tester::test`]), and that
    /// verdict is returned — or its witness satisfies every one of those lenses (or the
    /// rounds run out): then `Ok` with that witness, and the rows and basis stay in `s` for a
    /// [`Tester::test_keeping_rows`] of the same cube and `alpha` (by any tester of the same
    /// motions, box and margin: the rows are points of this cube's lenses), with the lenses
    /// for a [`Tester::test_growing`] of it by this tester.
    #[allow(clippy::too_many_arguments)]
    pub fn test_hints_only(
        &self,
        rotation: &Matrix3<f64>,
        alpha: f64,
        warm: Option<[f64; 3]>,
        hints: &Hints,
        seed: u64,
        s: &mut Scratch,
        counts: &mut TestCounts,
    ) -> Result<[f64; 3], Verdict> {
        s.rows.clear();
        s.row_source.clear();
        s.basis = None;
        self.clear_lenses(s, rotation);
        self.test_more_hints(rotation, alpha, warm, hints, seed, s, counts)
    }

    /// [`Tester::test_hints_only`] after another of the same cube and `alpha` by this tester
    /// (or a [`Tester::test_growing`] of it): keeps its lenses (with their residuals), rows and
    /// basis, adds the lenses of `hints` not built yet, and separates over all of them. The
    /// same answers, with the same validity (every lens is one of this cube's).
    #[allow(clippy::too_many_arguments)]
    pub fn test_more_hints(
        &self,
        rotation: &Matrix3<f64>,
        alpha: f64,
        warm: Option<[f64; 3]>,
        hints: &Hints,
        seed: u64,
        s: &mut Scratch,
        counts: &mut TestCounts,
    ) -> Result<[f64; 3], Verdict> {
        let angle = LensAngle::new(alpha);
        self.add_lenses(s, rotation, &angle, Some(hints.as_slice()));
        let mut t = warm.unwrap_or([0.0; 3]);
        for round in 0..self.max_rounds {
            self.separate(s, &t);
            if s.violated.is_empty() {
                break;
            }
            self.add_cuts(s, HINTS);
            counts.lps += 1;
            t = self.lp_round(s, t, seed.wrapping_add(round as u64))?;
        }
        Ok(t)
    }

    /// One LP over the rows in `s`, restarted from the basis the last one left there (which it
    /// replaces): its witness, or the infeasible verdict with its certificate's correspondences
    /// and lens sides.
    fn lp_round(&self, s: &mut Scratch, t: [f64; 3], seed: u64) -> Result<[f64; 3], Verdict> {
        let ans = lp::solve_warm_from(
            &s.rows,
            self.t_max,
            self.margin,
            t,
            s.basis.as_ref(),
            seed,
            &mut s.lp,
        );
        s.basis = ans.basis;
        if !ans.feasible {
            let certificate = ans
                .certificate
                .iter()
                .map(|&r| (s.row_source[r].0 as usize, s.row_source[r].2))
                .collect();
            s.certificate.clear();
            s.certificate
                .extend(ans.certificate.iter().map(|&r| s.row_source[r].1));
            s.certificate.sort_unstable();
            s.certificate.dedup();
            return Err(Verdict::Infeasible {
                residual: ans.residual,
                certificate,
            });
        }
        Ok(ans.t)
    }

    /// [`Tester::test_with_hints`] whose LPs also keep the rows left in `s` by the last test,
    /// which must have been of the same centre rotation at the same or a larger `alpha` by a
    /// tester of the same motions, box and margin (a subset's test, or the pruning test before
    /// a staged one, [`crate::search`]). Those rows are points of that test's lenses, and a
    /// lens only grows as `alpha` falls (both caps have radius `π/2 − alpha`), so they are
    /// points of this test's lenses: valid rows (§3). The warm witness satisfies them already,
    /// so the first LPs need not rediscover them.
    #[allow(clippy::too_many_arguments)]
    pub fn test_keeping_rows(
        &self,
        rotation: &Matrix3<f64>,
        alpha: f64,
        warm: Option<[f64; 3]>,
        hints: &Hints,
        seed: u64,
        s: &mut Scratch,
        counts: &mut TestCounts,
    ) -> Verdict {
        let angle = LensAngle::new(alpha);
        // With hints, only their lenses are built until an LP over them is feasible: a cube
        // that they prune never needs the others.
        let all = hints.is_empty();
        self.clear_lenses(s, rotation);
        self.add_lenses(s, rotation, &angle, (!all).then_some(hints.as_slice()));
        self.cut_loop(rotation, &angle, warm, !all, seed, s, counts)
    }

    /// The test of the cube of the last test by this tester (the same centre `rotation` and
    /// `alpha`: [`Tester::test_hints_only`], or this one over another `set`) over the lenses
    /// of that test and those of `set` (every correspondence where `None`): it keeps that
    /// test's lenses, with their residuals at its last witness, and its rows and basis, and
    /// builds only the lenses of `set` not built yet. All are lenses of this cube, so an
    /// *infeasible* verdict is valid (§3, as [`Tester::test`]); *feasible* is proven over the
    /// lenses built (every lens of the problem where `set` is `None`, or was before). The
    /// stages of a cube's test (its hints, a subset, every correspondence) so build each lens
    /// once, and the next stage separates only the lenses that the last witness may violate.
    #[allow(clippy::too_many_arguments)]
    pub fn test_growing(
        &self,
        rotation: &Matrix3<f64>,
        alpha: f64,
        warm: Option<[f64; 3]>,
        set: Option<&[u32]>,
        seed: u64,
        s: &mut Scratch,
        counts: &mut TestCounts,
    ) -> Verdict {
        let angle = LensAngle::new(alpha);
        self.add_lenses(s, rotation, &angle, set);
        self.cut_loop(rotation, &angle, warm, false, seed, s, counts)
    }

    /// The cutting-plane loop of [`Tester::test_keeping_rows`] over the lenses in `s` (at
    /// centre `rotation` and `angle`), from `warm`; where `pending_all`, the lenses of every
    /// other correspondence are added once those are satisfied or after the first LP.
    #[allow(clippy::too_many_arguments)]
    fn cut_loop(
        &self,
        rotation: &Matrix3<f64>,
        angle: &LensAngle,
        warm: Option<[f64; 3]>,
        pending_all: bool,
        seed: u64,
        s: &mut Scratch,
        counts: &mut TestCounts,
    ) -> Verdict {
        let mut all = !pending_all;
        s.cut.clear();
        let mut t = warm.unwrap_or([0.0; 3]);
        for round in 0..self.max_rounds {
            let mut residual = self.separate(s, &t);
            if s.violated.is_empty() && !all {
                all = true;
                self.add_lenses(s, rotation, angle, None);
                residual = self.separate(s, &t);
            }
            if s.violated.is_empty() {
                if round == 0 {
                    counts.witness_hits += 1;
                }
                return Verdict::Feasible {
                    t,
                    residual,
                    proven: true,
                };
            }
            if round > 0 {
                counts.cut_rounds += 1;
            }
            // Every violated hint is cut (they are few, and a stronger first LP prunes more
            // cubes before their other lenses are built); later rounds cut the worst few.
            self.add_cuts(s, if all { CUTS_PER_ROUND } else { HINTS });
            counts.lps += 1;
            // Restarted from the last LP's basis: its rows are a prefix of these (rows are
            // only added, and the kept rows of `test_keeping_rows` come with their basis).
            t = match self.lp_round(s, t, seed.wrapping_add(round as u64)) {
                Ok(t) => t,
                Err(verdict) => return verdict,
            };
            if !all {
                all = true;
                self.add_lenses(s, rotation, angle, None);
            }
        }
        let residual = self.separate(s, &t);
        Verdict::Feasible {
            t,
            residual,
            proven: s.violated.is_empty(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::max_error;
    use crate::testutil::{synth, Synth};

    #[test]
    fn true_transform_is_feasible_and_a_wrong_rotation_is_not() {
        let (problem, rx, tx) = synth(&Synth {
            noise_px: 0.5,
            ..Default::default()
        });
        let e = max_error(&problem, &rx, &tx);
        let scale = problem.translation_scale();
        let tester = Tester::new(&problem, 10.0 * scale, 1e-9 * scale, 50);
        let mut s = Scratch::default();
        let mut c = TestCounts::default();
        let v = tester.test(&rx, e * 1.0001, None, 1, &mut s, &mut c);
        let Verdict::Feasible { t, proven, .. } = v else {
            panic!("true X infeasible: {v:?}")
        };
        assert!(proven);
        assert!(max_error(&problem, &rx, &Vector3::from(t)) <= e * 1.0001 + 1e-9);
        // Below the optimum of this rotation nothing is feasible... far below, certainly.
        let v = tester.test(&rx, e * 0.2, None, 1, &mut s, &mut c);
        assert!(!v.is_feasible());
        // A rotation 5° away cannot explain the data at the true error.
        let wrong = crate::so3::exp(&Vector3::new(0.0, 0.0, 5f64.to_radians())) * rx;
        let v = tester.test(&wrong, e * 1.5, None, 1, &mut s, &mut c);
        let Verdict::Infeasible { certificate, .. } = v else {
            panic!("wrong rotation feasible")
        };
        // The certificate alone is infeasible: re-solve its rows.
        let motions = MotionRows::new(&problem);
        let rows: Vec<LpRow> = certificate
            .iter()
            .map(|(m, n)| motions.row(*m, n))
            .collect();
        let ans = lp::solve(
            &rows,
            tester.t_max,
            tester.margin,
            &[],
            0,
            &mut Workspace::new(),
        );
        assert!(!ans.feasible);
    }

    /// The hint stage ([`Tester::test_hints_only`]) never prunes a cube that holds a solution
    /// (10⁵ random cubes around the true rotation, random hints, at `ε = E(X_true)`), nor
    /// does the test that keeps its rows and starts from its witness; nor, on 5·10⁴ of them,
    /// the chain of stages that keeps the lenses (more hints, [`Tester::test_more_hints`];
    /// a subset, then all, [`Tester::test_growing`]), whose last verdict is proven over every
    /// lens; far from the solution it prunes most cubes by their hints alone.
    #[test]
    fn hint_stage_keeps_every_cube_that_holds_a_solution() {
        let mut rng = crate::testutil::Rng::new(41);
        let (mut kept, mut pruned_far, mut grown) = (0usize, 0usize, 0usize);
        let mut s = Scratch::default();
        let mut c = TestCounts::default();
        for seed in 0..10u64 {
            let (problem, rx, tx) = synth(&Synth {
                seed,
                motions: 3 + seed as usize % 4,
                points: 40,
                noise_px: 0.5 + (seed % 3) as f64,
                ..Default::default()
            });
            let e = max_error(&problem, &rx, &tx);
            let n = problem.correspondences.len();
            let scale = problem.translation_scale();
            let tester = Tester::new(&problem, 10.0 * scale, 1e-9 * scale, 50);
            let r = crate::so3::log(&rx);
            for trial in 0..10_000 {
                let sigma = [0.3, 0.05, 0.01, 1e-3][trial % 4];
                let mut hints = Hints::default();
                while hints.len() < 1 + trial % HINTS {
                    let k = rng.below(n) as u32;
                    if !hints.as_slice().contains(&k) {
                        hints.push(k);
                    }
                }
                let cube = crate::so3::Cube {
                    centre: std::array::from_fn(|i| r[i] + rng.uniform(-sigma, sigma)),
                    half_side: sigma,
                };
                let rc = cube.centre_rotation();
                let alpha = e + cube.uncertainty_angle();
                let staged = tester.test_hints_only(&rc, alpha, None, &hints, 7, &mut s, &mut c);
                let Ok(t) = staged else {
                    panic!("seed {seed} trial {trial}: the hint stage pruned E = {e}");
                };
                let v = tester.test_keeping_rows(
                    &rc,
                    alpha,
                    Some(t),
                    &Hints::default(),
                    7,
                    &mut s,
                    &mut c,
                );
                assert!(v.is_feasible(), "seed {seed} trial {trial}");
                kept += 1;
                if trial % 2 == 0 {
                    // The growing chain: other hints, every third correspondence, all.
                    let more = Hints::from_slice(&[rng.below(n) as u32, rng.below(n) as u32]);
                    let staged =
                        tester.test_hints_only(&rc, alpha, None, &hints, 7, &mut s, &mut c);
                    let t = staged.expect("hint stage");
                    let t = tester
                        .test_more_hints(&rc, alpha, Some(t), &more, 8, &mut s, &mut c)
                        .unwrap_or_else(|_| panic!("seed {seed} trial {trial}: more hints"));
                    let third: Vec<u32> = (0..n as u32).step_by(3).collect();
                    let v =
                        tester.test_growing(&rc, alpha, Some(t), Some(&third), 9, &mut s, &mut c);
                    let Verdict::Feasible { t, .. } = v else {
                        panic!("seed {seed} trial {trial}: the subset stage pruned E = {e}");
                    };
                    let v = tester.test_growing(&rc, alpha, Some(t), None, 10, &mut s, &mut c);
                    let Verdict::Feasible { t, proven, .. } = v else {
                        panic!("seed {seed} trial {trial}: the last stage pruned E = {e}");
                    };
                    // Proven over every lens: the witness fits every exact cone.
                    if proven {
                        let v = tester.test(&rc, alpha, Some(t), 11, &mut s, &mut c);
                        assert!(matches!(v, Verdict::Feasible { t: t2, .. } if t2 == t));
                    }
                    grown += 1;
                }
                // Far from the solution, at a small angle: hints alone often prune.
                let far = crate::so3::exp(&Vector3::new(0.2, -0.1, 0.15)) * rx;
                pruned_far += tester
                    .test_hints_only(&far, 0.5 * e, None, &hints, 7, &mut s, &mut c)
                    .is_err() as usize;
            }
        }
        eprintln!("{kept} kept, {pruned_far} far cubes pruned by their hints");
        assert!(kept == 100_000 && grown == 50_000);
        assert!(pruned_far > 1000, "only {pruned_far} pruned by hints");
    }
}
