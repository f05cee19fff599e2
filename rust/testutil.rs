//! Test helpers: a seeded random generator and a synthetic problem generator (COLMAP-style:
//! synthetic data drive the tests). Compiled for tests and benchmarks only.

use crate::lp::SplitMix64;
use crate::problem::{Correspondence, Motion, Problem};
use crate::so3;
use nalgebra::{Matrix3, Vector3};

/// Seeded random numbers for tests.
pub struct Rng(SplitMix64);

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Rng {
        Rng(SplitMix64::new(seed))
    }
    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.0.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
    /// Uniform in `0..n`.
    pub fn below(&mut self, n: usize) -> usize {
        self.0.below(n)
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u = self.uniform(1e-300, 1.0);
        let v = self.uniform(0.0, 1.0);
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
    /// Uniform on the unit sphere.
    pub fn unit_vector(&mut self) -> Vector3<f64> {
        loop {
            let v = Vector3::new(self.normal(), self.normal(), self.normal());
            if v.norm() > 1e-9 {
                return v.normalize();
            }
        }
    }
    /// A random rotation of angle in `[lo, hi)` radians.
    pub fn rotation(&mut self, lo: f64, hi: f64) -> Matrix3<f64> {
        let axis = self.unit_vector();
        so3::exp(&(axis * self.uniform(lo, hi)))
    }
}

/// Parameters of a synthetic problem.
#[derive(Clone, Debug)]
pub struct Synth {
    /// Seed.
    pub seed: u64,
    /// Number of motions (views = motions + 1, consecutive pairs).
    pub motions: usize,
    /// Points seen per motion.
    pub points: usize,
    /// Pixel noise (standard deviation) at focal length `focal_px`.
    pub noise_px: f64,
    /// Focal length, pixels.
    pub focal_px: f64,
    /// Fraction of correspondences replaced by random rays.
    pub outliers: f64,
}

impl Default for Synth {
    fn default() -> Self {
        Synth {
            seed: 0,
            motions: 5,
            points: 30,
            noise_px: 0.0,
            focal_px: 800.0,
            outliers: 0.0,
        }
    }
}

/// A synthetic problem with its true `gripper_from_camera` `(R, t)`: independent random robot
/// poses (rotations of 17–57°, translations of 0.2–0.6 units from the base), points at depth
/// 0.5–3 in front of camera i that camera j also sees; a pose is drawn again when its view
/// overlaps too little with the previous one.
pub fn synth(p: &Synth) -> (Problem, Matrix3<f64>, Vector3<f64>) {
    let mut rng = Rng::new(p.seed);
    let rx = rng.rotation(0.2, 3.0);
    let tx = rng.unit_vector() * rng.uniform(0.05, 0.3);
    let draw_pose = |rng: &mut Rng| {
        (
            rng.rotation(0.3, 1.0),
            rng.unit_vector() * rng.uniform(0.2, 0.6),
        )
    };
    let camera = |pose: &(Matrix3<f64>, Vector3<f64>)| (pose.0 * rx, pose.0 * tx + pose.1);
    let visible =
        |q: &Vector3<f64>| q.z > 0.2 && (q.x / q.z).abs() < 1.0 && (q.y / q.z).abs() < 1.0;
    let point = |rng: &mut Rng| {
        Vector3::new(rng.uniform(-0.5, 0.5), rng.uniform(-0.4, 0.4), 1.0) * rng.uniform(0.5, 3.0)
    };
    let mut poses = vec![draw_pose(&mut rng)];
    let mut motions = Vec::new();
    let mut corrs = Vec::new();
    let noise = p.noise_px / p.focal_px;
    for k in 0..p.motions {
        let (rci, tci) = camera(&poses[k]);
        // Draw view k+1 until at least 5% of camera i's points are in front of it.
        let mut tries = 0;
        let next = loop {
            tries += 1;
            let cand = draw_pose(&mut rng);
            let (rcj, tcj) = camera(&cand);
            let seen = (0..400)
                .filter(|_| visible(&(rcj.transpose() * (rci * point(&mut rng) + tci - tcj))))
                .count();
            if seen >= 20 || tries > 1000 {
                break cand;
            }
        };
        poses.push(next);
        let (ri, ti) = poses[k];
        let (rj, tj) = poses[k + 1];
        // B = inv(T_i) T_j
        motions.push(Motion {
            rotation: ri.transpose() * rj,
            translation: ri.transpose() * (tj - ti),
        });
        let (rcj, tcj) = camera(&poses[k + 1]);
        let mut made = 0;
        let mut attempts = 0usize;
        while made < p.points {
            attempts += 1;
            assert!(
                attempts < 10_000_000,
                "synth: views {k} and {} do not overlap",
                k + 1
            );
            let pc = point(&mut rng);
            let pj = rcj.transpose() * (rci * pc + tci - tcj);
            if !visible(&pj) {
                continue;
            }
            let mut xi = Vector3::new(pc.x / pc.z, pc.y / pc.z, 1.0);
            let mut xj = Vector3::new(pj.x / pj.z, pj.y / pj.z, 1.0);
            for x in [&mut xi, &mut xj] {
                x.x += noise * rng.normal();
                x.y += noise * rng.normal();
            }
            if rng.uniform(0.0, 1.0) < p.outliers {
                xj = Vector3::new(rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 1.0);
            }
            corrs.push(Correspondence {
                ray_i: xi.normalize(),
                ray_j: xj.normalize(),
                motion: k,
            });
            made += 1;
        }
    }
    (
        Problem::new(motions, corrs, None).expect("synthetic problem is valid"),
        rx,
        tx,
    )
}

/// Nelder–Mead minimisation in 3D from `x0` with initial simplex size `step` (for brute-force
/// checks in tests). Restarts until no progress.
pub fn nelder_mead(
    f: impl Fn(&Vector3<f64>) -> f64,
    x0: Vector3<f64>,
    step: f64,
    iters: usize,
) -> (f64, Vector3<f64>) {
    let mut best = (f(&x0), x0);
    let mut step = step;
    for _restart in 0..8 {
        let mut s: Vec<(f64, Vector3<f64>)> = vec![best];
        for i in 0..3 {
            let mut x = best.1;
            x[i] += step;
            s.push((f(&x), x));
        }
        for _ in 0..iters {
            s.sort_by(|a, b| a.0.total_cmp(&b.0));
            let centroid = (s[0].1 + s[1].1 + s[2].1) / 3.0;
            let worst = s[3];
            let xr = centroid + (centroid - worst.1);
            let fr = f(&xr);
            if fr < s[0].0 {
                let xe = centroid + 2.0 * (centroid - worst.1);
                let fe = f(&xe);
                s[3] = if fe < fr { (fe, xe) } else { (fr, xr) };
            } else if fr < s[2].0 {
                s[3] = (fr, xr);
            } else {
                let xc = centroid + 0.5 * (worst.1 - centroid);
                let fc = f(&xc);
                if fc < worst.0 {
                    s[3] = (fc, xc);
                } else {
                    let x0 = s[0].1;
                    for v in s.iter_mut().skip(1) {
                        v.1 = x0 + 0.5 * (v.1 - x0);
                        v.0 = f(&v.1);
                    }
                }
            }
        }
        s.sort_by(|a, b| a.0.total_cmp(&b.0));
        if s[0].0 >= best.0 - 1e-16 && _restart > 0 {
            best = if s[0].0 < best.0 { s[0] } else { best };
            break;
        }
        best = s[0];
        step = (best.1.norm() * 1e-3).max(1e-9);
    }
    best
}
