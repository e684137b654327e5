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
//! A second table gives each phase's median per row (the controller's
//! phase clock, `ControllerConfig::phase_clock`: 13 clock reads a step).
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
use controller::dvc::{Controller, STEP_PHASES, Scheduler};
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

/// What one row measured.
struct Row {
    /// Step latency quantiles in microseconds.
    p50: u64,
    p99: u64,
    max: u64,
    /// Mean macro inferences and network rows per measured step.
    inferences: f64,
    network_rows: f64,
    /// Median microseconds of each phase of the step ([`STEP_PHASES`]).
    phases: [f64; STEP_PHASES.len()],
}

/// Runs one row: `agents` AGVs on `spec`, `workers` helper threads.
fn measure(spec: &str, agents: usize, scheduler: Scheduler, workers: usize) -> Row {
    let mut sc = scenario(spec, agents, 1);
    let ctl = Controller::builder(sc.map.clone(), agents)
        .scheduler(scheduler)
        .workers(workers)
        .phase_clock(true)
        .policy(Policy::Shipped.make(agents))
        .build()
        .unwrap();
    let starts = sc.starts.clone();
    let mut ep = Episode::new(ctl, &starts, sc.workload.source(), true).unwrap();
    for _ in 0..WARMUP {
        ep.step().unwrap();
    }
    let mut lat = Vec::with_capacity(STEPS as usize);
    let mut phase_ns: Vec<Vec<u32>> = vec![Vec::with_capacity(STEPS as usize); STEP_PHASES.len()];
    let (mut inferences, mut network_rows) = (0u64, 0u64);
    for _ in 0..STEPS {
        let stats = ep.step().unwrap();
        inferences += stats.inferences as u64;
        network_rows += stats.network_rows as u64;
        lat.push(ep.last_step_us());
        for (all, &ns) in phase_ns.iter_mut().zip(&stats.phase_ns) {
            all.push(ns);
        }
    }
    lat.sort_unstable();
    let q = |p: f64| lat[((lat.len() - 1) as f64 * p).round() as usize];
    let per_step = |n: u64| n as f64 / STEPS as f64;
    let phases = std::array::from_fn(|k| {
        let v = &mut phase_ns[k];
        v.sort_unstable();
        v[v.len() / 2] as f64 / 1000.0
    });
    Row {
        p50: q(0.5),
        p99: q(0.99),
        max: *lat.last().unwrap(),
        inferences: per_step(inferences),
        network_rows: per_step(network_rows),
        phases,
    }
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
    let mut phases = Vec::with_capacity(BUDGETS.len());
    for (spec, n, s, workers, budget) in BUDGETS {
        let budget = (budget as f64 * scale) as u64;
        let r = measure(spec, n, s, workers);
        let ok = r.p99 <= budget;
        failed |= !ok;
        println!(
            "{spec:<16} {n:>6} {:>5} {:>7} {:>9} {:>9} {:>9} {budget:>10} {:>9.0} {:>9.0}  {}",
            format!("{s:?}").to_lowercase(),
            workers + 1,
            r.p50,
            r.p99,
            r.max,
            r.inferences,
            r.network_rows,
            if ok { "ok" } else { "MISSED" }
        );
        phases.push((n, workers + 1, r.phases));
    }
    // Where the time goes: each phase's median, one column per row above.
    println!();
    print!("{:<16}", "phase p50 us");
    for (n, threads, _) in &phases {
        print!(" {:>10}", format!("{n}/{threads}t"));
    }
    println!();
    for (k, name) in STEP_PHASES.iter().enumerate() {
        print!("{name:<16}");
        for (_, _, p) in &phases {
            print!(" {:>10.0}", p[k]);
        }
        println!();
    }
    println!();
    // Both on the loop thread alone, as in the paper's comparison.
    let (spec, n, cut) = ASY_VS_ALT;
    let asy = measure(spec, n, Scheduler::Asy, 0).p99;
    let alt = measure(spec, n, Scheduler::Alt, 0).p99;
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
