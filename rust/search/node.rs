//! The records of the search's open cubes ([`Node`], 240 bytes each, with its translation
//! box packed to single precision, [`PackedBox`]) and of the candidates for `U` ([`Pending`]),
//! and the prefix minima of their bounds (the anytime bound in O(1), ALGORITHM.md §4).

use crate::feasibility::Hints;
use crate::second_order;
use crate::so3::Cube;
use nalgebra::Matrix3;

/// A candidate for `U` from a feasible cube: its centre rotation, the test's witness and the
/// step of the polish.
pub(super) struct Pending {
    pub(super) rotation: Matrix3<f64>,
    pub(super) warm: Option<[f64; 3]>,
    pub(super) step: f64,
}

/// An open cube of the search and what its ancestors' tests hand down to it (240 bytes, the
/// record that [`crate::Options::max_open_cubes`] budgets).
#[derive(Clone, Copy, Debug)]
pub(super) struct Node {
    pub(super) cube: Cube,
    pub(super) depth: u32,
    /// A translation that was feasible for the parent (tried first).
    pub(super) warm: Option<[f64; 3]>,
    /// The correspondences whose lenses the parent's test cut last (separated first).
    pub(super) hints: Hints,
    /// The bound proven for the cube, radians: the largest `ε` at which the test of the cube or
    /// of an ancestor was infeasible (0 if none was): no rotation of the cube has `E < lb`.
    pub(super) lb: f64,
    /// Its parent's number (the count of cubes visited before it; an initial cube: its own
    /// grid index from `u32::MAX` down): siblings share it ([`super::cube_test::SIBLING_HINTS`]).
    pub(super) family: u32,
    /// The translation box of the parent's second-order test (tightened where it kept the
    /// parent): it holds every `t` of a rotation of the parent, a superset of this cube, with
    /// error at most the parent's threshold, at least this cube's, so it is valid here.
    pub(super) tbox: PackedBox,
    /// Wall seconds of the parent's test (0 for an initial cube): the predicted cost of this
    /// one's, which orders the batch's work ([`super::pipeline::longest_first`]) and nothing else.
    pub(super) cost: f32,
}

/// A [`second_order::TranslationBox`] in single precision, rounded outwards (so it holds
/// whatever the box held), for the open-cube records; NaN sides for none.
#[derive(Clone, Copy, Debug)]
pub(super) struct PackedBox {
    pub(super) lo: [f32; 3],
    pub(super) hi: [f32; 3],
}

impl PackedBox {
    pub(super) const NONE: PackedBox = PackedBox {
        lo: [f32::NAN; 3],
        hi: [f32::NAN; 3],
    };

    #[inline]
    pub(super) fn pack(b: Option<&second_order::TranslationBox>) -> PackedBox {
        let Some(b) = b else {
            return PackedBox::NONE;
        };
        let down = |x: f64| {
            let f = x as f32;
            if f as f64 > x {
                f.next_down()
            } else {
                f
            }
        };
        let up = |x: f64| {
            let f = x as f32;
            if (f as f64) < x {
                f.next_up()
            } else {
                f
            }
        };
        PackedBox {
            lo: b.lo.map(down),
            hi: b.hi.map(up),
        }
    }

    #[inline]
    pub(super) fn unpack(&self) -> Option<second_order::TranslationBox> {
        (!self.lo[0].is_nan()).then(|| second_order::TranslationBox {
            lo: self.lo.map(f64::from),
            hi: self.hi.map(f64::from),
        })
    }
}

impl Node {
    /// A seed for the LP's random order that depends on the cube alone (not on the schedule).
    #[inline]
    pub(super) fn lp_seed(&self, seed: u64) -> u64 {
        let mut h = seed ^ 0xD6E8_FEB8_6659_FD93;
        for v in self
            .cube
            .centre
            .iter()
            .chain(std::iter::once(&self.cube.half_side))
        {
            h = (h ^ v.to_bits())
                .wrapping_mul(0x100_0000_01B3)
                .rotate_left(29);
        }
        h
    }
}

/// `m[i]` = the least bound of `nodes[..=i]`.
pub(super) fn prefix_min(nodes: &[Node]) -> Vec<f64> {
    nodes
        .iter()
        .scan(f64::INFINITY, |m, n| {
            *m = m.min(n.lb);
            Some(*m)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The memory budget of [`crate::Options::max_open_cubes`] assumes 240 bytes per open cube
    /// (its record).
    #[test]
    fn open_cube_record_fits_the_budget() {
        let size = std::mem::size_of::<Node>();
        eprintln!("open cube record: {size} bytes");
        assert!(size <= 240, "{size} bytes");
    }

    /// A packed translation box holds whatever the box held (rounded outwards to single
    /// precision), and no box packs to none.
    #[test]
    fn packed_boxes_round_outwards() {
        let mut rng = crate::testutil::Rng::new(7);
        assert!(PackedBox::pack(None).unpack().is_none());
        for trial in 0..20_000 {
            let scale = [1e-9, 1e-3, 1.0, 37.0, 1e4][trial % 5];
            let a: [f64; 3] = std::array::from_fn(|_| rng.uniform(-1.0, 1.0) * scale);
            let b: [f64; 3] = std::array::from_fn(|i| a[i] + rng.uniform(0.0, 1.0) * scale);
            let exact = second_order::TranslationBox { lo: a, hi: b };
            let packed = PackedBox::pack(Some(&exact)).unpack().expect("a box");
            for i in 0..3 {
                assert!(
                    packed.lo[i] <= a[i] && packed.hi[i] >= b[i],
                    "trial {trial}"
                );
                assert!(packed.lo[i] >= a[i] - 1e-6 * scale.max(a[i].abs()));
            }
        }
    }
}
