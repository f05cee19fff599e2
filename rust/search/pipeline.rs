//! The pipeline of the search's batches (issue 10 item 4): one FIFO queue of items (families of
//! sibling cubes and probes of candidates for `U`) that every worker takes from, to which the
//! search adds the next batch *before* the one queued before it is done, so that a worker that
//! finishes the last items of one batch goes on with the next instead of waiting, and the
//! search's serial section between two batches (its bookkeeping, the polish of a new incumbent)
//! runs beside the queued batch instead of between the two.
//!
//! Measured (`BBHEC_SCHEDULE`: each item's CPU time on one thread, replayed on 2 model threads;
//! `--tol 1e-2`): with one batch at a time, each ended by a barrier and its items longest first
//! by the parent's test time, a worker waited at the batches' ends for 5.4 % (kuka_1), 4.5 %
//! (koide_calib_a), 2.8 % (CS_synthetic_1) of the items' time; ordered by their true costs it
//! would have been 1.2 / 0.8 / 0.7 %, but no feature of a family known before its test (the
//! parent's test time, its witness residual, LP count, translation box or hint count) ranked
//! them better than the parent's time, and splitting the families of the levels' last batches
//! (which then lose their siblings' hints) cost more instructions than it saved (callgrind:
//! kuka_1 +2.8 %, koide_calib_a +3.1 %, CS_synthetic_1 +1.2 %, for a model gain of 0.7-2.2 %).
//! With the pipeline within each level the model's 2-thread figure of the batches went 1.913x ->
//! 1.941x, 1.959x -> 1.982x, 1.936x -> 1.987x; what was left waited at the levels' ends (the
//! next level's cubes were the children of the batch in flight), so small levels are now taken in
//! two halves and the next level starts beside a level's last batch
//! ([`super::bnb::level_batch`]): 1.990x, 1.997x, 1.999x (4 threads 3.27x -> 3.93x, 3.50x ->
//! 3.98x, 3.59x -> 3.98x), with the same cubes, `E` and `L` on kuka_1 and koide_calib_a (a
//! batch queued beside another prunes with the `U` and hints of one batch earlier) and 13,740 ->
//! 13,772 cubes on CS_synthetic_1; callgrind, 1 thread: 17.82 -> 18.04 G, 8.99 -> 9.07 G, 10.71
//! -> 10.71 G instructions, the golden cases 16 / 17 / 9 +0.3 / +0.4 / -0.2 % and the README
//! sample -0.2 % (the same cubes). In `bbhec bench --threads-scaling --repeat 5` the share of the
//! two cores kept busy went 93 / 93 / 96 % -> 97 / 97 / 98 % (`--tol 1e-2`; kuka_1 and
//! koide_calib_a at `1e-3` 98 %).
//!
//! The order decides only which worker runs an item and when: each item is run once, with
//! inputs fixed when its batch was queued, and its result is kept by its index; the search
//! reads a batch's results only once all of them are in. The answer does not depend on the
//! number of threads.
//!
//! Why a queue of our own: rayon's scopes and `par_iter` end every call at a barrier (a worker
//! with nothing left in this call waits for the others), and their order of execution is not
//! that of submission (a worker runs its own newest job first). Every worker of the search's
//! rayon pool runs a [`Queue::work`] loop (spawned per batch, each returns once the queue is
//! empty); the search's thread runs items too while it waits ([`Queue::help_until`]).

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};

/// The results of a batch's items, by index (or the panic of an item, raised again where the
/// results are taken, instead of leaving the search's thread waiting), and how many are still
/// due.
pub(crate) struct Slots<T> {
    slots: Vec<Mutex<Option<std::thread::Result<T>>>>,
    left: Mutex<usize>,
    done: Condvar,
}

/// A poisoned lock's data (a panicking item is reported by rayon; the search's thread then
/// unwinds too).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl<T> Slots<T> {
    pub(crate) fn new(n: usize) -> Slots<T> {
        Slots {
            slots: (0..n).map(|_| Mutex::new(None)).collect(),
            left: Mutex::new(n),
            done: Condvar::new(),
        }
    }

    /// Runs `f` for item `i` and keeps its result (or its panic).
    pub(crate) fn put_with(&self, i: usize, f: impl FnOnce() -> T) {
        let value = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
        let old = lock(&self.slots[i]).replace(value);
        debug_assert!(old.is_none(), "item {i} ran twice");
        let mut left = lock(&self.left);
        *left -= 1;
        if *left == 0 {
            self.done.notify_all();
        }
    }

    /// Whether every item's result is in.
    pub(crate) fn done(&self) -> bool {
        *lock(&self.left) == 0
    }

    /// Blocks until every item's result is in.
    fn wait(&self) {
        let mut left = lock(&self.left);
        while *left > 0 {
            left = self.done.wait(left).unwrap_or_else(|e| e.into_inner());
        }
    }

    /// The results by index (once [`Slots::done`]); an item's panic is raised again here.
    pub(crate) fn take(&self) -> Vec<T> {
        self.slots
            .iter()
            .enumerate()
            .map(|(i, s)| {
                match lock(s)
                    .take()
                    .unwrap_or_else(|| panic!("item {i} did not run"))
                {
                    Ok(v) => v,
                    Err(payload) => std::panic::resume_unwind(payload),
                }
            })
            .collect()
    }
}

