//! The guide-path planner thread's scheduling class (its own test binary:
//! no other test's planner runs beside it). Off the step nothing waits for
//! a path, so the planner runs under `SCHED_IDLE` and never takes a core
//! from the step or its helpers; in lockstep the step waits for it, so it
//! keeps its priority.
#![cfg(target_os = "linux")]

use controller::policy::guide_path::{GuidePathConfig, Planning};
use controller::policy::guide_planner::Guides;
use hr_model::map::CoarseMap;

const SCHED_OTHER: u32 = 0;
const SCHED_IDLE: u32 = 5;

/// The scheduling policy of every thread of this process named `name`
/// (field 41 of `/proc/self/task/TID/stat`).
fn policies_of(name: &str) -> Vec<u32> {
    let tasks = std::fs::read_dir("/proc/self/task").expect("procfs");
    tasks
        .filter_map(|t| {
            let dir = t.ok()?.path();
            let comm = std::fs::read_to_string(dir.join("comm")).ok()?;
            (comm.trim() == name).then_some(())?;
            let stat = std::fs::read_to_string(dir.join("stat")).ok()?;
            // The fields after the command name, which is in parentheses.
            let rest = &stat[stat.rfind(')')? + 2..];
            rest.split(' ').nth(41 - 3)?.parse().ok()
        })
        .collect()
}

fn guides(planning: Planning) -> Guides {
    let map = CoarseMap::new_free("t", 6, 6).unwrap();
    let cfg = GuidePathConfig {
        planning,
        ..GuidePathConfig::default()
    };
    Guides::new(&map, 1, cfg)
}

#[test]
fn the_planner_runs_idle_unless_the_step_waits_for_it() {
    // The kernel keeps 15 bytes of a thread's name.
    let name = "hirad-guide-pat";
    let off = guides(Planning::OffStep);
    assert_eq!(policies_of(name), [SCHED_IDLE]);
    drop(off);
    assert!(
        policies_of(name).is_empty(),
        "the planner ends with its step"
    );
    let _lockstep = guides(Planning::OffStepInLockstep);
    assert_eq!(policies_of(name), [SCHED_OTHER]);
}
