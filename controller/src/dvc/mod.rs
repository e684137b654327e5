//! One control step of HiRAD: states of HR-step t in, commands for t+1 out
//! (paper, "Alternating Decision-Velocity Control" and "Inference Efficiency
//! Optimization").
//!
//! Pipeline of [`Controller::step`]:
//! 1. validate and decode states ([`hr_model::validate`]);
//! 2. exclusive claims: every AGV holds the grids it needs to stop from its
//!    current speed ([`crate::claims`]); this alone makes collisions
//!    impossible, whatever the policy says;
//! 3. priority keys ([`crate::priority`]) and exclusion zones
//!    ([`crate::exclusion`]);
//! 4. macro inference ([`crate::policy`]): every AGV (Alt-DVC) or only those
//!    at rest on a grid center (Asy-DVC, observation pruning);
//! 5. requests: the micro layer ([`crate::micro`]) turns a direction into the
//!    grids wanted ahead; cruising AGVs ask for one more grid or brake;
//! 6. priority resolution: pairwise (Alt-DVC, [`alt`]) or the map-oriented
//!    grid index (Asy-DVC, [`asy`]); then the hard claim check;
//! 7. commands, and bookkeeping against deadlock ([`crate::deadlock`]).
//!
//! Every buffer is sized at construction; `step` allocates nothing, takes no
//! lock and does no I/O.

pub mod alt;
pub mod asy;

use crate::claims::ClaimTable;
use crate::deadlock::{Demand, WaitTracker, pick_yield_move};
use crate::exclusion::ExclusionZone;
use crate::grants::GrantLog;
use crate::guidance::GuidanceFields;
use crate::micro::{self, DistancesAhead};
use crate::observe::{self, OBS_LEN, Occupancy};
use crate::policy::{BatchRow, GreedyGuidancePolicy, MacroAction, MacroBatch, MacroPolicy};
use crate::priority::{OccupancySat, PriorityKey, priority_key};
use hr_model::map::{CoarseMap, Dir, GridId};
use hr_model::validate::{self, StateError};
use hr_model::velocity_modes::{
    DecisionPoint, ModeChoice, Motion, VelocityMode, brake_stop_distance, brake_velocity,
};
use hr_model::view::AgvView;
use shm_types::{AgvCommand, AgvState, NONE_ID, command_flags, operating_mode, state_flags};

/// Which decision-velocity control scheme runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scheduler {
    /// Alt-DVC: macro inference for every AGV, pairwise priority, O(n^2).
    Alt,
    /// Asy-DVC: inference only at decision points, grid-indexed priority, O(n).
    Asy,
}

impl Scheduler {
    /// Both schemes.
    pub const ALL: [Scheduler; 2] = [Scheduler::Alt, Scheduler::Asy];

    /// The scheme's name on command lines and in reports: `alt` or `asy`.
    pub fn label(self) -> &'static str {
        match self {
            Scheduler::Alt => "alt",
            Scheduler::Asy => "asy",
        }
    }
}

impl std::fmt::Display for Scheduler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.label())
    }
}

impl std::str::FromStr for Scheduler {
    type Err = String;
    fn from_str(s: &str) -> Result<Scheduler, String> {
        Scheduler::ALL
            .into_iter()
            .find(|m| m.label() == s)
            .ok_or_else(|| format!("unknown scheduler {s:?}: expected alt or asy"))
    }
}

/// Tunables of the decision core.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControllerConfig {
    /// Alt-DVC or Asy-DVC.
    pub scheduler: Scheduler,
    /// Whether lower-priority AGVs also keep out of the left/right/rear
    /// (passive) zones of higher-priority moving AGVs, as the paper has it.
    pub passive_zones: bool,
    /// HR-steps an AGV may be blocked by a resting AGV before that one steps aside.
    pub yield_after: u32,
    /// Memory for shortest-path guidance fields, in bytes.
    pub guidance_budget_bytes: usize,
    /// Discrete stop-and-go baseline: every move is one Mvx, no cruising
    /// (how PRIMAL-style discrete methods run on real kinematics).
    pub stop_and_go: bool,
    /// HR-steps by which a vehicle may execute a command late (link and
    /// firmware latency, a stale or dropped state report). Every granted
    /// path stays claimed this many HR-steps past its command, and while an
    /// AGV is held (fault, lost driver, invalid state) its grants never
    /// expire, so a late vehicle always moves inside its own claim.
    pub command_latency_steps: u32,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            scheduler: Scheduler::Asy,
            passive_zones: true,
            yield_after: 12,
            guidance_budget_bytes: 512 << 20,
            stop_and_go: false,
            command_latency_steps: 1,
        }
    }
}

