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
//!    ([`crate::exclusion`]), those of moving AGVs in the grid index;
//! 4. macro inference ([`crate::policy`]) for the AGVs the scheme picks:
//!    every controlled AGV (Alt-DVC) or only those at rest on a grid center
//!    (Asy-DVC, observation pruning); the policy ranks every action;
//! 5. coordination of the AGVs at rest: priority inheritance with
//!    backtracking over those rankings ([`crate::pibt`], `coordinate.rs`);
//! 6. requests: the micro layer ([`crate::micro`]) turns a coordinated
//!    direction into the grids wanted ahead; cruising AGVs ask for one more
//!    grid or brake;
//! 7. priority resolution of cruising requests by the scheme: pairwise
//!    (Alt-DVC) or the map-oriented grid index (Asy-DVC); then the hard
//!    claim check, cruising AGVs first;
//! 8. commands, and waiting times ([`crate::waiting`]).
//!
//! Every buffer is sized at construction; `step` allocates nothing, takes no
//! lock and does no I/O.
//!
//! One file per job: `config.rs` (scheduler, tunables, builder, errors),
//! `operator.rs` (operator controls), `claim.rs` (step 2, with platoon
//! following), `infer.rs` (step 4), `coordinate.rs`
//! (step 5), `requests.rs` (steps 6 and 7: requests and grants), `emit.rs`
//! (step 8: commands), `phases.rs` (the optional clock of the step's
//! phases), `scheme.rs` (the scheduler seam), `alt.rs` and `asy.rs` (the schemes);
//! this file holds the controller, its step and its accessors.
//!
//! # Adding a scheduler
//! A scheme decides whom the macro policy is asked and how requests are cut
//! by priority, from flat per-AGV data (`Candidate`, `Contest` in
//! `scheme.rs`), never from the controller:
//! 1. write `dvc/<name>.rs` with `pub(super) const SCHEME: Scheme` holding
//!    its label, its `inferred` rule and its `resolve` (allocation-free);
//! 2. register it: `mod <name>;` below, a [`Scheduler`] variant listed in
//!    [`Scheduler::ALL`], and its arm in `Scheduler::scheme` (`config.rs`).
//!
//! Its label then parses on command lines and shows in reports. A scheme
//! meant to decide like the others joins the lockstep test
//! (`agv-sim/tests/schedulers.rs`).

mod alt;
mod asy;
mod claim;
mod config;
mod coordinate;
mod emit;
mod infer;
mod operator;
mod phases;
mod requests;
mod scheme;

pub use claim::FOLLOW_MAX_LATENCY;
pub use config::{
    BuildError, ControllerBuilder, ControllerConfig, Following, GoalError, OperatorError,
    Scheduler, StepError,
};

use crate::claims::ClaimTable;
use crate::dead_ends::DeadEnds;
use crate::door_flow::DoorFlow;
use crate::exclusion::{ExclusionZone, ZoneIndex};
use crate::grants::GrantLog;
use crate::guidance::{Anchor, GuidanceFields};
use crate::occupancy::Occupancy;
use crate::parked::ParkedWalls;
use crate::pibt::{CANDIDATES, Inheritance};
use crate::policy::{BatchRow, MacroAction, MacroPolicy, Preference};
use crate::priority::{PriorityKey, priority_key};
use crate::untangle::{Member, Untangle};
use crate::waiting::WaitTracker;
use crate::workers::Workers;
use hr_model::map::{CoarseMap, Dir, GridId};
use hr_model::validate::{self, StateError};
use hr_model::velocity_modes::DecisionPoint;
use hr_model::view::AgvView;
use phases::PhaseClock;
pub use phases::STEP_PHASES;
use requests::{Ahead, Request};
use scheme::Contest;
use shm_types::{AgvCommand, AgvState, NONE_ID, operating_mode, state_flags};

/// BFS grids spent per step on distance fields made stale by operator
/// blocks (about 0.5 ms on this machine's class).
const GUIDANCE_REFRESH_GRIDS: usize = 100_000;
/// Finished fields copied in from the guidance worker per step, in bytes
/// (at least one field): 4 MB is about 0.2 ms of copying.
const GUIDANCE_INSTALL_BYTES: usize = 4 << 20;
/// Longest wait per step for fields asked for at earlier steps: a worker
/// that keeps up (small and medium sites) delivers each at the next step,
/// so runs repeat exactly; a start-up of thousands spreads over steps.
const GUIDANCE_WAIT: std::time::Duration = std::time::Duration::from_millis(10);
/// AGVs without a field that may try for one per step: with inline BFS
/// each try costs a BFS, so one; with the worker a try only queues a job.
const GUIDANCE_RETRIES_INLINE: usize = 1;
const GUIDANCE_RETRIES_OFF_THREAD: usize = 256;

