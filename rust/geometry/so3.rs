//! Rotations as angle-axis vectors and the cubes that cover the angle-axis ball.
//!
//! ALGORITHM.md §3–§4: rotations are searched as angle-axis vectors `r`, `|r| ≤ π`, covered by
//! axis-aligned cubes. By the lemma of Hartley & Kahl (IJCV 2009), for every vector `v`,
//! `∠(R(r1) v, R(r2) v) ≤ |r1 − r2|`, so every ray rotated by a rotation of a cube of half-side
//! `σ` lies within `δ = √3 σ` of the same ray rotated by the cube's centre.

use nalgebra::{Matrix3, Vector3};
use std::f64::consts::PI;

/// Rotation matrix of the angle-axis vector `r` (radians), by Rodrigues' formula.
pub fn exp(r: &Vector3<f64>) -> Matrix3<f64> {
    let theta = r.norm();
    let k = skew(r);
    if theta < 1e-8 {
        // Second-order Taylor expansion; exact to rounding for such small angles.
        return Matrix3::identity() + k + 0.5 * k * k;
    }
    let a = theta.sin() / theta;
    let b = (1.0 - theta.cos()) / (theta * theta);
    Matrix3::identity() + a * k + b * k * k
}

/// Angle-axis vector (radians, `|r| ≤ π`) of a rotation matrix.
pub fn log(m: &Matrix3<f64>) -> Vector3<f64> {
    let theta = angle(m);
    let vee = Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    ) / 2.0;
    if theta < 1e-6 {
        // vee = sin θ · axis ≈ (θ − θ³/6) · axis.
        return vee * (1.0 + theta * theta / 6.0);
    }
    if theta < PI - 1e-3 {
        return vee * (theta / theta.sin());
    }
    nalgebra::Rotation3::from_matrix_unchecked(*m).scaled_axis()
}

/// Rotation angle of a rotation matrix, radians in `[0, π]`.
pub fn angle(m: &Matrix3<f64>) -> f64 {
    let c = ((m.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    let s = Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    )
    .norm()
        / 2.0;
    s.atan2(c)
}

/// `v/|v|` for a `v` of norm near 1 (a unit ray times a robot rotation, which is orthonormal
/// only to rounding: ~1e-9 in real data, [`crate::Problem::new`] admits up to 1e-6), without a
/// square root or a division: with `x = |v|² − 1`, `1/|v| = (1 + x)^(−1/2) = 1 − x/2 + 3x²/8 −
/// 5x³/16 + …`, whose first three terms are exact to rounding for `|x| ≤ 1e-6` (the rest is at
/// most `x³/3 ≤ 4e-19`; every robot rotation admitted gives such `x`, `|x| ≤ ‖R_BᵀR_B − I‖`);
/// farther from unit the exact quotient.
#[inline]
pub fn normalize_near_unit(v: &Vector3<f64>) -> Vector3<f64> {
    let x = v.norm_squared() - 1.0;
    if x.abs() <= 1e-6 {
        v * (1.0 + x * (-0.5 + 0.375 * x))
    } else {
        v / v.norm()
    }
}

/// The skew-symmetric matrix `[v]×` with `[v]× w = v × w`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Projects a nearly orthonormal matrix onto SO(3) (nearest rotation in Frobenius norm).
pub fn nearest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let u = svd.u.unwrap();
    let v_t = svd.v_t.unwrap();
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    u * d * v_t
}

/// An axis-aligned cube of angle-axis vectors: `{ r : |r − centre|_∞ ≤ half_side }`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cube {
    /// Centre of the cube, an angle-axis vector (radians).
    pub centre: [f64; 3],
    /// Half of the side length (radians).
    pub half_side: f64,
}

impl Cube {
    /// Uncertainty angle `δ = √3 σ` of ALGORITHM.md §3 (radians): every ray rotated by any
    /// rotation of the cube lies within `δ` of the ray rotated by the centre rotation.
    pub fn uncertainty_angle(&self) -> f64 {
        3f64.sqrt() * self.half_side
    }

    /// Rotation matrix of the cube's centre.
    pub fn centre_rotation(&self) -> Matrix3<f64> {
        exp(&Vector3::from(self.centre))
    }

    /// Distance from the origin to the nearest point of the cube (radians).
    pub fn nearest_distance_to_origin(&self) -> f64 {
        let mut s = 0.0;
        for c in self.centre {
            let d = (c.abs() - self.half_side).max(0.0);
            s += d * d;
        }
        s.sqrt()
    }

