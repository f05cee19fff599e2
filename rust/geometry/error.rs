//! The exact error of a correspondence (ALGORITHM.md §2).
//!
//! Under a hand-eye transform `(R, t)` a correspondence of motion `k` gives, in the gripper-i
//! frame, the rays `b = R x_i`, `c = R_B R x_j` and the baseline `tau = (R_B − I) t + t_B`. Its
//! error is the smallest angle by which both rays must turn so that they meet in front of both
//! cameras:
//!
//! ```text
//! e(b, c, tau) = min { ε ≥ 0 : tau ∈ K(b, ε) + K(−c, ε) }
//! ```
//!
//! `tau` lies in that cone iff `max_{n ∈ Λ(b, c, ε)} n · tau ≤ 0` ([`crate::lens`]); membership
//! is monotone in `ε`, and `e ≤ γ/2` (`γ = ∠(b, c)`: above `γ/2` the cone is all of space), so
//! bisection on `[0, γ/2]` gives `e` to [`ERROR_TOL`]. A zero baseline gives `e = 0`.

use crate::lens::{angle_between, Lens};
use crate::problem::{Correspondence, Problem};
use nalgebra::{Matrix3, Vector3};

/// Accuracy of the bisection of [`correspondence_error`], radians.
pub const ERROR_TOL: f64 = 1e-12;

/// Whether `tau ∈ K(b, ε) + K(−c, ε)` (`b`, `c` unit).
pub fn in_cone(b: &Vector3<f64>, c: &Vector3<f64>, eps: f64, tau: &Vector3<f64>) -> bool {
    match Lens::new(b, c, eps) {
        None => true,
        Some(lens) => lens.support(tau).0 <= 0.0,
    }
}

/// The exact error `e(b, c, tau)` of ALGORITHM.md §2, radians (to [`ERROR_TOL`]).
///
/// The value returned is always *proven* by two membership tests: `tau` is in the cone at the
/// returned `ε` and is not at `ε − ERROR_TOL` (membership is monotone in `ε`), exactly as the
/// bisection of [`correspondence_error_bisection`] proves its answer. The closed-form candidates
/// of [`error_candidates`] only choose where to test, so a wrong candidate costs time, never
/// accuracy: when none of them passes, the bisection decides.
pub fn correspondence_error(b: &Vector3<f64>, c: &Vector3<f64>, tau: &Vector3<f64>) -> f64 {
    if tau.norm() == 0.0 || in_cone(b, c, 0.0, tau) {
        return 0.0;
    }
    proven_candidate(b, c, tau).unwrap_or_else(|| correspondence_error_bisection(b, c, tau))
}

/// `e(b, c, tau)` for finite differences only (the polish's derivatives, which choose a step
/// that the exact `E` then accepts or rejects): the smallest candidate of [`error_candidates`]
/// whose cone holds `tau`, without the second membership test that proves nothing smaller
/// does. Where that proof would pass (almost always) it is the value of
/// [`correspondence_error`], bit for bit, at one membership test less; else the bisection's.
pub fn correspondence_error_unproven(
    b: &Vector3<f64>,
    c: &Vector3<f64>,
    tau: &Vector3<f64>,
) -> f64 {
    if tau.norm() == 0.0 || in_cone(b, c, 0.0, tau) {
        return 0.0;
    }
    first_candidate(b, c, tau).unwrap_or_else(|| correspondence_error_bisection(b, c, tau))
}

/// A pair of rays prepared for [`correspondence_error_unproven`] at many baselines (the
/// polish's translation differences): the lens at `ε = 0` and `γ/2`, formed once; the same
/// values bit for bit.
pub struct RayPair {
    /// `b`, unit.
    b: Vector3<f64>,
    /// `c`, unit.
    c: Vector3<f64>,
    /// `Λ(b, c, 0)` (`None`: empty, every baseline is in the cone).
    lens0: Option<Lens>,
    /// `γ/2 = ∠(b, c)/2`, radians.
    half: f64,
}

impl RayPair {
    /// The pair of unit rays `b`, `c`.
    pub fn new(b: Vector3<f64>, c: Vector3<f64>) -> RayPair {
        RayPair {
            lens0: Lens::new(&b, &c, 0.0),
            half: angle_between(&b, &c) / 2.0,
            b,
            c,
        }
    }

    /// [`correspondence_error_unproven`] of these rays at baseline `tau`.
    pub fn error_unproven(&self, tau: &Vector3<f64>) -> f64 {
        if tau.norm() == 0.0 || self.lens0.as_ref().is_none_or(|l| l.support(tau).0 <= 0.0) {
            return 0.0;
        }
        first_candidate_half(&self.b, &self.c, tau, self.half)
            .unwrap_or_else(|| correspondence_error_bisection(&self.b, &self.c, tau))
    }
}

