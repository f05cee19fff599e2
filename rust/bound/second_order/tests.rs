//! Property tests of the second-order test (ALGORITHM.md §7): the chart's remainder, the
//! validity of the moving rows over the whole ball, the corners' closed forms, and random
//! cubes holding a solution that no test, box or chosen subset may prune.

use super::rows::{corner_norm, corner_sin, frobenius, lens_corners, make_row, Chord};
use super::*;
use crate::error::{correspondence_error, max_error};
use crate::lens::Lens;
use crate::so3::{exp, log, skew, Cube};
use crate::testutil::Rng;

/// A correspondence of motion `(rb, tb)` at translation `t`: rays of a point, turned a
/// little so that the error is positive; returns `(b, c, tau, e)`.
fn draw(
    rng: &mut Rng,
    rb: &Matrix3<f64>,
    tb: &Vector3<f64>,
    t: &Vector3<f64>,
    turn: f64,
) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>, f64) {
    let tau = (rb - Matrix3::identity()) * t + tb;
    let x = rng.unit_vector() * rng.uniform(0.3, 5.0);
    let b = (x.normalize() + rng.unit_vector() * rng.uniform(0.0, turn)).normalize();
    let c = ((x - tau).normalize() + rng.unit_vector() * rng.uniform(0.0, turn)).normalize();
    let e = correspondence_error(&b, &c, &tau);
    (b, c, tau, e)
}

/// The remainder (1) of the module comment.
#[test]
fn exp_remainder_is_at_most_half_the_squared_angle() {
    let mut rng = Rng::new(90);
    for _ in 0..100000 {
        let w = rng.unit_vector() * rng.uniform(0.0, 3.0);
        let v = rng.unit_vector();
        let r = exp(&w) * v - v - w.cross(&v);
        assert!(r.norm() <= 0.5 * w.norm_squared() * (1.0 + 1e-12) + 1e-15);
    }
}

/// Validity of the moving rows, ALGORITHM.md §7 style: for 10⁵ random correspondences with
/// known exact error `e` at a rotation `ω` (`|ω| ≤ ρ`) away from the centre, every row that
/// [`valid`] accepts — the corner rows of the search, and rows of the other choices
/// `At = [n₀]×`, `R_Bᵀ [n₀]×` at support points near the arcs (the lemma holds for any
/// `At`) — in the form (3) and in the linear form (4) over a box around the true `t`,
/// holds at the true `(t, ω)`, and so does the lifted form (5) at `z = ω (t − t_ref)ᵀ`, whose
/// `z` term `β` bounds.
#[test]
fn moving_rows_hold_for_every_rotation_of_the_ball() {
    let mut rng = Rng::new(91);
    let (mut rows, mut corner, mut arc) = (0usize, 0usize, 0usize);
    for trial in 0..100000 {
        let rho = [0.2, 0.05, 0.01, 1e-3, 1e-4][trial % 5];
        let rb = rng.rotation(0.0, 2.0);
        let tb = rng.unit_vector() * rng.uniform(0.0, 1.0);
        let t = rng.unit_vector() * rng.uniform(0.0, 0.5);
        let turn = [0.0, 1e-3, 0.02, 0.1][(trial / 5) % 4];
        let (b, c, tau, e) = draw(&mut rng, &rb, &tb, &t, turn);
        let eps = e;
        let om = rng.unit_vector()
            * if trial % 3 == 0 {
                rho
            } else {
                rng.uniform(0.0, rho)
            };
        let p = exp(&-om) * b;
        let q = (exp(&-(rb * om)) * c).normalize();
        let rbt = rb.transpose();
        let se = eps.sin();
        let mut cands = corner_rows(&p, &q, &rbt, se, rho);
        corner += cands.len();
        let arc_sin = corner_sin(se, 2f64.sqrt(), rho) + 1e-12;
        if arc_sin < 1.0 {
            if let Some(lens) = Lens::new(&p, &q, arc_sin.asin()) {
                let [i1, i2] = lens.in_plane_points();
                let vs = [
                    tau + tau.cross(&om),
                    tau + tau.cross(&(rb * om)),
                    i1 + rng.unit_vector() * 0.1,
                    i2 + rng.unit_vector() * 0.1,
                ];
                for v in vs {
                    let n0 = lens.support(&v).1.normalize();
                    for at in [skew(&n0), rbt * skew(&n0)] {
                        if valid(&n0, &at, &p, &q, &rbt, se, rho) {
                            cands.push((n0, at));
                            arc += 1;
                        }
                    }
                }
            }
        }
        let m = rb - Matrix3::identity();
        let w = Vector3::from_fn(|_, _| rng.uniform(0.0, 0.2));
        let t_ref = t + Vector3::from_fn(|i, _| rng.uniform(-w[i], w[i]));
        let tau_ref = m * t_ref + tb;
        for (n0, at) in cands {
            let scale = 1e-12 * (1.0 + tau.norm());
            let v3 = n0.dot(&tau) + om.dot(&(at * tau));
            assert!(v3 <= scale, "trial {trial}: row (3) violated by {v3}");
            let r = make_row(&n0, &at, &m, &tb, &tau_ref, &w, rho);
            let v4 = r.value(&t, &om, &Matrix3::zeros(), false);
            assert!(v4 <= scale, "trial {trial}: row (4) violated by {v4}");
            let z = om * (t - t_ref).transpose();
            let v5 = r.value(&t, &om, &z, true);
            assert!(v5 <= scale, "trial {trial}: row (5) violated by {v5}");
            assert!(r.c.component_mul(&z).sum().abs() <= r.beta * (1.0 + 1e-12) + 1e-15);
            rows += 1;
        }
    }
    eprintln!("{rows} rows checked ({corner} corner, {arc} arc support)");
    assert!(corner > 50000 && arc > 20000, "{corner} corner, {arc} arc");
}

