//! What a controller is built with (paper, "Alternating Decision-Velocity
//! Control" and "Inference Efficiency Optimization" for the two schemes):
//! the scheduler, the tunables, the builder, and one error enum per
//! operation.

use super::requests::Request;
use super::scheme::Scheme;
use super::{AgvStatus, Controller, alt, asy};
use crate::claims::ClaimTable;
use crate::dead_ends::DeadEnds;
use crate::door_flow::DoorFlow;
use crate::exclusion::{ExclusionZone, ZoneIndex};
use crate::grants::GrantLog;
use crate::guidance::GuidanceFields;
use crate::observe::OBS_LEN;
use crate::occupancy::{Counting, Occupancy};
use crate::parked::ParkedWalls;
use crate::pibt::Inheritance;
use crate::policy::{ACTIONS, GreedyGuidancePolicy, MacroAction, MacroPolicy};
use crate::untangle::Untangle;
use crate::waiting::WaitTracker;
use crate::workers::Workers;
use hr_model::map::{CoarseMap, GridId};
use shm_types::NONE_ID;

/// Which decision-velocity control scheme runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scheduler {
    /// Alt-DVC: macro inference for every AGV, pairwise priority, O(n^2).
    Alt,
    /// Asy-DVC: inference only at decision points, grid-indexed priority, O(n).
    Asy,
}

impl Scheduler {
    /// Every scheme.
    pub const ALL: [Scheduler; 2] = [Scheduler::Alt, Scheduler::Asy];

    /// The scheme's name on command lines and in reports: `alt` or `asy`.
    pub fn label(self) -> &'static str {
        self.scheme().label
    }

    /// The scheme's rules: the one place a scheduler is registered.
    pub(super) fn scheme(self) -> &'static Scheme {
        match self {
            Scheduler::Alt => &alt::SCHEME,
            Scheduler::Asy => &asy::SCHEME,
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
            .ok_or_else(|| {
                let labels: Vec<&str> = Scheduler::ALL.iter().map(|m| m.label()).collect();
                format!("unknown scheduler {s:?}: expected {}", labels.join(" or "))
            })
    }
}

/// Where platoon following ([`crate::follow`]) may pair AGVs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Following {
    /// Never: a follower waits until its leader's claim is released.
    Off,
    /// Only two AGVs of one vehicle driver, the fleet split over this many
    /// as [`shm_types::link::driver_range`] does. Following rests on
    /// vehicles braking no harder than the HR model allows; a killed
    /// driver process stops its simulated vehicles dead where they are,
    /// all at once, so a pair on one driver stops together and keeps its
    /// distance, while a follower on another driver would run into them.
    /// One driver: the whole fleet (in-process simulation). Off whatever
    /// this says when `command_latency_steps` is above
    /// [`super::FOLLOW_MAX_LATENCY`].
    WithinDrivers(u32),
}

/// Tunables of the decision core.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControllerConfig {
    /// Alt-DVC or Asy-DVC.
    pub scheduler: Scheduler,
    /// Whether lower-priority AGVs also keep out of the left/right/rear
    /// (passive) zones of higher-priority moving AGVs, as the paper has it.
    pub passive_zones: bool,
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
    /// Site clearance margin, in grids: a grid is granted only when no
    /// other AGV claims a grid within this Chebyshev distance of it, so
    /// AGVs keep `(1 + clearance) * 10` cells apart beyond localization
    /// error (0: adjacent grids are safe, the paper's model).
    pub clearance_grids: u32,
    /// Platoon following ([`crate::follow`]): a follower may be granted
    /// the grid its leader is leaving as soon as physics keeps them a grid
    /// apart, not only once the leader's claim is released. Has no effect
    /// with a clearance margin.
    pub following: Following,
    /// How the priority windows are counted (the same counts either way;
    /// see [`crate::occupancy`]).
    pub counting: Counting,
    /// Compute guidance fields on a worker thread (the real-time loop),
    /// so a new goal never costs the step a BFS: the AGV waits at rest
    /// until its field is in. Off (inline BFS at `set_goal`, every run
    /// reproducible): offline evaluation, tests, training.
    pub guidance_off_thread: bool,
    /// Helper threads for the step's per-AGV phases (decoding, anchors,
    /// priority keys, observations, the learned policy's forward pass, the
    /// request pass's look ahead), besides the loop's own; 0: the loop
    /// thread alone. Decisions are the same for every count
    /// ([`crate::workers`]).
    pub workers: usize,
    /// Time each phase of the step into [`super::StepStats::phase_ns`]
    /// (names: [`super::STEP_PHASES`]): for benchmarks; off, the step
    /// reads no clock.
    pub phase_clock: bool,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            scheduler: Scheduler::Asy,
            passive_zones: true,
            guidance_budget_bytes: 512 << 20,
            stop_and_go: false,
            command_latency_steps: 1,
            clearance_grids: 0,
            following: Following::WithinDrivers(1),
            counting: Counting::Bits,
            guidance_off_thread: false,
            workers: 0,
            phase_clock: false,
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
    /// A clearance no aisle could honour.
    #[error("clearance_grids {0} is more than the supported {MAX_CLEARANCE_GRIDS}")]
    Clearance(u32),
    /// The guidance worker thread could not start.
    #[error("cannot start the guidance worker thread: {0}")]
    GuidanceWorker(std::io::Error),
    /// A helper thread of [`ControllerConfig::workers`] could not start.
    #[error("cannot start {count} step worker threads: {source}")]
    Workers {
        /// Helpers asked for.
        count: usize,
        /// The OS error.
        source: std::io::Error,
    },
}