/// Why an AGV is or is not under control this step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum AgvStatus {
    /// Valid state, automatic mode, no hold flags.
    Active,
    /// Valid state but paused, faulted, e-stopped or not in automatic mode:
    /// it brakes and holds, and others treat it as an obstacle.
    Held,
    /// The state failed validation: STOP, and an obstacle over the span of
    /// its last valid state (where it seems to be if it never had one).
    Invalid,
    /// Its claims overlap another AGV's (should never happen): STOP.
    Conflict,
}

/// What one step did, for metrics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepStats {
    /// AGVs given to the macro policy.
    pub inferences: u32,
    /// Of those, the rows that ran the network (the others were decided by
    /// the greedy heuristic, or could only stay).
    pub network_rows: u32,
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
    /// Grids granted to a follower while its leader still claimed them
    /// (platoon following, [`crate::follow`]).
    pub followed: u32,
    /// Of those, grids entered at right angles to the leader's way
    /// ([`crate::follow::may_turn_in_behind`]).
    pub turned_in: u32,
    /// AGVs with nonzero velocity after this step.
    pub moving: u32,
    /// AGVs waiting at rest for their goal's guidance field (being
    /// computed off the loop).
    pub guidance_pending: u32,
    /// AGVs with a goal but no field (the guidance memory is spent): they
    /// route by Manhattan distance until a field frees up.
    pub guidance_degraded: u32,
    /// Nanoseconds each of the step's phases took ([`STEP_PHASES`]), with
    /// [`ControllerConfig::phase_clock`] on; zeros otherwise.
    pub phase_ns: [u32; STEP_PHASES.len()],
}

