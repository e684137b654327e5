//! Single-agent training world (paper, appendix "Macro-RL-Routing Training"):
//! a random coarse map, a start and a goal in one connected area, rewards of
//! table "Reward Setting", and a shortest-path expert for the imitation warm
//! start. Static "other AGV" grids (channel 1 of W, masked like obstacles)
//! and exclusion zones around some of them (channel 2) teach the policy to
//! route around occupied grids.
//!
//! The expert's cost to enter a grid is 1, or `1 + ZONE_PENALTY` inside an
//! exclusion zone; AGV grids cannot be entered.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use controller::policy::learned::eval::{Episode, Outcome};
use controller::policy::{ACTIONS, MacroAction};
use hr_model::map::{Dir, GridId, MapError};

/// Reward for a move.
pub const REWARD_MOVE: f32 = -0.1;
/// Reward for staying.
pub const REWARD_STAY: f32 = -0.3;
/// Reward for a collision (a masked move; masking makes it rare).
pub const REWARD_COLLISION: f32 = -2.0;
/// Extra expert cost of entering an exclusion-zone grid.
pub const ZONE_PENALTY: u32 = 2;

const UNREACHABLE: u32 = u32::MAX;

/// Parameters of the worlds of one curriculum stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldSpec {
    /// Map side.
    pub size: u32,
    /// Obstacle density.
    pub density: f64,
    /// Fraction of free grids held by other AGVs.
    pub agv_density: f64,
    /// Reward for reaching the goal.
    pub goal_reward: f32,
}

/// One training episode with its expert.
pub struct TrainEnv {
    /// The episode.
    pub ep: Episode,
    /// Expert cost-to-go of every grid.
    cost: Vec<u32>,
    /// Step limit.
    pub limit: u32,
    /// Goal reward of this world.
    pub goal_reward: f32,
    /// Times each grid was entered (saturating).
    visits: Vec<u8>,
    /// Seed of the map and task, to replay the world.
    pub seed: u64,
}

/// Result of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Reward.
    pub reward: f32,
    /// The episode ended (goal or step limit).
    pub done: bool,
    /// It ended on the goal.
    pub success: bool,
}

impl TrainEnv {
    /// A fresh world.
    pub fn new(spec: &WorldSpec, rng: &mut ChaCha8Rng) -> Result<TrainEnv, MapError> {
        let seed = rng.random();
        TrainEnv::with_seed(spec, seed, rng)
    }

    /// The world of `seed` (map, start and goal); other AGVs from `rng`.
    pub fn with_seed(
        spec: &WorldSpec,
        seed: u64,
        rng: &mut ChaCha8Rng,
    ) -> Result<TrainEnv, MapError> {
        let mut ep = Episode::random(spec.size, spec.density, seed)?;
        place_agvs(&mut ep, spec.agv_density, rng);
        let mut cost = expert_costs(&ep);
        if cost[ep.pos as usize] == UNREACHABLE {
            // The AGVs cut the start off: drop them for this episode.
            ep.cells.agv.fill(false);
            ep.cells.zone.fill(false);
            cost = expert_costs(&ep);
        }
        let limit = 2 * ep.shortest + 30;
        let mut visits = vec![0u8; ep.map.len()];
        visits[ep.pos as usize] = 1;
        Ok(TrainEnv {
            ep,
            cost,
            limit,
            goal_reward: spec.goal_reward,
            visits,
            seed,
        })
    }

    /// Actions the expert considers optimal (Stay when the goal cannot be
    /// reached).
    pub fn expert(&self, valid: &[bool; ACTIONS]) -> [bool; ACTIONS] {
        let mut opt = [false; ACTIONS];
        let here = self.cost[self.ep.pos as usize];
        if here != UNREACHABLE && here != 0 {
            for d in Dir::ALL {
                let a = d as usize;
                if let Some(n) = self.ep.map.free_neighbor(self.ep.pos, d)
                    && valid[a]
                    && self.cost[n as usize] != UNREACHABLE
                    && self.cost[n as usize] + self.enter_cost(n) == here
                {
                    opt[a] = true;
                }
            }
        }
        if !opt.iter().any(|&o| o) {
            opt[MacroAction::Stay as usize] = true;
        }
        opt
    }

    /// Whether the AGV stands on a grid it had already visited (it is
    /// looping or backtracking).
    pub fn revisiting(&self) -> bool {
        self.visits[self.ep.pos as usize] > 1
    }

    fn enter_cost(&self, g: GridId) -> u32 {
        if self.ep.cells.zone[g as usize] {
            1 + ZONE_PENALTY
        } else {
            1
        }
    }