/// Errors of [`ControllerBuilder::build`].
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// Zero AGVs.
    #[error("a fleet needs at least one AGV")]
    NoAgents,
    /// More AGVs than the priority key can tell apart.
    #[error("{0} AGVs is more than the supported 2,000,000")]
    TooManyAgents(usize),
}

/// Errors of [`Controller::step`].
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum StepError {
    /// `states` or `commands` does not have one entry per AGV.
    #[error("expected {expected} states and commands, got {states} states and {commands} commands")]
    FleetSize {
        /// Fleet size.
        expected: usize,
        /// States given.
        states: usize,
        /// Command slots given.
        commands: usize,
    },
}

/// Errors of the operator controls.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum OperatorError {
    /// No such AGV.
    #[error("AGV {0} is not in the fleet")]
    UnknownAgv(u32),
    /// No such grid.
    #[error("grid {0} is not on the map")]
    UnknownGrid(u32),
    /// Static obstacles are part of the map.
    #[error("grid {0} is a static obstacle")]
    StaticObstacle(u32),
}

/// Errors of [`Controller::set_goal`].
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum GoalError {
    /// No such AGV.
    #[error("AGV {0} is not in the fleet")]
    UnknownAgv(u32),
    /// Goal off the map or on an obstacle.
    #[error("AGV {agv}: goal grid {goal} is off the map or blocked")]
    BadGoal {
        /// The AGV.
        agv: u32,
        /// The goal.
        goal: GridId,
    },
}

/// Builder for [`Controller`].
pub struct ControllerBuilder {
    map: CoarseMap,
    agents: usize,
    config: ControllerConfig,
    policy: Option<Box<dyn MacroPolicy>>,
}

impl ControllerBuilder {
    /// Alt-DVC or Asy-DVC.
    pub fn scheduler(mut self, s: Scheduler) -> Self {
        self.config.scheduler = s;
        self
    }
    /// Whole configuration.
    pub fn config(mut self, c: ControllerConfig) -> Self {
        self.config = c;
        self
    }
    /// The macro policy (default: [`GreedyGuidancePolicy`]).
    pub fn policy(mut self, p: Box<dyn MacroPolicy>) -> Self {
        self.policy = Some(p);
        self
    }
    /// Builds the controller with every buffer sized for the fleet.
    pub fn build(self) -> Result<Controller, BuildError> {
        let n = self.agents;
        if n == 0 {
            return Err(BuildError::NoAgents);
        }
        if n > 2_000_000 {
            return Err(BuildError::TooManyAgents(n));
        }
        let map = self.map;
        let policy = self
            .policy
            .unwrap_or_else(|| Box::new(GreedyGuidancePolicy::new()));
        let grants = GrantLog::new(n, self.config.command_latency_steps);
        let obs_len = if policy.needs_observations() {
            n * OBS_LEN
        } else {
            0
        };
        Ok(Controller {
            guidance: GuidanceFields::with_budget(&map, n, self.config.guidance_budget_bytes),
            claims: ClaimTable::with_extra(&map, n, grants.grids_per_agv()),
            grants,
            sat: OccupancySat::new(&map),
            zone_top: asy::ZoneIndex::new(&map, n),
            waits: WaitTracker::new(n),
            away_until: vec![0; n],
            goal: vec![NONE_ID; n],
            views: vec![None; n],
            status: vec![Status::Invalid; n],
            keys: vec![0; n],
            zones: vec![ExclusionZone::default(); n],
            requests: vec![Request::NONE; n],
            rows: Vec::with_capacity(n),
            row_agent: Vec::with_capacity(n),
            obs: vec![0.0; obs_len],
            actions: vec![MacroAction::Stay; n],
            requesters: Vec::with_capacity(n),
            faults: heapless::Vec::new(),
            config: self.config,
            policy,
            base_map: map.clone(),
            held: vec![false; n],
            out_of_service: vec![false; n],
            pause_all: false,
            hold_until: 0,
            map,
            n,
        })
    }
}

/// Why an AGV is or is not under control this step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Status {
    /// Valid state, automatic mode, no hold flags.
    Active,
    /// Valid state but paused, faulted, e-stopped or not in automatic mode:
    /// it brakes and holds, and others treat it as an obstacle.
    Held,
    /// The state failed validation: obstacle where it seems to be, STOP.
    Invalid,
    /// Its claims overlap another AGV's (should never happen): STOP.
    Conflict,
}

