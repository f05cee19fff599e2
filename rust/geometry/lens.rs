//! The lens `Λ(p, q, θ) = K(−p, π/2 − θ) ∩ K(q, π/2 − θ)` on the unit sphere and the support
//! function of its cone (ALGORITHM.md §2 and §3).
//!
//! `K(a, ρ)` is the circular cone (or spherical cap) of unit axis `a` and half-angle `ρ`. The lens
//! is the polar cone of `K(p, θ) + K(−q, θ)`: a baseline `tau` lies in that Minkowski sum iff
//! `n · tau ≤ 0` for every `n ∈ Λ`. With `γ = ∠(p, q)` the lens is non-empty iff `γ > 2θ`.
//!
//! [`support`] returns `max_{n ∈ Λ} n · tau` and a maximiser in closed form. Proof sketch: a
//! linear function `n ↦ n · tau = |tau| cos ∠(n, u)`, `u = tau/|tau|`, is maximised over a
//! spherically convex region (both caps have radius `< π/2`) at `u` when `u` lies in it, else on
//! its boundary. The boundary is two arcs of the caps' circles meeting at the two corners (the
//! points at angle `π/2 − θ` from both centres). On a circle the angle to `u` is unimodal in the
//! arc parameter and smallest at the circle point nearest to `u` (on the great circle through the
//! cap's centre and `u`); on an arc it is therefore smallest at that point when it lies on the
//! arc (equivalently: in the other cap), else at an end point, a corner.

use nalgebra::Vector3;

/// Tolerance of the membership tests of points in caps (cosine units).
const CAP_TOL: f64 = 1e-14;

/// Which candidate of the module comment attains the support value ([`Lens::support_value_at`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SupportAt {
    /// Corner `0` or `1`.
    Corner(usize),
    /// `tau/|tau|` itself (in the lens).
    Inside,
    /// The nearest point of the circle of cap `0` (axis `c1`) or `1` (axis `c2`).
    Circle(usize),
    /// A lens without corners (`p = −q`): [`Lens::support`] decides.
    NoCorners,
}

/// Geometry of a lens, computed once for a pair of rays and an angle.
#[derive(Clone, Copy, Debug)]
pub struct Lens {
    /// Axis of the first cap, `−p`.
    pub c1: Vector3<f64>,
    /// Axis of the second cap, `q`.
    pub c2: Vector3<f64>,
    /// `sin θ`: a unit `n` lies in a cap iff `n · axis ≥ sin θ`.
    pub sin_theta: f64,
    /// `cos θ`.
    pub cos_theta: f64,
    /// The two corners (`None` when `p = −q`, where both caps coincide and have no corners).
    pub corners: Option<[Vector3<f64>; 2]>,
    /// `c1 · c2 = −p · q`.
    pub axes_dot: f64,
}

/// The trigonometry of a lens angle `θ`, shared by all lenses of one cube.
#[derive(Clone, Copy, Debug)]
pub struct LensAngle {
    /// `θ`, radians.
    pub theta: f64,
    /// `sin θ`.
    pub sin_theta: f64,
    /// `cos θ`.
    pub cos_theta: f64,
    /// `cos 2θ`.
    pub cos_two_theta: f64,
    /// `sin 2θ`.
    pub sin_two_theta: f64,
}

impl LensAngle {
    /// The trigonometry of `theta` (radians).
    pub fn new(theta: f64) -> LensAngle {
        if theta.to_bits() == 0 {
            // θ = +0 (the cone test of every exact error, `in_cone` at 0): the values that
            // the library functions return there, exactly, without calling them.
            return LensAngle {
                theta,
                sin_theta: 0.0,
                cos_theta: 1.0,
                cos_two_theta: 1.0,
                sin_two_theta: 0.0,
            };
        }
        let (s, c) = theta.sin_cos();
        LensAngle {
            theta,
            sin_theta: s,
            cos_theta: c,
            cos_two_theta: (2.0 * theta).cos(),
            sin_two_theta: (2.0 * theta).sin(),
        }
    }
}

/// Angle between two unit vectors, radians, accurate also for small and near-π angles.
pub fn angle_between(p: &Vector3<f64>, q: &Vector3<f64>) -> f64 {
    p.cross(q).norm().atan2(p.dot(q))
}

