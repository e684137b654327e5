//! One HiRAD control step (states in, commands out) for growing fleets, on a
//! 160 x 160 random map, on Warehouse Layout-A G2 and, for 10,000 AGVs, on a
//! 400 x 400 random map; Alt-DVC against Asy-DVC (paper, "Inference
//! Efficiency Optimization": O(n^2) pairwise vs O(n) grid-indexed), with the
//! heuristic and the learned macro policy.
//!
//! `cargo bench -p benches --bench control_step`

use benches::{Policy, snapshot};
use controller::dvc::Scheduler;
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use std::time::Duration;

fn bench_map(c: &mut Criterion, group: &str, spec: &str, fleets: &[usize], policy: Policy) {
    let mut g = c.benchmark_group(group);
    g.sample_size(20)
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500));
    for &n in fleets {
        for (name, s) in [("asy", Scheduler::Asy), ("alt", Scheduler::Alt)] {
            // Alt-DVC at 10,000 AGVs takes ~100 million pair checks a step.
            if s == Scheduler::Alt && n > 4096 {
                continue;
            }
            let mut snap = snapshot(spec, n, s, policy, 150);
            g.throughput(Throughput::Elements(n as u64));
            g.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| b.iter(|| snap.step()));
        }
    }
    g.finish();
}

fn control_step(c: &mut Criterion) {
    let fleets = [64, 256, 1024, 2048];
    bench_map(
        c,
        "step/random160/greedy",
        "random:160:0.1",
        &fleets,
        Policy::Greedy,
    );
    bench_map(
        c,
        "step/random160/learned",
        "random:160:0.1",
        &fleets,
        Policy::Learned,
    );
    bench_map(
        c,
        "step/warehouse-g2/learned",
        "warehouse-a:g2",
        &[64, 256, 1024, 2048],
        Policy::Learned,
    );
    bench_map(
        c,
        "step/random400/learned",
        "random:400:0.1",
        &[10_000],
        Policy::Learned,
    );
}

criterion_group!(benches, control_step);
criterion_main!(benches);
