//! Solver options: plain data, validated by [`Options::check`], defaults documented per field.

use crate::solution::Progress;
use std::fmt;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// A progress callback: called from the thread that runs the search, between batches of cubes.
pub type ProgressFn = Arc<dyn Fn(&Progress) + Send + Sync>;

/// Options of [`crate::solve`].
#[derive(Clone)]
pub struct Options {
    /// Relative tolerance on `E`: the search is done when `U − L ≤ max(abs_tol, rel_tol · U)`.
    /// Unitless, default `1e-3`.
    pub rel_tol: f64,
    /// Absolute tolerance on `E`, radians. Default `1e-9`.
    pub abs_tol: f64,
    /// `t_max`: bound on `|t|_∞` of the hand-eye translation, in the robot's units (§3). The
    /// lower bound is certified for `|t|_∞ ≤ t_max` only. Default `None`: 10 × the largest robot
    /// translation `|t_B|` of any motion.
    pub max_translation: Option<f64>,
    /// Wall-clock limit of the search, seconds. Default `None` (no limit). When it stops the
    /// search, the cubes left open below the bound are bounded one by one for at most a tenth
    /// of it more (at most 5 s) before the answer returns.
    pub time_limit_s: Option<f64>,
    /// Limit on the number of cubes visited. Default `None` (no limit).
    pub node_limit: Option<u64>,
    /// Worker threads; `0` uses every core. Default `0`. The result does not depend on it.
    pub threads: usize,
    /// Seed of the LP's random constraint order. Default `0`.
    pub seed: u64,
    /// Cubes are not split below this half-side, radians; such cubes that stay feasible lower the
    /// bound (§4) and are counted in the stats. Default `1e-9`.
    pub min_half_side: f64,
    /// Infeasibility margin of the LP (§6): a cube is discarded only when no `t` satisfies every
    /// constraint to within `lp_margin × scale` (scale = largest `|t_B|`). Unitless, default `1e-9`.
    pub lp_margin: f64,
    /// Polish the incumbent rotation by a local pattern search (§4 speed levers). Default `true`.
    pub polish: bool,
    /// Without a prior rotation, estimate one from per-motion essential matrices (§5).
    /// Default `true`.
    pub sfm_seed: bool,
    /// Decision mode, radians: "is there a transform with `E ≤ target_error`?". The search stops
    /// as soon as it finds one (status `target_reached`), and discards cubes at
    /// `ε = target_error`, so a search that empties its frontier without reaching the target
    /// certifies `L = target_error` (status `target_unreachable`), much sooner than the optimum
    /// would be certified when the target is well below it. Used by the outlier rounds (each asks whether a set of
    /// correspondences can all be inliers). Default `None` (optimise).
    pub target_error: Option<f64>,
    /// Most cutting-plane rounds per feasibility test before a cube is kept as feasible.
    /// Default `50`.
    pub max_cut_rounds: usize,
    /// Kept cubes of at most this half-side (radians) also get the second-order test
    /// ([`crate::second_order`]), which prunes where the first-order one cannot; `0` turns it
    /// off (the plain search of ALGORITHM.md §3–§4). Default `0.03`. On problems of at most
    /// `second_order_prefilter` correspondences a quarter of it is used (two levels finer,
    /// where the test pays there; see `SMALL_SECOND_ORDER_DIVISOR` in `search/cube_test.rs`).
    pub second_order_half_side: f64,
    /// Where the second-order test keeps a cube, test it again with the products `ω_i t_j` as
    /// shared LP unknowns (sixteen instead of seven; [`crate::second_order`]): fewer cubes, more
    /// time per cube. Default `false`.
    pub second_order_lifted: bool,
    /// Most correspondences (a count) a second-order test uses: on larger problems, those whose
    /// first-order lenses are nearest to cutting the cube's witness (a subset keeps the test
    /// valid, only weaker). Default `16_384` (every correspondence of the shared real sets:
    /// measured on kuka_1 at `--tol 1e-2`, all 13,804 certify in 154,148 cubes and 163 s, 1024
    /// of them in 180,556 cubes and 176 s).
    pub second_order_max_correspondences: usize,
    /// On problems of more correspondences than this, a second-order test first runs over
    /// this many (those nearest to cutting the witness, a valid weaker test, and its
    /// translation box), and the full test only where that keeps the cube; on problems of at
    /// least 8 times as many, a middle tier over 4 times as many comes between (see
    /// `MID_FACTOR` in `search/cube_test.rs`). Default `256` (measured on kuka_1 at `--tol 1e-3`, 1 thread,
    /// with the middle tier: `L ≥ 0.9 E` after 11.3-12.3 s with 256, 15.7 s with 512, 16.1 s
    /// with 128; before the middle tier 19.1 s with 1024, 22.2 s with 2048).
    pub second_order_prefilter: usize,
    /// A second-order test that keeps a cube whose translation box is wide tightens the box
    /// over its own rows (six small LPs a pass, bound tightening; [`crate::second_order`]),
    /// tests again on it and hands it to the cube's children: smaller boxes, smaller products
    /// `ω · t`. Default `true`: measured at `--tol 1e-2` (callgrind, 1 thread), README sample
    /// 4.36 -> 3.85 G instructions (81,621 -> 80,581 cubes; with the earlier start of long
    /// searches on small problems that it makes pay, 46,822 cubes, `LONG_SEARCH_CUBES` in
    /// `bnb.rs`), koide_calib_a 21.7 -> 19.7 G (38,413 -> 37,589), kuka_1 2.3-3.5 -> 2.1-2.3 s
    /// on 2 threads (176,191 -> 175,023 cubes), CS_synthetic_1/2/3 +0.8 / +0.9 / +1.2%, the
    /// golden cases (at 0.1) -3.5 / +0.9 / +0.9%.
    pub second_order_tighten: bool,
    /// Cubes of more than this half-side (radians) get the first-order test over a fixed
    /// subset of at most `coarse_max_correspondences` correspondences (every k-th) instead of
    /// all of them: fewer constraints, so a valid (weaker) test, about N/k times cheaper where
    /// a large problem spends its time on coarse cubes that no first-order test can prove
    /// much about; finer cubes get the full test. Default `0.03`.
    pub coarse_half_side: f64,
    /// Most correspondences of the coarse test (see `coarse_half_side`); a problem with no more
    /// than 3 times this many is tested in full at every level (`COARSE_REGIME_FACTOR` in
    /// `rust/search/coarse.rs`: the subset at most a third of the problem). On larger problems
    /// every cube gets the subset's test first, and the full test only where the subset keeps
    /// it (and it is of at most `coarse_half_side`). Default `256` (was 2048, before the siblings' hints and
    /// the second-order tiers: then a 2048 subset kept 90 % of the cubes it tested, at about 16
    /// times the cost of 128; measured at 256 against 2048, 1 thread, `--tol 1e-2`, alternated
    /// runs: kuka_1 1.52x faster (202,492 cubes against 174,335; 1.47x at `1e-3`),
    /// koide_calib_a 1.31x, CS_synthetic_2 / 3 1.14x / 1.26x, CS_synthetic_1 0.98x; the
    /// unshared kuka_3 / koide calib_b 1.41x / 1.76x, kuka_2 at `1e-3` (2 threads) 1.17x, its
    /// `L ≥ 0.9 E` after 6.1 s instead of 8.8 s; instructions kuka_1 37.9 -> 22.2 G, 512: 26.1 G,
    /// 128 (one tier): 18.8 G but the README sample (180) then 53,773 cubes against 46,798).
    pub coarse_max_correspondences: usize,
    /// Most correspondences (a count) of a smaller subset (every k-th) tested first on
    /// problems of more than this many: before the coarse subset on problems of more than 3
    /// times `coarse_max_correspondences` (`coarse_regime`), before the full test on the others (which are still
    /// tested in full at every level: a subset that is infeasible only prunes sooner). Most
    /// cubes are pruned by a few lenses, found as well among fewer; `≥
    /// coarse_max_correspondences` turns it off. Default `128` (measured on kuka_1, 1 thread: the 106k cubes of depth 4
    /// took 6.6 s with the 2048 subset alone, 2.5 s with 256 first; with 128 and a
    /// `second_order_prefilter` of 512, `L ≥ 0.9 E` at `--tol 1e-3` comes 15% sooner than
    /// with 256 and 1024, 16.1-16.5 s against 18.7-20.0 s, 2 threads on a loaded machine).
    pub coarse_first_correspondences: usize,
    /// Most open cubes (a count) before the search takes the newest children first
    /// (depth-first) instead of finishing the level breadth-first; bounds the memory of a long
    /// search (240 bytes per open cube, at most twice that with the vectors' spare capacity).
    /// Default `1_048_576` (about 0.25 GB, about 0.5 GB with the spare capacity).
    pub max_open_cubes: usize,
    /// Progress callback, about every `progress_interval_s` seconds. Default `None`.
    pub progress: Option<ProgressFn>,
    /// Seconds between progress calls. Default `0.2`.
    pub progress_interval_s: f64,
    /// Set to `true` from anywhere to stop the search; it returns the best answer so far with
    /// status `Cancelled`. Default `None`.
    pub cancel: Option<Arc<AtomicBool>>,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            rel_tol: 1e-3,
            abs_tol: 1e-9,
            max_translation: None,
            time_limit_s: None,
            node_limit: None,
            threads: 0,
            seed: 0,
            min_half_side: 1e-9,
            lp_margin: 1e-9,
            polish: true,
            sfm_seed: true,
            target_error: None,
            max_cut_rounds: 50,
            second_order_half_side: 0.03,
            second_order_lifted: false,
            second_order_max_correspondences: 16_384,
            second_order_prefilter: 256,
            second_order_tighten: true,
            coarse_half_side: 0.03,
            coarse_max_correspondences: 256,
            coarse_first_correspondences: 128,
            max_open_cubes: 1 << 20,
            progress: None,
            progress_interval_s: 0.2,
            cancel: None,
        }
    }
}