    /// Whether the cube meets the ball `|r| ≤ π` (ALGORITHM.md §4: others are dropped).
    pub fn meets_ball(&self) -> bool {
        self.nearest_distance_to_origin() <= PI
    }

    /// The eight children of half the size, in a fixed order (x fastest).
    pub fn children(&self) -> [Cube; 8] {
        let h = self.half_side / 2.0;
        std::array::from_fn(|k| {
            let sx = if k & 1 == 0 { -h } else { h };
            let sy = if k & 2 == 0 { -h } else { h };
            let sz = if k & 4 == 0 { -h } else { h };
            Cube {
                centre: [
                    self.centre[0] + sx,
                    self.centre[1] + sy,
                    self.centre[2] + sz,
                ],
                half_side: h,
            }
        })
    }
}

/// The initial cover of `[−π, π]³` by a regular grid of `n³` cubes, keeping those that meet the
/// ball `|r| ≤ π` (ALGORITHM.md §4).
pub fn initial_cubes(n: usize) -> Vec<Cube> {
    let h = PI / n as f64;
    let mut out = Vec::new();
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let c = |m: usize| -PI + (2 * m + 1) as f64 * h;
                let cube = Cube {
                    centre: [c(i), c(j), c(k)],
                    half_side: h,
                };
                if cube.meets_ball() {
                    out.push(cube);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::Rng;

    #[test]
    fn exp_log_round_trip() {
        let mut rng = Rng::new(1);
        for _ in 0..1000 {
            let r = rng.unit_vector() * rng.uniform(0.0, PI - 1e-6);
            let m = exp(&r);
            assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-12);
            assert!((m.determinant() - 1.0).abs() < 1e-12);
            assert!((log(&m) - r).norm() < 1e-9, "{r:?}");
            assert!((angle(&m) - r.norm()).abs() < 1e-9);
        }
        let tiny = Vector3::new(1e-10, -2e-10, 3e-11);
        assert!((log(&exp(&tiny)) - tiny).norm() < 1e-15 * tiny.norm().max(1e-3));
    }

    /// The Hartley–Kahl lemma that the bound of §3 rests on.
    #[test]
    fn rotated_rays_move_at_most_the_angle_axis_distance() {
        let mut rng = Rng::new(2);
        for _ in 0..20000 {
            let r1 = rng.unit_vector() * rng.uniform(0.0, PI);
            let r2 = r1 + rng.unit_vector() * rng.uniform(0.0, 0.5);
            if r2.norm() > PI {
                continue;
            }
            let v = rng.unit_vector();
            let a = (exp(&r1) * v).angle(&(exp(&r2) * v));
            assert!(a <= (r1 - r2).norm() + 1e-12);
        }
    }

    #[test]
    fn initial_cover_keeps_every_rotation() {
        let cubes = initial_cubes(4);
        assert_eq!(cubes.len(), 64);
        assert!(initial_cubes(8).len() < 512);
        let mut rng = Rng::new(3);
        for _ in 0..2000 {
            let r = rng.unit_vector() * rng.uniform(0.0, PI);
            assert!(cubes
                .iter()
                .any(|c| (0..3).all(|i| (r[i] - c.centre[i]).abs() <= c.half_side)));
        }
        let kids = cubes[0].children();
        assert!(kids.iter().all(|k| k.half_side == cubes[0].half_side / 2.0));
    }

    /// `normalize_near_unit` against `normalize` on rays rotated by rotations perturbed as
    /// far as `Problem::new` admits, and on vectors far from unit (the exact branch).
    #[test]
    fn near_unit_normalisation_agrees_with_normalize() {
        let mut rng = Rng::new(4);
        for k in 0..20000 {
            let rot = exp(&(rng.unit_vector() * rng.uniform(0.0, PI)));
            let scale = [1e-12, 1e-9, 1e-7, 4e-7][k % 4];
            let noise = Matrix3::from_fn(|_, _| rng.uniform(-1.0, 1.0)) * scale;
            let v = (rot + noise) * rng.unit_vector();
            let (a, b) = (normalize_near_unit(&v), v.normalize());
            assert!((a - b).norm() <= 4e-16, "{k}: {:e}", (a - b).norm());
            assert!((a.norm() - 1.0).abs() <= 4e-16);
            let far = v * rng.uniform(0.1, 10.0);
            assert!((normalize_near_unit(&far) - far.normalize()).norm() <= 4e-16);
        }
    }
}
