//! Multi-process runs over iceoryx2 with real `agv-sim` processes: the
//! controller (`agv-sim control`), vehicle drivers (`agv-sim drive`) and
//! the orchestrator (`agv-sim demo`). Every test uses its own iceoryx2
//! prefix and checks that nothing of it is left in /dev/shm or
//! /tmp/iceoryx2 afterwards. Needs the binaries built first:
//! `cargo build --release --workspace --bins && cargo test --release -p hirad-tests`.

use hirad_tests::{Lines, Proc, Run, assert_clean, finish, u, unique_prefix};
use std::time::Duration;

const MAP: &str = "random:20:0.1";

fn run(prefix: &str, agents: usize, drivers: u32) -> Run<'_> {
    Run::new(prefix, MAP, agents, drivers, 3)
}

fn control(prefix: &str, agents: usize, drivers: u32, extra: &[&str]) -> (Proc, Lines) {
    run(prefix, agents, drivers).control(extra)
}

fn driver(prefix: &str, agents: usize, drivers: u32, d: u32, extra: &[&str]) -> Proc {
    run(prefix, agents, drivers).driver(d, extra)
}

#[test]
fn demo_lockstep_one_shot_two_drivers_no_collisions() {
    let prefix = unique_prefix("demo");
    let (mut demo, lines) = run(&prefix, 12, 2).demo(&["--steps", "3000", "--json"]);
    let r = finish(&mut demo, &lines, Duration::from_secs(120));
    assert_eq!(u(&r, "agents"), 12);
    assert_eq!(u(&r, "arrived"), 12, "one-shot instance completed: {r}");
    assert_eq!(r["end"], "Hook", "{r}");
    assert_eq!(u(&r, "collisions"), 0, "{r}");
    assert_eq!(u(&r, "kinematic_violations"), 0, "{r}");
    assert_eq!(u(&r, "frame_faults") + u(&r, "state_faults"), 0, "{r}");
    assert_eq!(u(&r, "monitored_steps") + 1, u(&r, "steps"), "{r}");
    // The controller process runs on the counting allocator: inside its
    // real-time windows the decision core allocates nothing; publishing
    // costs iceoryx2 0.10 one allocation per frame, no more.
    let w = &r["window_allocations"];
    assert!(w["frames"].as_u64().unwrap() > 0, "{r}");
    assert_eq!(w["decide"], 0, "{r}");
    assert!(
        w["publish"].as_u64().unwrap() <= w["frames"].as_u64().unwrap(),
        "{r}"
    );
    let [p50, p99, max] = ["step_p50_us", "step_p99_us", "step_max_us"].map(|k| u(&r, k));
    assert!(
        p50 <= p99 && p99 <= max,
        "latency percentiles in order: {r}"
    );
    assert!(u(&r, "deadline_misses") <= u(&r, "steps"), "{r}");
    // The drivers timed the whole loop (state frame published -> commands
    // received there) and reported it back in their frames.
    let [l50, l99, lmax] = ["loop_p50_us", "loop_p99_us", "loop_max_us"].map(|k| u(&r, k));
    assert!(
        0 < l50 && l50 <= l99 && l99 <= lmax && lmax < 60_000_000,
        "whole-loop percentiles reported and in order: {r}"
    );
    assert_clean(&prefix);
}

#[test]
fn rt_reports_every_part_of_its_set_up_and_the_run_goes_on() {
    let prefix = unique_prefix("rt");
    // A CPU no machine has: that part is refused by name, the rest is
    // applied or refused with its reason, and the fleet is served anyway.
    let (mut demo, lines) =
        run(&prefix, 12, 2).demo(&["--steps", "3000", "--json", "--rt", "--rt-cpu", "4000"]);
    let r = finish(&mut demo, &lines, Duration::from_secs(120));
    assert_eq!(u(&r, "arrived"), 12, "{r}");
    assert_eq!(u(&r, "collisions"), 0, "{r}");
    for part in ["memory", "scheduler", "cpu"] {
        let p = &r["rt"][part];
        assert!(p["applied"].is_boolean(), "{part}: {r}");
        assert!(
            !p["detail"].as_str().unwrap_or("").is_empty(),
            "{part}: {r}"
        );
    }
    assert_eq!(r["rt"]["cpu"]["applied"], false, "{r}");
    assert!(
        r["rt"]["cpu"]["detail"]
            .as_str()
            .unwrap()
            .contains("CPU 4000"),
        "{r}"
    );
    assert_clean(&prefix);
}

