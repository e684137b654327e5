//! Builds a runnable workload from a map spec (paper, "AGV Networks and
//! Experiment Designs"): random worlds with one-shot start/goal pairs,
//! Warehouse Layout-A with the lifelong pick-up -> drop-off stream, or a
//! MovingAI map with its scenario (the first N agents).

use crate::tasks::{LifelongConfig, LifelongTasks, OneShotTasks, TaskError, TaskSource};
use hr_model::fleet_args::FleetArgs;
use hr_model::map::spec::MapSpec;
use hr_model::map::{CoarseMap, GridId};
use hr_model::placement::{Fleet, Placement, PlacementError, place};
use std::path::Path;

/// A workload's task source.
// One per run, moved once: boxing the larger variant would buy nothing.
#[allow(clippy::large_enum_variant)]
pub enum Workload {
    /// One task per AGV.
    OneShot(OneShotTasks),
    /// The lifelong warehouse stream.
    Lifelong(LifelongTasks),
}

impl Workload {
    /// As the trait object the runner drives.
    pub fn source(&mut self) -> &mut dyn TaskSource {
        match self {
            Workload::OneShot(t) => t,
            Workload::Lifelong(t) => t,
        }
    }
    /// True for one-shot workloads.
    pub fn is_one_shot(&self) -> bool {
        matches!(self, Workload::OneShot(_))
    }
}

/// Map, start grids and tasks of one run.
pub struct Scenario {
    /// The map.
    pub map: CoarseMap,
    /// Start grid of each AGV.
    pub starts: Vec<GridId>,
    /// Tasks.
    pub workload: Workload,
}

/// Errors building a scenario.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The map, its scenario or the fleet size is unusable.
    #[error(transparent)]
    Placement(#[from] PlacementError),
    /// Task points are bad.
    #[error(transparent)]
    Task(#[from] TaskError),
}

/// Builds the scenario for `spec` with `agents` AGVs.
pub fn build(
    spec: &MapSpec,
    scen: Option<&Path>,
    agents: usize,
    seed: u64,
    lifelong_tasks: u32,
) -> Result<Scenario, ScenarioError> {
    scenario_of(
        place(spec, scen, agents, seed)?,
        agents,
        seed,
        lifelong_tasks,
    )
}

/// Builds the scenario of the fleet options (map, scenario or stations,
/// size, seed): the same fleet the drivers place from them.
pub fn build_fleet(f: &FleetArgs, lifelong_tasks: u32) -> Result<Scenario, ScenarioError> {
    scenario_of(f.place()?, f.agents, f.seed, lifelong_tasks)
}

fn scenario_of(
    Placement { map, fleet }: Placement,
    agents: usize,
    seed: u64,
    lifelong_tasks: u32,
) -> Result<Scenario, ScenarioError> {
    match fleet {
        Fleet::OneShot(pairs) => {
            let tasks = OneShotTasks::new(&map, pairs.iter().map(|p| (p.start, p.goal)))?;
            let starts = tasks.starts().to_vec();
            Ok(Scenario {
                map,
                starts,
                workload: Workload::OneShot(tasks),
            })
        }
        Fleet::Lifelong {
            starts,
            pickups,
            dropoffs,
        } => {
            let config = LifelongConfig {
                total_tasks: lifelong_tasks,
                seed,
            };
            let tasks = LifelongTasks::new(&map, &pickups, &dropoffs, agents, config)?;
            Ok(Scenario {
                map,
                starts,
                workload: Workload::Lifelong(tasks),
            })
        }
    }
}
