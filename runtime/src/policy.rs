//! The macro policies a run can select (`--policy`, `--weights`): every
//! program that builds a controller (`hirad run`, `agv-sim control`,
//! `eval`, the suites) picks from the same list.

use controller::policy::fallback::FALLBACK_AFTER;
use controller::policy::guide_path::{GuidePathConfig, Planning};
use controller::policy::learned::PolicyLoadError;
use controller::policy::{GreedyGuidancePolicy, LearnedPolicy, LearnedWithFallback, MacroPolicy};
use std::path::Path;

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
    /// Builds the policy for a fleet of `agents` with the shipped weights.
    pub fn make(self, agents: usize) -> Result<Box<dyn MacroPolicy>, PolicyLoadError> {
        self.make_with(agents, None)
    }
    /// Builds the policy for a fleet of `agents`; the learned ones read
    /// `weights` (a burnpack file) when given, else the shipped weights.
    /// Greedy has no weights: asking it for some is refused.
    pub fn make_with(
        self,
        agents: usize,
        weights: Option<&Path>,
    ) -> Result<Box<dyn MacroPolicy>, PolicyLoadError> {
        self.make_with_traffic(agents, weights, Some(GuidePathConfig::default()))
    }
    /// [`make_with`](Self::make_with) with the greedy heuristic's
    /// congestion-aware guide paths set (`None`: the free-flow field).
    pub fn make_with_traffic(
        self,
        agents: usize,
        weights: Option<&Path>,
        traffic: Option<GuidePathConfig>,
    ) -> Result<Box<dyn MacroPolicy>, PolicyLoadError> {
        let net = || match weights {
            Some(p) => LearnedPolicy::load_file(p, agents),
            None => LearnedPolicy::load_default(agents),
        };
        Ok(match self {
            PolicyName::Greedy => match weights {
                Some(p) => {
                    return Err(PolicyLoadError::Io {
                        path: p.display().to_string(),
                        reason: "--weights is for the learned policies; greedy has none".into(),
                    });
                }
                None => Box::new(GreedyGuidancePolicy::new().with_guide_paths(traffic)),
            },
            PolicyName::Learned => {
                Box::new(LearnedWithFallback::new(net()?, FALLBACK_AFTER).with_guide_paths(traffic))
            }
            PolicyName::LearnedOnly => Box::new(net()?),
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

/// Where guide paths are planned (`--guide-planning`,
/// `controller::policy::guide_planner`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum GuidePlanning {
    /// In the step, within its expansion budget (reproducible; the step
    /// pays for the searches).
    InStep,
    /// On a thread of its own; the step never waits (the real-time loop).
    OffStep,
    /// Off the step, the step waiting for the answers to its asks: a
    /// planner that keeps up within the step (reproducible).
    Lockstep,
}

impl From<GuidePlanning> for Planning {
    fn from(p: GuidePlanning) -> Planning {
        match p {
            GuidePlanning::InStep => Planning::InStep,
            GuidePlanning::OffStep => Planning::OffStep,
            GuidePlanning::Lockstep => Planning::OffStepInLockstep,
        }
    }
}

impl GuidePlanning {
    /// Lower-case name, as on the command line.
    pub fn label(self) -> &'static str {
        match self {
            GuidePlanning::InStep => "in-step",
            GuidePlanning::OffStep => "off-step",
            GuidePlanning::Lockstep => "lockstep",
        }
    }
}
