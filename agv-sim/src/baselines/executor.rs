//! Executes PIBT's discrete steps under the HR kinematic model (paper,
//! "Random Map Testing": baselines run in the same simulator, vehicles and
//! safety monitor as HiRAD).
//!
//! Time model: one discrete PIBT step is one synchronous round of Mvx moves
//! (one grid, profile 1,2,2,2,2,1,0 = 7 HR-steps). A round is planned when
//! every AGV is at rest on a grid center and ends when every planned move
//! has finished (or was cancelled); then the next round is planned in the
//! same HR-step. Without faults and without following a round lasts 7
//! HR-steps. A follower (an AGV entering the grid its leader is vacating,
//! always in the leader's direction by PIBT's constraint) starts only once
//! its leader is seen moving, i.e. one HR-step later per link of a chain,
//! so the gap never drops below one grid even if the leader starts late.
//! That needs leaders to keep the Mvx profile once started; a vehicle that
//! halts mid-move brakes slower than Mvx (v = 1 to the next center), so
//! with a fault layer the executor is built [`PibtFleet::cautious`]: a
//! follower starts only when its leader has arrived.
//! A planned mover that halts before starting (FAULT), and every follower
//! waiting on it, is cancelled for the round.

use super::pibt::Pibt;
use crate::fleet::FleetControl;
use controller::dvc::{GoalError, StepError, StepStats};
use hr_model::map::{CoarseMap, Dir, GridId};
use hr_model::velocity_modes::{MVX, min_stop_distance};
use shm_types::{AgvCommand, AgvState, NONE_ID, state_flags, velocity_mode};

/// Where one AGV is in the current round.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Not moving this round.
    Stay,
    /// Planned, not started yet.
    Pending,
    /// Moving towards its target.
    Started,
    /// Arrived at its target.
    Done,
    /// Dropped for this round.
    Cancelled,
}

/// One AGV's move in the current round.
#[derive(Debug, Clone, Copy)]
struct Move {
    phase: Phase,
    target: GridId,
    dir: Dir,
    /// The AGV whose grid this one enters (`NONE_ID`: an empty grid).
    leader: u32,
}

const STAY: Move = Move {
    phase: Phase::Stay,
    target: NONE_ID,
    dir: Dir::Up,
    leader: NONE_ID,
};

/// PIBT plus its executor, usable wherever the runner takes a controller.
pub struct PibtFleet {
    pibt: Pibt,
    map: CoarseMap,
    goals: Vec<Option<GridId>>,
    moves: Vec<Move>,
    in_round: bool,
    rounds: u64,
    pos: Vec<GridId>,
    fixed: Vec<bool>,
    cautious: bool,
}

impl PibtFleet {
    /// PIBT for `agents` AGVs on `map`, tie-breaks seeded by `seed`.
    pub fn new(map: CoarseMap, agents: usize, seed: u64) -> PibtFleet {
        PibtFleet {
            pibt: Pibt::new(map.clone(), agents, seed),
            map,
            goals: vec![None; agents],
            moves: vec![STAY; agents],
            in_round: false,
            rounds: 0,
            pos: vec![0; agents],
            fixed: vec![false; agents],
            cautious: false,
        }
    }

    /// Followers wait for their leader's arrival, not just its start (safe
    /// when leaders may slow down mid-move, as under the fault layer).
    pub fn cautious(mut self, on: bool) -> Self {
        self.cautious = on;
        self
    }

    /// Discrete PIBT steps planned so far.
    pub fn rounds(&self) -> u64 {
        self.rounds
    }