impl Lens {
    /// The lens of unit rays `p`, `q` at angle `theta` (radians), or `None` when it is empty
    /// (`γ ≤ 2θ`, ALGORITHM.md §3: the correspondence gives no constraint).
    pub fn new(p: &Vector3<f64>, q: &Vector3<f64>, theta: f64) -> Option<Lens> {
        Lens::with_angle(p, q, &LensAngle::new(theta))
    }

    /// [`Lens::new`] with the trigonometry of `θ` computed once for many lenses.
    ///
    /// One division and one square root per non-empty lens (the search builds a lens for
    /// every correspondence of most cubes, and these two are its most expensive operations):
    /// the emptiness test compares squares instead of `|p × q|` itself, and the corners'
    /// coefficients share the reciprocal of `|p − q|² |p × q|²` (see the comments).
    #[inline]
    pub fn with_angle(p: &Vector3<f64>, q: &Vector3<f64>, angle: &LensAngle) -> Option<Lens> {
        if angle.theta >= std::f64::consts::FRAC_PI_2 {
            return None;
        }
        let sin_theta = angle.sin_theta;
        let cross = p.cross(q);
        let cross2 = cross.norm_squared();
        // γ > 2θ iff sin(γ − 2θ) = |p × q| cos 2θ − (p · q) sin 2θ > 0, since γ − 2θ ∈ (−π, π]
        // (γ ∈ [0, π], 2θ ∈ [0, π)); the one exception, γ − 2θ = π, is θ = 0 with p = −q.
        // As precise as comparing atan2(|p × q|, p · q) with 2θ (comparing cos γ with cos 2θ
        // alone loses precision near γ = π), without the atan2, and on squares without the
        // square root: with c = cos 2θ and a = (p · q) sin 2θ, `|p × q| c > a` holds iff
        // a < 0 ≤ c, or c ≥ 0 and |p × q|² c² > a², or c < 0, a < 0 and a² > |p × q|² c²
        // (false for NaN, as the product form).
        let dot = p.dot(q);
        let (c, a) = (angle.cos_two_theta, dot * angle.sin_two_theta);
        let (lhs2, a2) = (cross2 * c * c, a * a);
        let nonempty = if c >= 0.0 {
            a < 0.0 || lhs2 > a2
        } else {
            a < 0.0 && a2 > lhs2
        };
        if !(nonempty || (angle.theta == 0.0 && dot < 0.0)) {
            return None;
        }
        let corners = if cross2 > 1e-24 {
            // Corners y e2 ± z e3 with e2 = (p − q)/|p − q|, |p − q| = 2 sin(γ/2),
            // e3 = p × q/|p × q|, y = −sin θ / sin(γ/2), z = sqrt(1 − y²); written as
            // cy (p − q) ± cz (p × q) with cy = y/|p − q| = −2 sin θ/|p − q|² and
            // cz = z/|p × q|, cz² = (1 − 4 sin²θ/|p − q|²)/|p × q|², both from
            // r = 1/(|p − q|² |p × q|²): cy = −2 sin θ |p × q|² r, cz² = (|p − q|² − 4 sin²θ) r.
            let diff = p - q;
            let d2 = diff.norm_squared();
            let r = 1.0 / (d2 * cross2);
            let cy = -2.0 * sin_theta * cross2 * r;
            let cz = ((d2 - 4.0 * sin_theta * sin_theta) * r).max(0.0).sqrt();
            let (a, b) = (diff * cy, cross * cz);
            Some([a + b, a - b])
        } else {
            None
        };
        Some(Lens::assemble(p, q, angle, dot, corners))
    }

    /// The construction of [`Lens::with_angle`] as first written (`|p × q|` itself, two square
    /// roots and two divisions), kept to check the faster one against and to time them side by
    /// side (`examples/bench_lens.rs`); same conventions and comments as there.
    #[doc(hidden)]
    pub fn with_angle_direct(
        p: &Vector3<f64>,
        q: &Vector3<f64>,
        angle: &LensAngle,
    ) -> Option<Lens> {
        if angle.theta >= std::f64::consts::FRAC_PI_2 {
            return None;
        }
        let (cross, dot) = (p.cross(q), p.dot(q));
        let cross_norm = cross.norm();
        let sin_diff = cross_norm * angle.cos_two_theta - dot * angle.sin_two_theta;
        if !(sin_diff > 0.0 || (angle.theta == 0.0 && dot < 0.0)) {
            return None;
        }
        let corners = (cross_norm > 1e-12).then(|| {
            let diff = p - q;
            let d2 = diff.norm_squared();
            let cy = -2.0 * angle.sin_theta / d2;
            let cz = (1.0 - cy * cy * d2).max(0.0).sqrt() / cross_norm;
            [diff * cy + cross * cz, diff * cy - cross * cz]
        });
        Some(Lens::assemble(p, q, angle, dot, corners))
    }

