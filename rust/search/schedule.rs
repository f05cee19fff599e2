//! A model of the search's thread scaling (issue 10 item 4), for measuring it on a machine
//! whose timings with several threads are unreliable (shared cores): on a search of one
//! thread, every cube's test and every probe is timed on its own in the thread's CPU time
//! (not wall time: a thread the machine's other jobs preempt is not charged for it), the
//! serial sections are the rest of the search thread's CPU time, and the items are scheduled on
//! `p` model threads greedily in their order (each item to the thread free first, as the
//! pipeline's queue does, [`super::pipeline`]) from one drain of the pipeline to the next (the
//! batches between two drains overlap: a batch is queued before the one before it is done),
//! and the polish (a serial section whose rows and
//! errors are computed in parallel, [`crate::upper::polish`]) takes `1/p` of its one-thread
//! time (its LP and sort, under a tenth of it, left out). The serial sections are added on top
//! of the items' makespan, though in the pipeline most of them run beside a queued batch: the
//! model's speedup is a lower bound where the serial part is concerned ("batches alone" leaves
//! it out). The ratio of the one-thread total to the model's `p`-thread total is the speedup
//! the schedule allows; what it leaves out (memory bandwidth, wake-ups) only lowers the real
//! one. Printed to stderr where `BBHEC_SCHEDULE` is set.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Readings of the clock that measure its cost.
const CALIBRATION_READINGS: usize = 1000;
/// The model threads of the report.
const THREADS: [usize; 3] = [2, 4, 8];

/// The per-item seconds of the batches and the serial seconds of one search.
#[derive(Default)]
pub(crate) struct Schedule {
    /// Whether the model is kept (`BBHEC_SCHEDULE` set).
    pub on: bool,
    /// The thread's CPU seconds when the search started.
    start_s: f64,
    /// CPU seconds of one reading of the clock (a system call, a few microseconds here: taken
    /// out of the items, each of which holds about one, and of the serial part).
    reading_s: f64,
    /// Readings of the clock.
    readings: AtomicU64,
    /// The sums (the batches are added by the search's thread while others test cubes).
    sums: Mutex<Sums>,
}

/// What [`Schedule`] adds up.
#[derive(Default)]
struct Sums {
    /// Seconds of the items (cube tests and probes) of all batches, summed.
    items_s: f64,
    /// The items of all batches.
    items: u64,
    /// Seconds of the segments (the batches from one drain to the next) on each model thread
    /// count (`THREADS`), summed over segments.
    makespan_s: [f64; THREADS.len()],
    /// The load of each model thread in the segment open now, per thread count.
    load: [Vec<f64>; THREADS.len()],
    /// Batches.
    batches: u64,
    /// Drains of the pipeline (the ends of segments).
    drains: u64,
    /// Seconds in the polish (of the seed and of new incumbents).
    polish_s: f64,
}

impl Sums {
    /// Closes the segment open now: its makespan on each model thread count.
    fn drain(&mut self) {
        for (m, load) in self.makespan_s.iter_mut().zip(self.load.iter_mut()) {
            *m += load.iter().copied().fold(0.0, f64::max);
            load.iter_mut().for_each(|l| *l = 0.0);
        }
        self.drains += 1;
    }
}

impl Schedule {
    pub fn new() -> Schedule {
        let on = std::env::var_os("BBHEC_SCHEDULE").is_some();
        let reading_s = if on {
            let t0 = thread_cpu_s();
            (0..CALIBRATION_READINGS).for_each(|_| {
                thread_cpu_s();
            });
            (thread_cpu_s() - t0) / (CALIBRATION_READINGS + 1) as f64
        } else {
            0.0
        };
        Schedule {
            on,
            start_s: if on { thread_cpu_s() } else { 0.0 },
            reading_s,
            ..Default::default()
        }
    }

    /// The calling thread's CPU seconds where the model is kept, else 0.
    pub fn now(&self) -> f64 {
        if self.on {
            self.readings.fetch_add(1, Ordering::Relaxed);
            thread_cpu_s()
        } else {
            0.0
        }
    }

    /// Adds one batch: the CPU seconds of its items in the order they were queued; `drained`:
    /// the pipeline was drained before the next batch was queued (a barrier).
    pub fn batch(&self, items: &[f64], drained: bool) {
        if !self.on {
            return;
        }
        let mut sums = self.sums.lock().unwrap_or_else(|e| e.into_inner());
        sums.batches += 1;
        for (load, &p) in sums.load.iter_mut().zip(&THREADS) {
            load.resize(p, 0.0);
        }
        for &x in items {
            // (Less the reading of the clock each holds.)
            let x = (x - self.reading_s).max(0.0);
            sums.items_s += x;
            sums.items += 1;
            for load in sums.load.iter_mut() {
                let k = (0..load.len())
                    .min_by(|&a, &b| load[a].total_cmp(&load[b]))
                    .unwrap_or(0);
                load[k] += x;
            }
        }
        if drained {
            sums.drain();
        }
    }

    /// Adds the seconds of one polish.
    pub fn polish(&self, seconds: f64) {
        if self.on {
            self.sums.lock().unwrap_or_else(|e| e.into_inner()).polish_s += seconds;
        }
    }

    /// Prints the model (at the end of a search of one thread, on its thread).
    pub fn print(&self) {
        if !self.on {
            return;
        }
        let mut sums = self.sums.lock().unwrap_or_else(|e| e.into_inner());
        sums.drain();
        // (The items are counted without their readings of the clock: all are taken out.)
        let total_s = thread_cpu_s() - self.start_s;
        let readings = self.readings.load(Ordering::Relaxed) as f64;
        let items = sums.items_s;
        let serial = (total_s - items - readings * self.reading_s).max(0.0);
        let one = serial + items;
        // The serial sections on `p` threads: the polish split between them.
        let serial_on = |p: usize| serial - sums.polish_s + sums.polish_s / p as f64;
        let speedups: Vec<String> = sums
            .makespan_s
            .iter()
            .zip(&THREADS)
            .map(|(m, p)| {
                format!(
                    "{p} threads {:.3}x (batches alone {:.3}x)",
                    one / (serial_on(*p) + m),
                    items / m
                )
            })
            .collect();
        eprintln!(
            "schedule: {} batches ({} drains), {} items {:.4} s, serial {:.4} s ({:.1}%, polish {:.4} s); model: {}",
            sums.batches,
            sums.drains - 1,
            sums.items,
            items,
            serial,
            100.0 * serial / one,
            sums.polish_s,
            speedups.join(", ")
        );
    }
}

/// The calling thread's CPU time, seconds (`CLOCK_THREAD_CPUTIME_ID`; wall time elsewhere
/// than on Linux).
#[cfg(target_os = "linux")]
fn thread_cpu_s() -> f64 {
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    extern "C" {
        fn clock_gettime(clock: i32, tp: *mut Timespec) -> i32;
    }
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
    let mut t = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid, writable timespec (two 64-bit fields on 64-bit Linux).
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut t) };
    if rc != 0 {
        return 0.0;
    }
    t.tv_sec as f64 + 1e-9 * t.tv_nsec as f64
}

/// The calling thread's CPU time, seconds (wall time here).
#[cfg(not(target_os = "linux"))]
fn thread_cpu_s() -> f64 {
    use std::sync::OnceLock;
    static START: OnceLock<std::time::Instant> = OnceLock::new();
    START
        .get_or_init(std::time::Instant::now)
        .elapsed()
        .as_secs_f64()
}
