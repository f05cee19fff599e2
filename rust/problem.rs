//! The hand-eye problem: gripper motions and ray correspondences (ALGORITHM.md §1).
//!
//! Frames: `T_base_gripper[v]` maps gripper-frame points to the base frame at view `v`; a motion
//! `k = (i, j)` has gripper motion `B = inv(T_base_gripper[i]) @ T_base_gripper[j]`
//! (gripper-j coordinates to gripper-i coordinates). The unknown is
//! `X = gripper_from_camera = (R, t)`. Eye-to-hand problems are given with every pose inverted
//! (then `X` is `base_from_camera`); the core does not distinguish them.

use crate::so3;
use nalgebra::{Matrix3, Vector3};
use std::fmt;

/// One robot motion `B = (R_B, t_B)`, gripper-j to gripper-i.
#[derive(Clone, Copy, Debug)]
pub struct Motion {
    /// `R_B`, rotation part of `gripper_i_from_gripper_j`.
    pub rotation: Matrix3<f64>,
    /// `t_B`, translation part of `gripper_i_from_gripper_j`, in the robot's units.
    pub translation: Vector3<f64>,
}

/// One point correspondence: unit rays of the same static scene point in the two views.
#[derive(Clone, Copy, Debug)]
pub struct Correspondence {
    /// Unit ray in camera i (camera frame).
    pub ray_i: Vector3<f64>,
    /// Unit ray in camera j (camera frame).
    pub ray_j: Vector3<f64>,
    /// Index of the motion in [`Problem::motions`].
    pub motion: usize,
}

/// A validated hand-eye problem.
#[derive(Clone, Debug)]
pub struct Problem {
    /// The gripper motions.
    pub motions: Vec<Motion>,
    /// The correspondences, each referring to one motion.
    pub correspondences: Vec<Correspondence>,
    /// Optional prior `gripper_from_camera` rotation that seeds the upper bound (§5).
    pub prior_rotation: Option<Matrix3<f64>>,
}

/// Why a problem was rejected. The message names the item and the fault.
#[derive(Clone, Debug, PartialEq)]
pub struct ProblemError(pub String);

impl fmt::Display for ProblemError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ProblemError {}

/// Smallest rotation angle (radians) for a motion to count as rotating in the observability test.
pub const MIN_OBSERVABLE_ANGLE: f64 = 1e-3;

fn is_rotation(m: &Matrix3<f64>) -> bool {
    (m.transpose() * m - Matrix3::identity()).norm() < 1e-6 && (m.determinant() - 1.0).abs() < 1e-6
}

impl Problem {
    /// Validates and builds a problem. Rays are normalised here.
    ///
    /// Rejects: non-finite values, rotations that are not orthonormal with determinant 1, zero
    /// rays, motion indices out of range, motions without correspondences, and unobservable
    /// problems (fewer than two motions with non-parallel rotation axes).
    pub fn new(
        motions: Vec<Motion>,
        mut correspondences: Vec<Correspondence>,
        prior_rotation: Option<Matrix3<f64>>,
    ) -> Result<Problem, ProblemError> {
        let err = |s: String| Err(ProblemError(s));
        if motions.is_empty() {
            return err("no motions".into());
        }
        if correspondences.is_empty() {
            return err("no correspondences".into());
        }
        for (k, m) in motions.iter().enumerate() {
            if !m
                .rotation
                .iter()
                .chain(m.translation.iter())
                .all(|v| v.is_finite())
            {
                return err(format!("motion {k}: non-finite value in R_B or t_B"));
            }
            if !is_rotation(&m.rotation) {
                return err(format!(
                    "motion {k}: R_B is not a rotation (orthonormal, det +1)"
                ));
            }
        }
        let mut count = vec![0usize; motions.len()];
        for (n, c) in correspondences.iter_mut().enumerate() {
            if c.motion >= motions.len() {
                return err(format!(
                    "correspondence {n}: motion index {} out of range (there are {} motions)",
                    c.motion,
                    motions.len()
                ));
            }
            for (name, r) in [("ray_i", &mut c.ray_i), ("ray_j", &mut c.ray_j)] {
                let len = r.norm();
                if !len.is_finite() || len == 0.0 {
                    return err(format!("correspondence {n}: {name} is zero or not finite"));
                }
                *r /= len;
            }
            count[c.motion] += 1;
        }
        if let Some(k) = count.iter().position(|&c| c == 0) {
            return err(format!("motion {k} has no correspondences"));
        }
        if let Some(r) = prior_rotation {
            if !is_rotation(&r) {
                return err("prior rotation is not a rotation (orthonormal, det +1)".into());
            }
        }
        let problem = Problem {
            motions,
            correspondences,
            prior_rotation,
        };
        if !problem.is_observable() {
            return err(format!(
                "unobservable: fewer than two motions with non-parallel rotation axes ({} of {} motions rotate by more than {:.2}°)",
                problem.rotating_motions().len(),
                problem.motions.len(),
                MIN_OBSERVABLE_ANGLE.to_degrees()
            ));
        }
        Ok(problem)
    }

    /// Indices of the motions that rotate by more than [`MIN_OBSERVABLE_ANGLE`].
    pub fn rotating_motions(&self) -> Vec<usize> {
        (0..self.motions.len())
            .filter(|&k| so3::angle(&self.motions[k].rotation) > MIN_OBSERVABLE_ANGLE)
            .collect()
    }

    /// Whether two rotating motions have rotation axes at least [`MIN_OBSERVABLE_ANGLE`] apart
    /// (then `R` is determined by `R_A = Rᵀ R_B R`, and `t` by the translations).
    pub fn is_observable(&self) -> bool {
        let axes: Vec<Vector3<f64>> = self
            .rotating_motions()
            .iter()
            .map(|&k| so3::log(&self.motions[k].rotation).normalize())
            .collect();
        axes.iter().enumerate().any(|(i, a)| {
            axes[i + 1..]
                .iter()
                .any(|b| a.cross(b).norm() > MIN_OBSERVABLE_ANGLE)
        })
    }

    /// Largest robot translation `|t_B|` of any motion (the problem's length scale).
    pub fn translation_scale(&self) -> f64 {
        self.motions
            .iter()
            .map(|m| m.translation.norm())
            .fold(0.0, f64::max)
    }

    /// Number of correspondences of each motion.
    pub fn correspondences_per_motion(&self) -> Vec<usize> {
        let mut count = vec![0; self.motions.len()];
        for c in &self.correspondences {
            count[c.motion] += 1;
        }
        count
    }
}
