//! Faults at the driver processes, with real `agv-sim control` and `agv-sim
//! drive` processes over iceoryx2 (lockstep): vehicle faults (halts,
//! delays, late vehicles), lost and duplicated samples, and a driver that
//! is SIGKILLed and restarted from its vehicle state file. Each test checks
//! that the fault happened (the drivers' JSON summaries), that nobody
//! collided (the controller's safety monitor over every HR-step of the
//! whole fleet) and that the fleet kept moving. Every test uses its own
//! iceoryx2 prefix and checks that nothing of it is left behind. Needs the
//! binaries: `cargo build --release --workspace --bins`.

use hirad_tests::{Lines, Proc, Run, assert_clean, u, unique_prefix};
use serde_json::Value;
use std::sync::OnceLock;
use std::time::Duration;

const MAP: &str = "random:20:0.1";
const AGENTS: usize = 24;
const DRIVERS: u32 = 2;
const SEED: u64 = 3;
const REPORT_WAIT: Duration = Duration::from_secs(180);

/// Sum of `k` over the drivers' summaries.
fn sum(drivers: &[Value], k: &str) -> u64 {
    drivers.iter().map(|r| u(r, k)).sum()
}

fn fleet(prefix: &str) -> Run<'_> {
    Run::new(prefix, MAP, AGENTS, DRIVERS, SEED)
}

fn control(prefix: &str, extra: &[&str]) -> (Proc, Lines) {
    let mut args = vec!["--steps", "2000"];
    args.extend_from_slice(extra);
    fleet(prefix).control(&args)
}

/// A driver printing its JSON summary on stdout.
fn driver(prefix: &str, d: u32, extra: &[&str]) -> (Proc, Lines) {
    let mut args = vec!["--json"];
    args.extend_from_slice(extra);
    fleet(prefix).driver_lines(d, &args)
}

/// Waits for a process's JSON report and a successful exit.
fn finish(p: &mut Proc, lines: &Lines) -> Value {
    hirad_tests::finish(p, lines, REPORT_WAIT)
}

/// Controller report and driver summaries of one run in which driver `d`
/// gets `per_driver[d]` extra options.
fn run(tag: &str, ctl_extra: &[&str], per_driver: [&[&str]; 2]) -> (Value, Vec<Value>) {
    let prefix = unique_prefix(tag);
    let (mut ctl, ctl_lines) = control(&prefix, ctl_extra);
    let mut drivers: Vec<(Proc, Lines)> = (0..DRIVERS)
        .map(|d| driver(&prefix, d, per_driver[d as usize]))
        .collect();
    let r = finish(&mut ctl, &ctl_lines);
    let summaries = drivers.iter_mut().map(|(p, l)| finish(p, l)).collect();
    assert_clean(&prefix);
    (r, summaries)
}

/// Nobody collided or broke physics in any monitored HR-step, and every
/// driver was live at the end.
fn assert_safe(r: &Value) {
    assert_eq!(u(r, "collisions"), 0, "{r}");
    assert_eq!(u(r, "obstacle_hits") + u(r, "off_map"), 0, "{r}");
    assert_eq!(u(r, "kinematic_violations"), 0, "{r}");
    assert_eq!(
        u(r, "monitored_steps") + 1,
        u(r, "steps"),
        "every HR-step monitored: {r}"
    );
    assert_eq!(r["lost_at_end"], serde_json::json!([]), "{r}");
}

/// Safe, and the fleet got its work done.
fn assert_safe_and_done(r: &Value) {
    assert_safe(r);
    assert_eq!(r["end"], "Hook", "every AGV arrived (one-shot): {r}");
    assert_eq!(u(r, "arrived"), AGENTS as u64, "{r}");
}

/// The fault-free run the lost-sample runs are compared with (once per
/// test binary).
fn baseline() -> &'static (Value, Vec<Value>) {
    static BASE: OnceLock<(Value, Vec<Value>)> = OnceLock::new();
    BASE.get_or_init(|| run("base", &[], [&[], &[]]))
}

/// Whether driver `d` lost the run's very last command frame, which is
/// never sent again (the run ends with it): only then may it count one
/// frame less than in the baseline `b`.
fn last_frame_dropped(d: &Value, b: &Value) -> bool {
    u(d, "dropped_commands") > 0
        && u(d, "frames") + 1 == u(b, "frames")
        && u(d, "step") + 1 == u(b, "step")
}

