//! Deadline benchmark: lockstep episodes with the learned macro policy, the
//! per-step latency (states in -> commands out) measured on one thread, a
//! table printed, and a non-zero exit when a budget is missed.
//!
//! `cargo bench -p benches --bench deadline`
//! (`HIRAD_BUDGET_SCALE=0.01` tightens every budget, to see it fail.)
//!
//! Why these budgets: an HR-step lasts 100 ms (a 1 m grid at 0.5 m/s top
//! speed is crossed in 2 HR-steps, c = 10); the decision must be done well
//! inside it so that receiving states, publishing commands over shared
//! memory and the vehicles' own control loops fit too (Lemma "RL Real-Time
//! Applicability Conditions", condition 3: decision time below the moving
//! time unit). We hold the controller to 2-20% of the step on one core.

use agv_sim::runner::Episode;
use benches::{Policy, scenario};
use controller::dvc::{Controller, Scheduler};
use std::process::ExitCode;

/// (map, AGVs, scheduler, p99 budget in microseconds).
const BUDGETS: [(&str, usize, Scheduler, u64); 3] = [
    ("random:160:0.1", 1024, Scheduler::Asy, 2_000),
    ("random:160:0.1", 2048, Scheduler::Asy, 4_000),
    ("random:400:0.1", 10_000, Scheduler::Asy, 20_000),
];
/// The paper's headline: Asy-DVC at least 71% below Alt-DVC at 2,048 AGVs.
const ASY_VS_ALT: (&str, usize, f64) = ("random:160:0.1", 2048, 0.71);

/// Lockstep HR-steps measured per row, after a warm-up.
const WARMUP: u64 = 50;
const STEPS: u64 = 300;

/// (p50, p99, max) step latency in microseconds, and the mean macro
/// inferences per measured step.
fn p99_us(spec: &str, agents: usize, scheduler: Scheduler) -> (u64, u64, u64, f64) {
    let mut sc = scenario(spec, agents, 1);
    let ctl = Controller::builder(sc.map.clone(), agents)
        .scheduler(scheduler)
        .policy(Policy::Learned.make(agents))
        .build()
        .unwrap();
    let starts = sc.starts.clone();
    let mut ep = Episode::new(ctl, &starts, sc.workload.source(), true).unwrap();
    for _ in 0..WARMUP {
        ep.step().unwrap();
    }
    let mut lat = Vec::with_capacity(STEPS as usize);
    let mut inferences = 0u64;
    for _ in 0..STEPS {
        inferences += ep.step().unwrap().inferences as u64;
        lat.push(ep.last_step_us());
    }
    lat.sort_unstable();
    let q = |p: f64| lat[((lat.len() - 1) as f64 * p).round() as usize];
    let per_step = inferences as f64 / STEPS as f64;
    (q(0.5), q(0.99), *lat.last().unwrap(), per_step)
}

fn main() -> ExitCode {
    // criterion-style flags from `cargo bench` are ignored.
    let scale: f64 = std::env::var("HIRAD_BUDGET_SCALE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.0);
    let mut failed = false;
    println!(
        "{:<16} {:>6} {:>5} {:>9} {:>9} {:>9} {:>10} {:>9}  result",
        "map", "AGVs", "mode", "p50 us", "p99 us", "max us", "budget us", "inf/step"
    );
    for (spec, n, s, budget) in BUDGETS {
        let budget = (budget as f64 * scale) as u64;
        let (p50, p99, max, inf) = p99_us(spec, n, s);
        let ok = p99 <= budget;
        failed |= !ok;
        println!(
            "{spec:<16} {n:>6} {:>5} {p50:>9} {p99:>9} {max:>9} {budget:>10} {inf:>9.0}  {}",
            format!("{s:?}").to_lowercase(),
            if ok { "ok" } else { "MISSED" }
        );
    }
    let (spec, n, cut) = ASY_VS_ALT;
    let (_, asy, _, _) = p99_us(spec, n, Scheduler::Asy);
    let (_, alt, _, _) = p99_us(spec, n, Scheduler::Alt);
    let got = 1.0 - asy as f64 / alt as f64;
    let want = (cut * scale).min(cut);
    let ok = got >= want;
    failed |= !ok;
    println!(
        "Asy-DVC vs Alt-DVC at {n} AGVs: p99 {asy} us vs {alt} us, {:.0}% below (budget >= {:.0}%)  {}",
        got * 100.0,
        cut * 100.0,
        if ok { "ok" } else { "MISSED" }
    );
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