/// What an AGV at a decision point asks for this step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Request {
    /// From rest: the wanted mode; cruising: `Mvv` (keep going).
    want: ModeChoice,
    /// Direction of travel.
    dir: Dir,
    /// Wanted grids ahead, nearest first (`len` valid).
    grids: [GridId; 2],
    len: u8,
    /// Of those, how many were granted.
    granted: u8,
    /// A cruising AGV (decision "keep going or stop").
    cruising: bool,
    /// A parked AGV stepping aside for a blocked one.
    yielding: bool,
}

impl Request {
    const NONE: Request = Request {
        want: ModeChoice::Hold,
        dir: Dir::Up,
        grids: [0; 2],
        len: 0,
        granted: 0,
        cruising: false,
        yielding: false,
    };
    fn grids(&self) -> &[GridId] {
        &self.grids[..self.len as usize]
    }
}

/// What one step did, for metrics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepStats {
    /// AGVs given to the macro policy.
    pub inferences: u32,
    /// AGVs that made a mode decision (at rest or cruising on a center).
    pub decisions: u32,
    /// Potential collisions found (an active zone meeting a higher-priority zone).
    pub potential_collisions: u32,
    /// Requests cut short by priority or claims (passive deceleration).
    pub yielded: u32,
    /// States rejected by validation.
    pub invalid_states: u32,
    /// Overlapping claims found on input (0 unless vehicles disobeyed).
    pub claim_conflicts: u32,
    /// AGVs with nonzero velocity after this step.
    pub moving: u32,
}

/// The HiRAD decision core for one fleet on one map.
///
/// ```
/// use controller::dvc::{Controller, Scheduler};
/// use hr_model::map::CoarseMap;
/// use shm_types::{AgvCommand, AgvState, state_flags};
///
/// let map = CoarseMap::new_free("demo", 8, 8).unwrap();
/// let mut ctl = Controller::builder(map, 1).scheduler(Scheduler::Asy).build().unwrap();
/// ctl.set_goal(0, 7).unwrap(); // row 0, col 7
/// let states = [AgvState { agv_id: 0, x_cells: 5, y_cells: 5, flags: state_flags::LOCALIZED, ..Default::default() }];
/// let mut cmds = [AgvCommand::default()];
/// ctl.step(0, &states, &mut cmds).unwrap();
/// assert_eq!(cmds[0].step, 1);
/// assert_eq!(cmds[0].target_velocity, 1, "starts to accelerate towards the goal");
/// ```
pub struct Controller {
    /// The routing map: static obstacles plus operator maintenance blocks.
    map: CoarseMap,
    /// The static map states are validated against.
    base_map: CoarseMap,
    /// Operator holds per AGV (paused, out of service) and for the fleet.
    held: Vec<bool>,
    out_of_service: Vec<bool>,
    pause_all: bool,
    /// Everyone is held for decisions of steps before this one.
    hold_until: u64,
    n: usize,
    config: ControllerConfig,
    policy: Box<dyn MacroPolicy>,
    guidance: GuidanceFields,
    goal: Vec<GridId>,
    waits: WaitTracker,
    /// After stepping aside, an AGV stays away until this HR-step.
    away_until: Vec<u64>,
    /// Paths of recent commands a late vehicle may still execute.
    grants: GrantLog,
    // Per-step scratch, sized at construction.
    claims: ClaimTable,
    sat: OccupancySat,
    zone_top: asy::ZoneIndex,
    views: Vec<Option<AgvView>>,
    status: Vec<Status>,
    keys: Vec<PriorityKey>,
    zones: Vec<ExclusionZone>,
    requests: Vec<Request>,
    requesters: Vec<u32>,
    rows: Vec<BatchRow>,
    row_agent: Vec<u32>,
    obs: Vec<f32>,
    actions: Vec<MacroAction>,
    faults: heapless::Vec<StateError, 32>,
}

impl Controller {
    /// Starts building a controller for `agents` AGVs (fleet ids 0..agents).
    pub fn builder(map: CoarseMap, agents: usize) -> ControllerBuilder {
        ControllerBuilder {
            map,
            agents,
            config: ControllerConfig::default(),
            policy: None,
        }
    }

    /// The map.
    pub fn map(&self) -> &CoarseMap {
        &self.map
    }
    /// Fleet size.
    pub fn agents(&self) -> usize {
        self.n
    }
    /// The configuration.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }
    /// Name of the macro policy.
    pub fn policy_name(&self) -> &str {
        self.policy.name()
    }
    /// The goal of `agv`, if it has one.
    pub fn goal(&self, agv: u32) -> Option<GridId> {
        self.goal
            .get(agv as usize)
            .copied()
            .filter(|&g| g != NONE_ID)
    }
    /// Validation failures of the last step (at most 32 kept).
    pub fn last_faults(&self) -> &[StateError] {
        &self.faults
    }
    /// HR-steps since `agv` last got closer to its goal than ever before.
    pub fn stall(&self, agv: u32) -> u32 {
        self.waits.stall(agv as usize)
    }
    /// HR-steps `agv` has waited without moving.
    pub fn waited(&self, agv: u32) -> u32 {
        self.waits.waited(agv as usize)
    }
    /// Strongest demand on `agv`'s grid from blocked AGVs, last step.
    pub fn demand(&self, agv: u32) -> Demand {
        self.waits.demand(agv as usize)
    }