/// Lockstep and a deterministic decision core: a lost or repeated sample
/// may cost time, never a different decision. Same steps, same distance
/// driven by each driver's vehicles as without faults.
fn assert_same_run_as_baseline(r: &Value, drivers: &[Value]) {
    let (base, base_drivers) = baseline();
    assert_eq!(u(r, "steps"), u(base, "steps"), "{r}\nbaseline {base}");
    for (d, b) in drivers.iter().zip(base_drivers) {
        if !last_frame_dropped(d, b) {
            assert_eq!(u(d, "frames"), u(b, "frames"), "{d}\nbaseline {b}");
        }
        assert_eq!(
            u(d, "moved_cells"),
            u(b, "moved_cells"),
            "{d}\nbaseline {b}"
        );
    }
}

#[test]
fn halting_and_delayed_vehicles_at_the_drivers_stay_collision_free() {
    let f: &[&str] = &["--faults", "30%"];
    let (r, drivers) = run("halts", &[], [f, f]);
    assert_safe_and_done(&r);
    for d in &drivers {
        assert_eq!(u(d, "faulty"), 4, "30% of 12 AGVs per driver: {d}");
    }
    assert!(sum(&drivers, "spells") > 0, "faults happened: {drivers:?}");
    assert!(
        sum(&drivers, "halted_steps") + sum(&drivers, "delayed_starts") > 0,
        "vehicles halted or started late: {drivers:?}"
    );
    assert_eq!(sum(&drivers, "late_commands"), 0, "no --late: {drivers:?}");
}

#[test]
fn late_vehicles_at_the_drivers_stay_collision_free_with_command_latency() {
    let f: &[&str] = &["--faults", "30%", "--late", "2"];
    let (r, drivers) = run("late", &["--command-latency", "2"], [f, f]);
    assert_safe(&r);
    assert!(
        u(&r, "arrived") >= AGENTS as u64 / 2,
        "the fleet kept moving: {r}"
    );
    // 4 faulty per driver split in thirds: at least one late vehicle each.
    for d in &drivers {
        assert!(u(d, "late_commands") > 0, "a late vehicle ran: {d}");
    }
}

/// A run with the lost-sample fault `f` at both drivers, checked to be safe
/// and done, to have had the fault (`counter`, summed over the drivers, is
/// above 0), to have lost no driver and to be the baseline's run. Returns
/// the controller report, the driver summaries and that sum.
fn lost_sample_run(tag: &str, f: &[&str], counter: &str) -> (Value, Vec<Value>, u64) {
    let (r, drivers) = run(tag, &[], [f, f]);
    assert_safe_and_done(&r);
    let n = sum(&drivers, counter);
    assert!(n > 0, "the fault happened ({counter}): {drivers:?}");
    assert_eq!(u(&r, "drivers_lost"), 0, "a lost sample costs latency: {r}");
    assert_same_run_as_baseline(&r, &drivers);
    (r, drivers, n)
}

#[test]
fn dropped_state_frames_are_recovered_by_the_heartbeat() {
    let (r, drivers, _) = lost_sample_run("dropst", &["--drop-states", "0.03"], "dropped_states");
    for d in &drivers {
        assert!(
            u(d, "heartbeats") >= u(d, "dropped_states"),
            "each dropped frame re-sent by a heartbeat: {d}"
        );
    }
    assert_eq!(u(&r, "frame_faults"), 0, "{r}");
}

#[test]
fn duplicated_state_frames_are_ignored() {
    let (r, _, dups) = lost_sample_run("dupst", &["--dup-states", "0.3"], "duplicated_states");
    assert!(
        u(&r, "repeated_frames") >= dups,
        "the controller saw and ignored every duplicate: {r}"
    );
    assert_eq!(u(&r, "frame_faults") + u(&r, "state_faults"), 0, "{r}");
}

#[test]
fn dropped_command_frames_are_retransmitted() {
    let f = ["--drop-commands", "0.03"];
    let (r, drivers, dropped) = lost_sample_run("dropcmd", &f, "dropped_commands");
    // A drop leaves the driver a step behind until the controller sends the
    // frame again (a retransmit can itself be dropped: more retransmits),
    // but for a drop of the run's last frame.
    let stale = sum(&drivers, "stale_commands");
    let (_, base_drivers) = baseline();
    let last = drivers
        .iter()
        .zip(base_drivers)
        .filter(|(d, b)| last_frame_dropped(d, b))
        .count() as u64;
    assert!(
        u(&r, "retransmits") + stale + last >= dropped,
        "every dropped frame was retransmitted: {r}\n{drivers:?}"
    );
    assert_eq!(u(&r, "retransmit_failures"), 0, "{r}");
    assert_eq!(u(&r, "frame_faults"), 0, "{r}");
}

