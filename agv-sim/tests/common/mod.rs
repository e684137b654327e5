//! Shared test driver: scripted AGVs that follow the paper's velocity modes
//! (Mvx, Mxx, Mvv, Mvz via `Motion::next`) and command the vehicle
//! integrator with the claim limit at the center they would stop at.
#![allow(dead_code)]

use agv_driver::vehicle::{integrate, rest_state};
use hr_model::map::{CoarseMap, Dir, GridId};
use hr_model::velocity_modes::{DecisionPoint, ModeChoice, Motion};
use shm_types::{AgvCommand, AgvState};
use std::collections::VecDeque;

/// One AGV following a list of (direction, choice) decisions, consumed at
/// the decision points of its motion.
pub struct Scripted {
    pub motion: Motion,
    pub dir: Dir,
    pub script: VecDeque<(Dir, ModeChoice)>,
}

impl Scripted {
    pub fn new(dir: Dir, script: &[(Dir, ModeChoice)]) -> Scripted {
        Scripted {
            motion: Motion::REST,
            dir,
            script: script.iter().copied().collect(),
        }
    }

    /// The command for `step`, given the vehicle's state of `step - 1`.
    pub fn command(&mut self, map: &CoarseMap, state: &AgvState, step: u64) -> AgvCommand {
        let choice = match self.motion.decision_point() {
            DecisionPoint::None => ModeChoice::Hold,
            DecisionPoint::AtRest => match self.script.pop_front() {
                Some((d, c)) => {
                    self.dir = d;
                    c
                }
                None => ModeChoice::Hold,
            },
            DecisionPoint::Cruising => self.script.pop_front().map_or(ModeChoice::Stop, |s| s.1),
        };
        self.motion = self.motion.next(choice);
        let ahead = (self.motion.velocity as u32 + self.motion.stop_distance()) as i32;
        AgvCommand {
            step,
            agv_id: state.agv_id,
            advance_limit_node: center_ahead(map, state, self.dir, ahead),
            heading: self.dir.code(),
            target_velocity: self.motion.velocity,
            velocity_mode: self.motion.mode.code(),
            mode_phase: self.motion.phase,
            ..AgvCommand::default()
        }
    }
}

/// The grid whose center lies `cells` ahead of the state along `dir`.
pub fn center_ahead(map: &CoarseMap, s: &AgvState, dir: Dir, cells: i32) -> GridId {
    let (dr, dc) = dir.delta();
    map.hr()
        .grid_at_center(s.x_cells + dc * cells, s.y_cells + dr * cells)
        .expect("scripted stop point is a grid center on the map")
}

/// Runs scripted AGVs for `steps` HR-steps; returns every fleet state,
/// index 0 being `start`.
pub fn run_fleet(
    map: &CoarseMap,
    start: Vec<AgvState>,
    agents: &mut [Scripted],
    steps: u64,
) -> Vec<Vec<AgvState>> {
    let mut history = vec![start];
    for step in 1..=steps {
        let prev = history.last().expect("non-empty");
        let next: Vec<AgvState> = prev
            .iter()
            .zip(agents.iter_mut())
            .map(|(s, a)| {
                let cmd = a.command(map, s, step);
                integrate(map, s, Some(&cmd), step)
            })
            .collect();
        history.push(next);
    }
    history
}

/// An adversarial macro policy: picks uniformly among all five actions,
/// ignoring the mask.
pub struct RandomPolicy(pub rand_chacha::ChaCha8Rng);

impl controller::policy::MacroPolicy for RandomPolicy {
    fn name(&self) -> &str {
        "random"
    }
    fn needs_observations(&self) -> bool {
        false
    }
    fn decide(
        &mut self,
        _batch: &controller::policy::MacroBatch<'_>,
        out: &mut [controller::policy::MacroAction],
    ) {
        use rand::Rng;
        for a in out {
            *a = controller::policy::MacroAction::from_index(self.0.random_range(0..5));
        }
    }
}

/// A seeded random world and fleet, as [`random_fleet`] builds them.
#[derive(Debug, Clone, Copy)]
pub struct World {
    /// Side of the square map, grids.
    pub size: u32,
    /// Obstacle density.
    pub density: f64,
    /// AGVs asked for (at most half the free grids get one).
    pub agents: usize,
    /// The controller's scheduler.
    pub scheduler: controller::dvc::Scheduler,
    /// Routed by [`RandomPolicy`] rather than the heuristic.
    pub random_policy: bool,
    /// Seed of map, pairs and policy.
    pub seed: u64,
}

/// The world `w`: its map, a controller (`config` with the world's
/// scheduler) with every goal set, and distinct start/goal pairs. None when
/// the world has no room for the pairs.
pub fn random_fleet(
    w: &World,
    config: controller::dvc::ControllerConfig,
) -> Option<(
    CoarseMap,
    controller::dvc::Controller,
    Vec<hr_model::map::StartGoal>,
)> {
    use rand::SeedableRng;
    let map = hr_model::map::random::random_map(w.size, w.density, w.seed).unwrap();
    let agents = w.agents.min(map.free_count() / 2).max(1);
    let pairs = hr_model::map::random::random_start_goals(&map, agents, w.seed).ok()?;
    let policy: Box<dyn controller::policy::MacroPolicy> = if w.random_policy {
        Box::new(RandomPolicy(rand_chacha::ChaCha8Rng::seed_from_u64(w.seed)))
    } else {
        Box::new(controller::policy::GreedyGuidancePolicy::new())
    };
    let config = controller::dvc::ControllerConfig {
        scheduler: w.scheduler,
        ..config
    };
    let ctl = controller_with_goals(&map, &pairs, config, policy);
    Some((map, ctl, pairs))
}

/// A controller on `map` for one AGV per pair, built from `config` and
/// `policy`, with every pair's goal set.
pub fn controller_with_goals(
    map: &CoarseMap,
    pairs: &[hr_model::map::StartGoal],
    config: controller::dvc::ControllerConfig,
    policy: Box<dyn controller::policy::MacroPolicy>,
) -> controller::dvc::Controller {
    let mut ctl = controller::dvc::Controller::builder(map.clone(), pairs.len())
        .config(config)
        .policy(policy)
        .build()
        .unwrap();
    for (i, p) in pairs.iter().enumerate() {
        ctl.set_goal(i as u32, p.goal).unwrap();
    }
    ctl
}

/// Alt-DVC or Asy-DVC by a fair coin from `r`.
pub fn coin_scheduler(r: &mut rand_chacha::ChaCha8Rng) -> controller::dvc::Scheduler {
    use rand::Rng;
    if r.random_bool(0.5) {
        controller::dvc::Scheduler::Alt
    } else {
        controller::dvc::Scheduler::Asy
    }
}

/// Every AGV at rest on its pair's start, headings drawn from `rng`.
pub fn rest_at_starts(
    map: &CoarseMap,
    pairs: &[hr_model::map::StartGoal],
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Vec<AgvState> {
    use rand::Rng;
    pairs
        .iter()
        .enumerate()
        .map(|(i, p)| rest_state(map, i as u32, p.start, rng.random_range(0..4), 0))
        .collect()
}
