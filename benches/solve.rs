//! One full certified solve of a small noisy synthetic problem (rel_tol 1e-2).

use bbhec::testutil::{synth, Synth};
use bbhec::{solve, Options};
use criterion::{criterion_group, criterion_main, Criterion};

fn full_solve(c: &mut Criterion) {
    let (problem, _, _) = synth(&Synth {
        seed: 2,
        motions: 6,
        points: 60,
        noise_px: 0.5,
        ..Default::default()
    });
    let options = Options {
        rel_tol: 1e-2,
        ..Default::default()
    };
    let mut group = c.benchmark_group("solve");
    group.sample_size(10);
    group.bench_function("synth_6x60_0.5px", |b| {
        b.iter(|| solve(&problem, &options).unwrap())
    });
    group.finish();
}

criterion_group!(benches, full_solve);
criterion_main!(benches);
