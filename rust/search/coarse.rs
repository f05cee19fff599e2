//! The subsets of the first-order cascade (issue 10): every k-th correspondence of a large
//! problem as a problem of its own, tested before (and on coarse cubes instead of) the full
//! set; a subset's infeasibility is the full problem's ([`CoarseSubset`]).

use crate::feasibility::Tester;
use crate::options::Options;
use crate::problem::Problem;

/// The sizes of the subsets of the cascade for a problem of `n` correspondences, ascending:
/// `coarse_first_correspondences` where fewer than `n` and than `coarse_max_correspondences`,
/// and `coarse_max_correspondences` where fewer than `n` (the coarse subset).
pub(super) fn coarse_sizes(options: &Options, n: usize) -> Vec<usize> {
    let keep = options.coarse_max_correspondences;
    let first = options.coarse_first_correspondences;
    let mut sizes = Vec::new();
    if first < keep && first < n {
        sizes.push(first);
    }
    if coarse_regime(options, n) {
        sizes.push(keep);
    }
    sizes
}

/// Whether a problem of `n` correspondences gets the coarse subset (and coarse cubes the
/// subsets' tests alone): where `n` exceeds [`COARSE_REGIME_FACTOR`] times
/// `coarse_max_correspondences`, so that the subset is at most a third of the problem.
pub(super) fn coarse_regime(options: &Options, n: usize) -> bool {
    n > options
        .coarse_max_correspondences
        .saturating_mul(COARSE_REGIME_FACTOR)
}

/// See [`coarse_regime`]. Measured with the subset of 256 (`--tol 1e-2`, 1 thread, medians of
/// three): three synthetic problems of 350 correspondences (7 motions of 50 points, 0.5 px)
/// took 0.99 / 0.55 / 0.48 s with a factor of 1 (the subset was half of them; one of them
/// 61,387 cubes), 0.73 / 0.55 / 0.48 s with 3 (45,031 cubes, as with the subset of 2048);
/// CS_synthetic_2 (972) keeps the coarse subset with 3 (0.16-0.20 s) and lost it with 4
/// (0.25 s); CS_synthetic_1 (756) is the same either way.
pub(super) const COARSE_REGIME_FACTOR: usize = 3;

/// The correspondences of the coarse first-order test (option `coarse_half_side`): every
/// `k`-th, at most `coarse_max_correspondences`, as a problem of their own.
///
/// **Validity.** The test over a subset has a subset of the constraints of the full test: if
/// some `(R, t)` of the cube has error at most `ε` on every correspondence it has on those of
/// the subset too, so a cube the subset test discards holds no transform with `E ≤ ε`, the
/// same certificate as the full test's. A cube it keeps is only kept (split or tested again at
/// the next levels): keeping is always valid. Its witness is a start (for the children's
/// tests, the candidates for `U`, whose `E` is evaluated exactly), never a claim.
pub(super) struct CoarseSubset {
    pub(super) problem: Problem,
    /// Index in the full problem of each correspondence of the subset.
    pub(super) full_of: Vec<u32>,
    /// Index in the subset of each correspondence of the full problem (`u32::MAX`: not in it).
    pub(super) sub_of: Vec<u32>,
}

impl CoarseSubset {
    pub(super) fn new(problem: &Problem, keep: usize) -> Option<CoarseSubset> {
        let n = problem.correspondences.len();
        if n <= keep {
            return None;
        }
        let stride = n.div_ceil(keep);
        let full_of: Vec<u32> = (0..n).step_by(stride).map(|k| k as u32).collect();
        let mut sub_of = vec![u32::MAX; n];
        for (i, &k) in full_of.iter().enumerate() {
            sub_of[k as usize] = i as u32;
        }
        let problem = Problem {
            motions: problem.motions.clone(),
            correspondences: full_of
                .iter()
                .map(|&k| problem.correspondences[k as usize])
                .collect(),
            prior_rotation: problem.prior_rotation,
        };
        Some(CoarseSubset {
            problem,
            full_of,
            sub_of,
        })
    }
}

