//! The learned macro policy with a deadlock fallback: every AGV is routed by
//! the learned policy (paper, "Macro-RL-Routing Layer"), except one that has
//! not got closer to its goal for `after` HR-steps; that one follows the
//! greedy guidance heuristic until its task ends. The learned policy was
//! trained single-agent with static obstacles: it reads an AGV ahead in an
//! aisle as a wall and turns back, so it never learned to break multi-AGV
//! standoffs. Handing back control at the first progress let an AGV gain
//! one grid per stall (measured on the MovingAI warehouse: one AGV shuttled
//! along a 1-wide aisle for 3,500 HR-steps, makespan 4,689 against 1,516
//! with the hand-over kept for the task).
//!
//! A handed-over AGV no longer runs the network (its LSTM state is reset
//! with its next task anyway): in crowds that is most rows, e.g. 8,559 of
//! 94,620 rows ran it on room-64-64-8 with 200 AGVs, and the step's p50
//! fell from 271 to 143 us with the same decisions.

use super::{
    GreedyGuidancePolicy, LearnedPolicy, MacroAction, MacroBatch, MacroPolicy, Preference,
};

/// Learned policy, greedy fallback for stalled AGVs.
pub struct LearnedWithFallback {
    learned: LearnedPolicy,
    greedy: GreedyGuidancePolicy,
    greedy_out: Vec<MacroAction>,
    greedy_prefs: Vec<Preference>,
    learned_prefs: Vec<Preference>,
    after: u32,
    /// Per AGV: handed over to the greedy heuristic for the rest of its task.
    stuck: Vec<bool>,
}

/// Default stall (HR-steps without a new best distance) before falling back.
pub const FALLBACK_AFTER: u32 = 150;

impl LearnedWithFallback {
    /// Wraps `learned`; buffers sized for its fleet.
    pub fn new(learned: LearnedPolicy, after: u32) -> LearnedWithFallback {
        let n = learned.max_agents();
        LearnedWithFallback {
            learned,
            greedy: GreedyGuidancePolicy::new(),
            greedy_out: vec![MacroAction::Stay; n],
            greedy_prefs: vec![[0.0; super::ACTIONS]; n],
            learned_prefs: vec![[0.0; super::ACTIONS]; n],
            after,
            stuck: vec![false; n],
        }
    }

    /// Hands the stalled AGVs among the first `n` rows over to the greedy
    /// heuristic; whether any row is handed over.
    fn mark_stalled(&mut self, batch: &MacroBatch<'_>, n: usize) -> bool {
        let mut any = false;
        for r in &batch.rows[..n] {
            if let Some(s) = self.stuck.get_mut(r.agv as usize) {
                *s |= r.stall >= self.after;
                any |= *s;
            }
        }
        any
    }
}

impl MacroPolicy for LearnedWithFallback {
    fn name(&self) -> &str {
        "learned+fallback"
    }
    fn needs_observations(&self) -> bool {
        true
    }
    fn decide(&mut self, batch: &MacroBatch<'_>, out: &mut [MacroAction]) {
        let n = batch.rows.len().min(self.greedy_out.len()).min(out.len());
        let mut prefs = std::mem::take(&mut self.learned_prefs);
        self.rank(batch, &mut out[..n], &mut prefs[..n]);
        self.learned_prefs = prefs;
    }
    /// The network runs only for the rows not handed over.
    fn rank(&mut self, batch: &MacroBatch<'_>, out: &mut [MacroAction], prefs: &mut [Preference]) {
        let n = batch.rows.len().min(self.greedy_out.len());
        let any = self.mark_stalled(batch, n);
        let stuck = &self.stuck;
        let handed_over = |agv: u32| stuck.get(agv as usize) == Some(&true);
        self.learned.rank_except(batch, out, prefs, &handed_over);
        if !any {
            return;
        }
        self.greedy.rank(
            batch,
            &mut self.greedy_out[..n],
            &mut self.greedy_prefs[..n],
        );
        for (i, row) in batch.rows[..n].iter().enumerate() {
            if handed_over(row.agv) {
                out[i] = self.greedy_out[i];
                prefs[i] = self.greedy_prefs[i];
            }
        }
    }
    fn network_rows(&self) -> u32 {
        self.learned.network_rows()
    }
    fn reset_agent(&mut self, agv: u32) {
        self.learned.reset_agent(agv);
        if let Some(s) = self.stuck.get_mut(agv as usize) {
            *s = false;
        }
    }
}
