//! LP throughput (constraints per second) of our Seidel LP on rows like those of a cube test.

use bbhec::bound::lens_rows;
use bbhec::lp::{solve, Workspace};
use bbhec::testutil::{synth, Synth};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

fn lp(c: &mut Criterion) {
    let mut group = c.benchmark_group("lp");
    for points in [20usize, 100, 500] {
        let (problem, rx, _) = synth(&Synth {
            seed: 1,
            motions: 8,
            points,
            noise_px: 0.5,
            ..Default::default()
        });
        // Rows of a small cube around the true rotation at the true error: feasible, tight.
        let (rows, _) = lens_rows(&problem, &rx, 2e-3);
        let t_max = 10.0 * problem.translation_scale();
        group.throughput(Throughput::Elements(rows.len() as u64));
        let mut ws = Workspace::new();
        let mut seed = 0;
        group.bench_with_input(BenchmarkId::from_parameter(rows.len()), &rows, |b, rows| {
            b.iter(|| {
                seed += 1;
                solve(rows, t_max, 1e-9, &[], seed, &mut ws)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, lp);
criterion_main!(benches);