    /// The lens of rays `p`, `q` at `angle` with `dot = p · q` and its corners.
    #[inline(always)]
    fn assemble(
        p: &Vector3<f64>,
        q: &Vector3<f64>,
        angle: &LensAngle,
        dot: f64,
        corners: Option<[Vector3<f64>; 2]>,
    ) -> Lens {
        Lens {
            c1: -p,
            c2: *q,
            sin_theta: angle.sin_theta,
            cos_theta: angle.cos_theta,
            corners,
            axes_dot: -dot,
        }
    }

    /// Whether the unit vector `n` lies in the lens (up to a rounding tolerance).
    pub fn contains(&self, n: &Vector3<f64>) -> bool {
        n.dot(&self.c1) >= self.sin_theta - CAP_TOL && n.dot(&self.c2) >= self.sin_theta - CAP_TOL
    }

    /// The point of the circle bounding the cap of axis `c` that is nearest to the unit `u`.
    fn nearest_on_circle(&self, c: &Vector3<f64>, u: &Vector3<f64>) -> Option<Vector3<f64>> {
        let w = u - u.dot(c) * c;
        let wn = w.norm();
        if wn < 1e-15 {
            return None; // u is (anti)parallel to the axis: the corners decide.
        }
        Some(self.sin_theta * c + self.cos_theta * (w / wn))
    }

    /// `max_{n ∈ Λ} n · tau` and a maximiser `n ∈ Λ` (closed form, see the module comment).
    pub fn support(&self, tau: &Vector3<f64>) -> (f64, Vector3<f64>) {
        let len = tau.norm();
        if len == 0.0 {
            let n = match self.corners {
                Some(c) => c[0],
                None => self.c1,
            };
            return (0.0, n);
        }
        let u = tau / len;
        if self.contains(&u) {
            return (len, u);
        }
        let mut best = (f64::NEG_INFINITY, self.c1);
        let mut consider = |n: Vector3<f64>| {
            let v = n.dot(tau);
            if v > best.0 {
                best = (v, n);
            }
        };
        if let Some(n) = self.nearest_on_circle(&self.c1, &u) {
            if n.dot(&self.c2) >= self.sin_theta - CAP_TOL {
                consider(n);
            }
        }
        if let Some(n) = self.nearest_on_circle(&self.c2, &u) {
            if n.dot(&self.c1) >= self.sin_theta - CAP_TOL {
                consider(n);
            }
        }
        match self.corners {
            Some(c) => {
                consider(c[0]);
                consider(c[1]);
            }
            None => {
                // Coinciding caps (p = −q): the lens is one cap; its boundary point nearest
                // to u was considered above unless u is on the axis line.
                let any = self.c1.cross(&Vector3::new(1.0, 0.0, 0.0));
                let any = if any.norm() < 0.5 {
                    self.c1.cross(&Vector3::new(0.0, 1.0, 0.0))
                } else {
                    any
                };
                consider(self.sin_theta * self.c1 + self.cos_theta * any.normalize());
            }
        }
        best
    }

    /// `max_{n ∈ Λ} n · tau` alone: the value of [`Lens::support`] (to rounding), from four dot
    /// products and two square roots, without normalising `tau` or forming the maximiser.
    ///
    /// With `a_i = tau · c_i`, `g = c1 · c2` and `T = |tau|²`, the candidates of the module
    /// comment become scalars: `tau` itself (value `|tau|`) when `a_1, a_2 ≥ |tau| sin θ`; the
    /// point of circle `i` nearest to `tau`, `n_i = sin θ c_i + cos θ w_i/|w_i|` with
    /// `w_i = tau − a_i c_i`, `|w_i| = sqrt(T − a_i²)`, of value `sin θ a_i + cos θ |w_i|`,
    /// when it lies in the other cap: `n_i · c_j ≥ sin θ`, i.e.
    /// `cos θ (a_j − a_i g) ≥ sin θ (1 − g) |w_i|`; and the two corners.
    #[inline]
    pub fn support_value(&self, tau: &Vector3<f64>) -> f64 {
        self.support_value_at(tau).0
    }

