//! The demo's report as text.

/// Prints the demo's report `r`, as text and, with `json`, as JSON last.
pub fn print(r: &serde_json::Value, json: bool) {
    let u = |k: &str| r[k].as_u64().unwrap_or(0);
    let over = if r["link"] == "vda5050" {
        "VDA 5050 vehicles through one adapter".to_string()
    } else {
        format!("{} driver processes", u("drivers"))
    };
    println!(
        "HiRAD multi-process demo: {} AGVs on {} over {over}, {} clock, {} HR-steps ({:.1} s)",
        u("agents"),
        r["map"].as_str().unwrap_or("?"),
        r["clock"].as_str().unwrap_or("?"),
        u("end_step"),
        r["runtime_s"].as_f64().unwrap_or(0.0)
    );
    if u("start_step") > 0 {
        println!(
            "last controller run: HR-steps {}..{} (took over at the drivers' step); the figures below are this run's unless marked otherwise",
            u("start_step"),
            u("end_step")
        );
    }
    println!(
        "tasks completed {} in total, {} in this run  throughput {:.1} tasks / 1,000 HR-steps",
        u("tasks_completed"),
        u("completed_this_run"),
        r["throughput_per_1000_steps"].as_f64().unwrap_or(0.0)
    );
    println!(
        "collisions {}  kinematic violations {}  obstacle hits {}  off-map {}  (monitor checked {} HR-steps of the whole fleet)",
        u("collisions"),
        u("kinematic_violations"),
        u("obstacle_hits"),
        u("off_map"),
        u("monitored_steps")
    );
    println!(
        "per-step latency (last state published -> last command out) p50/p99/max {}/{}/{} us; control step alone p50/p99 {}/{} us; deadline misses {}",
        u("step_p50_us"),
        u("step_p99_us"),
        u("step_max_us"),
        u("control_p50_us"),
        u("control_p99_us"),
        u("deadline_misses")
    );
    if r["link"] == "vda5050" {
        let p = |k: &str, q: &str| r[k][q].as_u64().unwrap_or(0) as f64 / 1000.0;
        let rejected: u64 = r["vda5050_rejected"]
            .as_object()
            .map_or(0, |m| m.values().filter_map(|v| v.as_u64()).sum());
        println!(
            "VDA 5050 through {}: orders {}  updates {}  states {}  rejected {}; broker vehicle -> adapter p50/p99 {:.1}/{:.1} ms; state -> order p50/p99 {:.1}/{:.1} ms",
            r["broker"].as_str().unwrap_or("?"),
            u("orders_sent"),
            u("order_updates_sent"),
            u("states_received"),
            rejected,
            p("broker_state_latency_us", "p50"),
            p("broker_state_latency_us", "p99"),
            p("state_to_command_latency_us", "p50"),
            p("state_to_command_latency_us", "p99"),
        );
    } else {
        println!(
            "whole loop at the drivers (last state published -> last driver has its commands) p50/p99/max {}/{}/{} us",
            u("loop_p50_us"),
            u("loop_p99_us"),
            u("loop_max_us")
        );
    }
    if r["clock"] == "lockstep" {
        println!(
            "lockstep round trip (commands out -> all states in, drivers integrating) p50/p99/max {}/{}/{} us",
            u("round_trip_p50_us"),
            u("round_trip_p99_us"),
            u("round_trip_max_us")
        );
    }
    println!(
        "frame faults {}  state faults {}  drivers lost {}",
        u("frame_faults"),
        u("state_faults"),
        u("drivers_lost")
    );
    println!(
        "tasks: issued {}  completed {}  in progress {}  (ledger consistent: {}; {} events recovered from the journal, {} journal events dropped)",
        u("tasks_issued"),
        u("tasks_completed"),
        u("tasks_in_progress"),
        r["ledger_consistent"],
        u("recovered_from_journal"),
        u("journal_events_dropped")
    );
    if u("controller_restarts") + u("driver_restarts") > 0 {
        println!(
            "chaos: controller restarts {}  driver restarts {}; over all controller runs: collisions {}  kinematic violations {}  obstacle hits {}  off-map {}",
            u("controller_restarts"),
            u("driver_restarts"),
            u("collisions_all_runs"),
            u("kinematic_violations_all_runs"),
            u("obstacle_hits_all_runs"),
            u("off_map_all_runs")
        );
    }
    println!(
        "RSS kB at start / end: controller {} / {}  drivers {} / {}",
        r["rss_start_kb"]["controller"],
        r["rss_end_kb"]["controller"],
        r["rss_start_kb"]["drivers"],
        r["rss_end_kb"]["drivers"]
    );
    if json {
        println!("{r}");
    }
}