/// The smallest candidate of [`error_candidates`] (raised by half of [`ERROR_TOL`], at most
/// `γ/2`) whose cone holds `tau`; at `γ/2` the cone is taken as all of space, as by the
/// bisection. `None` only where the candidates are not numbers.
fn first_candidate(b: &Vector3<f64>, c: &Vector3<f64>, tau: &Vector3<f64>) -> Option<f64> {
    first_candidate_half(b, c, tau, angle_between(b, c) / 2.0)
}

/// [`first_candidate`] with `half = ∠(b, c)/2` given.
fn first_candidate_half(
    b: &Vector3<f64>,
    c: &Vector3<f64>,
    tau: &Vector3<f64>,
    half: f64,
) -> Option<f64> {
    let mut cands = error_candidates(b, c, &tau.normalize(), half);
    cands.sort_unstable_by(f64::total_cmp);
    cands
        .into_iter()
        .map(|e| (e + 0.5 * ERROR_TOL).min(half))
        .find(|&hi| hi >= half || in_cone(b, c, hi, tau))
}

/// The smallest candidate of [`error_candidates`] that two membership tests prove to be `e`
/// (to [`ERROR_TOL`]), for `tau` not in the cone at `ε = 0`; `None` when none is proven.
fn proven_candidate(b: &Vector3<f64>, c: &Vector3<f64>, tau: &Vector3<f64>) -> Option<f64> {
    // The first candidate in the cone is the smallest; it is e if just below it is not.
    let hi = first_candidate(b, c, tau)?;
    let lo = hi - ERROR_TOL;
    (lo <= 0.0 || !in_cone(b, c, lo, tau)).then_some(hi)
}

/// Where `e` can be (radians, each at most `half = γ/2`), for unit `u = tau/|tau|` not in the
/// cone at `ε = 0`. At `ε = e` the largest `n · u` over the lens `Λ(b, c, ε)` is 0, attained on
/// the lens boundary (module [`crate::lens`]): on the circle of the cap `K(−b, π/2 − ε)`, where
/// the circle point nearest `u` is orthogonal to `u` iff `∠(u, b) = ε`; on the circle of
/// `K(c, π/2 − ε)`, iff `∠(u, −c) = ε`; at a corner `n` (`n · b = −sin ε`, `n · c = sin ε`, so
/// `n ⊥ b + c`), which with `n ⊥ u` fixes `n ∝ u × (b + c)` and `sin ε = |n · c|`; or the lens
/// vanishes, at `ε = γ/2`.
fn error_candidates(b: &Vector3<f64>, c: &Vector3<f64>, u: &Vector3<f64>, half: f64) -> [f64; 4] {
    let n = u.cross(&(b + c));
    let nn = n.norm();
    let corner = if nn > 1e-15 {
        (n.dot(c) / nn).abs().min(1.0).asin().min(half)
    } else {
        half
    };
    [
        half,
        angle_between(u, b).min(half),
        angle_between(u, &-c).min(half),
        corner,
    ]
}

