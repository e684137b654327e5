//! The macro policy seam (paper, "Macro-RL-Routing Layer"): a direction
//! decision for a batch of AGVs at decision points, from their observations.
//!
//! The decision core builds one [`MacroBatch`] per HR-step (buffers sized at
//! start-up) and calls [`MacroPolicy::decide`] once, which answers one
//! [`MacroAction`] per row, or [`MacroPolicy::rank`], which also says how much
//! each action is preferred. Implementations must not allocate in `decide`
//! or `rank` in the steady state.

use crate::guidance::GuidanceFields;
use crate::observe::OBS_LEN;
use crate::workers::Workers;
use hr_model::map::{CoarseMap, GridId};

pub mod action;
pub mod fallback;
pub mod guide_path;
pub mod guide_planner;
pub mod heuristic;
pub mod learned;
pub mod open_list;
pub mod turn_back;

pub use action::{ACTIONS, MacroAction};
pub use fallback::LearnedWithFallback;
pub use guide_planner::Routes;
pub use heuristic::GreedyGuidancePolicy;
pub use learned::LearnedPolicy;

/// One AGV asking for a direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatchRow {
    /// Fleet index of the AGV.
    pub agv: u32,
    /// Grid it rests on.
    pub pos: GridId,
    /// Its goal grid.
    pub goal: GridId,
    /// Its goal distance at `pos` (exact with a field, else Manhattan):
    /// the anchor of [`GuidanceFields::step`] for the grids around it.
    pub dist: u32,
    /// HR-steps it has been waiting at rest.
    pub waited: u32,
    /// HR-steps since it last got closer to its goal than ever before.
    pub stall: u32,
    /// Invalid-action mask: `valid[a]` false means action `a` must not be chosen.
    pub valid: [bool; ACTIONS],
}

/// Everything a policy may read for one batch.
pub struct MacroBatch<'a> {
    /// The coarse map.
    pub map: &'a CoarseMap,
    /// Shortest-path distance fields of the goals in use.
    pub guidance: &'a GuidanceFields,
    /// The AGVs to decide for.
    pub rows: &'a [BatchRow],
    /// Their observations, `OBS_LEN` floats each, row-major; empty when the
    /// policy said it does not need them.
    pub obs: &'a [f32],
    /// HR-step being decided (for deterministic tie-breaks).
    pub step: u64,
    /// Helper threads the policy may split its rows over (decisions are
    /// the same with or without).
    pub workers: Option<&'a Workers>,
}

impl MacroBatch<'_> {
    /// Observation of row `i`.
    pub fn observation(&self, i: usize) -> &[f32] {
        &self.obs[i * OBS_LEN..(i + 1) * OBS_LEN]
    }
}

/// How much a policy prefers each action of one row (indexed like
/// [`MacroAction`]): larger first; a masked action is `f32::NEG_INFINITY`.
pub type Preference = [f32; ACTIONS];

/// A macro routing policy shared by every AGV.
pub trait MacroPolicy: Send {
    /// Name for reports ("learned", "greedy-guidance", ...).
    fn name(&self) -> &str;
    /// Whether `decide` reads the observation tensors (W, u).
    fn needs_observations(&self) -> bool;
    /// Fills `out[i]` with the direction for `batch.rows[i]`. A returned move
    /// whose mask entry is false is treated as `Stay` by the caller.
    fn decide(&mut self, batch: &MacroBatch<'_>, out: &mut [MacroAction]);
    /// [`decide`](Self::decide), and the preference of every action of
    /// each row in `prefs`, for the decision core to try in ranked order
    /// (priority inheritance). The default ranks the decided action first
    /// and every other unmasked action after it, alike.
    fn rank(&mut self, batch: &MacroBatch<'_>, out: &mut [MacroAction], prefs: &mut [Preference]) {
        self.decide(batch, out);
        for ((p, &a), row) in prefs.iter_mut().zip(out.iter()).zip(batch.rows) {
            *p = std::array::from_fn(|k| match (k == a as usize, row.valid[k]) {
                (_, false) => f32::NEG_INFINITY,
                (true, true) => 1.0,
                (false, true) => 0.0,
            });
        }
    }
    /// Rows of the last call that ran a network (0 for policies without
    /// one; fewer than the batch when some were answered otherwise).
    fn network_rows(&self) -> u32 {
        0
    }
    /// Forget per-AGV memory (LSTM state, guide path) of `agv`, e.g. on a
    /// new task.
    fn reset_agent(&mut self, _agv: u32) {}
    /// Sizes per-AGV and per-grid buffers for `max_agents` AGVs on `map`
    /// (the controller calls it once, at start-up).
    fn prepare(&mut self, _map: &CoarseMap, _max_agents: usize) {}
    /// Work for this HR-step's `rows` that may run beside the step's own
    /// (guide paths asked of their planner thread); the controller calls
    /// it before the observations.
    fn plan_ahead(&mut self, _map: &CoarseMap, _step: u64, _rows: &[BatchRow]) {}
    /// Sets `aims[i]`, the grid the guidance vector u of `rows[i]` points
    /// at (the controller fills in the goals; a policy may put a waypoint
    /// instead). Called after [`plan_ahead`](Self::plan_ahead), before
    /// the network runs.
    fn aim(&mut self, _rows: &[BatchRow], _aims: &mut [GridId]) {}
    /// An operator blocked or freed `grid` (the controller calls it
    /// between steps).
    fn map_changed(&mut self, _grid: GridId, _blocked: bool) {}
    /// The routes the AGVs follow (their guide paths), for the micro
    /// layer to run as far as a route goes straight on and stop where it
    /// turns ([`Routes::straight_ahead`]); `None` without routes.
    fn routes(&self) -> Option<Routes<'_>> {
        None
    }
}