/// A batch whose items the queue runs.
pub(crate) trait Job: Send + Sync {
    /// Runs item `i` (and keeps its result).
    fn run(&self, i: usize);
}

/// The FIFO queue of the items of the batches in flight.
pub(crate) struct Queue<J> {
    items: Mutex<VecDeque<(Arc<J>, usize)>>,
}

impl<J: Job> Queue<J> {
    pub(crate) fn new() -> Queue<J> {
        Queue {
            items: Mutex::new(VecDeque::new()),
        }
    }

    /// Queues the items `order` of `job`, in that order, after those queued before.
    pub(crate) fn push(&self, job: &Arc<J>, order: &[usize]) {
        lock(&self.items).extend(order.iter().map(|&i| (Arc::clone(job), i)));
    }

    fn pop(&self) -> Option<(Arc<J>, usize)> {
        lock(&self.items).pop_front()
    }

    /// Runs queued items until the queue is empty.
    pub(crate) fn work(&self) {
        while let Some((job, i)) = self.pop() {
            job.run(i);
        }
    }

    /// Runs queued items on the calling thread until `slots` are all in; once nothing is
    /// queued, blocks until the items still running elsewhere are done (only the calling
    /// thread queues items, so nothing more can come).
    pub(crate) fn help_until<T>(&self, slots: &Slots<T>) {
        while !slots.done() {
            match self.pop() {
                Some((job, i)) => job.run(i),
                None => slots.wait(),
            }
        }
    }
}

/// The items `0..costs.len()` longest first by predicted cost (ties and non-finite costs in
/// index order, after the finite ones): with each worker taking the next item when it is free
/// (Graham's list scheduling), the LPT rule, whose makespan is within 4/3 of the optimum
/// (Graham, "Bounds on multiprocessing timing anomalies", SIAM J. Appl. Math. 17, 1969) where
/// the predictions are right.
pub(crate) fn longest_first(costs: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..costs.len()).collect();
    let key = |c: f64| if c.is_finite() { c } else { f64::NEG_INFINITY };
    order.sort_by(|&a, &b| key(costs[b]).total_cmp(&key(costs[a])).then(a.cmp(&b)));
    order
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// Longest first, ties by index, non-finite costs last.
    #[test]
    fn longest_first_orders_by_cost_then_index() {
        let order = longest_first(&[1.0, 3.0, f64::NAN, 3.0, 0.5, f64::INFINITY]);
        assert_eq!(order, vec![1, 3, 0, 4, 2, 5]);
    }

    struct Squares {
        slots: Slots<(usize, u64)>,
        runs: AtomicUsize,
    }

    impl Job for Squares {
        fn run(&self, i: usize) {
            self.runs.fetch_add(1, Ordering::Relaxed);
            // Nested parallel work, as an item may have.
            use rayon::prelude::*;
            self.slots.put_with(i, || {
                let inner: u64 = (0..100u64).into_par_iter().map(|k| k * i as u64).sum();
                (i, inner)
            });
        }
    }

    /// Two batches in flight at once on 1-3 threads: every item runs once, each batch's
    /// results come back by index, and the first batch can be read while the second runs.
    #[test]
    fn overlapping_batches_run_every_item_once() {
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let queue = Queue::new();
                rayon::scope(|s| {
                    let mut last: Option<Arc<Squares>> = None;
                    for n in [0usize, 1, 7, 64, 5] {
                        let job = Arc::new(Squares {
                            slots: Slots::new(n),
                            runs: AtomicUsize::new(0),
                        });
                        let order: Vec<usize> = (0..n).rev().collect();
                        queue.push(&job, &order);
                        for _ in 1..threads {
                            s.spawn(|_| queue.work());
                        }
                        if let Some(prev) = last.take() {
                            queue.help_until(&prev.slots);
                            check(&prev);
                        }
                        last = Some(job);
                    }
                    let prev = last.take().unwrap();
                    queue.help_until(&prev.slots);
                    check(&prev);
                });
            });
        }
        fn check(job: &Squares) {
            let out = job.slots.take();
            assert_eq!(job.runs.load(Ordering::Relaxed), out.len());
            for (i, &(j, inner)) in out.iter().enumerate() {
                assert_eq!(i, j);
                assert_eq!(inner, 4950 * i as u64);
            }
        }
    }

    struct Fails {
        slots: Slots<usize>,
    }

    impl Job for Fails {
        fn run(&self, i: usize) {
            self.slots
                .put_with(i, || if i == 3 { panic!("item 3 fails") } else { i });
        }
    }

    /// An item that panics on another thread does not leave the waiting thread blocked: its
    /// panic is raised where the results are taken.
    #[test]
    fn a_panicking_item_is_raised_where_the_results_are_taken() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let caught = pool.install(|| {
            let queue = Queue::new();
            let job = Arc::new(Fails {
                slots: Slots::new(8),
            });
            rayon::scope(|s| {
                queue.push(&job, &(0..8).collect::<Vec<_>>());
                s.spawn(|_| queue.work());
                queue.help_until(&job.slots);
            });
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| job.slots.take()))
        });
        let payload = caught.expect_err("the panic of item 3 comes back");
        assert_eq!(payload.downcast_ref::<&str>(), Some(&"item 3 fails"));
    }
}