    /// Plans a round if every AGV rests on a center.
    fn try_begin(&mut self, states: &[AgvState]) -> bool {
        for (i, s) in states.iter().enumerate() {
            let at_rest = s.velocity == 0 && s.at_grid_center();
            match self.map.hr().grid_at_center(s.x_cells, s.y_cells) {
                Some(g) if at_rest => self.pos[i] = g,
                _ => return false,
            }
            self.fixed[i] = s.has_flag(state_flags::FAULT);
        }
        let next = self.pibt.plan(&self.pos, &self.goals, &self.fixed);
        let mut occupant = vec![NONE_ID; self.map.len()];
        for (i, &g) in self.pos.iter().enumerate() {
            occupant[g as usize] = i as u32;
        }
        for (i, &to) in next.iter().enumerate() {
            let from = self.pos[i];
            self.moves[i] = match self.map.dir_between(from, to) {
                Some(dir) if to != from => Move {
                    phase: Phase::Pending,
                    target: to,
                    dir,
                    leader: occupant[to as usize],
                },
                _ => STAY,
            };
        }
        self.rounds += 1;
        true
    }

    /// Updates the phases from the states; true while the round goes on.
    fn track(&mut self, states: &[AgvState]) -> bool {
        for (m, s) in self.moves.iter_mut().zip(states) {
            let at_rest = s.velocity == 0 && s.at_grid_center();
            let here = self.map.hr().grid_at_center(s.x_cells, s.y_cells);
            m.phase = match m.phase {
                Phase::Pending if s.velocity > 0 => Phase::Started,
                Phase::Pending if s.has_flag(state_flags::FAULT) => Phase::Cancelled,
                Phase::Started if at_rest && here == Some(m.target) => Phase::Done,
                p => p,
            };
        }
        self.cancel_orphans();
        self.moves
            .iter()
            .any(|m| matches!(m.phase, Phase::Pending | Phase::Started))
    }

    /// Cancels pending followers whose leader will not leave this round.
    fn cancel_orphans(&mut self) {
        loop {
            let mut changed = false;
            for i in 0..self.moves.len() {
                let m = self.moves[i];
                if m.phase != Phase::Pending || m.leader == NONE_ID {
                    continue;
                }
                let lead = self.moves[m.leader as usize].phase;
                if matches!(lead, Phase::Stay | Phase::Cancelled) {
                    self.moves[i].phase = Phase::Cancelled;
                    changed = true;
                }
            }
            if !changed {
                return;
            }
        }
    }

    /// A pending mover starts once its target is empty or its leader is
    /// seen moving away (or arrived).
    fn may_start(&self, i: usize, s: &AgvState) -> bool {
        let m = &self.moves[i];
        let free = m.leader == NONE_ID
            || match self.moves[m.leader as usize].phase {
                Phase::Done => true,
                Phase::Started => !self.cautious,
                _ => false,
            };
        m.phase == Phase::Pending && free && !s.has_flag(state_flags::FAULT)
    }

    fn command(&self, i: usize, s: &AgvState, step: u64) -> AgvCommand {
        let m = &self.moves[i];
        let hold = AgvCommand {
            step,
            agv_id: s.agv_id,
            advance_limit_node: s.last_node_id,
            heading: s.heading,
            target_velocity: 0,
            velocity_mode: velocity_mode::IDLE,
            ..AgvCommand::default()
        };
        let moving = m.phase == Phase::Started && s.velocity > 0;
        if !moving && !self.may_start(i, s) {
            return hold;
        }
        let remaining = self.cells_to(s, m);
        let phase = if moving {
            s.mode_phase.saturating_add(1)
        } else {
            1
        };
        AgvCommand {
            advance_limit_node: m.target,
            heading: m.dir.code(),
            target_velocity: mvx_velocity(s.velocity, remaining),
            velocity_mode: velocity_mode::MVX,
            mode_phase: phase.min(MVX.len() as u8 - 1),
            ..hold
        }
    }

    /// Cells from the vehicle to its target center along its move.
    fn cells_to(&self, s: &AgvState, m: &Move) -> u32 {
        let (tx, ty) = self.map.hr().center_of(m.target);
        (tx - s.x_cells).unsigned_abs() + (ty - s.y_cells).unsigned_abs()
    }
}