/// The coarse test of a search: [`CoarseSubset`]'s tester and its renumbering.
pub(super) struct Coarse<'a> {
    pub(super) tester: Tester<'a>,
    pub(super) full_of: &'a [u32],
    pub(super) sub_of: &'a [u32],
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::max_error;
    use crate::feasibility::{Scratch, TestCounts, Verdict};
    use crate::so3::Cube;
    use crate::testutil::{synth, Rng, Synth};

    /// The coarse test (a fixed subset of the correspondences) and the smaller first subset of
    /// the cascade keep every cube that holds a transform of error at most `ε` (10⁵ random
    /// cubes around the true rotation of random problems, at `ε = E(X_true)`, each tested by
    /// both, the second warm-started from the first's witness), and the renumbering is
    /// consistent.
    #[test]
    fn coarse_subset_test_keeps_every_cube_that_holds_a_solution() {
        let mut rng = Rng::new(31);
        let (mut tested, mut pruned_low) = (0usize, 0usize);
        let mut s = Scratch::default();
        let mut counts = TestCounts::default();
        for seed in 0..20u64 {
            let (problem, rx, tx) = synth(&Synth {
                seed,
                motions: 3 + (seed as usize % 5),
                points: 40,
                noise_px: 0.5 + (seed % 3) as f64,
                outliers: if seed % 4 == 3 { 0.05 } else { 0.0 },
                ..Default::default()
            });
            let e = max_error(&problem, &rx, &tx);
            let options = Options {
                coarse_max_correspondences: 5 + seed as usize,
                ..Default::default()
            };
            let c =
                CoarseSubset::new(&problem, options.coarse_max_correspondences).expect("a subset");
            assert!(c.problem.correspondences.len() <= options.coarse_max_correspondences);
            for (i, &k) in c.full_of.iter().enumerate() {
                assert_eq!(c.sub_of[k as usize], i as u32);
                assert_eq!(
                    c.problem.correspondences[i].ray_i,
                    problem.correspondences[k as usize].ray_i
                );
            }
            let scale = problem.translation_scale();
            let tester = Tester::new(&c.problem, 10.0 * scale, 1e-9 * scale, 50);
            let first = CoarseSubset::new(&problem, 2 + seed as usize % 4).expect("a subset");
            let first_tester = Tester::new(&first.problem, 10.0 * scale, 1e-9 * scale, 50);
            let r = crate::so3::log(&rx);
            for trial in 0..5000 {
                let sigma = [0.5, 0.1, 0.03, 3e-3, 1e-4][trial % 5];
                let cube = Cube {
                    centre: std::array::from_fn(|i| r[i] + rng.uniform(-sigma, sigma)),
                    half_side: sigma,
                };
                let rc = cube.centre_rotation();
                let delta = cube.uncertainty_angle();
                let v = first_tester.test(&rc, e + delta, None, trial as u64, &mut s, &mut counts);
                let Verdict::Feasible { t: warm, .. } = v else {
                    panic!("seed {seed} trial {trial}: the first subset pruned E = {e}");
                };
                let v = tester.test(
                    &rc,
                    e + delta,
                    Some(warm),
                    trial as u64,
                    &mut s,
                    &mut counts,
                );
                assert!(
                    v.is_feasible(),
                    "seed {seed} trial {trial}: a cube holding E = {e} pruned (σ = {sigma})"
                );
                tested += 1;
                pruned_low += !tester
                    .test(&rc, 0.2 * e, None, 1, &mut s, &mut counts)
                    .is_feasible() as usize;
            }
        }
        eprintln!("{tested} kept, {pruned_low} centres pruned at ε = E/5 (no δ)");
        assert!(tested >= 100_000);
        assert!(pruned_low > 1000, "only {pruned_low} pruned at E/5");
    }
}
