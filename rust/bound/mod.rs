//! The constraint rows of a cube of rotations (ALGORITHM.md §3).
//!
//! For a cube with centre rotation `R_c` and uncertainty angle `δ`, put `p = R_c x_i`,
//! `q = R_B R_c x_j` and `α = ε + δ`. If some `R` in the cube and some `t` give `e ≤ ε`, then
//! `tau ∈ K(b, ε) + K(−c, ε) ⊆ K(p, α) + K(−q, α)` (each true ray is within `δ` of its centre
//! value), hence `n · tau ≤ 0` for every `n` in the lens `Λ(p, q, α)`
//! (proof: `∠(n, −p) ≤ π/2 − α` gives `∠(n, b') ≥ π/2` for every `b' ∈ K(p, α)`, so
//! `n · b' ≤ 0`; likewise `n · c' ≥ 0` for every `c' ∈ K(q, α)`; and `tau = λ b' − μ c'` with
//! `λ, μ ≥ 0`). Substituting `tau = (R_B − I) t + t_B` makes each such `n` one linear row
//! `a · t ≤ b` with `a = (R_B − I)ᵀ n`, `b = −n · t_B`. The four rows per correspondence are the
//! two lens corners and the two in-plane points ([`crate::lens`]); a correspondence with
//! `γ = ∠(p, q) ≤ 2α` has an empty lens and gives no row. A pure gripper translation
//! (`R_B = I`) gives rows with `a = 0`, i.e. `0 ≤ −n · t_B`, which depend on the rotation alone;
//! they are kept (the LP tests them first).

pub mod feasibility;
pub mod second_order;

use crate::lens::Lens;
use crate::lp::LpRow;
use crate::problem::Problem;
use nalgebra::{Matrix3, Vector3};

/// Per-motion data of the rows: `(R_B − I)ᵀ` and `t_B`.
#[derive(Clone, Debug)]
pub struct MotionRows {
    /// `(R_B − I)ᵀ` of each motion.
    pub mt: Vec<Matrix3<f64>>,
    /// `R_B − I` of each motion.
    pub m: Vec<Matrix3<f64>>,
    /// `t_B` of each motion.
    pub tb: Vec<Vector3<f64>>,
}

impl MotionRows {
    /// Precomputes the motion data of `problem`.
    pub fn new(problem: &Problem) -> MotionRows {
        let m: Vec<Matrix3<f64>> = problem
            .motions
            .iter()
            .map(|m| m.rotation - Matrix3::identity())
            .collect();
        MotionRows {
            mt: m.iter().map(|m| m.transpose()).collect(),
            m,
            tb: problem.motions.iter().map(|m| m.translation).collect(),
        }
    }

    /// The row `n · ((R_B − I) t + t_B) ≤ 0` of motion `k` as `a · t ≤ b`.
    #[inline]
    pub fn row(&self, k: usize, n: &Vector3<f64>) -> LpRow {
        let a = self.mt[k] * n;
        LpRow {
            a: [a.x, a.y, a.z],
            b: -n.dot(&self.tb[k]),
        }
    }

    /// The baselines `tau = (R_B − I) t + t_B` of every motion at `t`.
    pub fn baselines(&self, t: &[f64; 3], out: &mut Vec<Vector3<f64>>) {
        self.baselines_at(&Vector3::from(*t), out);
    }

    /// [`MotionRows::baselines`] at a vector `t`.
    pub fn baselines_at(&self, t: &Vector3<f64>, out: &mut Vec<Vector3<f64>>) {
        out.clear();
        out.extend(self.m.iter().zip(&self.tb).map(|(m, tb)| m * t + tb));
    }
}

/// The rays `p = R x_i`, `q = R_B R x_j` of every correspondence at rotation `rotation`.
pub fn centre_rays(
    problem: &Problem,
    rotation: &Matrix3<f64>,
    p: &mut Vec<Vector3<f64>>,
    q: &mut Vec<Vector3<f64>>,
) {
    p.clear();
    q.clear();
    for c in &problem.correspondences {
        p.push(rotation * c.ray_i);
        // Normalised: robot rotations are orthonormal only to rounding (~1e-9 in real data).
        q.push((problem.motions[c.motion].rotation * (rotation * c.ray_j)).normalize());
    }
}

/// Appends the four rows of one non-empty lens, in the order of `_core.lens_rows`: corner
/// `+e3`, corner `−e3`, in-plane point from `−p`, in-plane point from `q`. Where `p = −q`
/// (no corners) the two in-plane points stand in for the corners.
pub fn push_lens_rows(motions: &MotionRows, motion: usize, lens: &Lens, rows: &mut Vec<LpRow>) {
    for n in lens.constraint_normals() {
        rows.push(motions.row(motion, &n));
    }
}

