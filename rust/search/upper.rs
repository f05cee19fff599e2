//! Upper bounds: the best translation for a fixed rotation, and a local polish of the rotation
//! (ALGORITHM.md §4, "Obtain candidates" and "Known speed levers").
//!
//! For a fixed `R`, `min_t E(R, t)` is a quasi-convex problem in `t`: the set `{t : E ≤ ε}` is an
//! intersection of convex cones, tested exactly by [`Tester::test`] with `δ = 0`. Bisection on
//! `ε` therefore gives the optimal translation; the value reported is always the exact `E` of
//! §2 at the returned `t` ([`crate::error::max_error`]), evaluated independently of the test.

use crate::active_set;
use crate::error::{
    correspondence_error_unproven, errors_parallel, largest_error_of, max_error, RayPair,
};
use crate::feasibility::{Scratch, TestCounts, Tester, Verdict};
use crate::problem::Problem;
use crate::search::coarse::CoarseSubset;
use crate::so3;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// The most correspondences linearised in one step of the polish.
const ACTIVE_MAX: usize = 400;
/// The fewest rows of the polish's linear model built by one parallel task (a row is 12
/// errors, a few microseconds).
const POLISH_ROWS_PER_TASK: usize = 8;

/// A candidate hand-eye transform with its exact error.
#[derive(Clone, Copy, Debug)]
pub struct Candidate {
    /// Rotation `R` (gripper_from_camera).
    pub rotation: Matrix3<f64>,
    /// Translation `t`, robot units.
    pub translation: Vector3<f64>,
    /// Exact `E(R, t)`, radians.
    pub error: f64,
}

/// Best translation for `rotation` to relative precision `rel` (radians for `abs`): bisection on
/// `ε` in `(0, hi]`. Returns `None` when even `hi` is infeasible. `warm` seeds the witness.
#[allow(clippy::too_many_arguments)]
pub fn best_translation(
    tester: &Tester,
    rotation: &Matrix3<f64>,
    hi: f64,
    rel: f64,
    abs: f64,
    warm: Option<[f64; 3]>,
    seed: u64,
    s: &mut Scratch,
    counts: &mut TestCounts,
) -> Option<Candidate> {
    let mut best_t = match tester.test(rotation, hi, warm, seed, s, counts) {
        Verdict::Feasible { t, .. } => t,
        Verdict::Infeasible { .. } => return None,
    };
    let mut hi = hi;
    let mut lo = 0.0f64;
    let mut k = 0;
    while hi - lo > abs.max(rel * hi) && k < 64 {
        // Geometric steps while the bracket spans orders of magnitude.
        let mid = if lo < 1e-3 * hi {
            0.1 * hi
        } else {
            (lo * hi).sqrt()
        };
        match tester.test(rotation, mid, Some(best_t), seed.wrapping_add(k), s, counts) {
            Verdict::Feasible { t, .. } => {
                hi = mid;
                best_t = t;
            }
            Verdict::Infeasible { .. } => lo = mid,
        }
        k += 1;
    }
    let t = Vector3::from(best_t);
    Some(Candidate {
        rotation: *rotation,
        translation: t,
        error: max_error(tester.problem(), rotation, &t),
    })
}

/// Probes `rotation` for an error below `target`; on success refines the translation.
///
/// `subsets` are testers over subsets of `tester`'s correspondences (the search's cascade,
/// smallest first), each tested at `target` before the full problem: a subset with no
/// translation of error at most `target` proves that the full problem has none (its
/// constraints are a subset of the full ones, as for the cubes, `CoarseSubset`), so the answer
/// is the one of the full test alone. Most probes fail: on kuka_1 (13,804 correspondences,
/// `--tol 1e-2`) the candidates' probes, two per batch, were 12 % of the tests' time, each a
/// full first-order test of 0.2-2.6 ms, the longest items of their batches.
#[allow(clippy::too_many_arguments)]
pub fn probe(
    tester: &Tester,
    subsets: &[&Tester],
    rotation: &Matrix3<f64>,
    target: f64,
    rel: f64,
    warm: Option<[f64; 3]>,
    seed: u64,
    s: &mut Scratch,
    counts: &mut TestCounts,
) -> Option<Candidate> {
    for sub in subsets {
        if let Verdict::Infeasible { .. } = sub.test(rotation, target, warm, seed, s, counts) {
            return None;
        }
    }
    let c = best_translation(tester, rotation, target, rel, 1e-12, warm, seed, s, counts)?;
    (c.error < target * (1.0 + 1e-9) + 1e-12).then_some(c)
}

