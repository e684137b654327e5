//! Fleet snapshots shared by the criterion and deadline benchmarks: a
//! scenario run in process until the fleet is in motion, so a measured step
//! sees AGVs at rest, accelerating, cruising and braking.

use agv_sim::policy::PolicyName;
use agv_sim::runner::Episode;
use agv_sim::scenario::{self, Scenario};
use controller::dvc::{Controller, ControllerConfig, Scheduler};
use controller::policy::MacroPolicy;
use controller::policy::guide_path::{GuidePathConfig, Planning};
use hr_model::map::spec::MapSpec;
use shm_types::{AgvCommand, AgvState};

/// Which macro policy a benchmark runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Policy {
    /// The greedy heuristic baseline.
    Greedy,
    /// The shipped learned policy alone.
    Learned,
    /// What the real-time loop runs (`hirad run`, `agv-sim control`): the
    /// learned policy with its greedy fallback, guide paths planned off
    /// the step.
    Shipped,
}

impl Policy {
    /// Builds it for `agents`, as the programs do ([`PolicyName`]), guide
    /// paths planned off the step as in the real-time loop.
    pub fn make(self, agents: usize) -> Box<dyn MacroPolicy> {
        let off_step = GuidePathConfig {
            planning: Planning::OffStep,
            ..GuidePathConfig::default()
        };
        let name = match self {
            Policy::Greedy => PolicyName::Greedy,
            Policy::Learned => PolicyName::LearnedOnly,
            Policy::Shipped => PolicyName::Learned,
        };
        name.make_with_traffic(agents, None, Some(off_step))
            .expect("shipped weights load")
    }
}

/// A controller plus the states of one HR-step mid-episode.
pub struct Snapshot {
    /// Controller with goals set, ready to step `states`.
    pub controller: Controller,
    /// States of HR-step `t`.
    pub states: Vec<AgvState>,
    /// Command buffer.
    pub commands: Vec<AgvCommand>,
    /// The HR-step of `states`.
    pub t: u64,
}

/// Builds the scenario `spec` with `agents` AGVs.
pub fn scenario(spec: &str, agents: usize, seed: u64) -> Scenario {
    let spec: MapSpec = spec.parse().expect("valid map spec");
    scenario::build(&spec, None, agents, seed, 1_000_000).expect("scenario builds")
}

/// Runs `warmup` HR-steps of `spec` with `agents` AGVs, then returns a
/// controller of the given scheduler and policy holding the same goals.
pub fn snapshot(
    spec: &str,
    agents: usize,
    scheduler: Scheduler,
    policy: Policy,
    warmup: u64,
) -> Snapshot {
    let mut sc = scenario(spec, agents, 1);
    let build = |p: Policy| {
        let cfg = ControllerConfig {
            scheduler,
            ..ControllerConfig::default()
        };
        Controller::builder(sc.map.clone(), agents)
            .config(cfg)
            .policy(p.make(agents))
            .build()
            .unwrap()
    };
    let mut controller = build(policy);
    let warm = build(Policy::Greedy);
    let mut ep = Episode::new(warm, &sc.starts.clone(), sc.workload.source(), false).unwrap();
    for _ in 0..warmup {
        ep.step().unwrap();
    }
    for i in 0..agents as u32 {
        if let Some(g) = ep.controller().goal(i) {
            controller.set_goal(i, g).unwrap();
        }
    }
    let states = ep.states().to_vec();
    let t = ep.step_no();
    Snapshot {
        controller,
        commands: vec![AgvCommand::default(); agents],
        states,
        t,
    }
}

impl Snapshot {
    /// One control step on the snapshot.
    pub fn step(&mut self) {
        self.controller
            .step(self.t, &self.states, &mut self.commands)
            .unwrap();
    }
}

/// `HIRAD_BUDGET_SCALE` (default 1): every budget of the deadline benches
/// is multiplied by it, so below 1 tightens them all.
pub fn budget_scale() -> f64 {
    std::env::var("HIRAD_BUDGET_SCALE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.0)
}