    /// [`Lens::support_value`] and the candidate that attains it (the first of equal values
    /// in the order corners, circle 1, circle 2).
    #[inline(always)]
    pub fn support_value_at(&self, tau: &Vector3<f64>) -> (f64, SupportAt) {
        let Some([k0, k1]) = self.corners else {
            return (self.support(tau).0, SupportAt::NoCorners);
        };
        let tt = tau.norm_squared();
        if tt == 0.0 {
            return (0.0, SupportAt::Corner(0));
        }
        let (st, ct) = (self.sin_theta, self.cos_theta);
        let (a1, a2) = (tau.dot(&self.c1), tau.dot(&self.c2));
        // tau in the lens (as `contains`, with its tolerance scaled by |tau|): a_i ≥ s |tau|
        // for s = sin θ − CAP_TOL, tested on squares (no square root unless inside).
        let s = st - CAP_TOL;
        let in_cap = |a: f64| {
            if s >= 0.0 {
                a >= 0.0 && a * a >= s * s * tt
            } else {
                a >= 0.0 || a * a <= s * s * tt
            }
        };
        if in_cap(a1) && in_cap(a2) {
            return (tt.sqrt(), SupportAt::Inside);
        }
        let (v0, v1) = (tau.dot(&k0), tau.dot(&k1));
        let mut best = if v1 > v0 {
            (v1, SupportAt::Corner(1))
        } else {
            (v0, SupportAt::Corner(0))
        };
        let g = self.axes_dot;
        let circle = |ai: f64, aj: f64| -> Option<f64> {
            let w2 = tt - ai * ai;
            if w2 <= 1e-30 * tt {
                return None; // tau on the axis line: the corners decide
            }
            let w = w2.sqrt();
            // n_i · c_j ≥ sin θ − CAP_TOL, multiplied by |w_i| > 0.
            (ct * (aj - ai * g) >= (st * (1.0 - g) - CAP_TOL) * w).then_some(st * ai + ct * w)
        };
        if let Some(v) = circle(a1, a2) {
            if v > best.0 {
                best = (v, SupportAt::Circle(0));
            }
        }
        if let Some(v) = circle(a2, a1) {
            if v > best.0 {
                best = (v, SupportAt::Circle(1));
            }
        }
        best
    }

    /// A maximiser of `n · tau` over the lens for the candidate `at` that
    /// [`Lens::support_value_at`] found for this `tau`: the corner, `tau/|tau|`, or the point
    /// `sin θ c_i + cos θ w_i/|w_i|` of circle `i` (a lens point to the tolerance of the cap
    /// tests, as those of [`Lens::support`]); [`Lens::support`]'s where the lens has no
    /// corners. Any lens point is a valid row (§3): this only saves forming the other
    /// candidates.
    pub fn maximiser_at(&self, tau: &Vector3<f64>, at: SupportAt) -> Vector3<f64> {
        match (at, self.corners) {
            (SupportAt::Corner(i), Some(c)) => c[i],
            (SupportAt::Inside, _) => tau / tau.norm(),
            (SupportAt::Circle(i), _) => {
                let c = if i == 0 { &self.c1 } else { &self.c2 };
                let w = tau - tau.dot(c) * c;
                self.sin_theta * c + self.cos_theta * (w / w.norm())
            }
            _ => self.support(tau).1,
        }
    }

    /// The four lens points whose rows ALGORITHM.md §3 asks for, in the order of
    /// `_core.lens_rows`: corner `+e3`, corner `−e3`, in-plane point from `−p`, in-plane point
    /// from `q`. Where `p = −q` (no corners) the in-plane points stand in for the corners.
    pub fn constraint_normals(&self) -> [Vector3<f64>; 4] {
        let [a, b] = self.in_plane_points();
        let [c0, c1] = self.corners.unwrap_or([a, b]);
        [c0, c1, a, b]
    }

