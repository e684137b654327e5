//! The macro policies a run can select (`--policy`).

use controller::policy::fallback::FALLBACK_AFTER;
use controller::policy::learned::PolicyLoadError;
use controller::policy::{GreedyGuidancePolicy, LearnedPolicy, LearnedWithFallback, MacroPolicy};

/// Selectable macro policies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PolicyName {
    /// Greedy descent of the shortest-path field (heuristic baseline).
    Greedy,
    /// The shipped burn-trained policy; an AGV stalled for 150 HR-steps is
    /// routed by the greedy heuristic for the rest of its task (default).
    Learned,
    /// The shipped burn-trained policy alone, no fallback.
    LearnedOnly,
}

impl PolicyName {
    /// Builds the policy for a fleet of `agents`.
    pub fn make(self, agents: usize) -> Result<Box<dyn MacroPolicy>, PolicyLoadError> {
        Ok(match self {
            PolicyName::Greedy => Box::new(GreedyGuidancePolicy::new()),
            PolicyName::Learned => Box::new(LearnedWithFallback::new(
                LearnedPolicy::load_default(agents)?,
                FALLBACK_AFTER,
            )),
            PolicyName::LearnedOnly => Box::new(LearnedPolicy::load_default(agents)?),
        })
    }
    /// Lower-case name.
    pub fn label(self) -> &'static str {
        match self {
            PolicyName::Greedy => "greedy",
            PolicyName::Learned => "learned",
            PolicyName::LearnedOnly => "learned-only",
        }
    }
}
