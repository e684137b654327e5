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
//!
//! The area ratio is measured on two episodes stepped in alternating
//! blocks, so that a slow minute of a shared machine falls on both maps
//! alike; the table's rows run one after another. The 10,000-AGV fleet
//! runs on the loop thread alone (threads 1) and with one helper thread
//! (threads 2, `--workers 1`, the same decisions); the budget holds the
//! controller as shipped to the faster of the two.

use agv_sim::runner::Episode;
use agv_sim::scenario::Scenario;
use benches::{Policy, scenario};
use controller::dvc::{Controller, Scheduler};
use controller::guidance::GuidanceFields;
use std::process::ExitCode;
use std::time::Instant;

/// (map, AGVs, helper threads).
const ROWS: [(&str, usize, usize); 8] = [
    ("random:250:0.1", 100, 0),
    ("random:500:0.1", 100, 0),
    ("random:1000:0.1", 100, 0),
    ("random:2000:0.1", 100, 0),
    ("random:3000:0.1", 100, 0),
    ("random:1000:0.1", 1000, 0),
    ("random:1000:0.1", 10_000, 0),
    ("random:1000:0.1", 10_000, 1),
];
/// The area ratio's pair: (small map, big map), 100 AGVs each.
const AREA_PAIR: (&str, &str) = ("random:250:0.1", "random:2000:0.1");
/// Alternating blocks of the area ratio: rounds x steps per block.
const ROUNDS: usize = 10;
const BLOCK: u64 = 30;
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

struct Run<'a> {
    ep: Episode<'a, Controller>,
    degraded: u32,
    setup_s: f64,
    field: usize,
    agents: usize,
}

/// Builds the scenario (timed with the run's set-up).
fn build(spec: &str, agents: usize) -> (Scenario, Instant) {
    let t0 = Instant::now();
    (scenario(spec, agents, 1), t0)
}

fn start(built: &mut (Scenario, Instant), agents: usize, workers: usize) -> Run<'_> {
    let (sc, t0) = built;
    let ctl = Controller::builder(sc.map.clone(), agents)
        .scheduler(Scheduler::Asy)
        .workers(workers)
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
    Run {
        ep,
        degraded,
        setup_s,
        field,
        agents,
    }
}

impl Run<'_> {
    fn steps(&mut self, k: u64, lat: &mut Vec<u64>) {
        for _ in 0..k {
            self.degraded = self.degraded.max(self.ep.step().unwrap().guidance_degraded);
            lat.push(self.ep.last_step_us());
        }
    }
    fn row(&self, mut lat: Vec<u64>) -> Row {
        lat.sort_unstable();
        let q = |p: f64| lat[((lat.len() - 1) as f64 * p).round() as usize];
        let with_field = self.agents - self.degraded as usize;
        Row {
            p50: q(0.5),
            p99: q(0.99),
            max: *lat.last().unwrap(),
            setup_s: self.setup_s,
            degraded: self.degraded,
            fields_mb: (with_field * self.field) as f64 / 1e6,
        }
    }
}

fn measure(spec: &str, agents: usize, workers: usize) -> Row {
    let mut built = build(spec, agents);
    let mut run = start(&mut built, agents, workers);
    let mut lat = Vec::with_capacity(STEPS as usize);
    run.steps(STEPS, &mut lat);
    run.row(lat)
}

/// Median steps of the area pair, stepped in alternating blocks.
fn area_pair() -> (u64, u64) {
    let (mut a, mut b) = (build(AREA_PAIR.0, 100), build(AREA_PAIR.1, 100));
    let (mut small, mut big) = (start(&mut a, 100, 0), start(&mut b, 100, 0));
    let (mut ls, mut lb) = (Vec::new(), Vec::new());
    for _ in 0..ROUNDS {
        small.steps(BLOCK, &mut ls);
        big.steps(BLOCK, &mut lb);
    }
    (small.row(ls).p50, big.row(lb).p50)
}

fn main() -> ExitCode {
    let scale = benches::budget_scale();
    println!(
        "{:<16} {:>6} {:>7} {:>8} {:>8} {:>8} {:>10} {:>9} {:>9}",
        "map", "AGVs", "threads", "p50 us", "p99 us", "max us", "fields MB", "degraded", "setup s"
    );
    let mut big_p99 = u64::MAX;
    for (spec, n, workers) in ROWS {
        let r = measure(spec, n, workers);
        println!(
            "{spec:<16} {n:>6} {:>7} {:>8} {:>8} {:>8} {:>10.1} {:>9} {:>9.1}",
            workers + 1,
            r.p50,
            r.p99,
            r.max,
            r.fields_mb,
            r.degraded,
            r.setup_s
        );
        if n == 10_000 {
            big_p99 = big_p99.min(r.p99);
        }
    }
    let mut failed = false;
    let (small, big) = area_pair();
    let ratio = big as f64 / small.max(1) as f64;
    let want = AREA_RATIO * scale;
    let ok = ratio <= want;
    failed |= !ok;
    println!(
        "step p50, 100 AGVs, {} over {} (alternating blocks): {big} / {small} us = {ratio:.2}x (budget <= {want:.2}x)  {}",
        AREA_PAIR.1,
        AREA_PAIR.0,
        if ok { "ok" } else { "MISSED" }
    );
    let budget = (BIG_FLEET_P99_US as f64 * scale) as u64;
    let ok = big_p99 <= budget;
    failed |= !ok;
    println!(
        "step p99, 10,000 AGVs on random:1000 (faster of 1 and 2 threads): {big_p99} us (budget {budget} us)  {}",
        if ok { "ok" } else { "MISSED" }
    );
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
