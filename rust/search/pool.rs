//! Greedy list scheduling of a batch's items on the current rayon pool (issue 10 item 4).
//!
//! `par_iter` over a batch splits it into a few contiguous runs, one per worker, and splits a
//! run further only when another worker steals from it; a worker that finishes first finds
//! nothing to steal while the other is inside its last unsplit run, and waits. Measured on
//! kuka_1 / koide_calib_a / CS_synthetic_1 at `--tol 1e-2` on 2 threads, one thread was idle
//! at the end of the batches for 13–15 % of the search. Here every worker takes the next item
//! of a shared order when it is free (Graham's list scheduling), so a worker only waits during
//! the last item; with the order longest first (predicted), this is the LPT rule, whose
//! makespan is within 4/3 of the optimum (Graham, "Bounds on multiprocessing timing
//! anomalies", SIAM J. Appl. Math. 17, 1969).
//!
//! The order decides only which worker runs an item and when: every item is run once, with
//! the same inputs, and the results are returned by item index, so the caller's answer does
//! not depend on the order, the prediction or the number of threads.

use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Runs `f(i)` for every item `i` of `order` (a permutation of `0..order.len()`), each worker
/// of the current rayon pool taking the next item of `order` when it is free, and returns the
/// results indexed by item.
pub(crate) fn run_in_order<T: Send>(order: &[usize], f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let n = order.len();
    let next = AtomicUsize::new(0);
    let workers = rayon::current_num_threads().clamp(1, n.max(1));
    let done: Vec<Vec<(usize, T)>> = (0..workers)
        .into_par_iter()
        .with_max_len(1)
        .map(|_| {
            let mut out = Vec::new();
            loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                if k >= n {
                    break out;
                }
                out.push((order[k], f(order[k])));
            }
        })
        .collect();
    let mut slots: Vec<Option<T>> = (0..n).map(|_| None).collect();
    for (i, r) in done.into_iter().flatten() {
        debug_assert!(slots[i].is_none(), "item {i} ran twice");
        slots[i] = Some(r);
    }
    slots
        .into_iter()
        .enumerate()
        .map(|(i, r)| r.unwrap_or_else(|| panic!("item {i} of the order did not run")))
        .collect()
}

/// The items `0..costs.len()` longest first by predicted cost (ties and non-finite costs in
/// index order, after the finite ones).
pub(crate) fn longest_first(costs: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..costs.len()).collect();
    let key = |c: f64| if c.is_finite() { c } else { f64::NEG_INFINITY };
    order.sort_by(|&a, &b| key(costs[b]).total_cmp(&key(costs[a])).then(a.cmp(&b)));
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every item runs once and its result comes back at its index, whatever the order and the
    /// number of threads (also when items nest parallel work of their own).
    #[test]
    fn every_item_runs_once_and_results_keep_their_index() {
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            for n in [0usize, 1, 2, 7, 64] {
                let costs: Vec<f64> = (0..n).map(|i| ((i * 37) % 11) as f64).collect();
                let order = longest_first(&costs);
                let mut sorted = order.clone();
                sorted.sort();
                assert_eq!(sorted, (0..n).collect::<Vec<_>>());
                let runs = AtomicUsize::new(0);
                let out = pool.install(|| {
                    run_in_order(&order, |i| {
                        runs.fetch_add(1, Ordering::Relaxed);
                        let inner: u64 = (0..100u64).into_par_iter().map(|k| k * i as u64).sum();
                        (i, inner)
                    })
                });
                assert_eq!(runs.load(Ordering::Relaxed), n);
                for (i, &(j, inner)) in out.iter().enumerate() {
                    assert_eq!(i, j);
                    assert_eq!(inner, 4950 * i as u64);
                }
            }
        }
    }

    /// Longest first, ties by index, non-finite costs last.
    #[test]
    fn longest_first_orders_by_cost_then_index() {
        let order = longest_first(&[1.0, 3.0, f64::NAN, 3.0, 0.5, f64::INFINITY]);
        assert_eq!(order, vec![1, 3, 0, 4, 2, 5]);
    }
}