/// `e(b, c, tau)` by plain bisection on `[0, γ/2]` (the definition; the fallback and test
/// oracle of [`correspondence_error`]).
pub fn correspondence_error_bisection(
    b: &Vector3<f64>,
    c: &Vector3<f64>,
    tau: &Vector3<f64>,
) -> f64 {
    if tau.norm() == 0.0 || in_cone(b, c, 0.0, tau) {
        return 0.0;
    }
    let mut lo = 0.0; // tau is not in the cone at lo
    let mut hi = angle_between(b, c) / 2.0; // ... and is at hi (the whole space just above γ/2)
    while hi - lo > ERROR_TOL {
        let mid = 0.5 * (lo + hi);
        if in_cone(b, c, mid, tau) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    hi
}

/// The exact error of every correspondence of `problem` under `gripper_from_camera = (R, t)`,
/// radians, in input order.
pub fn errors(problem: &Problem, rotation: &Matrix3<f64>, translation: &Vector3<f64>) -> Vec<f64> {
    let taus = motion_taus(problem, translation);
    problem
        .correspondences
        .iter()
        .map(|c| error_at(problem, rotation, &taus, c))
        .collect()
}

/// Each motion's `τ = (R_B − I) t + t_B` for translation `t`.
fn motion_taus(problem: &Problem, translation: &Vector3<f64>) -> Vec<Vector3<f64>> {
    problem
        .motions
        .iter()
        .map(|m| (m.rotation - Matrix3::identity()) * translation + m.translation)
        .collect()
}

/// The exact error of correspondence `c` at `rotation`, with its motion's `τ` from `taus`.
fn error_at(
    problem: &Problem,
    rotation: &Matrix3<f64>,
    taus: &[Vector3<f64>],
    c: &Correspondence,
) -> f64 {
    let m = &problem.motions[c.motion];
    let b = rotation * c.ray_i;
    let cc = (m.rotation * (rotation * c.ray_j)).normalize();
    correspondence_error(&b, &cc, &taus[c.motion])
}

/// [`errors`] computed in parallel on the current rayon pool (chunks of
/// [`PARALLEL_CHUNK`] correspondences; the same function of each, so the same values bit for
/// bit). For the search's serial sections (the polish, the final answer), which run inside its
/// pool; elsewhere use [`errors`], which starts no threads.
pub fn errors_parallel(
    problem: &Problem,
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
) -> Vec<f64> {
    use rayon::prelude::*;
    let taus = motion_taus(problem, translation);
    problem
        .correspondences
        .par_iter()
        .with_min_len(PARALLEL_CHUNK)
        .map(|c| error_at(problem, rotation, &taus, c))
        .collect()
}

/// The largest exact error of the correspondences `indices` of `problem` under
/// `gripper_from_camera = (R, t)`, radians (0 for none): the same function of each as
/// [`errors`], so at most [`max_error`].
pub fn largest_error_of(
    problem: &Problem,
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    indices: &[usize],
) -> f64 {
    let taus = motion_taus(problem, translation);
    indices
        .iter()
        .map(|&k| error_at(problem, rotation, &taus, &problem.correspondences[k]))
        .fold(0.0, f64::max)
}

/// The fewest correspondences of one task of [`errors_parallel`] (one error costs about a
/// microsecond; a task costs a few).
pub const PARALLEL_CHUNK: usize = 64;

/// `E(R, t)`, the largest exact error over all correspondences (radians).
pub fn max_error(problem: &Problem, rotation: &Matrix3<f64>, translation: &Vector3<f64>) -> f64 {
    errors(problem, rotation, translation)
        .into_iter()
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{nelder_mead, Rng};

    /// The error of a given scene point: the larger of the angles between each ray and the
    /// direction from its camera centre to the point (camera i at 0, camera j at tau).
    fn point_error(
        b: &Vector3<f64>,
        c: &Vector3<f64>,
        tau: &Vector3<f64>,
        x: &Vector3<f64>,
    ) -> f64 {
        let ai = angle_between(b, &x.normalize());
        let aj = angle_between(c, &(x - tau).normalize());
        ai.max(aj)
    }

    /// Minimum of the point error over 3D points: a grid of directions and depths, then
    /// Nelder–Mead from the best few.
    fn brute_force(b: &Vector3<f64>, c: &Vector3<f64>, tau: &Vector3<f64>, rng: &mut Rng) -> f64 {
        let f = |x: &Vector3<f64>| point_error(b, c, tau, x);
        let bis = (b + c).normalize();
        let mut starts: Vec<(f64, Vector3<f64>)> = vec![(f(&(bis * 1e9)), bis * 1e9)];
        for _ in 0..400 {
            let dir =
                (b + (c - b) * rng.uniform(0.0, 1.0) + rng.unit_vector() * rng.uniform(0.0, 0.3))
                    .normalize();
            for k in 0..25 {
                let x = dir * 10f64.powf(-2.0 + 0.25 * k as f64);
                starts.push((f(&x), x));
            }
        }
        starts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut best = starts[0].0;
        for &(_, x0) in starts.iter().take(3) {
            best = best.min(nelder_mead(f, x0, 0.05 * x0.norm(), 3000).0);
        }
        best
    }

    /// Brute force over 3D points: the error is never beaten, and is reached.
    #[test]
    fn exact_error_agrees_with_brute_force_over_points() {
        let mut rng = Rng::new(11);
        for trial in 0..200 {
            let b = rng.unit_vector();
            let c = (b + rng.unit_vector() * rng.uniform(0.0, 1.5)).normalize();
            let tau = rng.unit_vector() * rng.uniform(0.05, 2.0);
            let e = correspondence_error(&b, &c, &tau);
            assert!(e <= angle_between(&b, &c) / 2.0 + 1e-12);
            let best = brute_force(&b, &c, &tau, &mut rng);
            assert!(
                best >= e - 1e-9,
                "trial {trial}: a point with error {best} beats e = {e}"
            );
            assert!(
                best <= e + 1e-6,
                "trial {trial}: brute force {best} above e = {e}; b={b:?} c={c:?} tau={tau:?}"
            );
        }
    }

    /// The closed-form candidates, proven by two membership tests, give the bisection's value
    /// to [`ERROR_TOL`], and almost never need the bisection.
    #[test]
    fn proven_candidates_agree_with_bisection() {
        let mut rng = Rng::new(5);
        let (mut total, mut proven) = (0usize, 0usize);
        for trial in 0..60000 {
            // Rays of a point, turned by small to large amounts, some behind a camera.
            let tau = rng.unit_vector() * rng.uniform(1e-3, 2.0);
            let x = rng.unit_vector() * 10f64.powf(rng.uniform(-1.0, 2.0));
            let turn = [1e-6, 1e-4, 1e-2, 0.3][trial % 4];
            let b = (x.normalize() + rng.unit_vector() * rng.uniform(0.0, turn)).normalize();
            let mut c =
                ((x - tau).normalize() + rng.unit_vector() * rng.uniform(0.0, turn)).normalize();
            if trial % 7 == 0 {
                c = -c;
            }
            let exact = correspondence_error_bisection(&b, &c, &tau);
            let fast = correspondence_error(&b, &c, &tau);
            assert!(
                (fast - exact).abs() <= ERROR_TOL,
                "trial {trial}: {fast} vs bisection {exact}"
            );
            if exact > 0.0 {
                total += 1;
                proven += proven_candidate(&b, &c, &tau).is_some() as usize;
            }
            // The polish's unproven value is the proven one wherever the proof passes.
            if exact == 0.0 || proven_candidate(&b, &c, &tau).is_some() {
                let guess = correspondence_error_unproven(&b, &c, &tau);
                assert_eq!(guess.to_bits(), fast.to_bits(), "trial {trial}");
            }
        }
        eprintln!("{proven} of {total} proven without bisection");
        assert!(total > 50000);
        assert!(
            proven as f64 >= 0.99 * total as f64,
            "only {proven} of {total} proven without bisection"
        );
    }

    /// A prepared pair of rays ([`RayPair`]) gives the unproven error of the rays bit for bit
    /// at any baseline (random, small and zero baselines, rays behind each other), and
    /// [`errors_parallel`] the errors of [`errors`].
    #[test]
    fn prepared_pairs_and_parallel_errors_give_the_same_bits() {
        let mut rng = Rng::new(23);
        for trial in 0..20000 {
            let b = rng.unit_vector();
            let c = match trial % 5 {
                0 => -b,
                1 => b,
                _ => (b + rng.unit_vector() * rng.uniform(0.0, 2.0)).normalize(),
            };
            let pair = RayPair::new(b, c);
            for k in 0..4 {
                let tau = match k {
                    0 => Vector3::zeros(),
                    _ => rng.unit_vector() * 10f64.powf(rng.uniform(-6.0, 1.0)),
                };
                let a = correspondence_error_unproven(&b, &c, &tau);
                assert_eq!(
                    pair.error_unproven(&tau).to_bits(),
                    a.to_bits(),
                    "trial {trial}"
                );
            }
        }
        let (problem, r, t) = crate::testutil::synth(&crate::testutil::Synth {
            seed: 3,
            motions: 5,
            points: 60,
            noise_px: 1.0,
            ..Default::default()
        });
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let par = pool.install(|| errors_parallel(&problem, &r, &t));
        let one: Vec<u64> = errors(&problem, &r, &t)
            .iter()
            .map(|e| e.to_bits())
            .collect();
        assert_eq!(par.iter().map(|e| e.to_bits()).collect::<Vec<_>>(), one);
    }

    #[test]
    fn degenerate_cases() {
        let b = Vector3::new(0.0, 0.0, 1.0);
        let c = Vector3::new(0.1, 0.0, 1.0).normalize();
        // Zero baseline: the camera only rotated about its centre.
        assert_eq!(correspondence_error(&b, &c, &Vector3::zeros()), 0.0);
        // Parallel rays: a point at infinity explains them whatever the baseline.
        assert!(correspondence_error(&b, &b, &Vector3::new(1.0, 2.0, 3.0)) <= 1e-12);
        // A consistent point: rays through X from 0 and from tau.
        let x = Vector3::new(0.3, -0.2, 2.0);
        let tau = Vector3::new(0.5, 0.1, 0.0);
        let e = correspondence_error(&x.normalize(), &(x - tau).normalize(), &tau);
        assert!(e < 1e-11, "{e}");
        // The same point behind camera j: cheirality violated, a positive error.
        let e = correspondence_error(&x.normalize(), &(tau - x).normalize(), &tau);
        assert!(e > 0.01);
    }
}