impl fmt::Debug for Options {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Options")
            .field("rel_tol", &self.rel_tol)
            .field("abs_tol", &self.abs_tol)
            .field("max_translation", &self.max_translation)
            .field("time_limit_s", &self.time_limit_s)
            .field("node_limit", &self.node_limit)
            .field("threads", &self.threads)
            .field("seed", &self.seed)
            .field("min_half_side", &self.min_half_side)
            .field("lp_margin", &self.lp_margin)
            .field("polish", &self.polish)
            .field("sfm_seed", &self.sfm_seed)
            .field("target_error", &self.target_error)
            .field("max_cut_rounds", &self.max_cut_rounds)
            .field("second_order_half_side", &self.second_order_half_side)
            .field("second_order_lifted", &self.second_order_lifted)
            .field(
                "second_order_max_correspondences",
                &self.second_order_max_correspondences,
            )
            .field("second_order_prefilter", &self.second_order_prefilter)
            .field("second_order_tighten", &self.second_order_tighten)
            .field("coarse_half_side", &self.coarse_half_side)
            .field(
                "coarse_max_correspondences",
                &self.coarse_max_correspondences,
            )
            .field(
                "coarse_first_correspondences",
                &self.coarse_first_correspondences,
            )
            .field("max_open_cubes", &self.max_open_cubes)
            .field("progress", &self.progress.is_some())
            .field("progress_interval_s", &self.progress_interval_s)
            .field("cancel", &self.cancel.is_some())
            .finish()
    }
}