    /// The first two of [`Lens::constraint_normals`]: the corners, or where `p = −q` (no
    /// corners) the in-plane points standing in for them (computed only then).
    pub fn corner_normals(&self) -> [Vector3<f64>; 2] {
        self.corners.unwrap_or_else(|| self.in_plane_points())
    }

    /// The two in-plane lens points of ALGORITHM.md §3: at angle `π/2 − θ` from `−p` towards
    /// `q`, and at `π/2 − θ` from `q` towards `−p` (the lens's extreme points along the great
    /// circle through both axes; they encode cheirality).
    pub fn in_plane_points(&self) -> [Vector3<f64>; 2] {
        let toward = |from: &Vector3<f64>, to: &Vector3<f64>| {
            let w = to - to.dot(from) * from;
            self.sin_theta * from + self.cos_theta * w.normalize()
        };
        [toward(&self.c1, &self.c2), toward(&self.c2, &self.c1)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::so3::exp;
    use crate::testutil::Rng;

    /// Largest `n · tau` over random lens points near `around` (and anywhere).
    fn sampled_support(
        lens: &Lens,
        tau: &Vector3<f64>,
        around: &Vector3<f64>,
        rng: &mut Rng,
    ) -> f64 {
        let mut best = f64::NEG_INFINITY;
        for k in 0..20000 {
            let spread = [1.0, 0.1, 0.01, 1e-3][k % 4];
            let n = (around + rng.unit_vector() * spread).normalize();
            if lens.contains(&n) {
                best = best.max(n.dot(tau));
            }
        }
        best
    }

    #[test]
    fn support_is_attained_and_not_beaten_by_sampling() {
        let mut rng = Rng::new(7);
        let mut checked = 0;
        while checked < 300 {
            let p = rng.unit_vector();
            let q = rng.unit_vector();
            let theta = rng.uniform(0.0, 0.6);
            let Some(lens) = Lens::new(&p, &q, theta) else {
                continue;
            };
            let tau = rng.unit_vector() * rng.uniform(0.1, 3.0);
            let (v, n) = lens.support(&tau);
            // Attained: the maximiser is a lens point with that value.
            assert!(lens.contains(&n), "maximiser outside the lens");
            assert!((n.norm() - 1.0).abs() < 1e-12);
            assert!((n.dot(&tau) - v).abs() < 1e-12);
            // Not beaten: no lens point near the maximiser (or elsewhere) does better.
            let b = sampled_support(&lens, &tau, &n, &mut rng);
            assert!(b <= v + 1e-9, "sampled {b} beats closed form {v}");
            checked += 1;
        }
    }

    #[test]
    fn corners_and_in_plane_points_lie_on_the_boundary() {
        let mut rng = Rng::new(8);
        for _ in 0..1000 {
            let p = rng.unit_vector();
            let q = rng.unit_vector();
            let theta = rng.uniform(0.0, 0.7);
            let Some(lens) = Lens::new(&p, &q, theta) else {
                continue;
            };
            let s = theta.sin();
            for c in lens.corners.unwrap() {
                assert!((c.dot(&-p) - s).abs() < 1e-12 && (c.dot(&q) - s).abs() < 1e-12);
            }
            let [a, b] = lens.in_plane_points();
            assert!((a.dot(&-p) - s).abs() < 1e-12 && lens.contains(&a));
            assert!((b.dot(&q) - s).abs() < 1e-12 && lens.contains(&b));
            assert!(a.dot(&p.cross(&q)).abs() < 1e-12);
        }
    }

    /// A random lens of the support tests (axes generic, nearly opposite or close, by
    /// `trial`) and a direction `tau` to evaluate it at (random, between the axes, on an axis
    /// line or next to one); None where the lens is empty.
    fn random_lens_and_direction(rng: &mut Rng, trial: usize) -> Option<(Lens, Vector3<f64>)> {
        let p = rng.unit_vector();
        let q = match trial % 3 {
            0 => rng.unit_vector(),
            1 => (-p + rng.unit_vector() * rng.uniform(0.0, 0.1)).normalize(),
            _ => (p + rng.unit_vector() * rng.uniform(0.0, 0.5)).normalize(),
        };
        let theta = rng.uniform(0.0, 0.8);
        let lens = Lens::new(&p, &q, theta)?;
        let scale = rng.uniform(1e-3, 10.0);
        let tau = match trial % 4 {
            0 => rng.unit_vector() * scale,
            1 => {
                (rng.uniform(0.0, 1.0) * p - rng.uniform(0.0, 1.0) * q
                    + rng.unit_vector() * rng.uniform(0.0, 0.2))
                    * scale
            }
            2 => lens.c1 * scale, // on an axis line
            _ => (lens.c2 + rng.unit_vector() * 1e-9) * scale,
        };
        Some((lens, tau))
    }

    /// The scalar support value agrees with the maximiser's value of [`Lens::support`].
    #[test]
    fn support_value_agrees_with_support() {
        let mut rng = Rng::new(43);
        let (mut checked, mut worst) = (0, 0.0f64);
        for trial in 0..100000 {
            let Some((lens, tau)) = random_lens_and_direction(&mut rng, trial) else {
                continue;
            };
            let (v, _) = lens.support(&tau);
            let w = lens.support_value(&tau);
            // Rounding differs only where the two caps nearly coincide (p ≈ −q).
            let rel = (v - w).abs() / tau.norm().max(1e-300);
            worst = worst.max(rel);
            assert!(
                rel <= 1e-10,
                "trial {trial}: support {v} vs support_value {w}"
            );
            checked += 1;
        }
        eprintln!("largest relative difference {worst:.1e}");
        assert!(checked > 50000);
    }

    /// The maximiser formed for the candidate that attains the support value
    /// ([`Lens::maximiser_at`]) is a unit lens point of that value (the cutting planes' rows).
    #[test]
    fn maximiser_at_is_a_lens_point_of_the_support_value() {
        let mut rng = Rng::new(44);
        let mut checked = 0;
        for trial in 0..100000 {
            let Some((lens, tau)) = random_lens_and_direction(&mut rng, trial) else {
                continue;
            };
            let (v, at) = lens.support_value_at(&tau);
            let n = lens.maximiser_at(&tau, at);
            assert!(
                (n.norm() - 1.0).abs() < 1e-12,
                "trial {trial}: |n| = {}",
                n.norm()
            );
            assert!(
                n.dot(&lens.c1) >= lens.sin_theta - 1e-12
                    && n.dot(&lens.c2) >= lens.sin_theta - 1e-12,
                "trial {trial}: {at:?} outside the lens"
            );
            let rel = (n.dot(&tau) - v).abs() / tau.norm();
            assert!(
                rel <= 1e-10,
                "trial {trial}: {at:?} value {} vs {v}",
                n.dot(&tau)
            );
            assert!((lens.support(&tau).0 - v).abs() / tau.norm() <= 1e-10);
            checked += 1;
        }
        assert!(checked > 50000);
    }

    /// The shortcut of [`LensAngle::new`] at `θ = 0` gives the library's values bit for bit.
    #[test]
    fn lens_angle_at_zero_is_the_library_trigonometry() {
        let z = 0.0f64;
        let a = LensAngle::new(z);
        let (s, c) = z.sin_cos();
        let b = [s, c, (2.0 * z).cos(), (2.0 * z).sin()];
        let a = [a.sin_theta, a.cos_theta, a.cos_two_theta, a.sin_two_theta];
        assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits));
    }