/// Guidance of the fleet at the last step (see [`StepStats`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GuidanceStatus {
    /// AGVs waiting at rest for their field.
    pub pending: u32,
    /// AGVs routing by Manhattan distance for want of memory.
    pub degraded: u32,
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
    /// Helper threads of the per-AGV phases.
    workers: Workers,
    guidance: GuidanceFields,
    goal: Vec<GridId>,
    /// Each AGV's goal distance at its rear grid, this step.
    anchors: Vec<Anchor>,
    /// Whether each AGV holds a reference on its goal's field.
    guided: Vec<bool>,
    /// Per AGV: its goal's field is still being computed this step.
    field_pending: Vec<bool>,
    /// Last step's (pending, degraded) guidance counts.
    guidance_status: GuidanceStatus,
    waits: WaitTracker,
    /// Paths of recent commands a late vehicle may still execute.
    grants: GrantLog,
    /// Per AGV: its vehicle reported a valid state and is under control
    /// this step (Active at ingest), so its outstanding grants expire
    /// ([`crate::grants`]). A claim conflict found later does not change
    /// it: STOP is the controller's verdict, and the vehicle still reports
    /// and executes within the latency bounds.
    reporting: Vec<bool>,
    // Per-step scratch, sized at construction.
    claims: ClaimTable,
    occupancy: Occupancy,
    zone_index: ZoneIndex,
    views: Vec<Option<AgvView>>,
    status: Vec<AgvStatus>,
    keys: Vec<PriorityKey>,
    zones: Vec<ExclusionZone>,
    requests: Vec<Request>,
    /// Per AGV: what the request pass found ahead of it this step.
    ahead: Vec<Option<Ahead>>,
    /// Per AGV: its grids best first on its own turn (coordination's
    /// candidates when nobody pushes it), ranked over the workers.
    first_choice: Vec<[GridId; CANDIDATES]>,
    requesters: Vec<u32>,
    rows: Vec<BatchRow>,
    row_agent: Vec<u32>,
    /// Per batch row: the grid its guidance vector u points at (its goal,
    /// or a waypoint the policy sets).
    aims: Vec<GridId>,
    obs: Vec<f32>,
    actions: Vec<MacroAction>,
    /// This step's validation failures (capacity: one per AGV).
    faults: Vec<StateError>,
    /// Each AGV's validation failure this step, if any.
    decode_errors: Vec<Option<StateError>>,
    /// Each AGV's goal distance at its current grid, this step.
    goal_dist: Vec<u32>,
    /// Each AGV's last state that passed validation.
    last_valid: Vec<Option<AgvView>>,
    /// Coordination of the AGVs at rest ([`crate::pibt`]).
    inheritance: Inheritance,
    /// Dead ends of the base map and the goals pending in them.
    dead_ends: DeadEnds,
    /// The knot being untangled by joint search, and scratch for its AGVs.
    untangle: Untangle,
    knot: Vec<Member>,
    /// Action preferences of the inferred rows, and each AGV's row.
    prefs: Vec<Preference>,
    row_of: Vec<u32>,
    /// HR-step from which each AGV has had its goal.
    goal_since: Vec<u64>,
    /// Participants by priority: (elapsed << 32 | tie-break, id), and
    /// scratch for sorting them.
    order: Vec<(u64, u32)>,
    order_scratch: Vec<(u64, u32)>,
    /// The direction of the last entry into each 1-wide grid.
    door_flow: DoorFlow,
    /// The routing map: `map` plus the grids of AGVs held for long.
    parked: ParkedWalls,
    /// HR-step being decided (or last decided).
    now: u64,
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
    /// Whether `agv` has a goal whose field is still being computed (it
    /// waits at rest; it may still be pushed aside).
    pub fn awaiting_guidance(&self, agv: u32) -> bool {
        self.goal(agv).is_some_and(|g| self.guidance.pending(g))
    }
    /// Blocks until no AGV awaits its guidance field, or `timeout` passes;
    /// returns whether none does. For start-up, before the real-time loop
    /// (never from inside it): the first steps then find every field in,
    /// however slow the worker thread is scheduled.
    pub fn await_guidance(&mut self, timeout: std::time::Duration) -> bool {
        let until = std::time::Instant::now() + timeout;
        loop {
            self.guidance.install(usize::MAX, std::time::Duration::ZERO);
            if (0..self.n as u32).all(|i| !self.awaiting_guidance(i)) {
                return true;
            }
            if std::time::Instant::now() >= until {
                return false;
            }
            std::thread::yield_now();
        }
    }
    /// How many AGVs waited for or went without a guidance field last step.
    pub fn guidance_status(&self) -> GuidanceStatus {
        self.guidance_status
    }
    /// Validation failures of the last step (every one).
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
        let (guidance, policy) = (&mut self.guidance, &mut *self.policy);
        self.parked
            .goal_changed(i, goal, &self.map, |routing, g, blocked| {
                reroute(guidance, policy, routing, g, blocked)
            });
        self.guided[i] = self.guidance.acquire(goal);
        self.goal[i] = goal;
        self.anchors[i] = Anchor::NONE;
        self.goal_since[i] = self.now + 1;
        self.waits.reset(i);
        self.policy.reset_agent(agv);
        Ok(())
    }

    /// Removes the goal of `agv`: it rests (and still steps aside when blocking).
    pub fn clear_goal(&mut self, agv: u32) {
        if let Some(g) = self.goal(agv) {
            self.policy.reset_agent(agv);
            if self.guided[agv as usize] {
                self.guidance.release(g);
            }
            self.guided[agv as usize] = false;
            self.goal[agv as usize] = NONE_ID;
            self.parked
                .goal_changed(agv as usize, NONE_ID, &self.map, |_, _, _| {});
        }
    }

    /// The static map (what states are validated against).
    pub fn base_map(&self) -> &CoarseMap {
        &self.base_map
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
        let mut clock = PhaseClock::start(self.config.phase_clock);
        self.now = t;
        // Fields an operator's map change made stale: a bounded share per
        // step (at most one field on maps above the budget).
        self.guidance.refresh(GUIDANCE_REFRESH_GRIDS);
        self.guidance.install(
            (GUIDANCE_INSTALL_BYTES / GuidanceFields::field_bytes(&self.map).max(1)).max(1),
            GUIDANCE_WAIT,
        );
        self.retry_guidance(&mut stats);
        clock.lap(&mut stats);
        self.ingest(t, states, &mut stats);
        clock.lap(&mut stats);
        self.track_progress();
        clock.lap(&mut stats);
        self.claim_all(states, &mut stats);
        clock.lap(&mut stats);
        self.wall_parked(t, states);
        clock.lap(&mut stats);
        self.rank_and_zone();
        clock.lap(&mut stats);
        self.infer(t, &mut stats);
        clock.lap(&mut stats);
        self.coordinate(t);
        clock.lap(&mut stats);
        self.make_requests(&mut stats);
        clock.lap(&mut stats);
        stats.potential_collisions = self.resolve_priorities();
        clock.lap(&mut stats);
        self.grant_claims(&mut stats);
        clock.lap(&mut stats);
        self.emit(t + 1, commands, &mut stats);
        clock.lap(&mut stats);
        Ok(stats)
    }

    /// Counts AGVs waiting for or without a field; a few of the latter
    /// try again for one (a slot may have freed up).
    fn retry_guidance(&mut self, stats: &mut StepStats) {
        let mut tries = if self.guidance.off_thread() {
            GUIDANCE_RETRIES_OFF_THREAD
        } else {
            GUIDANCE_RETRIES_INLINE
        };
        // O(pool) per look for room, at most once per try.
        let mut room = self.guidance.can_take();
        for i in 0..self.n {
            // The first look-up of each AGV's goal in a step.
            if let Some(&g) = self.goal.get(i + 2 * PREFETCH_AHEAD) {
                self.guidance.prefetch_goal(g);
            }
            let goal = self.goal[i];
            if goal == NONE_ID {
                self.field_pending[i] = false;
                continue;
            }
            if !self.guided[i] && tries > 0 && room {
                tries -= 1;
                self.guided[i] = self.guidance.acquire(goal);
                room = self.guided[i] && self.guidance.can_take();
            }
            self.field_pending[i] = self.guided[i] && self.guidance.pending(goal);
            if !self.guided[i] {
                stats.guidance_degraded += 1;
            } else if self.field_pending[i] {
                stats.guidance_pending += 1;
            }
        }
        self.guidance_status = GuidanceStatus {
            pending: stats.guidance_pending,
            degraded: stats.guidance_degraded,
        };
    }

    fn ingest(&mut self, t: u64, states: &[AgvState], stats: &mut StepStats) {
        self.faults.clear();
        // Decoding is per AGV: in chunks over the workers.
        let map = &self.base_map;
        self.workers.zip_each(
            &mut self.views,
            &mut self.decode_errors,
            AGV_CHUNK,
            |i, v, e| {
                (*v, *e) = match validate::decode(map, &states[i], i as u32, t) {
                    Ok(view) => (Some(view), None),
                    Err(err) => (None, Some(err)),
                };
            },
        );
        for (i, s) in states.iter().enumerate() {
            match self.views[i] {
                Some(v) => {
                    self.last_valid[i] = Some(v);
                    let held = is_held(s) || self.is_operator_held(i as u32) || t < self.hold_until;
                    self.status[i] = if held {
                        AgvStatus::Held
                    } else {
                        AgvStatus::Active
                    };
                    self.reporting[i] = !held;
                }
                None => {
                    self.status[i] = AgvStatus::Invalid;
                    self.reporting[i] = false;
                    stats.invalid_states += 1;
                    // Within the capacity reserved at start-up: no allocation.
                    if let Some(e) = self.decode_errors[i]
                        && self.faults.len() < self.faults.capacity()
                    {
                        self.faults.push(e);
                    }
                }
            }
        }
    }

    /// Goal distances at every AGV's rear grid (anchors for the step's
    /// guidance queries), then the stall clocks; those stand still while an
    /// AGV is held (paused, faulted), so a fleet-wide pause does not age
    /// everyone at once, and while its goal's field is still coming: that
    /// wait is the controller's, and its Manhattan stand-in would set a
    /// best distance the exact one cannot beat (a fleet's start-up handed
    /// 112 of 1,024 AGVs to the greedy fallback at HR-step 152).
    fn track_progress(&mut self) {
        // Anchors and distances per AGV, in chunks over the workers.
        let (guidance, map) = (&self.guidance, &self.map);
        let (views, goals, status) = (&self.views, &self.goal, &self.status);
        self.workers.zip_each(
            &mut self.anchors,
            &mut self.goal_dist,
            AGV_CHUNK,
            |i, a, d| {
                // The field words of the AGV PREFETCH_AHEAD places on
                // (none without a goal: `prefetch` finds no slot).
                if let (Some(Some(w)), Some(&g)) =
                    (views.get(i + PREFETCH_AHEAD), goals.get(i + PREFETCH_AHEAD))
                {
                    guidance.prefetch(g, w.rear);
                    guidance.prefetch(g, w.current(map));
                }
                let (Some(v), goal) = (views[i], goals[i]) else {
                    return;
                };
                if goal != NONE_ID {
                    *a = guidance.locate(goal, v.rear, *a);
                }
                if status[i] == AgvStatus::Active {
                    *d = if goal == NONE_ID {
                        u32::MAX
                    } else {
                        guidance.near(goal, *a, v.current(map))
                    };
                }
            },
        );
        for i in 0..self.n {
            if self.views[i].is_some()
                && self.status[i] == AgvStatus::Active
                && !self.field_pending[i]
            {
                self.waits.progress(i, self.goal_dist[i]);
            }
        }
    }

    /// Walls on the routing map for AGVs held on their own account for
    /// long, off for those back under control ([`crate::parked`]).
    fn wall_parked(&mut self, t: u64, states: &[AgvState]) {
        let (status, held, out) = (&self.status, &self.held, &self.out_of_service);
        let own_account = |i: usize| match status[i] {
            AgvStatus::Invalid => true,
            AgvStatus::Held => is_held(&states[i]) || held[i] || out[i],
            AgvStatus::Active | AgvStatus::Conflict => false,
        };
        let (guidance, policy) = (&mut self.guidance, &mut *self.policy);
        self.parked.update(
            t,
            own_account,
            &self.claims,
            &self.map,
            |routing, g, blocked| reroute(guidance, policy, routing, g, blocked),
        );
    }

    /// Priority keys and the zones of moving AGVs.
    fn rank_and_zone(&mut self) {
        for r in &mut self.requests {
            *r = Request::NONE;
        }
        // Keys and zones per AGV, in chunks over the workers.
        let (map, occupancy, waits, views) = (&self.map, &self.occupancy, &self.waits, &self.views);
        let passive = self.config.passive_zones;
        self.workers.zip_each(
            &mut self.keys,
            &mut self.zones,
            AGV_CHUNK,
            |i, key, zone| {
                *zone = ExclusionZone::default();
                let Some(v) = views[i] else {
                    *key = 0;
                    return;
                };
                let cur = v.current(map);
                let (r, c) = map.row_col(cur);
                let counts = occupancy.counts(r, c);
                *key = priority_key(counts, v.motion.velocity, waits.waited(i), i as u32);
                if v.motion.velocity > 0 {
                    *zone = zone_of(map, passive, cur, v.heading);
                }
            },
        );
        // Read by the observation channel "zones of higher-priority AGVs"
        // and by Asy-DVC's resolution.
        self.zone_index.clear();
        for i in 0..self.n {
            self.zone_index
                .insert(&self.zones[i], self.keys[i], i as u32);
        }
    }

    fn zone(&self, g: GridId, h: Dir) -> ExclusionZone {
        zone_of(&self.map, self.config.passive_zones, g, h)
    }

    /// Whether AGV i is at rest, under control and has something to decide.
    fn at_rest(&self, i: usize) -> bool {
        self.status[i] == AgvStatus::Active
            && self.views[i].is_some_and(|v| v.motion.decision_point() == DecisionPoint::AtRest)
    }

    /// At rest on a center with a goal elsewhere: the macro decision of
    /// this AGV is actionable.
    /// An AGV whose field is still being computed waits at rest.
    fn wants_direction(&self, i: usize) -> bool {
        let goal = self.goal[i];
        self.at_rest(i)
            && goal != NONE_ID
            && self.views[i].is_some_and(|v| v.rear != goal)
            && !self.guidance.pending(goal)
    }

    /// The scheme's priority resolution over this step's requests.
    fn resolve_priorities(&mut self) -> u32 {
        (self.config.scheduler.scheme().resolve)(Contest {
            zones: &self.zones,
            keys: &self.keys,
            requesters: &self.requesters,
            requests: &mut self.requests,
            zone_index: &mut self.zone_index,
        })
    }
}