    /// Sets the goal of `agv` (computing its guidance field if a slot is
    /// free). Call between steps, e.g. when a task is assigned.
    pub fn set_goal(&mut self, agv: u32, goal: GridId) -> Result<(), GoalError> {
        let i = agv as usize;
        if i >= self.n {
            return Err(GoalError::UnknownAgv(agv));
        }
        if goal as usize >= self.map.len() || self.map.is_blocked(goal) {
            return Err(GoalError::BadGoal { agv, goal });
        }
        self.clear_goal(agv);
        self.guidance.acquire(&self.map, goal);
        self.goal[i] = goal;
        self.waits.reset(i);
        self.policy.reset_agent(agv);
        Ok(())
    }

    /// Removes the goal of `agv`: it rests (and still steps aside when blocking).
    pub fn clear_goal(&mut self, agv: u32) {
        if let Some(g) = self.goal(agv) {
            self.guidance.release(g);
            self.goal[agv as usize] = NONE_ID;
        }
    }

    /// The static map (what states are validated against).
    pub fn base_map(&self) -> &CoarseMap {
        &self.base_map
    }

    /// Operator control: marks a grid blocked or free at run time
    /// (maintenance zones). Takes effect at the next step: no AGV is granted
    /// it any more; an AGV already holding it keeps its claim, stops as usual
    /// and leaves. A goal inside a blocked grid becomes unreachable (the task
    /// layer should reassign it). Static obstacles cannot be freed.
    pub fn set_grid_blocked(&mut self, g: GridId, blocked: bool) -> Result<(), OperatorError> {
        if g as usize >= self.map.len() {
            return Err(OperatorError::UnknownGrid(g));
        }
        if self.base_map.is_blocked(g) {
            return Err(OperatorError::StaticObstacle(g));
        }
        if self.map.is_blocked(g) != blocked {
            self.map.set_blocked(g, blocked);
            self.guidance.rebuild(&self.map);
        }
        Ok(())
    }

    /// Operator control: pauses (true) or resumes one AGV. A paused AGV
    /// brakes to the nearest grid center within its claims and holds there;
    /// the others route around it. Takes effect at the next step.
    pub fn set_paused(&mut self, agv: u32, paused: bool) -> Result<(), OperatorError> {
        *self
            .held
            .get_mut(agv as usize)
            .ok_or(OperatorError::UnknownAgv(agv))? = paused;
        Ok(())
    }

    /// Holds every AGV (brake, hold, nothing granted) for the decisions of
    /// HR-steps before `step`. A controller taking over a running fleet
    /// calls it so that commands of its predecessor a late vehicle may
    /// still execute are spent before it grants anything.
    pub fn hold_all_until(&mut self, step: u64) {
        self.hold_until = step;
    }

    /// Operator control: pauses or resumes the whole fleet.
    pub fn set_pause_all(&mut self, paused: bool) {
        self.pause_all = paused;
    }

    /// Operator control: takes an AGV out of service (it stops, holds, and
    /// loses its goal) or puts it back (without a goal).
    pub fn set_out_of_service(&mut self, agv: u32, out: bool) -> Result<(), OperatorError> {
        let slot = self
            .out_of_service
            .get_mut(agv as usize)
            .ok_or(OperatorError::UnknownAgv(agv))?;
        *slot = out;
        if out {
            self.clear_goal(agv);
        }
        Ok(())
    }

    /// True while `agv` is held by an operator (paused, fleet paused, or out
    /// of service).
    pub fn is_operator_held(&self, agv: u32) -> bool {
        let i = agv as usize;
        self.pause_all
            || self.held.get(i).copied().unwrap_or(false)
            || self.out_of_service.get(i).copied().unwrap_or(false)
    }