#[test]
fn killed_driver_restarts_from_its_vehicle_state_and_rejoins() {
    let prefix = unique_prefix("restart");
    let state = std::env::temp_dir().join(format!("{prefix}vehicles1.txt"));
    let state_arg = state.to_string_lossy().to_string();
    let (mut ctl, lines) = control(&prefix, &["--progress-every", "5", "--driver-timeout", "1"]);
    // A vehicle-link delay makes the run slow enough to kill and restart
    // driver 1 mid-way, long before driver 0's AGVs are all home.
    let d1_args = ["--delay-ms", "20", "--vehicle-state", &state_arg];
    let (mut d0, d0_lines) = driver(&prefix, 0, &["--delay-ms", "20"]);
    let (mut d1, _) = driver(&prefix, 1, &d1_args);
    assert!(
        lines.until_progress(30, Duration::from_secs(60)),
        "run reached step 30"
    );
    d1.kill(); // SIGKILL by PID
    assert!(state.exists(), "driver 1 persisted its vehicles");
    // The fleet moves on without driver 1: it was declared lost.
    assert!(
        lines.until_progress(45, Duration::from_secs(60)),
        "run went on"
    );
    let (mut d1b, d1b_lines) = driver(&prefix, 1, &d1_args);
    let r = finish(&mut ctl, &lines);
    let s0 = finish(&mut d0, &d0_lines);
    let s1 = finish(&mut d1b, &d1b_lines);
    drop(d1);
    let resumed = s1["resumed_from"]
        .as_u64()
        .unwrap_or_else(|| panic!("restarted driver resumed from its file: {s1}"));
    let first = u(&s1, "first_command");
    assert!(resumed >= 25, "file is at the step of the kill: {s1}");
    assert!(
        first > resumed + 10,
        "the run went on while driver 1 was dead: {s1}"
    );
    assert!(
        u(&s1, "watchdog_steps") >= (first - resumed - 1) * 12,
        "the dead time ran under the vehicles' watchdog: {s1}"
    );
    assert!(
        u(&s1, "moved_cells") > 0,
        "driver 1's AGVs moved after the restart: {s1}"
    );
    assert!(u(&s0, "frames") > 0, "{s0}");
    assert!(u(&r, "drivers_lost") >= 1, "{r}");
    assert!(
        u(&r, "drivers_joined") > DRIVERS as u64,
        "driver 1 rejoined: {r}"
    );
    assert_eq!(u(&r, "frame_faults"), 0, "the rejoin was clean: {r}");
    assert_eq!(u(&r, "collisions"), 0, "{r}");
    assert_eq!(u(&r, "obstacle_hits") + u(&r, "off_map"), 0, "{r}");
    assert_eq!(r["end"], "Hook", "every AGV arrived, driver 1's too: {r}");
    assert_eq!(u(&r, "arrived"), AGENTS as u64, "{r}");
    assert_eq!(r["lost_at_end"], serde_json::json!([]), "{r}");
    assert!(
        !state.exists(),
        "the state file is removed at the end of the run"
    );
    assert_clean(&prefix);
}

#[test]
fn foreign_vehicle_state_file_is_a_clear_error() {
    let prefix = unique_prefix("foreign");
    let state = std::env::temp_dir().join(format!("{prefix}vehicles.txt"));
    // A file of driver 0 given to driver 1.
    std::fs::write(
        &state,
        format!(
            "hirad-vehicle-state 1\nmap {MAP}\nseed {SEED}\nfleet {AGENTS} drivers {DRIVERS} driver 0\nstep 5\n"
        ),
    )
    .unwrap();
    let state_arg = state.to_string_lossy().to_string();
    let out = fleet(&prefix).driver_output(1, &["--vehicle-state", &state_arg]);
    let _ = std::fs::remove_file(&state);
    assert!(!out.status.success(), "a foreign state file is refused");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&state.to_string_lossy().to_string())
            && err.contains("driver 0 of 2")
            && err.contains("driver 1 of 2"),
        "error names the file and the mismatch: {err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert_clean(&prefix);
}