/// The closed forms of the corner construction: `At` maps `p`, `q`, `n₀` as stated,
/// `‖At‖_F` matches the matrix, and the corners from `sin θ` are those of [`Lens`].
#[test]
fn corner_closed_forms_match_their_definitions() {
    let mut rng = Rng::new(93);
    let mut checked = 0;
    for _ in 0..20000 {
        let rb = rng.rotation(0.0, 2.0);
        let rbt = rb.transpose();
        let p = rng.unit_vector();
        let q = rng.unit_vector();
        let theta = rng.uniform(0.0, 0.3);
        let Some(lens) = Lens::new(&p, &q, theta) else {
            assert!(
                lens_corners(&Chord::new(&p, &q), theta.sin()).is_none()
                    || angle_gap(&p, &q, theta)
            );
            continue;
        };
        let (Some(k), Some(c)) = (lens.corners, lens_corners(&Chord::new(&p, &q), theta.sin()))
        else {
            continue;
        };
        for i in 0..2 {
            assert!((k[i] - c[i]).norm() <= 1e-12, "{:?} vs {:?}", k[i], c[i]);
            let n0 = c[i].normalize();
            let Some(at) = corner_at(&n0, &p, &q, &rbt) else {
                continue;
            };
            let a = frobenius(&at);
            let tol = 1e-9 * (1.0 + a);
            assert!((at * p - n0.cross(&p)).norm() <= tol);
            assert!((at * q - rbt * n0.cross(&q)).norm() <= tol);
            assert!((at * n0).norm() <= tol);
            let an = corner_norm(&n0, &p, &q, &rbt).unwrap();
            assert!((an - a).abs() <= tol, "{an} vs {a}");
            checked += 1;
        }
    }
    assert!(checked > 20000, "{checked}");
}

/// Whether the lens of `p`, `q` at `theta` is at its emptiness limit (to rounding).
fn angle_gap(p: &Vector3<f64>, q: &Vector3<f64>, theta: f64) -> bool {
    (crate::lens::angle_between(p, q) - 2.0 * theta).abs() < 1e-9
}

/// A small problem whose correspondences all have error at most `e` at `(rot, t)`.
/// With `skew`, the robot rotations are orthonormal only to about `5·10⁻⁷` (as
/// [`Problem::new`] admits).
fn problem_at(rng: &mut Rng, rot: &Matrix3<f64>, t: &Vector3<f64>, skew: bool) -> (Problem, f64) {
    let mut motions = Vec::new();
    let mut corrs = Vec::new();
    for k in 0..3 {
        let mut rb = rng.rotation(0.2, 1.5);
        if skew {
            rb += Matrix3::from_fn(|_, _| rng.uniform(-1e-7, 1e-7));
            assert!((rb.transpose() * rb - Matrix3::identity()).norm() < 1e-6);
        }
        let tb = rng.unit_vector() * rng.uniform(0.1, 1.0);
        motions.push(crate::problem::Motion {
            rotation: rb,
            translation: tb,
        });
        for _ in 0..6 {
            let (b, c, _, _) = draw(rng, &rb, &tb, t, 0.01);
            corrs.push(crate::problem::Correspondence {
                ray_i: rot.transpose() * b,
                ray_j: rot.transpose() * (rb.transpose() * c),
                motion: k,
            });
        }
    }
    let problem = Problem {
        motions,
        correspondences: corrs,
        prior_rotation: None,
    };
    let e = max_error(&problem, rot, t);
    (problem, e)
}