    /// Applies `a` and returns the reward.
    pub fn step(&mut self, a: MacroAction) -> Step {
        let mut reward = match self.ep.apply(a) {
            Outcome::Moved => REWARD_MOVE,
            Outcome::Stayed => REWARD_STAY,
            Outcome::Collided => REWARD_COLLISION,
        };
        let v = &mut self.visits[self.ep.pos as usize];
        *v = v.saturating_add(1);
        let success = self.ep.reached();
        if success {
            reward += self.goal_reward;
        }
        Step {
            reward,
            done: success || self.ep.steps >= self.limit,
            success,
        }
    }
}

/// Marks `agv_density` of the free grids (not start or goal) as other AGVs,
/// and the exclusion zone (two ahead, left, right, rear) of half of them.
fn place_agvs(ep: &mut Episode, agv_density: f64, rng: &mut ChaCha8Rng) {
    if agv_density <= 0.0 {
        return;
    }
    let n = (ep.map.free_count() as f64 * agv_density).round() as usize;
    let cells = ep.map.len() as u32;
    let mut placed = 0;
    for _ in 0..n * 4 {
        if placed == n {
            break;
        }
        let g = rng.random_range(0..cells);
        if ep.map.is_blocked(g) || g == ep.pos || g == ep.goal || ep.cells.agv[g as usize] {
            continue;
        }
        ep.cells.agv[g as usize] = true;
        placed += 1;
        if rng.random_bool(0.5) {
            let heading = Dir::ALL[rng.random_range(0..4)];
            mark_zone(ep, g, heading);
        }
    }
}

fn mark_zone(ep: &mut Episode, g: GridId, heading: Dir) {
    let ahead = ep.map.neighbor(g, heading);
    let zone = [
        ahead,
        ahead.and_then(|a| ep.map.neighbor(a, heading)),
        ep.map.neighbor(g, heading.left()),
        ep.map.neighbor(g, heading.right()),
        ep.map.neighbor(g, heading.reverse()),
    ];
    for z in zone.into_iter().flatten() {
        if z != ep.pos && z != ep.goal && !ep.map.is_blocked(z) && !ep.cells.agv[z as usize] {
            ep.cells.zone[z as usize] = true;
        }
    }
}

/// Dijkstra from the goal: cost-to-go of every grid.
fn expert_costs(ep: &Episode) -> Vec<u32> {
    let mut cost = vec![UNREACHABLE; ep.map.len()];
    let mut heap = BinaryHeap::new();
    cost[ep.goal as usize] = 0;
    heap.push(Reverse((0u32, ep.goal)));
    while let Some(Reverse((c, g))) = heap.pop() {
        if c > cost[g as usize] {
            continue;
        }
        let step = if ep.cells.zone[g as usize] {
            1 + ZONE_PENALTY
        } else {
            1
        };
        for d in Dir::ALL {
            if let Some(n) = ep.map.free_neighbor(g, d)
                && !ep.cells.agv[n as usize]
                && c + step < cost[n as usize]
            {
                cost[n as usize] = c + step;
                heap.push(Reverse((c + step, n)));
            }
        }
    }
    cost
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Follows the expert through 20 episodes on worlds of `spec` (seeded
    /// `seed`), up to each episode's step limit; `each` sees every chosen
    /// action and its step, `end` every finished episode.
    fn follow_expert(
        seed: u64,
        spec: WorldSpec,
        mut each: impl FnMut(MacroAction, &Step),
        end: impl Fn(&TrainEnv),
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for _ in 0..20 {
            let mut env = TrainEnv::new(&spec, &mut rng).unwrap();
            let mut obs = vec![0.0; controller::observe::OBS_LEN];
            while !env.ep.reached() && env.ep.steps < env.limit {
                let valid = env.ep.observe(&mut obs);
                let opt = env.expert(&valid);
                let a = MacroAction::from_index(opt.iter().position(|&o| o).unwrap());
                let s = env.step(a);
                each(a, &s);
            }
            end(&env);
        }
    }

    #[test]
    fn expert_follows_shortest_paths_on_free_maps() {
        let spec = WorldSpec {
            size: 20,
            density: 0.2,
            agv_density: 0.0,
            goal_reward: 5.0,
        };
        follow_expert(
            3,
            spec,
            |a, _| assert_ne!(a, MacroAction::Stay),
            |env| assert_eq!(env.ep.steps, env.ep.shortest),
        );
    }

    #[test]
    fn expert_routes_around_other_agvs() {
        let spec = WorldSpec {
            size: 30,
            density: 0.1,
            agv_density: 0.05,
            goal_reward: 5.0,
        };
        follow_expert(
            4,
            spec,
            |_, s| assert_ne!(s.reward, REWARD_COLLISION),
            |env| assert!(env.ep.reached()),
        );
    }
}
