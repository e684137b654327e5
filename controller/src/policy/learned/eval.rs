//! SR1 of the single-agent routing policy (paper, "RL-Routing Training
//! Performance", table of training results): success rate on fresh random
//! maps and mean path length against the BFS shortest path.
//!
//! An episode fails when the AGV has not reached its goal after
//! `4 * shortest + 50` decisions. Episodes run in parallel lanes, one LSTM
//! state per lane, so one batched forward pass serves all lanes.

use super::LearnedPolicy;
use super::fast::BatchError;
use crate::observe::{OBS_LEN, Occupancy, write_observation};
use crate::policy::{ACTIONS, MacroAction};
use hr_model::map::{CoarseMap, GridId, MapError, random_map, random_start_goals};

/// Result of [`single_agent_success`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sr1Report {
    /// Episodes run.
    pub episodes: usize,
    /// Episodes that reached the goal.
    pub successes: usize,
    /// successes / episodes.
    pub success_rate: f64,
    /// Mean decisions of the successful episodes.
    pub mean_steps: f64,
    /// Mean BFS shortest path of the successful episodes.
    pub mean_shortest: f64,
    /// Total steps over total shortest path, successful episodes.
    pub steps_ratio: f64,
}

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The random world could not be built.
    #[error(transparent)]
    Map(#[from] MapError),
    /// The policy refused a batch.
    #[error(transparent)]
    Batch(#[from] BatchError),
    /// Nothing to evaluate.
    #[error("an evaluation needs at least one episode")]
    NoEpisodes,
}

/// Per-grid dynamic obstacles of a single-agent world: grids held by (static)
/// other AGVs and exclusion-zone grids of higher-priority AGVs.
#[derive(Debug, Clone, Default)]
pub struct Cells {
    /// Other AGV on a grid.
    pub agv: Vec<bool>,
    /// Exclusion zone on a grid.
    pub zone: Vec<bool>,
}

impl Occupancy for Cells {
    fn other_agv(&self, g: GridId) -> bool {
        self.agv.get(g as usize).copied().unwrap_or(false)
    }
    fn higher_priority_zone(&self, g: GridId) -> bool {
        self.zone.get(g as usize).copied().unwrap_or(false)
    }
}

/// One single-agent routing episode.
#[derive(Debug, Clone)]
pub struct Episode {
    /// The map.
    pub map: CoarseMap,
    /// Dynamic obstacles (none in SR1).
    pub cells: Cells,
    /// Current grid.
    pub pos: GridId,
    /// Goal grid.
    pub goal: GridId,
    /// BFS shortest path from the start over the static map.
    pub shortest: u32,
    /// Decisions taken.
    pub steps: u32,
}

/// What applying an action did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Moved one grid.
    Moved,
    /// Stayed on purpose.
    Stayed,
    /// Tried to move into an obstacle, an AGV or off the map; stayed.
    Collided,
}

impl Episode {
    /// A fresh episode on a `size` x `size` random map of obstacle `density`.
    pub fn random(size: u32, density: f64, seed: u64) -> Result<Episode, MapError> {
        let map = random_map(size, density, seed)?;
        let task = random_start_goals(&map, 1, splitmix(seed))?;
        let (start, goal) = task
            .first()
            .map(|t| (t.start, t.goal))
            .ok_or_else(|| MapError::Invalid("no task drawn".into()))?;
        let shortest = bfs_length(&map, start, goal)
            .ok_or_else(|| MapError::Invalid("goal unreachable".into()))?;
        let cells = Cells {
            agv: vec![false; map.len()],
            zone: vec![false; map.len()],
        };
        Ok(Episode {
            map,
            cells,
            pos: start,
            goal,
            shortest,
            steps: 0,
        })
    }

    /// Writes the observation and returns the valid-action mask.
    pub fn observe(&self, out: &mut [f32]) -> [bool; ACTIONS] {
        write_observation(&self.map, &self.cells, self.pos, self.goal, out)
    }

    /// Whether the AGV is on its goal.
    pub fn reached(&self) -> bool {
        self.pos == self.goal
    }

    /// Applies `a`, counting one decision.
    pub fn apply(&mut self, a: MacroAction) -> Outcome {
        self.steps += 1;
        let Some(d) = a.dir() else {
            return Outcome::Stayed;
        };
        match self.map.free_neighbor(self.pos, d) {
            Some(n) if !self.cells.other_agv(n) => {
                self.pos = n;
                Outcome::Moved
            }
            _ => Outcome::Collided,
        }
    }
}