    /// One HR-step: `states[i]` is AGV i's state after HR-step `t`; fills
    /// `commands[i]` for HR-step `t + 1`.
    pub fn step(
        &mut self,
        t: u64,
        states: &[AgvState],
        commands: &mut [AgvCommand],
    ) -> Result<StepStats, StepError> {
        if states.len() != self.n || commands.len() != self.n {
            return Err(StepError::FleetSize {
                expected: self.n,
                states: states.len(),
                commands: commands.len(),
            });
        }
        let mut stats = StepStats::default();
        self.ingest(t, states, &mut stats);
        self.track_progress();
        self.claim_all(states, &mut stats);
        self.rank_and_zone();
        self.infer(t, &mut stats);
        self.make_requests(t, &mut stats);
        stats.potential_collisions = match self.config.scheduler {
            Scheduler::Alt => alt::resolve(self),
            Scheduler::Asy => asy::resolve(self),
        };
        self.grant_claims(t, &mut stats);
        self.emit(t + 1, commands, &mut stats);
        self.waits.end_step();
        Ok(stats)
    }

    fn ingest(&mut self, t: u64, states: &[AgvState], stats: &mut StepStats) {
        self.faults.clear();
        for (i, s) in states.iter().enumerate() {
            match validate::decode(&self.base_map, s, i as u32, t) {
                Ok(v) => {
                    self.views[i] = Some(v);
                    let held = is_held(s) || self.is_operator_held(i as u32) || t < self.hold_until;
                    self.status[i] = if held { Status::Held } else { Status::Active };
                }
                Err(e) => {
                    self.views[i] = None;
                    self.status[i] = Status::Invalid;
                    stats.invalid_states += 1;
                    let _ = self.faults.push(e);
                }
            }
        }
    }

    /// Stall clocks; they stand still while an AGV is held (paused,
    /// faulted), so a fleet-wide pause does not age everyone at once.
    fn track_progress(&mut self) {
        for i in 0..self.n {
            let (Some(v), goal) = (self.views[i], self.goal[i]) else {
                continue;
            };
            if self.status[i] != Status::Active {
                continue;
            }
            let d = if goal == NONE_ID {
                u32::MAX
            } else {
                self.guidance.distance(goal, v.current(&self.map))
            };
            self.waits.progress(i, d);
        }
    }

    fn claim_all(&mut self, states: &[AgvState], stats: &mut StepStats) {
        self.claims.clear();
        for (i, state) in states.iter().enumerate() {
            let ok = match self.views[i] {
                Some(v) => self.claims.claim_span(&self.map, i as u32, &v),
                None => self.claims.claim_around(&self.map, i as u32, state),
            };
            if let Err(other) = ok {
                stats.claim_conflicts += 1;
                self.status[i] = Status::Conflict;
                self.status[other as usize] = Status::Conflict;
            }
        }
        // Outstanding grants after every span: a late vehicle may still
        // drive them, so nobody else may be granted them.
        for i in 0..self.n {
            let held = self.status[i] != Status::Active;
            for g in self.grants.grids(i, held) {
                if let Err(other) = self.claims.try_claim(g, i as u32) {
                    stats.claim_conflicts += 1;
                    self.status[i] = Status::Conflict;
                    self.status[other as usize] = Status::Conflict;
                }
            }
        }
        self.sat.reset(&self.map);
        for &g in self.claims.claimed() {
            self.sat.mark(g);
        }
        self.sat.build();
    }

    /// Priority keys and the zones of moving AGVs.
    fn rank_and_zone(&mut self) {
        for i in 0..self.n {
            self.zones[i] = ExclusionZone::default();
            self.requests[i] = Request::NONE;
            let Some(v) = self.views[i] else {
                self.keys[i] = 0;
                continue;
            };
            let cur = v.current(&self.map);
            let (r, c) = self.map.row_col(cur);
            self.keys[i] = priority_key(
                &self.sat,
                v.motion.velocity,
                self.waits.waited(i),
                r,
                c,
                i as u32,
            );
            if v.motion.velocity > 0 {
                self.zones[i] = self.zone(cur, v.heading);
            }
        }
        // The observation channel "zones of higher-priority AGVs" reads this.
        self.zone_top.clear();
        for i in 0..self.n {
            self.zone_top.insert(&self.zones[i], self.keys[i], i as u32);
        }
    }

    fn zone(&self, g: GridId, h: Dir) -> ExclusionZone {
        let z = ExclusionZone::of(&self.map, g, h);
        if self.config.passive_zones {
            z
        } else {
            z.active_only()
        }
    }

    /// Whether AGV i is at rest, under control and has something to decide.
    fn at_rest(&self, i: usize) -> bool {
        self.status[i] == Status::Active
            && self.views[i].is_some_and(|v| v.motion.decision_point() == DecisionPoint::AtRest)
    }

    /// At rest on a center, with a goal elsewhere and not staying away after
    /// stepping aside: the macro decision of this AGV is actionable.
    fn wants_direction(&self, i: usize, step: u64) -> bool {
        let goal = self.goal[i];
        self.at_rest(i)
            && goal != NONE_ID
            && self.views[i].is_some_and(|v| v.rear != goal)
            && step >= self.away_until[i]
    }

