//! Where a fleet stands at the start of a run, from a map spec (paper, "AGV
//! Networks and Experiment Designs"): the seeded start/goal pairs of a
//! random world, the first N pairs of a MovingAI scenario, or distinct
//! seeded start grids off the station rows of Warehouse Layout-A (whose
//! tasks are lifelong and come from elsewhere). The controller, the
//! vehicle drivers and the simulator all place the same fleet from the
//! same spec, seed and size, so this is written once.

use crate::map::spec::MapSpec;
use crate::map::warehouse::{WarehouseLayout, warehouse_a};
use crate::map::{
    CoarseMap, GridId, MapError, StartGoal, Stations, load_scenario, load_stations,
    random_start_goals,
};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// A placed fleet.
pub struct Placement {
    /// The map.
    pub map: CoarseMap,
    /// One-shot pairs or lifelong starts.
    pub fleet: Fleet,
}

/// How the fleet of a [`Placement`] starts.
pub enum Fleet {
    /// One (start, goal) pair per AGV.
    OneShot(Vec<StartGoal>),
    /// Start grids; tasks come from the layout's stations.
    Lifelong {
        /// Start grid of each AGV.
        starts: Vec<GridId>,
        /// Pick-up stations.
        pickups: Vec<GridId>,
        /// Drop-off stations.
        dropoffs: Vec<GridId>,
    },
}

impl Placement {
    /// Start grid of each AGV.
    pub fn starts(&self) -> Vec<GridId> {
        match &self.fleet {
            Fleet::OneShot(pairs) => pairs.iter().map(|p| p.start).collect(),
            Fleet::Lifelong { starts, .. } => starts.clone(),
        }
    }
}

/// Errors placing a fleet.
#[derive(Debug, thiserror::Error)]
pub enum PlacementError {
    /// The map or scenario file is bad.
    #[error(transparent)]
    Map(#[from] MapError),
    /// A .map file needs its .scen.
    #[error("map file {0} needs a scenario (--scen FILE) or stations (--stations FILE)")]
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
    /// Stations were given for a map that has its own (or none).
    #[error("--stations is for .map files; {0} has its own tasks")]
    StationsNeedFile(String),
    /// One-shot goals and lifelong stations at once.
    #[error("--scen (one-shot goals) and --stations (lifelong tasks) exclude each other")]
    ScenAndStations,
    /// The map cannot hold the fleet.
    #[error("map {map} has {free} free start grids, {want} AGVs requested")]
    TooManyAgents {
        /// The map.
        map: String,
        /// Free grids available.
        free: usize,
        /// AGVs asked for.
        want: usize,
    },
}

/// Places `agents` AGVs on the map of `spec` (`scen` for a .map file).
///
/// ```
/// use hr_model::map::spec::MapSpec;
/// use hr_model::placement::{Fleet, place};
/// let p = place(&"random:20:0.1".parse::<MapSpec>().unwrap(), None, 5, 1).unwrap();
/// assert!(matches!(p.fleet, Fleet::OneShot(ref pairs) if pairs.len() == 5));
/// ```
pub fn place(
    spec: &MapSpec,
    scen: Option<&Path>,
    agents: usize,
    seed: u64,
) -> Result<Placement, PlacementError> {
    place_with(spec, scen, None, agents, seed)
}

/// [`place`], where a `.map` file may instead come with a station file
/// (`stations`, [`crate::map::stations`]): then the fleet runs lifelong
/// tasks between those stations, from seeded free start grids off them.
pub fn place_with(
    spec: &MapSpec,
    scen: Option<&Path>,
    stations: Option<&Path>,
    agents: usize,
    seed: u64,
) -> Result<Placement, PlacementError> {
    if let Some(st) = stations {
        let MapSpec::File(_) = spec else {
            return Err(PlacementError::StationsNeedFile(spec.to_string()));
        };
        if scen.is_some() {
            return Err(PlacementError::ScenAndStations);
        }
        let map = spec.build(seed)?;
        let Stations { pickups, dropoffs } = load_stations(st, &map)?;
        let is_station = |g: GridId| pickups.contains(&g) || dropoffs.contains(&g);
        let starts = seeded_starts(&map, agents, seed, |g| !is_station(g))?;
        return Ok(Placement {
            map,
            fleet: Fleet::Lifelong {
                starts,
                pickups,
                dropoffs,
            },
        });
    }
    match spec {
        MapSpec::Random { .. } => {
            let map = spec.build(seed)?;
            let pairs = random_start_goals(&map, agents, seed)?;
            Ok(Placement {
                map,
                fleet: Fleet::OneShot(pairs),
            })
        }
        MapSpec::File(path) => {
            let map = spec.build(seed)?;
            let scen =
                scen.ok_or_else(|| PlacementError::NoScenario(path.display().to_string()))?;
            let mut pairs = load_scenario(scen, &map)?;
            if pairs.len() < agents {
                return Err(PlacementError::TooFewAgents {
                    file: scen.display().to_string(),
                    have: pairs.len(),
                    want: agents,
                });
            }
            pairs.truncate(agents);
            Ok(Placement {
                map,
                fleet: Fleet::OneShot(pairs),
            })
        }
        MapSpec::WarehouseA(size) => {
            let WarehouseLayout {
                map,
                pickups,
                dropoffs,
            } = warehouse_a(*size);
            let starts = warehouse_starts(&map, agents, seed)?;
            Ok(Placement {
                map,
                fleet: Fleet::Lifelong {
                    starts,
                    pickups,
                    dropoffs,
                },
            })
        }
    }
}

/// Distinct random free grids off the station rows (top and bottom), seeded.
fn warehouse_starts(
    map: &CoarseMap,
    agents: usize,
    seed: u64,
) -> Result<Vec<GridId>, PlacementError> {
    let rows = 1..map.height() as i32 - 1;
    seeded_starts(map, agents, seed, |g| rows.contains(&map.row_col(g).0))
}

/// `agents` distinct free grids where `allowed` holds, seeded.
fn seeded_starts(
    map: &CoarseMap,
    agents: usize,
    seed: u64,
    allowed: impl Fn(GridId) -> bool,
) -> Result<Vec<GridId>, PlacementError> {
    let mut free: Vec<GridId> = (0..map.len() as GridId)
        .filter(|&g| !map.is_blocked(g) && allowed(g))
        .collect();
    if free.len() < agents {
        return Err(PlacementError::TooManyAgents {
            map: map.name().to_string(),
            free: free.len(),
            want: agents,
        });
    }
    free.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    free.truncate(agents);
    Ok(free)
}
