//! Site-scaling benchmark: the step's cost against the map's side at a
//! fixed fleet, and against the fleet at a fixed map, in one run. Lockstep
//! episodes in process, learned policy, Asy-DVC; a table printed and a
//! non-zero exit when a check fails.
//!
//! `cargo bench -p benches --bench site_scaling`
//! (`HIRAD_BUDGET_SCALE` below 1 tightens every check, to see it fail.)
//!
//! The checks are the promise of O(n) per HR-step: at 100 AGVs the median
//! step on a 2,000 x 2,000 map costs at most 1.5x that on 250 x 250
//! (nothing per step grows with the map's area), and 10,000 AGVs on a
//! 1,000 x 1,000 map keep p99 within 10 ms. Each row also shows the
//! guidance memory and how many AGVs went without an exact field.

use agv_sim::runner::Episode;
use benches::{Policy, scenario};
use controller::dvc::{Controller, Scheduler};
use controller::guidance::GuidanceFields;
use std::process::ExitCode;
use std::time::Instant;

/// (map, AGVs).
const ROWS: [(&str, usize); 7] = [
    ("random:250:0.1", 100),
    ("random:500:0.1", 100),
    ("random:1000:0.1", 100),
    ("random:2000:0.1", 100),
    ("random:3000:0.1", 100),
    ("random:1000:0.1", 1000),
    ("random:1000:0.1", 10_000),
];
/// Median step at 2,000 over 250, at 100 AGVs.
const AREA_RATIO: f64 = 1.5;
/// p99 budget of 10,000 AGVs on random:1000:0.1, microseconds.
const BIG_FLEET_P99_US: u64 = 10_000;

const WARMUP: u64 = 30;
const STEPS: u64 = 300;

struct Row {
    p50: u64,
    p99: u64,
    max: u64,
    setup_s: f64,
    degraded: u32,
    fields_mb: f64,
}

fn measure(spec: &str, agents: usize) -> Row {
    let t0 = Instant::now();
    let mut sc = scenario(spec, agents, 1);
    let ctl = Controller::builder(sc.map.clone(), agents)
        .scheduler(Scheduler::Asy)
        .policy(Policy::Learned.make(agents))
        .build()
        .unwrap();
    let field = GuidanceFields::field_bytes(&sc.map);
    let starts = sc.starts.clone();
    let mut ep = Episode::new(ctl, &starts, sc.workload.source(), true).unwrap();
    let setup_s = t0.elapsed().as_secs_f64();
    let mut degraded = 0;
    for _ in 0..WARMUP {
        degraded = degraded.max(ep.step().unwrap().guidance_degraded);
    }
    let mut lat = Vec::with_capacity(STEPS as usize);
    for _ in 0..STEPS {
        degraded = degraded.max(ep.step().unwrap().guidance_degraded);
        lat.push(ep.last_step_us());
    }
    lat.sort_unstable();
    let q = |p: f64| lat[((lat.len() - 1) as f64 * p).round() as usize];
    let with_field = agents - degraded as usize;
    Row {
        p50: q(0.5),
        p99: q(0.99),
        max: *lat.last().unwrap(),
        setup_s,
        degraded,
        fields_mb: (with_field * field) as f64 / 1e6,
    }
}

fn main() -> ExitCode {
    let scale: f64 = std::env::var("HIRAD_BUDGET_SCALE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.0);
    println!(
        "{:<16} {:>6} {:>8} {:>8} {:>8} {:>10} {:>9} {:>9}",
        "map", "AGVs", "p50 us", "p99 us", "max us", "fields MB", "degraded", "setup s"
    );
    let mut rows = Vec::new();
    for (spec, n) in ROWS {
        let r = measure(spec, n);
        println!(
            "{spec:<16} {n:>6} {:>8} {:>8} {:>8} {:>10.1} {:>9} {:>9.1}",
            r.p50, r.p99, r.max, r.fields_mb, r.degraded, r.setup_s
        );
        rows.push(r);
    }
    let mut failed = false;
    let ratio = rows[3].p50 as f64 / rows[0].p50.max(1) as f64;
    let want = AREA_RATIO * scale;
    let ok = ratio <= want;
    failed |= !ok;
    println!(
        "step p50, 100 AGVs, random:2000 over random:250: {ratio:.2}x (budget <= {want:.2}x)  {}",
        if ok { "ok" } else { "MISSED" }
    );
    let (p99, budget) = (rows[6].p99, (BIG_FLEET_P99_US as f64 * scale) as u64);
    let ok = p99 <= budget;
    failed |= !ok;
    println!(
        "step p99, 10,000 AGVs on random:1000: {p99} us (budget {budget} us)  {}",
        if ok { "ok" } else { "MISSED" }
    );
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
