//! What the demo follows of its controller runs, and when it kills what.

use crate::checkpoint::{Checkpoint, MonitorTotals, Progress};
use crate::control::merge;
use serde::Deserialize;

/// What the demo learned about one controller process.
#[derive(Debug, Clone, Default)]
pub struct ControllerRun {
    pid: u32,
    /// SIGKILLed by the demo (its totals come from `checkpoint` lines).
    pub killed: bool,
    first_progress: Option<u64>,
    pub last_progress: u64,
    last_checkpoint: Checkpoint,
    pub report: Option<serde_json::Value>,
}

impl ControllerRun {
    pub fn new(pid: u32) -> ControllerRun {
        ControllerRun {
            pid,
            ..ControllerRun::default()
        }
    }

    /// Takes in one stdout line; returns the step of a progress line.
    pub fn line(&mut self, line: &str) -> Option<u64> {
        if let Ok(Progress(n)) = line.parse() {
            self.first_progress.get_or_insert(n);
            self.last_progress = n;
            return Some(n);
        }
        if let Ok(c) = line.parse::<Checkpoint>() {
            self.last_checkpoint = c;
        } else if line.starts_with('{') {
            self.report = serde_json::from_str(line).ok();
        }
        None
    }

    /// Monitor totals: the report's for a run that ended, else the last
    /// checkpoint's.
    pub fn totals(&self) -> MonitorTotals {
        match &self.report {
            Some(r) => MonitorTotals::deserialize(r).unwrap_or_default(),
            None => self.last_checkpoint.totals,
        }
    }

    pub fn json(&self) -> serde_json::Value {
        let report = |k: &str| self.report.as_ref().map(|r| r[k].clone());
        let completed = report("tasks_completed").and_then(|c| c.as_u64());
        let mut j = serde_json::json!({
            "pid": self.pid,
            "killed": self.killed,
            "first_progress": self.first_progress,
            "last_progress": self.last_progress,
            "start_step": report("start_step"),
            "tasks_completed": completed.unwrap_or(self.last_checkpoint.completed),
        });
        merge(&mut j, serde_json::json!(self.totals()));
        j
    }
}

/// When to kill what, in HR-steps as seen in progress lines.
pub struct Chaos {
    controller_every: u64,
    driver_every: u64,
    steps: u64,
    controller_at: u64,
    driver_at: u64,
    next_driver: u32,
    drivers: u32,
    pub controller_restarts: u64,
    pub driver_restarts: u64,
}

/// A kill the demo decided on.
pub enum Strike {
    Controller,
    Driver(u32),
}

impl Chaos {
    /// Kills the controller every `controller_every` and one of `drivers`
    /// drivers every `driver_every` HR-steps (0: never) of a run of `steps`.
    pub fn new(controller_every: u64, driver_every: u64, steps: u64, drivers: u32) -> Chaos {
        Chaos {
            controller_every,
            driver_every,
            steps,
            controller_at: 0,
            driver_at: 0,
            next_driver: 0,
            drivers,
            controller_restarts: 0,
            driver_restarts: 0,
        }
    }

    /// At most one kill per progress line; none in the last half period,
    /// so that a run is not killed while it delivers its report.
    pub fn strike(&mut self, step: u64) -> Option<Strike> {
        let due = |every: u64, at: u64| {
            every > 0 && step >= at + every && self.steps.saturating_sub(step) >= every / 2
        };
        if due(self.controller_every, self.controller_at) {
            self.controller_at = step;
            self.controller_restarts += 1;
            return Some(Strike::Controller);
        }
        if due(self.driver_every, self.driver_at) {
            self.driver_at = step;
            self.driver_restarts += 1;
            let d = self.next_driver;
            self.next_driver = (d + 1) % self.drivers;
            return Some(Strike::Driver(d));
        }
        None
    }
}