/// The whole test is valid (with and without the lifted LP, on all correspondences and on a
/// subset, with robot rotations orthonormal to rounding and to 10⁻⁷): for random cubes,
/// rotations
/// inside them and problems with every error at most `E(R, t)`, the translation box holds
/// `t` and the test at
/// `ε = E(R, t)` never proves the cube infeasible; at half that `ε` it does prune (the
/// test is not vacuous).
/// A random cube of half-side 0.02, 3e-3, 1e-3 or 1e-4 (by `trial`), a rotation inside it
/// and a translation of at most 0.5: the half-side, the cube, the rotation and `t`.
fn cube_holding(rng: &mut Rng, trial: usize) -> (f64, Cube, Matrix3<f64>, Vector3<f64>) {
    let sigma = [0.02, 3e-3, 1e-3, 1e-4][trial % 4];
    let cube = Cube {
        centre: std::array::from_fn(|_| rng.uniform(-1.5, 1.5)),
        half_side: sigma,
    };
    let r = Vector3::from(cube.centre) + Vector3::from_fn(|_, _| rng.uniform(-sigma, sigma));
    let rot = exp(&r);
    let t = rng.unit_vector() * rng.uniform(0.0, 0.5);
    (sigma, cube, rot, t)
}

#[test]
fn second_order_test_keeps_every_cube_that_holds_a_solution() {
    let mut rng = Rng::new(92);
    let (mut kept, mut pruned_low, mut tightened) = (0usize, 0usize, 0usize);
    let mut s = Scratch::default();
    let mut counts = SecondOrderCounts::default();
    for trial in 0..3000 {
        let (sigma, cube, rot, t) = cube_holding(&mut rng, trial);
        let (problem, e) = problem_at(&mut rng, &rot, &t, (trial / 4) % 2 == 1);
        let mut so = SecondOrder::new(&problem, 10.0, 1e-9, 20);
        so.lifted = trial % 2 == 1;
        so.tighten = trial % 5 >= 3;
        if trial % 3 == 2 {
            so.max_correspondences = 8; // a subset of the 18
        }
        let rc = cube.centre_rotation();
        let rho = cube.uncertainty_angle();
        assert!(log(&(rot * rc.transpose())).norm() <= rho + 1e-12);
        let tbox = so.translation_box(&rc, e + rho, &t.into(), &mut s, &mut counts);
        assert!(
            tbox.contains(&t),
            "trial {trial}: box {tbox:?} misses t = {t:?}"
        );
        assert!(
            !so.test(&rc, rho, e, &tbox, &t.into(), &mut s, &mut counts),
            "trial {trial}: a cube holding E = {e} pruned at that ε (σ = {sigma})"
        );
        if let Some(tight) = s.tight {
            assert!(
                tight.contains(&t),
                "trial {trial}: tightened box {tight:?} misses t = {t:?}"
            );
            tightened += 1;
        }
        if so.max_correspondences < problem.correspondences.len() {
            // The prefilter of the search: the full test in the subset's box.
            let mut full = SecondOrder::new(&problem, 10.0, 1e-9, 20);
            full.lifted = so.lifted;
            full.tighten = so.tighten;
            assert!(
                !full.test(&rc, rho, e, &tbox, &t.into(), &mut s, &mut counts),
                "trial {trial}: the full test in the subset's box pruned E = {e}"
            );
        }
        kept += 1;
        pruned_low += so.test(&rc, rho, 0.5 * e, &tbox, &t.into(), &mut s, &mut counts) as usize;
    }
    eprintln!("{kept} kept ({tightened} boxes tightened), {pruned_low} pruned at ε = E/2");
    assert!(pruned_low > 300, "only {pruned_low} pruned at ε = E/2");
    assert!(tightened > 100, "only {tightened} boxes tightened");
}