    #[test]
    fn empty_exactly_when_rays_are_within_two_theta() {
        let p = Vector3::new(1.0, 0.0, 0.0);
        let q = Vector3::new(0.3f64.cos(), 0.3f64.sin(), 0.0);
        assert!(Lens::new(&p, &q, 0.149).is_some());
        assert!(Lens::new(&p, &q, 0.151).is_none());
        assert!(Lens::new(&p, &p, 0.0).is_none());
        // Opposite rays: both caps coincide; still a valid lens without corners.
        let lens = Lens::new(&p, &-p, 0.1).unwrap();
        assert!(lens.corners.is_none());
        let (v, n) = lens.support(&Vector3::new(0.0, 1.0, 0.0));
        assert!(lens.contains(&n) && (v - 0.1f64.cos()).abs() < 1e-12);
        assert!(Lens::new(&p, &-p, 0.0).is_some());
        // The sine test agrees with comparing γ = atan2(|p × q|, p · q) with 2θ, also near
        // γ = π and near the threshold.
        let mut rng = Rng::new(3);
        for trial in 0..20000 {
            let p = rng.unit_vector();
            let q = if trial % 2 == 0 {
                rng.unit_vector()
            } else {
                (-p + rng.unit_vector() * 1e-6 * rng.uniform(0.0, 1.0)).normalize()
            };
            let gamma = angle_between(&p, &q);
            let theta = match trial % 3 {
                0 => rng.uniform(0.0, 1.57),
                1 => gamma / 2.0 + rng.uniform(-1e-9, 1e-9),
                _ => rng.uniform(0.0, 1e-6),
            };
            if (gamma - 2.0 * theta).abs() < 1e-13 {
                continue;
            }
            assert_eq!(
                Lens::new(&p, &q, theta).is_some(),
                gamma > 2.0 * theta,
                "trial {trial}: γ = {gamma}, θ = {theta}"
            );
        }
    }