/// BFS path length from `start` to `goal` over the static map.
pub fn bfs_length(map: &CoarseMap, start: GridId, goal: GridId) -> Option<u32> {
    let mut dist = vec![u16::MAX; map.len()];
    let mut queue = vec![0; map.len()];
    map.bfs_distances(goal, &mut dist, &mut queue);
    dist.get(start as usize)
        .copied()
        .filter(|&d| d != u16::MAX)
        .map(u32::from)
}

/// Step limit of an SR1 episode.
pub fn step_limit(shortest: u32) -> u32 {
    4 * shortest + 50
}

/// SplitMix64 step, for deriving per-episode seeds.
pub fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[derive(Default)]
struct Totals {
    done: usize,
    successes: usize,
    steps: u64,
    shortest: u64,
}

impl Totals {
    fn report(&self) -> Sr1Report {
        let s = self.successes.max(1) as f64;
        Sr1Report {
            episodes: self.done,
            successes: self.successes,
            success_rate: self.successes as f64 / self.done.max(1) as f64,
            mean_steps: self.steps as f64 / s,
            mean_shortest: self.shortest as f64 / s,
            steps_ratio: self.steps as f64 / (self.shortest.max(1)) as f64,
        }
    }
}

/// SR1: greedy single-agent episodes on fresh `size` x `size` random maps of
/// obstacle `density`, seeded from `seed` (episode `e` uses map seed
/// `splitmix(seed + e)`). Uses the policy's first lanes as AGV indices and
/// resets their LSTM states.
pub fn single_agent_success(
    policy: &mut LearnedPolicy,
    size: u32,
    density: f64,
    episodes: usize,
    seed: u64,
) -> Result<Sr1Report, EvalError> {
    if episodes == 0 {
        return Err(EvalError::NoEpisodes);
    }
    let lanes = episodes.min(policy.max_agents()).min(64);
    let mut next = 0usize;
    let mut live: Vec<Option<Episode>> = Vec::with_capacity(lanes);
    for lane in 0..lanes {
        live.push(Some(Episode::random(
            size,
            density,
            splitmix(seed + next as u64),
        )?));
        next += 1;
        super::MacroPolicy::reset_agent(policy, lane as u32);
    }
    let mut totals = Totals::default();
    let mut obs = vec![0.0; lanes * OBS_LEN];
    let mut valid = vec![[false; ACTIONS]; lanes];
    let mut agvs = Vec::with_capacity(lanes);
    let mut lane_of = Vec::with_capacity(lanes);
    let mut out = vec![MacroAction::Stay; lanes];
    while live.iter().any(Option::is_some) {
        agvs.clear();
        lane_of.clear();
        for (lane, ep) in live.iter().enumerate() {
            if let Some(ep) = ep {
                let k = agvs.len();
                valid[k] = ep.observe(&mut obs[k * OBS_LEN..(k + 1) * OBS_LEN]);
                agvs.push(lane as u32);
                lane_of.push(lane);
            }
        }
        let k = agvs.len();
        policy.decide_rows(&agvs, &obs[..k * OBS_LEN], &valid[..k], &mut out)?;
        for (i, &lane) in lane_of.iter().enumerate() {
            let finished = live[lane]
                .as_mut()
                .and_then(|ep| step_lane(ep, out[i], &mut totals));
            if finished.is_some() {
                live[lane] = if next < episodes {
                    next += 1;
                    super::MacroPolicy::reset_agent(policy, lane as u32);
                    Some(Episode::random(
                        size,
                        density,
                        splitmix(seed + next as u64 - 1),
                    )?)
                } else {
                    None
                };
            }
        }
    }
    Ok(totals.report())
}

/// Applies one action; `Some(success)` when the episode ended.
fn step_lane(ep: &mut Episode, a: MacroAction, totals: &mut Totals) -> Option<bool> {
    ep.apply(a);
    let success = ep.reached();
    if !success && ep.steps < step_limit(ep.shortest) {
        return None;
    }
    totals.done += 1;
    if success {
        totals.successes += 1;
        totals.steps += u64::from(ep.steps);
        totals.shortest += u64::from(ep.shortest);
    }
    Some(success)
}