/// An invalid option: the message names the field and the value.
#[derive(Clone, Debug, PartialEq)]
pub struct OptionsError(pub String);

impl fmt::Display for OptionsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for OptionsError {}

impl Options {
    /// Validates every field (COLMAP's `Check()`).
    pub fn check(&self) -> Result<(), OptionsError> {
        let bad = |name: &str, v: f64, want: &str| {
            Err(OptionsError(format!("option {name} = {v}: must be {want}")))
        };
        if !(self.rel_tol.is_finite() && self.rel_tol >= 0.0 && self.rel_tol < 1.0) {
            return bad("rel_tol", self.rel_tol, "in [0, 1)");
        }
        if !(self.abs_tol.is_finite() && self.abs_tol >= 0.0) {
            return bad("abs_tol", self.abs_tol, "finite and >= 0");
        }
        if self.rel_tol == 0.0 && self.abs_tol == 0.0 {
            return Err(OptionsError(
                "options rel_tol and abs_tol are both 0: the search could not end".into(),
            ));
        }
        if let Some(t) = self.max_translation {
            if !(t.is_finite() && t > 0.0) {
                return bad("max_translation", t, "finite and > 0");
            }
        }
        if let Some(t) = self.time_limit_s {
            if !(t.is_finite() && t > 0.0) {
                return bad("time_limit_s", t, "finite and > 0");
            }
        }
        if let Some(t) = self.target_error {
            if !(t.is_finite() && t >= 0.0) {
                return bad("target_error", t, "finite and >= 0");
            }
        }
        if self.node_limit == Some(0) {
            return Err(OptionsError("option node_limit = 0: must be >= 1".into()));
        }
        if !(self.min_half_side.is_finite() && self.min_half_side > 0.0) {
            return bad("min_half_side", self.min_half_side, "finite and > 0");
        }
        if !(self.lp_margin.is_finite() && self.lp_margin > 0.0 && self.lp_margin < 1e-3) {
            return bad("lp_margin", self.lp_margin, "in (0, 1e-3)");
        }
        if !(self.second_order_half_side.is_finite() && self.second_order_half_side >= 0.0) {
            return bad(
                "second_order_half_side",
                self.second_order_half_side,
                "finite and >= 0",
            );
        }
        if self.second_order_max_correspondences == 0 {
            return Err(OptionsError(
                "option second_order_max_correspondences = 0: must be >= 1".into(),
            ));
        }
        if self.second_order_prefilter == 0 {
            return Err(OptionsError(
                "option second_order_prefilter = 0: must be >= 1".into(),
            ));
        }
        if !(self.coarse_half_side.is_finite() && self.coarse_half_side >= 0.0) {
            return bad("coarse_half_side", self.coarse_half_side, "finite and >= 0");
        }
        if self.coarse_max_correspondences == 0 {
            return Err(OptionsError(
                "option coarse_max_correspondences = 0: must be >= 1".into(),
            ));
        }
        if self.coarse_first_correspondences == 0 {
            return Err(OptionsError(
                "option coarse_first_correspondences = 0: must be >= 1".into(),
            ));
        }
        if self.max_open_cubes == 0 {
            return Err(OptionsError(
                "option max_open_cubes = 0: must be >= 1".into(),
            ));
        }
        if self.max_cut_rounds == 0 {
            return Err(OptionsError(
                "option max_cut_rounds = 0: must be >= 1".into(),
            ));
        }
        if !(self.progress_interval_s.is_finite() && self.progress_interval_s > 0.0) {
            return bad(
                "progress_interval_s",
                self.progress_interval_s,
                "finite and > 0",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_are_named() {
        assert!(Options::default().check().is_ok());
        let o = Options {
            rel_tol: -1.0,
            ..Default::default()
        };
        assert!(o.check().unwrap_err().0.contains("rel_tol"));
        let o = Options {
            max_translation: Some(0.0),
            ..Default::default()
        };
        assert!(o.check().unwrap_err().0.contains("max_translation"));
        let o = Options {
            rel_tol: 0.0,
            abs_tol: 0.0,
            ..Default::default()
        };
        assert!(o.check().is_err());
        let o = Options {
            time_limit_s: Some(f64::NAN),
            ..Default::default()
        };
        assert!(o.check().unwrap_err().0.contains("time_limit_s"));
        for (o, name) in [
            (
                Options {
                    second_order_prefilter: 0,
                    ..Default::default()
                },
                "second_order_prefilter",
            ),
            (
                Options {
                    max_open_cubes: 0,
                    ..Default::default()
                },
                "max_open_cubes",
            ),
            (
                Options {
                    coarse_half_side: -1.0,
                    ..Default::default()
                },
                "coarse_half_side",
            ),
            (
                Options {
                    coarse_max_correspondences: 0,
                    ..Default::default()
                },
                "coarse_max_correspondences",
            ),
            (
                Options {
                    coarse_first_correspondences: 0,
                    ..Default::default()
                },
                "coarse_first_correspondences",
            ),
        ] {
            assert!(o.check().unwrap_err().0.contains(name), "{name}");
        }
    }
}