    /// The construction of `with_angle` (squares, one division, one square root) against the
    /// direct one (`with_angle_direct`), on random rays and angles and on the hard cases:
    /// `γ` at `2θ` (the emptiness boundary), tiny `γ`, `γ` near `π`, `θ = 0`.
    #[test]
    fn with_angle_agrees_with_the_direct_construction() {
        let mut rng = Rng::new(11);
        let (mut checked, mut boundary) = (0, 0);
        for k in 0..200000 {
            let p = rng.unit_vector();
            let (q, theta) = match k % 5 {
                0 => (rng.unit_vector(), rng.uniform(0.0, 1.5)),
                1 => {
                    // γ within 1e-9 relative of 2θ.
                    let theta = rng.uniform(1e-6, 1.2);
                    let g = 2.0 * theta * (1.0 + rng.uniform(-1e-9, 1e-9));
                    let axis = p.cross(&rng.unit_vector()).normalize();
                    (exp(&(axis * g)) * p, theta)
                }
                2 => {
                    let g = 10f64.powf(rng.uniform(-9.0, -2.0));
                    let axis = p.cross(&rng.unit_vector()).normalize();
                    (exp(&(axis * g)) * p, g * rng.uniform(0.0, 0.6))
                }
                3 => {
                    let g = std::f64::consts::PI - 10f64.powf(rng.uniform(-9.0, -1.0));
                    let axis = p.cross(&rng.unit_vector()).normalize();
                    (exp(&(axis * g)) * p, rng.uniform(0.0, 1.5))
                }
                _ => (rng.unit_vector(), 0.0),
            };
            let angle = LensAngle::new(theta);
            let (a, b) = (
                Lens::with_angle(&p, &q, &angle),
                Lens::with_angle_direct(&p, &q, &angle),
            );
            match (a, b) {
                (Some(a), Some(b)) => {
                    checked += 1;
                    match (a.corners, b.corners) {
                        (Some(ka), Some(kb)) => {
                            // Where the corners are well conditioned (the lens not thin) they
                            // agree to rounding; near γ = 2θ both lose digits to cancellation.
                            let gap = angle_between(&p, &q) - 2.0 * theta;
                            let tol = 1e-14 + 1e-15 / gap.abs().max(1e-300).sqrt();
                            for i in 0..2 {
                                assert!(
                                    (ka[i] - kb[i]).norm() <= tol,
                                    "{k}: {:e} > {tol:e}",
                                    (ka[i] - kb[i]).norm()
                                );
                                // Each corner is as far inside both caps as the direct one
                                // (to 2e-15, well within CAP_TOL).
                                let dev = |n: &Vector3<f64>| {
                                    (n.dot(&a.c1) - a.sin_theta).min(n.dot(&a.c2) - a.sin_theta)
                                };
                                assert!(
                                    dev(&ka[i]) >= dev(&kb[i]).min(0.0) * (1.0 + 1e-5) - 2e-15,
                                    "{k}: corner {i} {:e} outside, direct {:e}",
                                    dev(&ka[i]),
                                    dev(&kb[i])
                                );
                            }
                        }
                        (None, None) => {}
                        _ => panic!("{k}: corners on one side only"),
                    }
                }
                (None, None) => {}
                _ => {
                    // Only at the boundary, to rounding.
                    let gap = angle_between(&p, &q) - 2.0 * theta;
                    assert!(gap.abs() < 1e-12, "{k}: verdicts differ {gap:e}");
                    boundary += 1;
                }
            }
        }
        assert!(checked > 100000, "{checked}");
        assert!(boundary < 1000, "{boundary}");
    }
}