    /// Macro inference: Alt-DVC asks for every controllable AGV, Asy-DVC only
    /// for those at rest on a center with a goal elsewhere.
    fn infer(&mut self, step: u64, stats: &mut StepStats) {
        self.rows.clear();
        self.row_agent.clear();
        let all = self.config.scheduler == Scheduler::Alt;
        let needs_obs = self.policy.needs_observations();
        for i in 0..self.n {
            let Some(v) = self.views[i] else { continue };
            let goal = self.goal[i];
            if !(self.wants_direction(i, step)
                || all && self.status[i] == Status::Active && goal != NONE_ID)
            {
                continue;
            }
            let pos = v.current(&self.map);
            let row = self.rows.len();
            let view = ObsView {
                claims: &self.claims,
                zones: &self.zone_top,
                me: i as u32,
                key: self.keys[i],
            };
            let valid = if needs_obs {
                let out = &mut self.obs[row * OBS_LEN..(row + 1) * OBS_LEN];
                observe::write_observation(&self.map, &view, pos, goal, out)
            } else {
                observe::valid_actions(&self.map, &view, pos)
            };
            let waited = self.waits.waited(i);
            self.rows.push(BatchRow {
                agv: i as u32,
                pos,
                goal,
                waited,
                stall: self.waits.stall(i),
                valid,
            });
            self.row_agent.push(i as u32);
        }
        let rows = self.rows.len();
        stats.inferences = rows as u32;
        if rows == 0 {
            return;
        }
        let obs_len = if needs_obs { rows * OBS_LEN } else { 0 };
        let batch = MacroBatch {
            map: &self.map,
            guidance: &self.guidance,
            rows: &self.rows,
            obs: &self.obs[..obs_len],
            step,
        };
        self.policy.decide(&batch, &mut self.actions[..rows]);
        // A masked-out move is never executed.
        for (a, row) in self.actions[..rows].iter_mut().zip(&self.rows) {
            if !row.valid[*a as usize] {
                *a = MacroAction::Stay;
            }
        }
    }

    /// Turns macro actions (AGVs at rest) and cruise decisions into requests
    /// for grids ahead.
    fn make_requests(&mut self, t: u64, stats: &mut StepStats) {
        self.requesters.clear();
        self.note_demands();
        for row in 0..self.rows.len() {
            let i = self.row_agent[row] as usize;
            if self.wants_direction(i, t) {
                self.request_from_rest(i, self.actions[row].dir());
            }
        }
        for i in 0..self.n {
            let Some(v) = self.views[i] else { continue };
            if self.status[i] != Status::Active {
                continue;
            }
            match v.motion.decision_point() {
                DecisionPoint::Cruising => self.request_cruise(i, &v),
                // Resting AGVs the policy was not asked about (no goal, at the
                // goal) still step aside when they block others for long.
                DecisionPoint::AtRest if self.requests[i].len == 0 => self.request_yield(i, &v),
                _ => {}
            }
            if v.motion.decision_point() != DecisionPoint::None {
                stats.decisions += 1;
            }
        }
    }

    fn request_from_rest(&mut self, i: usize, dir: Option<Dir>) {
        let Some(v) = self.views[i] else { return };
        let Some(d) = dir else { return };
        let (free, dist) = self.look_ahead(i, v.rear, d);
        let free = if self.config.stop_and_go {
            free.min(1)
        } else {
            free
        };
        let (want, n) = micro::plan_from_rest(free, &dist);
        if n > 0 {
            self.set_request(i, v.rear, d, want, 1, n, false);
        }
    }

    /// A resting AGV that blocks a long-waiting one moves to a free
    /// neighbour; with none free it passes the demand on to the resting AGVs
    /// around it (a push chain, one hop per HR-step).
    fn request_yield(&mut self, i: usize, v: &AgvView) {
        if !self.waits.must_yield(i, self.config.yield_after) {
            return;
        }
        let goal = self.goal[i];
        let mv = pick_yield_move(
            &self.map,
            &self.claims,
            &self.guidance,
            v.rear,
            goal,
            i as u32,
            v.heading,
        );
        if let Some(d) = mv {
            self.set_request(i, v.rear, d, ModeChoice::Mvx, 1, 1, false);
            self.requests[i].yielding = true;
            return;
        }
        let demand = self.waits.demand(i);
        for d in Dir::ALL {
            let Some(n) = self.map.free_neighbor(v.rear, d) else {
                continue;
            };
            let o = self.claims.owner(n);
            if o != NONE_ID && o != demand.from() && self.resting(o) {
                self.waits.add_demand(o as usize, demand);
            }
        }
    }