/// The Mvx velocity for the next HR-step: accelerate by one up to 2 while a
/// stop exactly at the target stays possible.
fn mvx_velocity(v0: u8, remaining: u32) -> u8 {
    let top = v0.saturating_add(1).min(2);
    (0..=top)
        .rev()
        .find(|&v| v as u32 <= remaining && remaining - v as u32 >= min_stop_distance(v))
        .unwrap_or(0)
}

impl FleetControl for PibtFleet {
    fn map(&self) -> &CoarseMap {
        &self.map
    }
    fn agents(&self) -> usize {
        self.goals.len()
    }
    fn goal(&self, agv: u32) -> Option<GridId> {
        self.goals.get(agv as usize).copied().flatten()
    }
    fn set_goal(&mut self, agv: u32, goal: GridId) -> Result<(), GoalError> {
        let Some(slot) = self.goals.get_mut(agv as usize) else {
            return Err(GoalError::UnknownAgv(agv));
        };
        if goal as usize >= self.map.len() || self.map.is_blocked(goal) {
            return Err(GoalError::BadGoal { agv, goal });
        }
        *slot = Some(goal);
        self.pibt.prepare_goal(goal);
        Ok(())
    }
    fn clear_goal(&mut self, agv: u32) {
        if let Some(slot) = self.goals.get_mut(agv as usize) {
            *slot = None;
        }
    }
    fn step(
        &mut self,
        t: u64,
        states: &[AgvState],
        commands: &mut [AgvCommand],
    ) -> Result<StepStats, StepError> {
        let n = self.goals.len();
        if states.len() != n || commands.len() != n {
            return Err(StepError::FleetSize {
                expected: n,
                states: states.len(),
                commands: commands.len(),
            });
        }
        let mut stats = StepStats::default();
        if self.in_round {
            self.in_round = self.track(states);
        }
        if !self.in_round && self.try_begin(states) {
            stats.decisions = n as u32;
            self.in_round = self.track(states);
        }
        for (i, s) in states.iter().enumerate() {
            commands[i] = self.command(i, s, t + 1);
            stats.moving += (s.velocity > 0) as u32;
        }
        Ok(stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runner::{Episode, EpisodeLimits};
    use crate::scenario;
    use agv_driver::faults::FaultConfig;

    fn random_run(agents: usize, seed: u64, faults: bool) -> crate::runner::EpisodeReport {
        let spec = hr_model::map::spec::MapSpec::Random {
            size: 40,
            density: 0.1,
        };
        let mut sc = scenario::build(&spec, None, agents, seed, 0).unwrap();
        let fleet = PibtFleet::new(sc.map.clone(), agents, seed).cautious(faults);
        let mut ep = Episode::new(fleet, &sc.starts, sc.workload.source(), true).unwrap();
        if faults {
            ep = ep.with_faults(FaultConfig::with_fraction(0.1, seed));
        }
        let limits = EpisodeLimits {
            max_steps: 20_000,
            endurance_steps: 3_000,
        };
        ep.run(limits).unwrap()
    }

    #[test]
    fn pibt_runs_are_collision_free_and_mostly_arrive() {
        for seed in 1..=3 {
            let r = random_run(64, seed, false);
            assert!(r.safety.is_clean(), "seed {seed}: {:?}", r.safety);
            assert!(r.success >= 60, "seed {seed}: {} of 64 arrived", r.success);
        }
    }

    #[test]
    fn pibt_stays_collision_free_under_faults() {
        for seed in 1..=3 {
            let r = random_run(64, seed, true);
            assert!(r.safety.is_clean(), "seed {seed}: {:?}", r.safety);
            assert!(r.faults.spells > 0, "the fault layer did something");
        }
    }

    #[test]
    fn mvx_profile_is_reproduced() {
        let mut v = 0;
        let mut left = 10u32;
        let mut seen = vec![];
        while left > 0 {
            v = mvx_velocity(v, left);
            left -= v as u32;
            seen.push(v);
        }
        assert_eq!(seen, MVX[1..7].to_vec());
    }
}