/// The seed's subset for [`polish_seed`]: every `SEED_SUBSET_STRIDE`-th correspondence, at
/// most [`SEED_SUBSET_MAX`], where that leaves at least [`SEED_SUBSET_MIN`].
const SEED_SUBSET_STRIDE: usize = 8;
/// See [`SEED_SUBSET_STRIDE`].
const SEED_SUBSET_MIN: usize = 256;
/// See [`SEED_SUBSET_STRIDE`].
const SEED_SUBSET_MAX: usize = 2048;

/// The polish of the search's first candidate (the seed rotation's best translation), which
/// starts far from the optimum: on problems of at least `SEED_SUBSET_STRIDE ·
/// SEED_SUBSET_MIN` correspondences first over a subset (every k-th of them, at most
/// [`SEED_SUBSET_MAX`]), whose optimum lies near the full one's, then over all of them from
/// the better of the start and the subset's answer (by the exact `E` over all). Each step of
/// [`polish`] evaluates every error, so its first steps, which cross most of the distance, cost
/// a fraction over the subset. Measured on kuka_1 (13,804 correspondences; the seed 1.12° from
/// an optimum of 0.0686°; `bench_case` at `1e-2`, 1 thread, thread CPU time): 0.28-0.36 s over
/// all of them (0.21 s once the active-set LP no longer took rounding for descent), 0.04 s
/// with the subset of 1,725 first, the same `E` and 202,476 cubes (202,500); subsets of 256
/// and 2,048 took 0.12 and 0.08 s. koide_calib_a (2,079; a subset of 259): 0.034-0.045 s ->
/// 0.015 s, the same cubes. Where the seed is already near the optimum it costs a few
/// iterations more (synthetic chains of 3,600 correspondences: 7.5 -> 13-21 ms; a step's rows
/// cost the same over a subset of at least `ACTIVE_MAX`). The candidate returned is the same
/// for any number of threads.
pub fn polish_seed(
    problem: &Problem,
    start: Candidate,
    step: f64,
    t_max: f64,
    max_iterations: usize,
    good_enough: f64,
) -> Candidate {
    let n = problem.correspondences.len();
    let keep = (n / SEED_SUBSET_STRIDE).min(SEED_SUBSET_MAX);
    let mut from = start;
    // Every k-th correspondence, as the cascade forms its subsets.
    let subset = (keep >= SEED_SUBSET_MIN)
        .then(|| CoarseSubset::new(problem, keep))
        .flatten();
    if let Some(sub) = subset {
        let sub_start = Candidate {
            error: max_error(&sub.problem, &start.rotation, &start.translation),
            ..start
        };
        let c = polish(
            &sub.problem,
            sub_start,
            step,
            t_max,
            max_iterations,
            good_enough,
        );
        let error = max_error(problem, &c.rotation, &c.translation);
        if error < from.error {
            from = Candidate { error, ..c };
        }
    }
    polish(problem, from, step, t_max, max_iterations, good_enough)
}

