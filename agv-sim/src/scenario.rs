//! Builds a runnable workload from a map spec (paper, "AGV Networks and
//! Experiment Designs"): random worlds with one-shot start/goal pairs,
//! Warehouse Layout-A with the lifelong pick-up -> drop-off stream, or a
//! MovingAI map with its scenario (the first N agents).

use crate::tasks::{LifelongConfig, LifelongTasks, OneShotTasks, TaskError, TaskSource};
use controller::map::spec::MapSpec;
use controller::map::warehouse::warehouse_a;
use controller::map::{CoarseMap, GridId, MapError, load_scenario, random::random_start_goals};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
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
    /// The map or scenario file is bad.
    #[error(transparent)]
    Map(#[from] MapError),
    /// Task points are bad.
    #[error(transparent)]
    Task(#[from] TaskError),
    /// A .map file needs its .scen.
    #[error("map file {0} needs a scenario: pass --scen FILE")]
    NoScenario(String),
    /// The scenario is too short.
    #[error("scenario {file} has {have} agents, {want} requested")]
    TooFewAgents {
        /// The file.
        file: String,
        /// Pairs in it.
        have: usize,
        /// Agents asked for.
        want: usize,
    },
    /// The warehouse cannot hold the fleet.
    #[error("warehouse {map} has {free} free start grids, {want} AGVs requested")]
    TooManyAgents {
        /// The map.
        map: String,
        /// Free grids available.
        free: usize,
        /// AGVs asked for.
        want: usize,
    },
}

/// Builds the scenario for `spec` with `agents` AGVs.
pub fn build(
    spec: &MapSpec,
    scen: Option<&Path>,
    agents: usize,
    seed: u64,
    lifelong_tasks: u32,
) -> Result<Scenario, ScenarioError> {
    match spec {
        MapSpec::Random { .. } => {
            let map = spec.build(seed)?;
            let pairs = random_start_goals(&map, agents, seed)?;
            one_shot(map, pairs.iter().map(|p| (p.start, p.goal)))
        }
        MapSpec::File(path) => {
            let map = spec.build(seed)?;
            let scen = scen.ok_or_else(|| ScenarioError::NoScenario(path.display().to_string()))?;
            let pairs = load_scenario(scen, &map)?;
            if pairs.len() < agents {
                return Err(ScenarioError::TooFewAgents {
                    file: scen.display().to_string(),
                    have: pairs.len(),
                    want: agents,
                });
            }
            one_shot(map, pairs[..agents].iter().map(|p| (p.start, p.goal)))
        }
        MapSpec::WarehouseA(size) => {
            let layout = warehouse_a(*size);
            let starts = warehouse_starts(&layout.map, agents, seed)?;
            let config = LifelongConfig {
                total_tasks: lifelong_tasks,
                seed,
            };
            let tasks = LifelongTasks::new(
                &layout.map,
                &layout.pickups,
                &layout.dropoffs,
                agents,
                config,
            )?;
            Ok(Scenario {
                map: layout.map,
                starts,
                workload: Workload::Lifelong(tasks),
            })
        }
    }
}

fn one_shot(
    map: CoarseMap,
    pairs: impl Iterator<Item = (GridId, GridId)>,
) -> Result<Scenario, ScenarioError> {
    let tasks = OneShotTasks::new(&map, pairs)?;
    let starts = tasks.starts().to_vec();
    Ok(Scenario {
        map,
        starts,
        workload: Workload::OneShot(tasks),
    })
}

/// Distinct random free grids off the station rows (top and bottom), seeded.
fn warehouse_starts(
    map: &CoarseMap,
    agents: usize,
    seed: u64,
) -> Result<Vec<GridId>, ScenarioError> {
    let rows = 1..map.height() as i32 - 1;
    let mut free: Vec<GridId> = (0..map.len() as GridId)
        .filter(|&g| !map.is_blocked(g) && rows.contains(&map.row_col(g).0))
        .collect();
    if free.len() < agents {
        return Err(ScenarioError::TooManyAgents {
            map: map.name().to_string(),
            free: free.len(),
            want: agents,
        });
    }
    free.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    free.truncate(agents);
    Ok(free)
}