    fn resting(&self, agv: u32) -> bool {
        self.views
            .get(agv as usize)
            .copied()
            .flatten()
            .is_some_and(|o| o.motion.velocity == 0)
    }

    fn request_cruise(&mut self, i: usize, v: &AgvView) {
        let (free, dist) = self.look_ahead(i, v.rear, v.heading);
        self.zones[i] = self.zone(v.rear, v.heading);
        // The next grid is already held; keep going needs the one after.
        if free >= 2 && micro::keep_cruising(&dist) {
            self.set_request(i, v.rear, v.heading, ModeChoice::Mvv, 2, 1, true);
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn set_request(
        &mut self,
        i: usize,
        from: GridId,
        d: Dir,
        want: ModeChoice,
        first: u32,
        n: u32,
        cruising: bool,
    ) {
        let mut r = Request {
            want,
            dir: d,
            cruising,
            ..Request::NONE
        };
        for k in 0..n {
            match self.map.grid_ahead(from, d, first + k) {
                Some(g) => {
                    r.grids[k as usize] = g;
                    r.len += 1;
                }
                None => break,
            }
        }
        if r.len == 0 {
            return;
        }
        self.requests[i] = r;
        self.zones[i] = self.zone(from, d);
        self.requesters.push(i as u32);
    }

    /// Claimable grids ahead of `from` along `d` (up to 3; the AGV's own
    /// claims count as free) and goal distances of the grids there.
    fn look_ahead(&self, i: usize, from: GridId, d: Dir) -> (u32, DistancesAhead) {
        let goal = self.goal[i];
        let dist_of = |g: GridId| {
            if goal == NONE_ID {
                u32::MAX
            } else {
                self.guidance.distance(goal, g)
            }
        };
        let mut dist = [u32::MAX; 4];
        dist[0] = dist_of(from);
        let mut free = 0;
        let mut open = true;
        for k in 1..=3u32 {
            let Some(g) = self.map.grid_ahead(from, d, k) else {
                break;
            };
            if self.map.is_blocked(g) {
                break;
            }
            dist[k as usize] = dist_of(g);
            open &= self.claims.free_for(g, i as u32);
            if open {
                free = k;
            }
        }
        (free, dist)
    }

    /// The hard check: a request keeps only a prefix of grids nobody else
    /// claims; granted grids become claims at once.
    fn grant_claims(&mut self, t: u64, stats: &mut StepStats) {
        for k in 0..self.requesters.len() {
            let i = self.requesters[k] as usize;
            let mut r = self.requests[i];
            let mut granted = 0;
            for &g in &r.grids()[..r.granted as usize] {
                if !self.claims.free_for(g, i as u32) {
                    // Priority resolution already separated requesters.
                    debug_assert!(false, "grid {g} granted twice");
                    break;
                }
                self.claims.claim(g, i as u32);
                granted += 1;
            }
            r.granted = granted;
            if r.yielding && granted > 0 {
                // Long enough for the blocked AGV to pass before it returns.
                self.away_until[i] = t + 3 * self.config.yield_after as u64;
            }
            if granted < r.len {
                stats.yielded += 1;
                self.note_blocker(i, r.grids[granted as usize]);
            }
            self.requests[i] = r;
        }
    }

    /// Policy-independent yielding signal: an AGV waiting at rest whose
    /// shortest-path next grid is held by a resting AGV puts demand on it.
    fn note_demands(&mut self) {
        for i in 0..self.n {
            let waited = self.waits.waited(i);
            let goal = self.goal[i];
            if waited == 0 || goal == NONE_ID || !self.at_rest(i) {
                continue;
            }
            let Some(v) = self.views[i] else { continue };
            let here = self.guidance.distance(goal, v.rear);
            let best = Dir::ALL
                .into_iter()
                .filter_map(|d| self.map.free_neighbor(v.rear, d))
                .map(|n| (self.guidance.distance(goal, n), n))
                .filter(|&(d, _)| d < here)
                .min();
            if let Some((_, n)) = best {
                let owner = self.claims.owner(n);
                if owner != NONE_ID && owner as usize != i && self.resting(owner) {
                    self.waits
                        .add_demand(owner as usize, Demand::new(self.waits.stall(i), i as u32));
                }
            }
        }
    }

    /// Remembers who blocked a resting requester, for yielding.
    fn note_blocker(&mut self, i: usize, g: GridId) {
        if self.requests[i].cruising {
            return;
        }
        let owner = self.claims.owner(g);
        if owner != NONE_ID && owner as usize != i && self.resting(owner) {
            let d = Demand::new(self.waits.stall(i), i as u32);
            self.waits.add_demand(owner as usize, d);
        }
    }

    fn emit(&mut self, next: u64, commands: &mut [AgvCommand], stats: &mut StepStats) {
        for (i, slot) in commands.iter_mut().enumerate() {
            let cmd = self.command(i, next);
            if let (Some(v), Status::Active, Some(h)) =
                (self.views[i], self.status[i], Dir::from_code(cmd.heading))
            {
                self.grants
                    .record(&self.map, i, &v, h, cmd.advance_limit_node);
            }
            if cmd.target_velocity > 0 {
                stats.moving += 1;
            }
            let moved = cmd.target_velocity > 0;
            let at_goal = self.views[i].is_some_and(|v| v.rear == self.goal[i] && v.offset == 0);
            self.waits.record(
                i,
                moved,
                at_goal || self.goal[i] == NONE_ID || !self.at_rest(i),
            );
            *slot = cmd;
        }
    }

    fn command(&self, i: usize, next: u64) -> AgvCommand {
        let base = AgvCommand {
            step: next,
            agv_id: i as u32,
            advance_limit_node: NONE_ID,
            ..AgvCommand::default()
        };
        let Some(v) = self.views[i] else {
            return AgvCommand {
                flags: command_flags::STOP,
                velocity_mode: VelocityMode::Brake.code(),
                ..base
            };
        };
        let stop_grid = v.ahead(&self.map, v.span()).unwrap_or(v.rear);
        if self.status[i] != Status::Active {
            // STOP, not PAUSE: a vehicle reports `paused` only for its own
            // (local) pause, which the controller then honours as a hold.
            return brake_command(&v, stop_grid, command_flags::STOP, base);
        }
        let r = self.requests[i];
        let (motion, heading, limit) = match v.motion.decision_point() {
            DecisionPoint::AtRest => {
                let choice = micro::realised(r.want, r.granted as u32);
                if choice == ModeChoice::Hold {
                    (Motion::REST, v.heading, v.rear)
                } else {
                    (
                        v.motion.next(choice),
                        r.dir,
                        r.grids[r.granted as usize - 1],
                    )
                }
            }
            DecisionPoint::Cruising if r.granted > 0 => {
                (v.motion.next(ModeChoice::Mvv), v.heading, r.grids[0])
            }
            DecisionPoint::Cruising => (v.motion.next(ModeChoice::Stop), v.heading, stop_grid),
            DecisionPoint::None
                if matches!(v.motion.mode, VelocityMode::Brake | VelocityMode::Idle) =>
            {
                return brake_command(&v, stop_grid, 0, base);
            }
            DecisionPoint::None => (v.motion.next(ModeChoice::Hold), v.heading, stop_grid),
        };
        AgvCommand {
            advance_limit_node: limit,
            heading: heading.code(),
            target_velocity: motion.velocity,
            velocity_mode: motion.mode.code(),
            mode_phase: motion.phase,
            ..base
        }
    }
}

/// A command that brakes to the nearest reachable center (or holds).
fn brake_command(v: &AgvView, stop_grid: GridId, flags: u8, base: AgvCommand) -> AgvCommand {
    let remaining = brake_stop_distance(v.motion.velocity, v.offset);
    let vel = brake_velocity(v.motion.velocity, remaining).unwrap_or(0);
    let mode = if vel == 0 && v.offset == 0 {
        VelocityMode::Idle
    } else {
        VelocityMode::Brake
    };
    AgvCommand {
        advance_limit_node: stop_grid,
        heading: v.heading.code(),
        target_velocity: if v.motion.velocity == 0 { 0 } else { vel },
        velocity_mode: mode.code(),
        flags,
        ..base
    }
}

fn is_held(s: &AgvState) -> bool {
    let hold = state_flags::PAUSED | state_flags::FAULT | state_flags::E_STOP;
    s.flags & hold != 0
        || s.flags & state_flags::LOCALIZED == 0
        || !matches!(
            s.operating_mode,
            operating_mode::AUTOMATIC | operating_mode::SEMIAUTOMATIC
        )
}

/// What an observing AGV sees of the others.
struct ObsView<'a> {
    claims: &'a ClaimTable,
    zones: &'a asy::ZoneIndex,
    me: u32,
    key: PriorityKey,
}

impl Occupancy for ObsView<'_> {
    fn other_agv(&self, g: GridId) -> bool {
        !self.claims.free_for(g, self.me)
    }
    fn higher_priority_zone(&self, g: GridId) -> bool {
        self.zones
            .top(g)
            .is_some_and(|(k, owner)| owner != self.me && k > self.key)
    }
}