/// Local refinement of `(R, t)` by sequential linear programming with a trust region, the
/// classical method for minimax problems (e.g. Madsen, "Minimax solution of non-linear
/// equations without calculating derivatives", Math. Prog. Study 3, 1975).
///
/// At the current point every correspondence whose error is near the maximum is linearised in
/// the six unknowns — a left rotation increment `ω` (`R ← exp(ω) R`) and a translation increment
/// `Δt` — by central differences of its exact error; the LP
/// `min s  s.t.  e_k + ∇e_k · (ω, Δt) ≤ s,  |ω|_∞ ≤ ρ,  |Δt|_∞ ≤ ρ_t` (seven unknowns, our own
/// [`active_set::minimize`]) proposes a step, which is kept when the exact `E` decreases; the
/// trust region grows after good steps and shrinks after bad ones. Near a sharp minimum (the generic
/// case for L∞) the steps converge fast. Only the exact `E` decides, so the result is never worse
/// than `start`. It stops at `E ≤ good_enough` (radians; the search passes its absolute
/// tolerance, below which a smaller `E` changes no decision and the answer is already certified
/// within tolerance), when the model predicts no descent, or after `max_iterations`. The
/// rows and the exact errors are computed in parallel on the current rayon pool (the search's:
/// the polish is one of its serial sections), the same values bit for bit as one by one.
pub fn polish(
    problem: &Problem,
    start: Candidate,
    step: f64,
    t_max: f64,
    max_iterations: usize,
    good_enough: f64,
) -> Candidate {
    let scale = problem.translation_scale().max(1e-12);
    let mut best = start;
    let mut rho = step.max(1e-9);
    let mut rho_t = (step * scale).max(1e-12);
    let motions: Vec<(Matrix3<f64>, Vector3<f64>)> = problem
        .motions
        .iter()
        .map(|m| (m.rotation, m.translation))
        .collect();
    // Correspondence k's rays at rotation r.
    let rays_k = |k: usize, r: &Matrix3<f64>| {
        let c = &problem.correspondences[k];
        let rb = motions[c.motion].0;
        (r * c.ray_i, (rb * (r * c.ray_j)).normalize())
    };
    // Each motion's baseline (R_B − I) t + t_B at translation t.
    let taus_at = |t: &Vector3<f64>| -> Vec<Vector3<f64>> {
        motions
            .iter()
            .map(|(rb, tb)| (rb - Matrix3::identity()) * t + tb)
            .collect()
    };
    let mut errs = errors_parallel(problem, &best.rotation, &best.translation);
    // The order of the current point's correspondences and the rows of its last step (by
    // position in that order), kept while a step is refused: the point, its errors and
    // hence its order and rows stay the same, and the smaller trust region's active set is a
    // prefix of the last one (its band `e − 4ρ` only rises), so its rows are a prefix of
    // these, the same values bit for bit.
    let mut order: Vec<usize> = Vec::new();
    let mut rows: Vec<([f64; 7], f64)> = Vec::new();
    let mut moved = true;
    for _ in 0..max_iterations {
        let e = best.error;
        if e <= good_enough || rho < 1e-11 {
            break;
        }
        // Correspondences that the step could make the maximum.
        // (The first `ACTIVE_MAX` in the order of a stable sort by decreasing error: selected,
        // then sorted, with the index breaking ties as the stable sort does.)
        if moved {
            let by_error = |a: &usize, b: &usize| errs[*b].total_cmp(&errs[*a]).then(a.cmp(b));
            order = (0..errs.len()).collect();
            if order.len() > ACTIVE_MAX {
                order.select_nth_unstable_by(ACTIVE_MAX - 1, by_error);
                order.truncate(ACTIVE_MAX);
            }
            order.sort_unstable_by(by_error);
        }
        let band = e - 4.0 * rho.max(1e-9);
        let active: Vec<usize> = order
            .iter()
            .copied()
            .enumerate()
            .take_while(|&(i, k)| i < 24 || (errs[k] >= band && i < ACTIVE_MAX))
            .map(|(_, k)| k)
            .collect();
        if moved || active.len() > rows.len() {
            let h = 1e-7f64;
            let ht = 1e-7 * scale;
            // The rotations of the central differences, formed once for every correspondence.
            let turned: [[Matrix3<f64>; 2]; 3] = std::array::from_fn(|i| {
                let mut w = Vector3::zeros();
                w[i] = h;
                [so3::exp(&w) * best.rotation, so3::exp(&-w) * best.rotation]
            });
            // Each row on its own (in parallel on the search's pool: the polish is a serial
            // section of the search, and the rows are most of its cost on small problems).
            // The baselines of the differences, per motion: at `t` (for the turned rotations)
            // and at `t ± ht e_i`; the rays at `R` are shared by the six translation differences.
            let tau0 = taus_at(&best.translation);
            let shifted: [[Vec<Vector3<f64>>; 2]; 3] = std::array::from_fn(|i| {
                let mut d = Vector3::zeros();
                d[i] = ht;
                [
                    taus_at(&(best.translation + d)),
                    taus_at(&(best.translation - d)),
                ]
            });
            rows = active
                .par_iter()
                .with_min_len(POLISH_ROWS_PER_TASK)
                .map(|&k| {
                    let motion = problem.correspondences[k].motion;
                    let turned_err = |r: &Matrix3<f64>| {
                        let (b, c) = rays_k(k, r);
                        correspondence_error_unproven(&b, &c, &tau0[motion])
                    };
                    let (b, c) = rays_k(k, &best.rotation);
                    let pair = RayPair::new(b, c);
                    let mut g = [0.0; 7];
                    for i in 0..3 {
                        let plus = turned_err(&turned[i][0]);
                        let minus = turned_err(&turned[i][1]);
                        g[i] = (plus - minus) / (2.0 * h);
                        let plus = pair.error_unproven(&shifted[i][0][motion]);
                        let minus = pair.error_unproven(&shifted[i][1][motion]);
                        // Unknown u = Δt / scale keeps the LP's unknowns of one size.
                        g[3 + i] = (plus - minus) / (2.0 * ht) * scale;
                    }
                    g[6] = -1.0;
                    (g, -errs[k])
                })
                .collect();
        } else {
            rows.truncate(active.len());
        }
        let mut lo = [0.0; 7];
        let mut hi = [0.0; 7];
        for i in 0..3 {
            lo[i] = -rho;
            hi[i] = rho;
            // Stay inside |t|_∞ ≤ t_max.
            lo[3 + i] = (-rho_t).max(-t_max - best.translation[i]) / scale;
            hi[3 + i] = rho_t.min(t_max - best.translation[i]) / scale;
        }
        lo[6] = -1.0;
        hi[6] = 10.0;
        let mut c = [0.0; 7];
        c[6] = 1.0;
        // Feasible start: no step, s = the largest error of the rows.
        let mut start = [0.0; 7];
        start[6] = rows.iter().map(|r| -r.1).fold(0.0, f64::max);
        let Some(x) = active_set::minimize(&rows, &c, &lo, &hi, &start) else {
            break;
        };
        let predicted = x[6];
        if e - predicted <= 1e-12 * e {
            // No descent in the linear model: a smaller trust region cannot find one either
            // (its LP is the same LP in a smaller box).
            break;
        }
        let rot = so3::exp(&Vector3::new(x[0], x[1], x[2])) * best.rotation;
        let t = best.translation + Vector3::new(x[3], x[4], x[5]) * scale;
        // A step that makes an active correspondence's error at least `e` is refused (`E` is
        // at least that error) without the errors of the others.
        if active.len() < errs.len() && largest_error_of(problem, &rot, &t, &active) >= e {
            moved = false;
            rho *= 0.25;
            rho_t *= 0.25;
            continue;
        }
        let new_errs = errors_parallel(problem, &rot, &t);
        let e_new = new_errs.iter().copied().fold(0.0, f64::max);
        moved = e_new < e;
        if moved {
            let ratio = (e - e_new) / (e - predicted).max(1e-300);
            best = Candidate {
                rotation: rot,
                translation: t,
                error: e_new,
            };
            errs = new_errs;
            if ratio > 0.5 {
                rho *= 2.0;
                rho_t *= 2.0;
            }
        } else {
            rho *= 0.25;
            rho_t *= 0.25;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{synth, Rng, Synth};

    /// A probe that tests the cascade's subsets first gives the answer of the full test alone
    /// (160 rotations up to 2° from the truth of a problem of 4,000 correspondences, each at
    /// targets below and above its best error), and the subsets decide some of the failures.
    #[test]
    fn a_probe_through_the_subsets_answers_as_the_full_test() {
        let (problem, r_true, _) = synth(&Synth {
            seed: 12,
            motions: 10,
            points: 400,
            noise_px: 0.5,
            ..Default::default()
        });
        let scale = problem.translation_scale();
        let (t_max, margin) = (10.0 * scale, 1e-9 * scale);
        let subsets: Vec<CoarseSubset> = [64, 256]
            .iter()
            .filter_map(|&k| CoarseSubset::new(&problem, k))
            .collect();
        let testers: Vec<Tester> = subsets
            .iter()
            .map(|c| Tester::new(&c.problem, t_max, margin, 50).numbered(&c.full_of))
            .collect();
        let subs: Vec<&Tester> = testers.iter().collect();
        let full = Tester::new(&problem, t_max, margin, 50);
        let mut rng = Rng::new(5);
        let (mut s, mut counts) = (Scratch::default(), TestCounts::default());
        let (mut found, mut failed, mut by_subset) = (0, 0, 0);
        for trial in 0..160u64 {
            let angle = [2.0, 0.3, 0.05, 0.01][trial as usize % 4] * rng.uniform(0.0, 1.0);
            let r = so3::exp(&(rng.unit_vector() * angle.to_radians())) * r_true;
            let best = best_translation(&full, &r, 1.0, 1e-4, 1e-12, None, 1, &mut s, &mut counts)
                .expect("feasible at 1 rad");
            let target = best.error * [0.6, 0.9, 1.01, 1.3][(trial / 4) as usize % 4];
            let with = probe(
                &full,
                &subs,
                &r,
                target,
                1e-3,
                None,
                trial,
                &mut s,
                &mut counts,
            );
            let without = probe(
                &full,
                &[],
                &r,
                target,
                1e-3,
                None,
                trial,
                &mut s,
                &mut counts,
            );
            assert_eq!(with.is_some(), without.is_some(), "trial {trial}");
            if let (Some(a), Some(b)) = (with, without) {
                assert_eq!(a.error, b.error, "trial {trial}");
                found += 1;
            } else {
                failed += 1;
                by_subset += subs.iter().any(|t| {
                    !t.test(&r, target, None, trial, &mut s, &mut counts)
                        .is_feasible()
                }) as usize;
            }
        }
        eprintln!("found {found}, failed {failed}, {by_subset} of them decided by a subset");
        assert!(found > 30 && failed > 30, "found {found}, failed {failed}");
        assert!(
            by_subset > 15,
            "the subsets decided {by_subset} of {failed} failures"
        );
    }

    /// The seed's polish over a subset first ends where the polish over every correspondence
    /// does (to a fraction of the error), never worse than its start, on a problem large
    /// enough for the subset (4,000 correspondences, a start 2° from the truth); below that
    /// size it is the plain polish, bit for bit.
    #[test]
    fn the_seed_polish_over_a_subset_ends_where_the_plain_one_does() {
        for (points, subset) in [(400, true), (100, false)] {
            let (problem, r_true, t_true) = synth(&Synth {
                seed: 11,
                motions: 10,
                points,
                noise_px: 0.5,
                ..Default::default()
            });
            let n = problem.correspondences.len();
            assert_eq!(n / SEED_SUBSET_STRIDE >= SEED_SUBSET_MIN, subset, "n = {n}");
            let turn = so3::exp(&(Vector3::new(1.0, -2.0, 0.5).normalize() * 2f64.to_radians()));
            let rotation = turn * r_true;
            let start = Candidate {
                rotation,
                translation: t_true,
                error: max_error(&problem, &rotation, &t_true),
            };
            let t_max = 10.0 * problem.translation_scale();
            let plain = polish(&problem, start, 0.02, t_max, 60, 1e-9);
            let staged = polish_seed(&problem, start, 0.02, t_max, 60, 1e-9);
            assert!(staged.error <= start.error);
            assert_eq!(
                staged.error,
                max_error(&problem, &staged.rotation, &staged.translation)
            );
            if subset {
                assert!(
                    (staged.error - plain.error).abs() <= 0.02 * plain.error,
                    "staged {} vs plain {} (start {})",
                    staged.error.to_degrees(),
                    plain.error.to_degrees(),
                    start.error.to_degrees()
                );
                let off = so3::angle(&(staged.rotation * r_true.transpose())).to_degrees();
                assert!(off < 0.2, "{off}° from the truth");
            } else {
                assert_eq!(staged.error, plain.error);
                assert_eq!(staged.rotation, plain.rotation);
            }
        }
    }
}