/// How many AGVs ahead a per-AGV loop prefetches the words of guidance
/// fields ([`GuidanceFields::prefetch`]): enough misses in flight to
/// cover a trip to memory, few enough that the lines are still there.
pub(super) const PREFETCH_AHEAD: usize = 8;

/// AGVs per chunk of the step's per-AGV phases over the workers.
const AGV_CHUNK: usize = 256;

/// The exclusion zone at `g` heading `h` (active only, unless `passive`).
fn zone_of(map: &CoarseMap, passive: bool, g: GridId, h: Dir) -> ExclusionZone {
    let z = ExclusionZone::of(map, g, h);
    if passive { z } else { z.active_only() }
}

/// Grid `g` of the routing map `routing` was blocked or freed: the
/// distance fields and the policy's guide paths follow.
fn reroute(
    guidance: &mut GuidanceFields,
    policy: &mut dyn MacroPolicy,
    routing: &CoarseMap,
    g: GridId,
    blocked: bool,
) {
    // O(fields); affected fields are recomputed over the next steps.
    guidance.map_changed(routing, g, blocked);
    policy.map_changed(g, blocked);
}

/// Whether the vehicle holds itself: paused, faulted, e-stopped, not
/// localized or in neither automatic nor semi-automatic mode.
fn is_held(s: &AgvState) -> bool {
    let hold = state_flags::PAUSED | state_flags::FAULT | state_flags::E_STOP;
    s.flags & hold != 0
        || s.flags & state_flags::LOCALIZED == 0
        || !matches!(
            s.operating_mode,
            operating_mode::AUTOMATIC | operating_mode::SEMIAUTOMATIC
        )
}
