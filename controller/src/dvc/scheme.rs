//! The scheduler seam (paper, "Alternating Decision-Velocity Control" and
//! "Asynchronous Decision-Velocity Control"): a decision-velocity control
//! scheme decides two things per HR-step, whom the macro policy is asked
//! (every controlled AGV, or only those where a direction is actionable:
//! observation pruning) and how far each request may go past the zones of
//! higher-priority AGVs (pairwise checks, or the map-oriented grid index).
//!
//! A scheme sees flat per-AGV data, never the controller; see the dvc module
//! doc for how to add one.

use super::requests::Request;
use crate::exclusion::{ExclusionZone, ZoneIndex};
use crate::priority::PriorityKey;

/// One decision-velocity control scheme.
pub(super) struct Scheme {
    /// Name on command lines and in reports.
    pub label: &'static str,
    /// Whether the macro policy is asked for this AGV this step.
    pub inferred: fn(Candidate) -> bool,
    /// Priority resolution: sets each request's `granted` to the prefix of
    /// its grids it may take and returns how many requests were cut short
    /// (the potential collisions). Must not allocate.
    pub resolve: fn(Contest<'_>) -> u32,
}

/// What an inference rule knows of one AGV this step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Candidate {
    /// Under control (valid state, automatic, not held) and given a goal.
    pub controlled: bool,
    /// Controlled, at rest on a grid center short of its goal and not
    /// staying away after stepping aside: a direction is actionable now.
    pub actionable: bool,
}

/// The data priority resolution reads and writes, flat by AGV id.
pub(super) struct Contest<'a> {
    /// Exclusion zone per AGV: moving AGVs and requesters have one.
    pub zones: &'a [ExclusionZone],
    /// Priority key per AGV (larger wins).
    pub keys: &'a [PriorityKey],
    /// AGVs with a request this step.
    pub requesters: &'a [u32],
    /// Request per AGV (empty for the others).
    pub requests: &'a mut [Request],
    /// Grid index holding the zones of every AGV moving at ranking time.
    pub zone_index: &'a mut ZoneIndex,
}
