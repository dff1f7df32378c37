//! Benchmark: generating all six thesis data sets (1,488 trajectories × 4 fingers × 100 frames).
//!
//! `cargo bench -p smg-softhand --bench suite` (release profile; uses all rayon threads).
#![allow(missing_docs)]
#![allow(clippy::expect_used)] // a failed generation must fail the benchmark, not time an error

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use smg_softhand::suite::{SetName, SuiteConfig, generate_set, generate_suite};

fn bench_suite(c: &mut Criterion) {
    let cfg = SuiteConfig::default();
    let mut g = c.benchmark_group("softhand");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(70))
        .warm_up_time(Duration::from_secs(1));
    g.bench_function("thesis_suite_all_six_sets", |b| {
        b.iter(|| {
            black_box(
                generate_suite(&cfg, &|_, _, _| {})
                    .expect("the default suite generates")
                    .len(),
            )
        })
    });
    g.bench_function("testset2_120_trajectories", |b| {
        b.iter(|| {
            black_box(
                generate_set(&cfg, SetName::Testset2, &|_| {})
                    .expect("Testset 2 generates")
                    .samples(),
            )
        })
    });
    g.finish();
}

criterion_group!(benches, bench_suite);
criterion_main!(benches);
