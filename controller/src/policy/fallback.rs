//! The learned macro policy with a deadlock fallback: every AGV is routed by
//! the learned policy (paper, "Macro-RL-Routing Layer"), except one that has
//! not got closer to its goal for `after` HR-steps; that one follows the
//! greedy guidance heuristic (which waits, then detours) until it makes
//! progress again. The learned policy was trained single-agent with static
//! obstacles and never learned to break multi-AGV standoffs; this bounds
//! such standoffs without changing its decisions anywhere else.

use super::{
    GreedyGuidancePolicy, LearnedPolicy, MacroAction, MacroBatch, MacroPolicy, Preference,
};

/// Learned policy, greedy fallback for stalled AGVs.
pub struct LearnedWithFallback {
    learned: LearnedPolicy,
    greedy: GreedyGuidancePolicy,
    greedy_out: Vec<MacroAction>,
    greedy_prefs: Vec<Preference>,
    after: u32,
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
            after,
        }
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
        self.learned.decide(batch, out);
        let n = batch.rows.len().min(self.greedy_out.len());
        if !batch.rows[..n].iter().any(|r| r.stall >= self.after) {
            return;
        }
        self.greedy.decide(batch, &mut self.greedy_out[..n]);
        for (i, row) in batch.rows[..n].iter().enumerate() {
            if row.stall >= self.after {
                out[i] = self.greedy_out[i];
            }
        }
    }
    fn rank(&mut self, batch: &MacroBatch<'_>, out: &mut [MacroAction], prefs: &mut [Preference]) {
        self.learned.rank(batch, out, prefs);
        let n = batch.rows.len().min(self.greedy_out.len());
        if !batch.rows[..n].iter().any(|r| r.stall >= self.after) {
            return;
        }
        self.greedy.rank(
            batch,
            &mut self.greedy_out[..n],
            &mut self.greedy_prefs[..n],
        );
        for (i, row) in batch.rows[..n].iter().enumerate() {
            if row.stall >= self.after {
                out[i] = self.greedy_out[i];
                prefs[i] = self.greedy_prefs[i];
            }
        }
    }
    fn reset_agent(&mut self, agv: u32) {
        self.learned.reset_agent(agv);
    }
}
