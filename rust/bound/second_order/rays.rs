//! Which correspondences a second-order test uses, and their centre rays `p = R_c x_i`,
//! `q = R_B R_c x_j` ([`SecondOrder::rays`]): all of them, the subset the caller chose
//! ([`SecondOrder::choose`]), or those whose first-order lenses are nearest to cutting the
//! cube's witness. Any subset only drops rows, so every test on it stays valid.

use super::{Corr, RaysKey, Row, Scratch, SecondOrder};
use crate::lens::{Lens, LensAngle};
use crate::so3::normalize_near_unit;
use nalgebra::{Matrix3, Vector3};

impl<'a> SecondOrder<'a> {
    /// The centre rays `p`, `q` of the correspondences at `rotation`: of all of them, or where
    /// there are more than [`SecondOrder::max_correspondences`], of that many whose lenses at
    /// `alpha` are nearest to cutting `witness` (the largest residuals there, the lenses that
    /// decide the test). Leaving correspondences out only drops constraints, so every test on
    /// the subset is still valid.
    pub(super) fn rays(
        &self,
        rotation: &Matrix3<f64>,
        alpha: f64,
        witness: &[f64; 3],
        s: &mut Scratch,
    ) {
        let rotation_bits = std::array::from_fn(|i| rotation[i].to_bits());
        let keep = self.max_correspondences;
        // A subset chosen by the caller for these tests and this rotation
        // ([`SecondOrder::choose`]): the same for every test of the cube, whatever its angle
        // and start.
        let preset = s.chosen_for == Some((self.id, rotation_bits));
        // The translation box and the test of a cube ask for the same rays: computed once.
        let key = RaysKey {
            id: self.id,
            rotation: rotation_bits,
            alpha: if preset { 0 } else { alpha.to_bits() },
            witness: if preset {
                [0; 3]
            } else {
                witness.map(f64::to_bits)
            },
            keep,
        };
        if s.rays_key == Some(key) {
            return;
        }
        s.rays_key = Some(key);
        if preset {
            s.rb_r.clear();
            s.rb_r
                .extend(self.problem.motions.iter().map(|m| m.rotation * rotation));
            s.corrs.clear();
            for &k in &s.chosen {
                let c = &self.problem.correspondences[k];
                s.corrs.push(Corr {
                    p: rotation * c.ray_i,
                    q: normalize_near_unit(&(s.rb_r[c.motion] * c.ray_j)),
                    motion: c.motion,
                    k: k as u32,
                    corners: [Row::default(); 2],
                    n_corners: 0,
                });
            }
            return;
        }
        s.corrs.clear();
        // q = R_B R x_j with R_B R formed once per motion.
        s.rb_r.clear();
        s.rb_r
            .extend(self.problem.motions.iter().map(|m| m.rotation * rotation));
        let corr = |k: usize, rb_r: &[Matrix3<f64>]| {
            let c = &self.problem.correspondences[k];
            Corr {
                p: rotation * c.ray_i,
                q: normalize_near_unit(&(rb_r[c.motion] * c.ray_j)),
                motion: c.motion,
                k: k as u32,
                corners: [Row::default(); 2],
                n_corners: 0,
            }
        };
        let n = self.problem.correspondences.len();
        let keep = self.max_correspondences;
        if n <= keep || alpha >= std::f64::consts::FRAC_PI_2 {
            s.corrs.extend((0..n).map(|k| corr(k, &s.rb_r)));
            return;
        }
        // Scored first (the rays alone), the records built for the kept ones only.
        let angle = LensAngle::new(alpha);
        let t = Vector3::from(*witness);
        self.motions.baselines_at(&t, &mut s.taus);
        s.scored.clear();
        let (taus, rb_r) = (&s.taus, &s.rb_r);
        s.scored.extend(
            self.problem
                .correspondences
                .iter()
                .enumerate()
                .map(|(k, c)| {
                    let p = rotation * c.ray_i;
                    let q = normalize_near_unit(&(rb_r[c.motion] * c.ray_j));
                    let v = Lens::with_angle(&p, &q, &angle)
                        .map_or(f64::NEG_INFINITY, |l| l.support_value(&taus[c.motion]));
                    (v, k)
                }),
        );
        let scored = &mut s.scored;
        scored.select_nth_unstable_by(keep, |a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        scored.truncate(keep);
        scored.sort_unstable_by_key(|&(_, k)| k);
        let (scored, rb_r) = (&s.scored, &s.rb_r);
        s.corrs.extend(scored.iter().map(|&(_, k)| corr(k, rb_r)));
    }

    /// Sets the subset of at most [`SecondOrder::max_correspondences`] correspondences that
    /// these tests use for the cube of centre `rotation`: those of the largest scores of
    /// `scored` (`(score, correspondence)`, e.g. the first-order lens residuals at the cube's
    /// witness: the lenses nearest to cutting it). Any subset keeps every test valid (fewer
    /// rows, a weaker relaxation); this one saves the tests their own scoring of every
    /// correspondence (one support value each).
    pub fn choose(
        &self,
        rotation: &Matrix3<f64>,
        scored: impl Iterator<Item = (f64, usize)>,
        s: &mut Scratch,
    ) {
        let keep = self.max_correspondences;
        let n = self.problem.correspondences.len();
        s.scored.clear();
        s.scored.extend(scored.filter(|&(_, k)| k < n));
        if s.scored.len() > keep {
            s.scored
                .select_nth_unstable_by(keep, |a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            s.scored.truncate(keep);
        }
        s.chosen.clear();
        s.chosen.extend(s.scored.iter().map(|&(_, k)| k));
        s.chosen.sort_unstable();
        s.chosen.dedup();
        s.chosen_for = Some((self.id, std::array::from_fn(|i| rotation[i].to_bits())));
        s.rays_key = None;
    }

    /// Sets the correspondences whose corner rows start the LPs of the next
    /// [`SecondOrder::translation_box`] (e.g. those whose lenses the cube's first-order test
    /// cut last, [`crate::feasibility::Scratch::hints`]): its working set begins with their
    /// rows instead of none. Any rows of the box's LP are valid, so the box stays valid; it
    /// only saves cutting-plane rounds.
    pub fn seed_box(&self, correspondences: &[u32], s: &mut Scratch) {
        s.box_seed.clear();
        s.box_seed.extend_from_slice(correspondences);
        s.box_seed.sort_unstable();
        s.box_seed.dedup();
    }
}
