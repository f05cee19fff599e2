//! What the developer examples share: the options they read from the environment and the
//! line of search statistics they print.

use bbhec::{Options, Stats};

/// `options` with the second-order settings from the environment: `BBHEC_SECOND_ORDER`
/// (radians, the option `second_order_half_side`; `0` = the plain search) and `BBHEC_LIFTED`
/// (set: `second_order_lifted`), `BBHEC_SO_CORRS` (`second_order_max_correspondences`);
/// `BBHEC_SO_PRE` (`second_order_prefilter`), `BBHEC_TIGHTEN` (`0`: `second_order_tighten`
/// off), `BBHEC_COARSE` (`coarse_half_side`), `BBHEC_COARSE_CORRS`
/// (`coarse_max_correspondences`), `BBHEC_COARSE_FIRST` (`coarse_first_correspondences`); `BBHEC_THREADS` (threads) and `BBHEC_TIME_LIMIT` (seconds)
/// for measuring the real sets.
pub fn with_env(options: Options) -> Options {
    Options {
        threads: std::env::var("BBHEC_THREADS").map_or(options.threads, |v| {
            v.parse().expect("BBHEC_THREADS: a count")
        }),
        time_limit_s: std::env::var("BBHEC_TIME_LIMIT").map_or(options.time_limit_s, |v| {
            Some(v.parse().expect("BBHEC_TIME_LIMIT: seconds"))
        }),
        second_order_half_side: std::env::var("BBHEC_SECOND_ORDER")
            .map_or(options.second_order_half_side, |v| {
                v.parse().expect("BBHEC_SECOND_ORDER: radians")
            }),
        second_order_lifted: options.second_order_lifted
            || std::env::var_os("BBHEC_LIFTED").is_some(),
        second_order_max_correspondences: std::env::var("BBHEC_SO_CORRS")
            .map_or(options.second_order_max_correspondences, |v| {
                v.parse().expect("BBHEC_SO_CORRS: a count")
            }),
        second_order_tighten: match std::env::var("BBHEC_TIGHTEN").as_deref() {
            Ok("0") => false,
            Ok(_) => true,
            Err(_) => options.second_order_tighten,
        },
        second_order_prefilter: std::env::var("BBHEC_SO_PRE")
            .map_or(options.second_order_prefilter, |v| {
                v.parse().expect("BBHEC_SO_PRE: a count")
            }),
        coarse_half_side: std::env::var("BBHEC_COARSE").map_or(options.coarse_half_side, |v| {
            v.parse().expect("BBHEC_COARSE: radians")
        }),
        coarse_first_correspondences: std::env::var("BBHEC_COARSE_FIRST")
            .map_or(options.coarse_first_correspondences, |v| {
                v.parse().expect("BBHEC_COARSE_FIRST: a count")
            }),
        coarse_max_correspondences: std::env::var("BBHEC_COARSE_CORRS")
            .map_or(options.coarse_max_correspondences, |v| {
                v.parse().expect("BBHEC_COARSE_CORRS: a count")
            }),
        ..options
    }
}

/// The second-order counts, the seconds in each test, the cubes per depth and the depth-first
/// batches of a solve, one line.
pub fn stats_line(s: &Stats) -> String {
    format!(
        "second-order: {} tests, {} pruned, {} lps; seconds in tests (first order, second order, staged): {:.2} {:.2} {:.2}; cubes per depth {:?}; depth-first batches {}",
        s.second_order_tests,
        s.second_order_pruned,
        s.second_order_lps,
        s.first_order_s,
        s.second_order_s,
        s.staged_s,
        s.cubes_per_depth,
        s.depth_first_batches
    )
}
