//! What a driver run did: how it ended and its counters, printed as one
//! line and (with `--json`) as one JSON object.

use super::DriveArgs;
use crate::faults::FaultStats;

/// How a driver run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveEnd {
    /// The controller sent the end-of-run frame.
    EndOfRun,
    /// SIGINT or SIGTERM.
    Signal,
    /// No command for `--idle-exit` seconds.
    Idle,
}

/// Summary of a driver run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriveReport {
    /// How it ended (None while running).
    pub end: Option<DriveEnd>,
    /// Last HR-step integrated.
    pub step: u64,
    /// Command frames applied.
    pub frames: u64,
    /// Command frames rejected.
    pub rejected: u64,
    /// Command frames for a step already applied (crossed retransmits).
    pub stale_commands: u64,
    /// Times the driver adopted a controller counting from a lower step.
    pub adopted: u64,
    /// Vehicle-steps run under the watchdog (no usable command).
    pub watchdog_steps: u64,
    /// Cells moved by the vehicles under commands.
    pub moved_cells: u64,
    /// State frames published (duplicates and heartbeats included).
    pub published: u64,
    /// State frames dropped (`--drop-states`).
    pub dropped_states: u64,
    /// State frames published twice (`--dup-states`).
    pub duplicated_states: u64,
    /// Command frames discarded as lost (`--drop-commands`).
    pub dropped_commands: u64,
    /// Heartbeats: last state frame published again.
    pub heartbeats: u64,
    /// Step of the vehicle state file the driver resumed from.
    pub resumed_from: Option<u64>,
    /// Step of the first command applied.
    pub first_command: Option<u64>,
    /// Dead predecessor nodes whose resources the driver removed.
    pub cleaned_predecessors: u64,
    /// Vehicle state file writes.
    pub persisted: u64,
    /// Slowest write, microseconds.
    pub persist_max_us: u64,
    /// All writes, microseconds.
    pub persist_total_us: u64,
    /// What the fault layer did.
    pub faults: FaultStats,
}

pub(super) fn summary_json(a: &DriveArgs, r: &DriveReport, end: DriveEnd) -> serde_json::Value {
    let f = &r.faults;
    serde_json::json!({
        "driver": a.driver,
        "end": format!("{end:?}"),
        "step": r.step,
        "frames": r.frames,
        "rejected": r.rejected,
        "stale_commands": r.stale_commands,
        "adopted": r.adopted,
        "watchdog_steps": r.watchdog_steps,
        "moved_cells": r.moved_cells,
        "published": r.published,
        "dropped_states": r.dropped_states,
        "duplicated_states": r.duplicated_states,
        "dropped_commands": r.dropped_commands,
        "heartbeats": r.heartbeats,
        "resumed_from": r.resumed_from,
        "first_command": r.first_command,
        "cleaned_predecessors": r.cleaned_predecessors,
        "persisted": r.persisted,
        "persist_max_us": r.persist_max_us,
        "persist_mean_us": r.persist_total_us.checked_div(r.persisted).unwrap_or(0),
        "faulty": f.faulty,
        "spells": f.spells,
        "halted_steps": f.halted_steps,
        "delayed_starts": f.delayed_starts,
        "late_commands": f.late_commands,
    })
}