#[test]
fn killed_driver_is_held_and_the_rest_keeps_moving() {
    let prefix = unique_prefix("kill");
    let (agents, drivers) = (12, 2);
    let (mut ctl, lines) = control(
        &prefix,
        agents,
        drivers,
        &[
            "--steps",
            "1500",
            "--progress-every",
            "5",
            "--driver-timeout",
            "1",
        ],
    );
    // A vehicle-link delay makes the run slow enough to kill mid-way.
    let mut d0 = driver(&prefix, agents, drivers, 0, &["--delay-ms", "10"]);
    let mut d1 = driver(&prefix, agents, drivers, 1, &["--delay-ms", "10"]);
    assert!(
        lines.until_progress(20, Duration::from_secs(60)),
        "run reached step 20"
    );
    d1.kill(); // SIGKILL by PID
    let r = finish(&mut ctl, &lines, Duration::from_secs(120));
    let d0_status = d0
        .wait_for(Duration::from_secs(15))
        .expect("driver 0 exits");
    assert!(
        d0_status.success(),
        "driver 0 ended on end-of-run: {d0_status}"
    );
    assert!(u(&r, "drivers_lost") >= 1, "{r}");
    assert_eq!(r["lost_at_end"], serde_json::json!([1]), "{r}");
    assert!(
        u(&r, "moved_while_held") > 0,
        "driver 0's AGVs kept moving: {r}"
    );
    assert_eq!(u(&r, "collisions"), 0, "{r}");
    let first = 0..(agents / 2);
    assert!(
        u(&r, "arrived") >= first.len() as u64 / 2,
        "most of driver 0's AGVs arrived: {r}"
    );
    drop(d1);
    assert_clean(&prefix);
}

#[test]
fn invalid_state_frames_are_rejected_and_reported() {
    let prefix = unique_prefix("bad");
    let (agents, drivers) = (12, 2);
    let (mut ctl, lines) = control(&prefix, agents, drivers, &["--steps", "3000"]);
    // Driver 1 owns AGVs 6..12: garbage heading for AGV 7 at step 10, a
    // foreign id in AGV 9's slot at step 12.
    let _d0 = driver(&prefix, agents, drivers, 0, &[]);
    let _d1 = driver(
        &prefix,
        agents,
        drivers,
        1,
        &["--inject-garbage", "7@10", "--inject-foreign-id", "9@12"],
    );
    let r = finish(&mut ctl, &lines, Duration::from_secs(120));
    assert!(u(&r, "state_faults") >= 1, "{r}");
    assert!(u(&r, "frame_faults") >= 1, "{r}");
    let faults: Vec<String> = r["first_faults"]
        .as_array()
        .expect("first_faults")
        .iter()
        .map(|f| f.as_str().unwrap_or_default().to_string())
        .collect();
    assert!(
        faults
            .iter()
            .any(|f| f.contains("driver 1") && f.contains("AGV 7") && f.contains("heading")),
        "garbage heading reported with driver, AGV and field: {faults:?}"
    );
    assert!(
        faults
            .iter()
            .any(|f| f.contains("driver 1") && f.contains("AGV 9") && f.contains("agv_id")),
        "foreign id reported with driver, AGV and field: {faults:?}"
    );
    assert_eq!(u(&r, "drivers_lost"), 0, "{r}");
    assert_eq!(u(&r, "collisions"), 0, "{r}");
    assert_eq!(u(&r, "arrived"), agents as u64, "run completed: {r}");
    assert_clean(&prefix);
}
