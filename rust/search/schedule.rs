//! A model of the search's thread scaling (issue 10 item 4), for measuring it on a machine
//! whose timings with several threads are unreliable (shared cores): every cube's test and
//! every probe is timed on its own (on one thread these times are those of the work alone),
//! the serial sections are the rest of the search's wall time, and each batch is scheduled on
//! `p` model threads greedily in its order (each item to the thread free first, as work
//! stealing does at the grain of one cube), and the polish (a serial section whose rows and
//! errors are computed in parallel, [`crate::upper::polish`]) takes `1/p` of its one-thread
//! time (its LP and sort, under a tenth of it, left out). The ratio of the one-thread total to the model's
//! `p`-thread total is the speedup the schedule allows; what it leaves out (memory bandwidth,
//! wake-ups) only lowers the real one. Printed to stderr where `BBHEC_SCHEDULE` is set.

/// The model threads of the report.
const THREADS: [usize; 3] = [2, 4, 8];

/// The per-item seconds of the batches and the serial seconds of one search.
#[derive(Default)]
pub(crate) struct Schedule {
    /// Whether the model is kept (`BBHEC_SCHEDULE` set).
    pub on: bool,
    /// Seconds of the items (cube tests and probes) of all batches, summed.
    items_s: f64,
    /// Seconds of each batch on each model thread count (`THREADS`), summed over batches.
    makespan_s: [f64; THREADS.len()],
    /// Wall seconds of the batches (tests and probes with their join), summed.
    batches_wall_s: f64,
    /// Batches.
    batches: u64,
    /// Batches of fewer than 256 items (the ends of levels).
    short_batches: u64,
    /// Seconds in the polish (of the seed and of new incumbents).
    polish_s: f64,
}

impl Schedule {
    pub fn new() -> Schedule {
        Schedule {
            on: std::env::var_os("BBHEC_SCHEDULE").is_some(),
            ..Default::default()
        }
    }

    /// Adds one batch: the seconds of its items in their order, and its wall seconds.
    pub fn batch(&mut self, items: &[f64], wall_s: f64) {
        if !self.on {
            return;
        }
        self.batches += 1;
        self.short_batches += (items.len() < 256) as u64;
        self.batches_wall_s += wall_s;
        self.items_s += items.iter().sum::<f64>();
        for (m, &p) in self.makespan_s.iter_mut().zip(&THREADS) {
            let mut load = vec![0.0f64; p];
            for &x in items {
                let k = (0..p).min_by(|&a, &b| load[a].total_cmp(&load[b])).unwrap();
                load[k] += x;
            }
            *m += load.iter().copied().fold(0.0, f64::max);
        }
    }

    /// Adds the seconds of one polish.
    pub fn polish(&mut self, seconds: f64) {
        self.polish_s += seconds;
    }

    /// Prints the model for a search of `total_s` wall seconds (batches included).
    pub fn print(&self, total_s: f64) {
        if !self.on {
            return;
        }
        let serial = (total_s - self.batches_wall_s).max(0.0);
        let one = serial + self.items_s;
        // The serial sections on `p` threads: the polish split between them.
        let serial_on = |p: usize| serial - self.polish_s + self.polish_s / p as f64;
        let speedups: Vec<String> = self
            .makespan_s
            .iter()
            .zip(&THREADS)
            .map(|(m, p)| {
                format!(
                    "{p} threads {:.3}x (batches alone {:.3}x)",
                    one / (serial_on(*p) + m),
                    self.items_s / m
                )
            })
            .collect();
        eprintln!(
            "schedule: {} batches ({} short), items {:.4} s, batch overhead {:.4} s, serial {:.4} s ({:.1}%, polish {:.4} s); model: {}",
            self.batches,
            self.short_batches,
            self.items_s,
            self.batches_wall_s - self.items_s,
            serial,
            100.0 * serial / one,
            self.polish_s,
            speedups.join(", ")
        );
    }
}
