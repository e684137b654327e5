//! End-to-end deadline benchmark: the whole loop over iceoryx2 with real
//! driver processes. For each fleet the multi-process demo runs (one
//! controller process, 4 driver processes, lockstep, learned policy,
//! Asy-DVC), and the drivers measure every step: from the moment the last
//! driver published its state frame (`FrameHeader::sent_ns`) to the moment
//! the last driver received its commands (`FrameHeader::peer_ns`, the
//! host's monotonic clock). A table is printed, with a non-zero exit when
//! a p99 budget is missed.
//!
//! `cargo bench -p benches --bench loop_deadline [-- --rt]`
//! (`HIRAD_BUDGET_SCALE` below 1 tightens every budget, to see it fail;
//! `--rt` runs the controller with its real-time set-up, `runtime::rt`.)
//!
//! Every step counts, start-up included (the fleet's first goals and
//! guidance fields), as a site would see it. The in-process step alone is
//! `--bench deadline`.

use std::process::{Command, ExitCode};

/// (map, AGVs, HR-steps, p99 budget in microseconds).
const ROWS: [(&str, usize, u64, u64); 3] = [
    ("random:160:0.1", 1024, 400, 1_500),
    ("random:160:0.1", 2048, 400, 2_500),
    ("random:400:0.1", 10_000, 300, 12_000),
];
const DRIVERS: usize = 4;

struct Run {
    loop_p50: u64,
    loop_p99: u64,
    loop_max: u64,
    window_p99: u64,
    /// Mean AGVs given to the macro policy, and rows that ran its
    /// network, per step.
    inferences: f64,
    network_rows: f64,
    misses: u64,
    collisions: u64,
    lost: u64,
    /// With `--rt`: the parts of the set-up refused, named.
    rt_refused: Vec<String>,
}

fn run(spec: &str, agents: usize, steps: u64, rt: bool) -> Result<Run, String> {
    let out = Command::new(env!("CARGO_BIN_EXE_loop-deadline-sim"))
        .args(["demo", "--json", "--map", spec])
        .args(rt.then_some("--rt"))
        .args(["--agents", &agents.to_string()])
        .args(["--drivers", &DRIVERS.to_string()])
        .args(["--steps", &steps.to_string()])
        // The real-time loop's planning: the step never waits for it.
        .args(["--guide-planning", "off-step"])
        .env("RUST_LOG", "warn")
        .output()
        .map_err(|e| format!("cannot start the demo: {e}"))?;
    let text = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        return Err(format!(
            "the demo exited with {}: {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let json = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .ok_or("the demo printed no JSON summary")?;
    let j: serde_json::Value = serde_json::from_str(json).map_err(|e| e.to_string())?;
    let u = |k: &str| {
        j[k].as_u64()
            .ok_or_else(|| format!("demo JSON has no number `{k}`"))
    };
    let f = |k: &str| {
        j[k].as_f64()
            .ok_or_else(|| format!("demo JSON has no number `{k}`"))
    };
    Ok(Run {
        loop_p50: u("loop_p50_us")?,
        loop_p99: u("loop_p99_us")?,
        loop_max: u("loop_max_us")?,
        window_p99: u("step_p99_us")?,
        inferences: f("inferences_per_step")?,
        network_rows: f("network_rows_per_step")?,
        misses: u("deadline_misses")?,
        collisions: u("collisions")?,
        lost: u("drivers_lost")?,
        rt_refused: ["memory", "scheduler", "cpu"]
            .into_iter()
            .filter(|p| j["rt"][p]["applied"] == false)
            .map(|p| format!("{p}: {}", j["rt"][p]["detail"]))
            .collect(),
    })
}

fn main() -> ExitCode {
    // criterion-style flags from `cargo bench` are ignored.
    let scale = benches::budget_scale();
    let rt = std::env::args().any(|a| a == "--rt");
    println!(
        "{:<16} {:>6} {:>7} {:>5} {:>9} {:>9} {:>9} {:>10} {:>10} {:>9} {:>9}  result",
        "map",
        "AGVs",
        "drivers",
        "mode",
        "p50 us",
        "p99 us",
        "max us",
        "budget us",
        "window p99",
        "inf/step",
        "net/step"
    );
    let mut failed = false;
    for (spec, n, steps, budget) in ROWS {
        let budget = (budget as f64 * scale) as u64;
        match run(spec, n, steps, rt) {
            Ok(r) => {
                let safe = r.collisions == 0 && r.lost == 0;
                let ok = r.loop_p99 <= budget && safe;
                failed |= !ok;
                println!(
                    "{spec:<16} {n:>6} {DRIVERS:>7} {:>5} {:>9} {:>9} {:>9} {budget:>10} {:>10} {:>9.0} {:>9.0}  {}",
                    "asy",
                    r.loop_p50,
                    r.loop_p99,
                    r.loop_max,
                    r.window_p99,
                    r.inferences,
                    r.network_rows,
                    match (ok, safe) {
                        (true, _) => "ok".to_string(),
                        (false, true) => "MISSED".to_string(),
                        (false, false) => format!(
                            "FAILED ({} collisions, {} drivers lost)",
                            r.collisions, r.lost
                        ),
                    }
                );
                for refused in &r.rt_refused {
                    println!("  --rt refused {refused}");
                }
                if r.misses > 0 {
                    println!("  ({} steps over the demo's 100 ms deadline)", r.misses);
                }
            }
            Err(e) => {
                failed = true;
                println!("{spec:<16} {n:>6} {DRIVERS:>7}   asy  FAILED: {e}");
            }
        }
    }
    if rt {
        println!(
            "controller run with --rt (memory locked, SCHED_FIFO, pinned) unless refused above"
        );
    }
    println!(
        "p50/p99/max: last state published -> last driver has its commands, as the drivers measure it; window p99: the controller's own (last state published -> last command out)"
    );
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
