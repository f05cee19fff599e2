//! The corner rows of the second-order test: rows (4) and (5) of the module comment
//! ([`super`]) and the conditions (2) that make each valid.
//!
//! For a correspondence with centre rays `p`, `q` a corner row is a moving lens normal
//! `n(ω) = n₀ + A ω` whose `At = Aᵀ` maps `p`, `q`, `n₀` to `n₀ × p`, `R_Bᵀ (n₀ × q)`, `0`
//! ([`corner_at`]), `n₀` a corner of the lens `Λ(p, q, α₂)` with `α₂` chosen so that the
//! cap conditions hold for every `|ω| ≤ ρ` ([`valid`]); [`make_row`] turns `(n₀, At)` into the
//! LP row on a translation box (the products `ω · At M (t − t_ref)` bounded by `β`).

use super::{Row, ORTHO, SAFE};
use nalgebra::{Matrix3, Vector3};

/// `‖m‖_F`.
pub(super) fn frobenius(m: &Matrix3<f64>) -> f64 {
    m.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// Whether the moving normal `n(ω) = n₀ + A ω` (`At = Aᵀ`) lies in both caps of the lens
/// `Λ(exp([ω]) p, exp([R_B ω]) q, ε)` for every `|ω| ≤ rho` (the conditions (2) of the module
/// comment): then row (3) holds for every rotation of the cube with error at most `ε`.
/// `p`, `q`, `n0` unit; `sin_eps = sin ε`; `rbt = R_Bᵀ`.
pub fn valid(
    n0: &Vector3<f64>,
    at: &Matrix3<f64>,
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    rbt: &Matrix3<f64>,
    sin_eps: f64,
    rho: f64,
) -> bool {
    valid_norm(n0, at, frobenius(at), p, q, rbt, sin_eps, rho)
}

/// [`valid`] with `a = ‖At‖_F` already computed.
#[allow(clippy::too_many_arguments)]
#[inline]
pub(super) fn valid_norm(
    n0: &Vector3<f64>,
    at: &Matrix3<f64>,
    a: f64,
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    rbt: &Matrix3<f64>,
    sin_eps: f64,
    rho: f64,
) -> bool {
    let g1 = n0.cross(p) - at * p;
    let g2 = rbt * q.cross(n0) + at * q;
    let norm = (1.0 + 2.0 * rho * (at * n0).norm() + a * a * rho * rho).sqrt();
    let rem = rho * rho * (a + 0.5 * (1.0 + a * rho));
    let need = sin_eps * norm + SAFE + ORTHO * rho * (1.0 + a * rho);
    -n0.dot(p) - rho * g1.norm() - rem >= need && n0.dot(q) - rho * g2.norm() - rem >= need
}

/// The corner construction: `At` with `At p = n₀ × p`, `At q = R_Bᵀ (n₀ × q)`, `At n₀ = 0`, or
/// `None` where `p`, `q`, `n₀` are (nearly) dependent.
///
/// In closed form: with `d = p · (q × n₀)` the rows of `[p q n₀]⁻¹` are `(q × n₀)/d`,
/// `(n₀ × p)/d` and `(p × q)/d`, so `At = (u₁ v₁ᵀ + u₂ v₂ᵀ)/d` with `u₁ = n₀ × p`,
/// `v₁ = q × n₀`, `u₂ = R_Bᵀ (n₀ × q)`, `v₂ = n₀ × p` (two outer products; the third column
/// of `Y` is zero).
pub fn corner_at(
    n0: &Vector3<f64>,
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    rbt: &Matrix3<f64>,
) -> Option<Matrix3<f64>> {
    let (u1, v1, u2, d) = corner_factors(n0, p, q, rbt)?;
    // (One division; the matrix formed is the one `valid` then checks.)
    let at = (u1 * v1.transpose() + u2 * u1.transpose()) * (1.0 / d);
    at.iter().all(|v| v.is_finite()).then_some(at)
}

/// `(u₁, v₁, u₂, d)` of [`corner_at`].
pub(super) type CornerFactors = (Vector3<f64>, Vector3<f64>, Vector3<f64>, f64);

/// The factors of [`corner_at`]: `(u₁, v₁, u₂, d)` (`v₂ = u₁`), or `None` where `d = 0`.
#[inline]
pub(super) fn corner_factors(
    n0: &Vector3<f64>,
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    rbt: &Matrix3<f64>,
) -> Option<CornerFactors> {
    let v1 = q.cross(n0);
    let d = p.dot(&v1);
    if d == 0.0 || !d.is_finite() {
        return None;
    }
    let u1 = n0.cross(p);
    let u2 = rbt * n0.cross(q);
    Some((u1, v1, u2, d))
}

/// `‖At‖_F` of [`corner_at`] without forming it:
/// `‖u₁ v₁ᵀ + u₂ u₁ᵀ‖²_F = |u₁|² |v₁|² + |u₂|² |u₁|² + 2 (u₁ · u₂)(v₁ · u₁)`, over `d²`.
/// Only an estimate for choosing `α₂` ([`valid`] decides with the matrix itself).
pub(super) fn corner_norm(
    n0: &Vector3<f64>,
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    rbt: &Matrix3<f64>,
) -> Option<f64> {
    let (u1, v1, u2, d) = corner_factors(n0, p, q, rbt)?;
    let uu = u1.norm_squared();
    let f2 = uu * (v1.norm_squared() + u2.norm_squared()) + 2.0 * u1.dot(&u2) * v1.dot(&u1);
    let a = f2.max(0.0).sqrt() / d.abs();
    a.is_finite().then_some(a)
}

/// The angle-independent products of a lens's rays `p`, `q` ([`lens_corners`]).
pub(super) struct Chord {
    cross: Vector3<f64>,
    cross_norm: f64,
    diff: Vector3<f64>,
    d2: f64,
}

impl Chord {
    #[inline]
    pub(super) fn new(p: &Vector3<f64>, q: &Vector3<f64>) -> Chord {
        let cross = p.cross(q);
        let diff = p - q;
        Chord {
            cross,
            cross_norm: cross.norm(),
            diff,
            d2: diff.norm_squared(),
        }
    }
}

/// The two corners of the lens `Λ(p, q, θ)` of the chord of `p`, `q` from `sin θ` alone (unit
/// up to rounding; the formulas of [`crate::lens::Lens::with_angle_direct`] without its
/// trigonometry, `|p × q|` kept in the chord: the one-reciprocal form of
/// [`crate::lens::Lens::with_angle`] measured no faster here, where three angles share each
/// chord), or `None` where the lens has no corners (`2 sin θ ≥ |p − q|`, i.e. `γ ≤ 2θ`, or
/// `p`, `q` (anti)parallel).
#[inline]
pub(super) fn lens_corners(chord: &Chord, sin_theta: f64) -> Option<[Vector3<f64>; 2]> {
    let Chord {
        cross,
        cross_norm,
        diff,
        d2,
    } = *chord;
    // (Written so that NaN gives None.)
    if cross_norm.is_nan() || cross_norm <= 1e-12 || sin_theta.is_nan() || sin_theta >= 1.0 {
        return None;
    }
    let cy = -2.0 * sin_theta / d2;
    let z2 = 1.0 - cy * cy * d2;
    if z2.is_nan() || z2 <= 0.0 {
        return None;
    }
    let cz = z2.sqrt() / cross_norm;
    let (a, b) = (diff * cy, cross * cz);
    Some([a + b, a - b])
}

/// `sin α₂` of the corner rows for a corner whose `‖At‖_F` is `a` (module comment).
pub(super) fn corner_sin(sin_eps: f64, a: f64, rho: f64) -> f64 {
    let norm = (1.0 + a * a * rho * rho).sqrt();
    sin_eps * norm
        + rho * rho * (a + 0.5 * (1.0 + a * rho))
        + 2.0 * SAFE
        + 2.0 * ORTHO * rho * (1.0 + a * rho)
}

/// The valid corner rows of one correspondence: up to two `(n₀, At)` from the corners of
/// `Λ(p, q, α₂)` (two refinements of `α₂` from the corners' own `‖At‖`).
pub fn corner_rows(
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    rbt: &Matrix3<f64>,
    sin_eps: f64,
    rho: f64,
) -> Vec<(Vector3<f64>, Matrix3<f64>)> {
    let (rows, n) = corner_rows_fixed(p, q, rbt, sin_eps, rho);
    rows[..n].to_vec()
}

/// A corner row's `(n₀, At)`.
pub(super) type CornerRow = (Vector3<f64>, Matrix3<f64>);

/// [`corner_rows`] without allocating: the rows and how many of them are valid (the search
/// builds them for every correspondence of every second-order test).
pub(super) fn corner_rows_fixed(
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    rbt: &Matrix3<f64>,
    sin_eps: f64,
    rho: f64,
) -> ([CornerRow; 2], usize) {
    let mut out = [(Vector3::zeros(), Matrix3::zeros()); 2];
    // First the corners at ε itself, only for their ‖At‖ (they have no slack): the norm in
    // closed form, no matrix.
    let chord = Chord::new(p, q);
    let Some(corners) = lens_corners(&chord, sin_eps) else {
        return (out, 0);
    };
    let mut a_max = 0.0f64;
    for c in corners {
        // (Unit to rounding: an estimate needs no normalisation.)
        let Some(a) = corner_norm(&c, p, q, rbt) else {
            return (out, 0);
        };
        a_max = a_max.max(a);
    }
    let mut s = corner_sin(sin_eps, a_max * 1.02, rho).max(sin_eps * (1.0 + 1e-9));
    let mut n = 0;
    for _pass in 1..3 {
        let Some(corners) = lens_corners(&chord, s) else {
            return (out, 0);
        };
        n = 0;
        let mut a_max = 0.0f64;
        for c in corners {
            let n0 = c.normalize();
            let Some(at) = corner_at(&n0, p, q, rbt) else {
                return (out, 0);
            };
            let a = frobenius(&at);
            a_max = a_max.max(a);
            if valid_norm(&n0, &at, a, p, q, rbt, sin_eps, rho) {
                out[n] = (n0, at);
                n += 1;
            }
        }
        if n == 2 {
            break;
        }
        s = corner_sin(sin_eps, a_max * 1.02, rho).max(s * (1.0 + 1e-9));
    }
    (out, n)
}

/// `Σ_j |c_j| w_j` over the columns `c_j` of `c`: with `|ω| ≤ ρ` (the chart's lemma) and
/// `|d_j| ≤ w_j`, `|ωᵀ c d| = |Σ_j d_j (c_j · ω)| ≤ ρ Σ_j |c_j| w_j`, at most both
/// `ρ Σ_ij |c_ij| w_j` (`|c_j| ≤ Σ_i |c_ij|`) and `ρ ‖c‖_F |w|` (Cauchy-Schwarz).
pub(super) fn column_form(c: &Matrix3<f64>, w: &Vector3<f64>) -> f64 {
    (0..3).map(|j| c.column(j).norm() * w[j]).sum()
}

/// Rows (4) and (5) of `(n₀, At)` for a correspondence of motion data `M = R_B − I`, `t_B`, at
/// the reference baseline `tau_ref = M t_ref + t_B` and box half-widths `w`: `c = At M`
/// multiplies `z = ω (t − t_ref)ᵀ`, and `β = ρ Σ_j |c_j| w_j` ([`column_form`], at most the
/// box form `ρ Σ_ij |c_ij| w_j`, kept as `beta_box`, and the Frobenius form) bounds
/// `|Σ c_ij z_ij|`.
pub(super) fn make_row(
    n0: &Vector3<f64>,
    at: &Matrix3<f64>,
    m: &Matrix3<f64>,
    tb: &Vector3<f64>,
    tau_ref: &Vector3<f64>,
    w: &Vector3<f64>,
    rho: f64,
) -> Row {
    let c = at * m;
    let (beta_box, beta) = product_bounds(&c, w, rho);
    Row {
        beta_box,
        a_t: m.transpose() * n0,
        a_w: at * tau_ref,
        c,
        beta,
        b: -n0.dot(tb),
        at_tb: at * tb,
    }
}

/// The bounds of a row's products `ω · c (t − t_ref)` over `|ω| ≤ ρ` and the box of
/// half-widths `w`: `(ρ Σ_ij |c_ij| w_j, β)`, the box form (the most `Σ c_ij z_ij` reaches in
/// the box of `z`) and `β`, the column form, which is at most the box and Frobenius forms
/// (`|c_j| ≤ Σ_i |c_ij|`; Cauchy-Schwarz), so it alone is `β`.
pub(super) fn product_bounds(c: &Matrix3<f64>, w: &Vector3<f64>, rho: f64) -> (f64, f64) {
    let mut beta = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            beta += c[(i, j)].abs() * w[j];
        }
    }
    (rho * beta, rho * column_form(c, w))
}

impl Row {
    /// The same corner row (the same `n₀`, `At`) on the box of centre `t_ref` and half-widths
    /// `w`: the box enters only `a_w` and the products' bounds (`β`, `beta_box`), as in
    /// [`make_row`].
    pub(super) fn rebox(&mut self, t_ref: &Vector3<f64>, w: &Vector3<f64>, rho: f64) {
        (self.beta_box, self.beta) = product_bounds(&self.c, w, rho);
        self.a_w = self.c * t_ref + self.at_tb;
    }

    /// The value of row (5) at `(t, ω, z)`, or of row (4) at `(t, ω)` (robot units).
    pub(super) fn value(
        &self,
        t: &Vector3<f64>,
        om: &Vector3<f64>,
        z: &Matrix3<f64>,
        lifted: bool,
    ) -> f64 {
        let v = self.a_t.dot(t) + self.a_w.dot(om) - self.b;
        if lifted {
            v + self.c.component_mul(z).sum()
        } else {
            v - self.beta
        }
    }
}