/// Largest clearance margin, in grids.
pub const MAX_CLEARANCE_GRIDS: u32 = 4;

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
    pub(super) map: CoarseMap,
    pub(super) agents: usize,
    pub(super) config: ControllerConfig,
    pub(super) policy: Option<Box<dyn MacroPolicy>>,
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
    /// Helper threads for the per-AGV phases ([`ControllerConfig::workers`]).
    pub fn workers(mut self, helpers: usize) -> Self {
        self.config.workers = helpers;
        self
    }
    /// Times each phase of the step ([`ControllerConfig::phase_clock`]).
    pub fn phase_clock(mut self, on: bool) -> Self {
        self.config.phase_clock = on;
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
        if self.config.clearance_grids > MAX_CLEARANCE_GRIDS {
            return Err(BuildError::Clearance(self.config.clearance_grids));
        }
        let map = self.map;
        let mut policy = self
            .policy
            .unwrap_or_else(|| Box::new(GreedyGuidancePolicy::new()));
        policy.prepare(&map, n);
        let grants = GrantLog::new(n, self.config.command_latency_steps);
        let obs_len = if policy.needs_observations() {
            n * OBS_LEN
        } else {
            0
        };
        let mut guidance = GuidanceFields::with_budget(&map, n, self.config.guidance_budget_bytes);
        if self.config.guidance_off_thread {
            guidance = guidance
                .with_worker(&map)
                .map_err(BuildError::GuidanceWorker)?;
        }
        let claims = ClaimTable::with_extra(&map, n, grants.grids_per_agv())
            .with_clearance(self.config.clearance_grids);
        let workers = Workers::new(self.config.workers).map_err(|source| BuildError::Workers {
            count: self.config.workers,
            source,
        })?;
        Ok(Controller {
            workers,
            guidance,
            occupancy: Occupancy::new(&map, &claims, self.config.counting),
            claims,
            grants,
            zone_index: ZoneIndex::new(&map, n),
            waits: WaitTracker::new(n),
            goal: vec![NONE_ID; n],
            anchors: vec![crate::guidance::Anchor::NONE; n],
            guided: vec![false; n],
            field_pending: vec![false; n],
            reporting: vec![false; n],
            guidance_status: Default::default(),
            views: vec![None; n],
            status: vec![AgvStatus::Invalid; n],
            keys: vec![0; n],
            zones: vec![ExclusionZone::default(); n],
            requests: vec![Request::NONE; n],
            ahead: vec![None; n],
            first_choice: vec![[NONE_ID; crate::pibt::CANDIDATES]; n],
            rows: Vec::with_capacity(n),
            row_agent: Vec::with_capacity(n),
            aims: vec![NONE_ID; n],
            obs: vec![0.0; obs_len],
            actions: vec![MacroAction::Stay; n],
            requesters: Vec::with_capacity(n),
            faults: Vec::with_capacity(n),
            decode_errors: vec![None; n],
            goal_dist: vec![u32::MAX; n],
            last_valid: vec![None; n],
            inheritance: Inheritance::new(map.len(), n),
            dead_ends: DeadEnds::new(&map, n),
            untangle: Untangle::new(&map, n),
            knot: Vec::with_capacity(crate::untangle::MAX_AGENTS),
            prefs: vec![[0.0; ACTIONS]; n],
            row_of: vec![NONE_ID; n],
            goal_since: vec![0; n],
            order: Vec::with_capacity(n),
            order_scratch: Vec::with_capacity(n),
            door_flow: DoorFlow::new(map.len()),
            parked: ParkedWalls::new(&map, n),
            now: 0,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scheduler_labels_display_and_parse_back() {
        assert_eq!(Scheduler::Alt.label(), "alt");
        assert_eq!(Scheduler::Asy.label(), "asy");
        for s in Scheduler::ALL {
            assert_eq!(s.to_string(), s.label());
            assert_eq!(s.label().parse::<Scheduler>(), Ok(s));
        }
        let labels: std::collections::HashSet<_> = Scheduler::ALL.map(Scheduler::label).into();
        assert_eq!(labels.len(), Scheduler::ALL.len(), "labels are distinct");
    }

    #[test]
    fn an_unknown_scheduler_names_the_known_ones() {
        assert_eq!(
            "pibt".parse::<Scheduler>(),
            Err("unknown scheduler \"pibt\": expected alt or asy".to_string())
        );
        assert!("ASY".parse::<Scheduler>().is_err(), "labels are exact");
    }

    #[test]
    fn builder_refuses_empty_and_oversized_fleets() {
        let map = CoarseMap::new_free("t", 4, 4).unwrap();
        let build = |n| {
            Controller::builder(map.clone(), n)
                .build()
                .map(|c| c.agents())
        };
        assert!(matches!(build(0), Err(BuildError::NoAgents)));
        assert!(matches!(
            build(2_000_001),
            Err(BuildError::TooManyAgents(2_000_001))
        ));
        assert_eq!(build(3).unwrap(), 3);
    }

    #[test]
    fn builder_defaults_to_asy_and_greedy_and_config_replaces_everything() {
        let map = CoarseMap::new_free("t", 4, 4).unwrap();
        let ctl = Controller::builder(map.clone(), 1).build().unwrap();
        assert_eq!(*ctl.config(), ControllerConfig::default());
        assert_eq!(ctl.config().scheduler, Scheduler::Asy);
        assert_eq!(ctl.policy_name(), "greedy-guidance");
        let custom = ControllerConfig {
            command_latency_steps: 3,
            ..ControllerConfig::default()
        };
        let ctl = Controller::builder(map, 1)
            .scheduler(Scheduler::Alt)
            .config(custom)
            .build()
            .unwrap();
        assert_eq!(*ctl.config(), custom, "config() after scheduler() wins");
    }
}
