//! The lockstep thesis route with three followers (target: at least 200x faster than real time).

use std::hint::black_box;

use convoy_proto::Preset;
use convoy_sim::lockstep::{SimConfig, run};
use convoy_sim::scenario;
use criterion::{Criterion, criterion_group, criterion_main};

fn bench(c: &mut Criterion) {
    let cfg = SimConfig::new(
        scenario::THESIS_ROUTE.to_string(),
        3,
        Preset::Thesis.params(),
        scenario::thesis_world(3),
    );
    // One run up front gives the simulated duration, to print the real-time factor.
    let started = std::time::Instant::now();
    let sim_s = run(&cfg, |_| {})
        .map(|o| o.run.summary.sim_seconds)
        .unwrap_or(0.0);
    let wall = started.elapsed().as_secs_f64();
    println!(
        "thesis route, 3 followers: {sim_s:.1} s simulated in {wall:.3} s = {:.0}x real time",
        sim_s / wall
    );
    let mut group = c.benchmark_group("lockstep");
    group.sample_size(10);
    group.bench_function("thesis_route_3_followers", |b| {
        b.iter(|| black_box(run(&cfg, |_| {}).map(|o| o.run.summary.sim_seconds)))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
