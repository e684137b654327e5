//! Deadline benchmark: lockstep episodes with the learned macro policy, the
//! per-step latency (states in -> commands out) measured on one thread, a
//! table printed, and a non-zero exit when a budget is missed.
//!
//! `cargo bench -p benches --bench deadline`
//! (`HIRAD_BUDGET_SCALE` below 1 tightens every budget, the Asy/Alt cut
//! included, to see it fail; above 1 loosens them.)
//!
//! Each fleet runs twice: on the loop thread alone (threads 1) and with
//! one helper thread for the per-AGV phases (threads 2,
//! `ControllerConfig::workers`, `--workers 1`), which decides the same.
//!
//! Why these budgets: an HR-step lasts 100 ms (a 1 m grid at 0.5 m/s top
//! speed is crossed in 2 HR-steps, c = 10); the decision must be done well
//! inside it so that receiving states, publishing commands over shared
//! memory and the vehicles' own control loops fit too (Lemma "RL Real-Time
//! Applicability Conditions", condition 3: decision time below the moving
//! time unit). The whole loop over iceoryx2 is held to 1.5 / 2.5 / 12 ms
//! at 1,024 / 2,048 / 10,000 AGVs (`--bench loop_deadline`); the step in
//! process gets 0.7 / 1.5 / 7 ms of that, with or without a helper, so
//! that transport, the per-step hook and the driver processes fit in the
//! rest (issue 14). Until 2026-12-25 this bench held the step to the
//! older 2 / 4 / 20 ms.

use agv_sim::runner::Episode;
use benches::{Policy, scenario};
use controller::dvc::{Controller, Scheduler};
use std::process::ExitCode;

/// (map, AGVs, scheduler, helper threads, p99 budget in microseconds).
const BUDGETS: [(&str, usize, Scheduler, usize, u64); 6] = [
    ("random:160:0.1", 1024, Scheduler::Asy, 0, 700),
    ("random:160:0.1", 2048, Scheduler::Asy, 0, 1_500),
    ("random:400:0.1", 10_000, Scheduler::Asy, 0, 7_000),
    ("random:160:0.1", 1024, Scheduler::Asy, 1, 700),
    ("random:160:0.1", 2048, Scheduler::Asy, 1, 1_500),
    ("random:400:0.1", 10_000, Scheduler::Asy, 1, 7_000),
];
/// The paper's headline: Asy-DVC at least 71% below Alt-DVC at 2,048 AGVs.
const ASY_VS_ALT: (&str, usize, f64) = ("random:160:0.1", 2048, 0.71);

/// Lockstep HR-steps measured per row, after a warm-up.
const WARMUP: u64 = 50;
const STEPS: u64 = 300;

/// (p50, p99, max) step latency in microseconds, and the mean macro
/// inferences and network rows per measured step.
fn p99_us(
    spec: &str,
    agents: usize,
    scheduler: Scheduler,
    workers: usize,
) -> (u64, u64, u64, f64, f64) {
    let mut sc = scenario(spec, agents, 1);
    let ctl = Controller::builder(sc.map.clone(), agents)
        .scheduler(scheduler)
        .workers(workers)
        .policy(Policy::Shipped.make(agents))
        .build()
        .unwrap();
    let starts = sc.starts.clone();
    let mut ep = Episode::new(ctl, &starts, sc.workload.source(), true).unwrap();
    for _ in 0..WARMUP {
        ep.step().unwrap();
    }
    let mut lat = Vec::with_capacity(STEPS as usize);
    let (mut inferences, mut network_rows) = (0u64, 0u64);
    for _ in 0..STEPS {
        let stats = ep.step().unwrap();
        inferences += stats.inferences as u64;
        network_rows += stats.network_rows as u64;
        lat.push(ep.last_step_us());
    }
    lat.sort_unstable();
    let q = |p: f64| lat[((lat.len() - 1) as f64 * p).round() as usize];
    let per_step = |n: u64| n as f64 / STEPS as f64;
    (
        q(0.5),
        q(0.99),
        *lat.last().unwrap(),
        per_step(inferences),
        per_step(network_rows),
    )
}

fn main() -> ExitCode {
    // criterion-style flags from `cargo bench` are ignored.
    let scale = benches::budget_scale();
    let mut failed = false;
    println!(
        "{:<16} {:>6} {:>5} {:>7} {:>9} {:>9} {:>9} {:>10} {:>9} {:>9}  result",
        "map",
        "AGVs",
        "mode",
        "threads",
        "p50 us",
        "p99 us",
        "max us",
        "budget us",
        "inf/step",
        "net/step"
    );
    for (spec, n, s, workers, budget) in BUDGETS {
        let budget = (budget as f64 * scale) as u64;
        let (p50, p99, max, inf, net) = p99_us(spec, n, s, workers);
        let ok = p99 <= budget;
        failed |= !ok;
        println!(
            "{spec:<16} {n:>6} {:>5} {:>7} {p50:>9} {p99:>9} {max:>9} {budget:>10} {inf:>9.0} {net:>9.0}  {}",
            format!("{s:?}").to_lowercase(),
            workers + 1,
            if ok { "ok" } else { "MISSED" }
        );
    }
    // Both on the loop thread alone, as in the paper's comparison.
    let (spec, n, cut) = ASY_VS_ALT;
    let (_, asy, ..) = p99_us(spec, n, Scheduler::Asy, 0);
    let (_, alt, ..) = p99_us(spec, n, Scheduler::Alt, 0);
    let got = 1.0 - asy as f64 / alt as f64;
    // The scale applies to Asy's allowed share of Alt's p99, as to every
    // budget: below 1 demands a deeper cut.
    let want = (1.0 - (1.0 - cut) * scale).clamp(0.0, 1.0);
    let ok = got >= want;
    failed |= !ok;
    println!(
        "Asy-DVC vs Alt-DVC at {n} AGVs: p99 {asy} us vs {alt} us, {:.0}% below (budget >= {:.0}%)  {}",
        got * 100.0,
        want * 100.0,
        if ok { "ok" } else { "MISSED" }
    );
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