/// The tests as the search runs them since issue 10 keep every cube that holds a solution:
/// the translation box by cutting planes, the correspondences chosen by
/// [`SecondOrder::choose`] from any scores (here random ones, also out of range and
/// repeated), its subset reused at a lower level, and the lifted LP behind its gate
/// (10⁵ random cubes, rotations inside them and problems with every error at most
/// `E(R, t)`; 0 violations). The box holds `t`, no test prunes at `ε = E`, and the lifted
/// test prunes at least where the plain one does (the gate only skips the lifted LP).
#[test]
fn chosen_subsets_cutting_plane_boxes_and_the_lift_gate_keep_every_solution() {
    let mut rng = Rng::new(1093);
    let (mut pruned_low, mut lifted_more, mut tightened) = (0usize, 0usize, 0usize);
    let mut s = Scratch::default();
    let mut counts = SecondOrderCounts::default();
    let trials = 100_000;
    for trial in 0..trials {
        let (sigma, cube, rot, t) = cube_holding(&mut rng, trial);
        let (problem, e) = problem_at(&mut rng, &rot, &t, trial % 7 == 3);
        let mut so = SecondOrder::new(&problem, 10.0, 1e-9, 20);
        so.max_correspondences = 4 + trial % 15; // 4..18 of the 18
        let rc = cube.centre_rotation();
        let rho = cube.uncertainty_angle();
        let n = problem.correspondences.len();
        let scores: Vec<(f64, usize)> = (0..n + 3)
            .map(|_| {
                (
                    rng.uniform(-1.0, 1.0),
                    (rng.uniform(0.0, (n + 2) as f64)) as usize,
                )
            })
            .collect();
        so.choose(&rc, scores.into_iter(), &mut s);
        let tbox = so.translation_box(&rc, e + rho, &t.into(), &mut s, &mut counts);
        assert!(
            tbox.contains(&t),
            "trial {trial}: box {tbox:?} misses t = {t:?}"
        );
        let start: [f64; 3] = t.into();
        let tighten = trial % 2 == 0;
        let rot_r = log(&rot);
        let query = |eps, lifted| SecondQuery {
            rotation: &rc,
            rho,
            eps,
            tbox: &tbox,
            start: &start,
            lifted,
            tighten,
        };
        for lifted in [false, true] {
            assert!(
                !so.test_lifted(&query(e, lifted), &mut s, &mut counts),
                "trial {trial}: a cube holding E = {e} pruned (σ = {sigma}, lifted {lifted})"
            );
            // A tightened box holds t, and so does the box of a child cube that holds the
            // rotation (the tightened box met with the child's own), whose test keeps it.
            if let Some(tight) = s.tight {
                assert!(
                    tight.contains(&t),
                    "trial {trial}: tightened box {tight:?} misses t = {t:?}"
                );
                tightened += 1;
                let child = cube
                    .children()
                    .into_iter()
                    .find(|c| {
                        let r = Vector3::from(c.centre);
                        (0..3).all(|i| (rot_r[i] - r[i]).abs() <= c.half_side)
                    })
                    .expect("a child holds the rotation");
                let cr = child.centre_rotation();
                let crho = child.uncertainty_angle();
                let own = so.translation_box(&cr, e + crho, &start, &mut s, &mut counts);
                let inherited = own.meet(&tight);
                assert!(inherited.contains(&t), "trial {trial}: child box misses t");
                let q = SecondQuery {
                    rotation: &cr,
                    rho: crho,
                    eps: e,
                    tbox: &inherited,
                    start: &start,
                    lifted,
                    tighten,
                };
                assert!(
                    !so.test_lifted(&q, &mut s, &mut counts),
                    "trial {trial}: the child holding E = {e} pruned in its inherited box"
                );
                if let Some(b) = s.tight {
                    assert!(
                        b.contains(&t),
                        "trial {trial}: child's tightened box misses t"
                    );
                }
            }
        }
        let low = 0.5 * e;
        let plain = so.test_lifted(&query(low, false), &mut s, &mut counts);
        let lifted = so.test_lifted(&query(low, true), &mut s, &mut counts);
        assert!(
            lifted || !plain,
            "trial {trial}: the lifted test kept what the plain pruned"
        );
        pruned_low += plain as usize;
        lifted_more += (lifted && !plain) as usize;
    }
    eprintln!(
        "{trials} kept; at ε = E/2 {pruned_low} pruned, {lifted_more} more lifted; {} by the \
         multipliers of rows (4) on rows (5)",
        counts.lifted_bounds
    );
    assert!(pruned_low > 10_000, "only {pruned_low} pruned at ε = E/2");
    eprintln!("{tightened} boxes tightened");
    assert!(tightened > 5_000, "only {tightened} boxes tightened");
    // The bound of rows (5) from the multipliers of rows (4) ran (and, by the asserts
    // above, never pruned a cube holding a solution).
    assert!(
        counts.lifted_bounds > 100,
        "{} lifted bounds",
        counts.lifted_bounds
    );
}