/// All rows of ALGORITHM.md §3 at rotation `rotation` and angle `alpha`, with the index of the
/// correspondence of each row (for tests and the Python `lens_rows`).
pub fn lens_rows(
    problem: &Problem,
    rotation: &Matrix3<f64>,
    alpha: f64,
) -> (Vec<LpRow>, Vec<usize>) {
    let motions = MotionRows::new(problem);
    let (mut p, mut q) = (Vec::new(), Vec::new());
    centre_rays(problem, rotation, &mut p, &mut q);
    let mut rows = Vec::new();
    let mut corr = Vec::new();
    for (k, c) in problem.correspondences.iter().enumerate() {
        if let Some(lens) = Lens::new(&p[k], &q[k], alpha) {
            push_lens_rows(&motions, c.motion, &lens, &mut rows);
            corr.extend([k; 4]);
        }
    }
    (rows, corr)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::correspondence_error;
    use crate::so3::{exp, Cube};
    use crate::testutil::Rng;
    use std::f64::consts::PI;

    /// ALGORITHM.md §7, validity of the bound: for random cubes of several sizes, random
    /// rotations inside them and correspondences with known exact error `e`, every lens row at
    /// the cube centre with `α = e + √3 σ` holds.
    #[test]
    fn lens_rows_hold_for_every_rotation_in_the_cube() {
        let mut rng = Rng::new(31);
        let mut checked_rows = 0usize;
        for trial in 0..6000 {
            let sigma = [0.3, 0.05, 0.01, 1e-3, 1e-5][trial % 5];
            let cube = Cube {
                centre: std::array::from_fn(|_| rng.uniform(-2.0, 2.0)),
                half_side: sigma,
            };
            if !cube.meets_ball() {
                continue;
            }
            // A rotation inside the cube.
            let r =
                Vector3::from(cube.centre) + Vector3::from_fn(|_, _| rng.uniform(-sigma, sigma));
            let rot = exp(&r);
            // A motion and a hand-eye translation; a correspondence made from a point, then
            // perturbed so that its error is positive.
            let rb = rng.rotation(0.0, 1.5);
            let tb = rng.unit_vector() * rng.uniform(0.0, 1.0);
            let t = rng.unit_vector() * rng.uniform(0.0, 0.5);
            let tau = (rb - Matrix3::identity()) * t + tb;
            let x = rng.unit_vector() * rng.uniform(0.3, 5.0);
            let b = x.normalize();
            let c = (x - tau).normalize();
            let b = (b + rng.unit_vector() * rng.uniform(0.0, 0.05)).normalize();
            let c = (c + rng.unit_vector() * rng.uniform(0.0, 0.05)).normalize();
            let e = correspondence_error(&b, &c, &tau);
            // Camera rays that give b and c under rot.
            let xi = rot.transpose() * b;
            let xj = rot.transpose() * (rb.transpose() * c);
            let problem = Problem {
                motions: vec![crate::problem::Motion {
                    rotation: rb,
                    translation: tb,
                }],
                correspondences: vec![crate::problem::Correspondence {
                    ray_i: xi,
                    ray_j: xj,
                    motion: 0,
                }],
                prior_rotation: None,
            };
            let alpha = e + cube.uncertainty_angle();
            let (rows, _) = lens_rows(&problem, &cube.centre_rotation(), alpha);
            for row in &rows {
                let v = row.a[0] * t.x + row.a[1] * t.y + row.a[2] * t.z - row.b;
                assert!(
                    v <= 1e-9,
                    "trial {trial}: row violated by {v} (e = {e}, σ = {sigma})"
                );
                checked_rows += 1;
            }
        }
        assert!(checked_rows > 4000, "only {checked_rows} rows checked");
        let _ = PI;
    }

    #[test]
    fn four_rows_per_nonempty_lens_in_order() {
        let (problem, rx, _) = crate::testutil::synth(&crate::testutil::Synth::default());
        let (rows, corr) = lens_rows(&problem, &rx, 1e-3);
        assert_eq!(rows.len(), corr.len());
        assert_eq!(rows.len() % 4, 0);
        assert!(corr.chunks(4).all(|c| c.iter().all(|&k| k == c[0])));
        // A huge alpha empties every lens.
        assert!(lens_rows(&problem, &rx, 2.0).0.is_empty());
    }
}
