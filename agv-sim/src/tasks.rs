//! Task sources (paper, "Problem Formulation": tasks tau_i = <s_i, d_i>;
//! "Warehouse Lifelong Task Testing": a lifelong stream of pick-up ->
//! drop-off tasks on Warehouse Layout-A).
//!
//! Both sources share one ledger so that the run can be audited: every
//! issued task is either completed or in progress, never lost
//! (`issued == completed + in_progress`). The simulation loop drives a
//! source through [`TaskSource`]: `assign` when an AGV is free, `target` for
//! the grid it should head to, `arrive` when it comes to rest on a grid.

use hr_model::map::{CoarseMap, GridId};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;

mod state;

pub use state::{Retain, RngState, SourceState};

/// One task: optionally go to `pickup` first, then to `goal`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Task {
    /// Unique within its source, in issue order from 0.
    pub id: u32,
    /// Pick-up point to visit first (None for one-shot tasks).
    pub pickup: Option<GridId>,
    /// Final destination (drop-off point for lifelong tasks).
    pub goal: GridId,
}

/// A finished task and its timing, in HR-steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Completion {
    /// The task.
    pub task: Task,
    /// The AGV that did it.
    pub agv: u32,
    /// Step at which it was assigned.
    pub issued_at: u64,
    /// Step at which the pick-up was reached (None without pick-up).
    pub picked_at: Option<u64>,
    /// Step at which the goal was reached.
    pub completed_at: u64,
}

/// Task accounting of a source.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Ledger {
    /// Tasks handed to AGVs.
    pub issued: u64,
    /// Tasks finished.
    pub completed: u64,
    /// Tasks handed out and not finished.
    pub in_progress: u64,
    /// Tasks not yet handed out.
    pub remaining: u64,
}

impl Ledger {
    /// True when no issued task went missing.
    pub fn is_consistent(&self) -> bool {
        self.issued == self.completed + self.in_progress
    }
}

/// What an arrival meant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arrival {
    /// The AGV reached its pick-up point; it now heads for the goal.
    PickedUp(Task),
    /// The AGV reached its goal; the task is complete and the AGV free.
    Completed(Task),
    /// The grid is not the AGV's current target.
    NotTarget,
    /// The AGV has no active task.
    Idle,
}

/// Errors of task sources.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TaskError {
    /// A point is off the map or on an obstacle.
    #[error("{what} point {grid} is not a free grid of the map")]
    BadPoint {
        /// Which list the point came from.
        what: &'static str,
        /// The offending grid id.
        grid: GridId,
    },
    /// A point list that must not be empty is.
    #[error("no {0} points given")]
    NoPoints(&'static str),
    /// The AGV id is outside the fleet the source was built for.
    #[error("AGV {0} is not part of this task source's fleet")]
    UnknownAgv(u32),
    /// The AGV already has an active task.
    #[error("AGV {agv} is busy with task {task}")]
    AgvBusy {
        /// The AGV.
        agv: u32,
        /// Its active task.
        task: u32,
    },
}

/// The interface the simulation loop drives.
pub trait TaskSource {
    /// Hands the next task to free AGV `agv` at `step`; Ok(None) when the
    /// source has no more tasks for it.
    fn assign(&mut self, agv: u32, step: u64) -> Result<Option<Task>, TaskError>;
    /// The grid `agv` should head for now, if it has an active task.
    fn target(&self, agv: u32) -> Option<GridId>;
    /// `agv` came to rest on `grid` at `step`.
    fn arrive(&mut self, agv: u32, grid: GridId, step: u64) -> Arrival;
    /// Current accounting.
    fn ledger(&self) -> Ledger;
    /// Finished tasks in completion order: all, or each AGV's first (see
    /// [`Retain`]).
    fn completed(&self) -> &[Completion];
    /// True when every task was issued and completed.
    fn is_finished(&self) -> bool {
        let l = self.ledger();
        l.remaining == 0 && l.in_progress == 0
    }
    /// The complete state, for a journal snapshot (None: this source has
    /// none, and its journal is never compacted).
    fn state(&self) -> Option<SourceState> {
        None
    }
    /// Continues from `state`; Err says why it is not a state of this
    /// source's scenario (the source is then unchanged).
    fn restore(&mut self, state: &SourceState) -> Result<(), String> {
        let _ = state;
        Err("this task source has no snapshots".into())
    }
    /// An independent copy (the journal writer's replica; None without
    /// snapshots).
    fn replica(&self) -> Option<Box<dyn TaskSource + Send>> {
        None
    }
}

/// An AGV's task in flight.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Active {
    /// The task.
    pub task: Task,
    /// Step it was assigned at.
    pub issued_at: u64,
    /// Step its pick-up was reached at.
    pub picked_at: Option<u64>,
}

impl Active {
    fn target(&self) -> GridId {
        match (self.task.pickup, self.picked_at) {
            (Some(p), None) => p,
            _ => self.task.goal,
        }
    }
}

/// Per-AGV active tasks plus the ledger, shared by both sources.
#[derive(Debug, Clone)]
struct Board {
    active: Vec<Option<Active>>,
    issued: u64,
    completed: u64,
    retain: Retain,
    /// Per AGV: one of its completions is kept.
    kept: Vec<bool>,
    completions: Vec<Completion>,
}

impl Board {
    fn new(n_agents: usize) -> Board {
        Board {
            active: vec![None; n_agents],
            issued: 0,
            completed: 0,
            retain: Retain::All,
            kept: vec![false; n_agents],
            completions: Vec::new(),
        }
    }

    /// The AGV's slot, checked to exist and be free.
    fn free_slot(&self, agv: u32) -> Result<(), TaskError> {
        match self.active.get(agv as usize) {
            None => Err(TaskError::UnknownAgv(agv)),
            Some(Some(a)) => Err(TaskError::AgvBusy {
                agv,
                task: a.task.id,
            }),
            Some(None) => Ok(()),
        }
    }

    fn start(&mut self, agv: u32, task: Task, step: u64) {
        self.active[agv as usize] = Some(Active {
            task,
            issued_at: step,
            picked_at: None,
        });
        self.issued += 1;
    }

    fn target(&self, agv: u32) -> Option<GridId> {
        self.active.get(agv as usize)?.as_ref().map(Active::target)
    }

    /// Advances the AGV's task if `grid` is its target.
    fn arrive(&mut self, agv: u32, grid: GridId, step: u64) -> Arrival {
        let Some(slot) = self.active.get_mut(agv as usize) else {
            return Arrival::Idle;
        };
        let Some(a) = slot.as_mut() else {
            return Arrival::Idle;
        };
        if a.target() != grid {
            return Arrival::NotTarget;
        }
        if a.task.pickup.is_some() && a.picked_at.is_none() {
            a.picked_at = Some(step);
            return Arrival::PickedUp(a.task);
        }
        let done = *a;
        *slot = None;
        self.completed += 1;
        let kept = &mut self.kept[agv as usize];
        if self.retain == Retain::All || !*kept {
            *kept = true;
            self.completions.push(Completion {
                task: done.task,
                agv,
                issued_at: done.issued_at,
                picked_at: done.picked_at,
                completed_at: step,
            });
        }
        Arrival::Completed(done.task)
    }

    fn ledger(&self, remaining: u64) -> Ledger {
        Ledger {
            issued: self.issued,
            completed: self.completed,
            in_progress: self.active.iter().filter(|a| a.is_some()).count() as u64,
            remaining,
        }
    }
}

/// Checks that every point is a free grid of `map`.
fn validate(map: &CoarseMap, what: &'static str, points: &[GridId]) -> Result<(), TaskError> {
    match points
        .iter()
        .find(|&&g| g as usize >= map.len() || map.is_blocked(g))
    {
        Some(&grid) => Err(TaskError::BadPoint { what, grid }),
        None => Ok(()),
    }
}

/// One-shot scenario: AGV i starts at `starts()[i]` and gets exactly one
/// task, to its goal.
#[derive(Debug, Clone)]
pub struct OneShotTasks {
    starts: Vec<GridId>,
    goals: Vec<GridId>,
    handed: Vec<bool>,
    board: Board,
}

impl OneShotTasks {
    /// From (start, goal) pairs, one per AGV in order.
    pub fn new(
        map: &CoarseMap,
        pairs: impl IntoIterator<Item = (GridId, GridId)>,
    ) -> Result<OneShotTasks, TaskError> {
        let (starts, goals): (Vec<GridId>, Vec<GridId>) = pairs.into_iter().unzip();
        validate(map, "start", &starts)?;
        validate(map, "goal", &goals)?;
        let n = starts.len();
        Ok(OneShotTasks {
            starts,
            goals,
            handed: vec![false; n],
            board: Board::new(n),
        })
    }

    /// Start grid of every AGV.
    pub fn starts(&self) -> &[GridId] {
        &self.starts
    }

    /// Goal grid of every AGV.
    pub fn goals(&self) -> &[GridId] {
        &self.goals
    }

    /// Number of AGVs (= tasks).
    pub fn len(&self) -> usize {
        self.starts.len()
    }

    /// True for a scenario without AGVs.
    pub fn is_empty(&self) -> bool {
        self.starts.is_empty()
    }

    /// Keeps only each AGV's first completion (see [`Retain`]).
    pub fn retain_first_completions(&mut self) {
        self.board.retain_first();
    }
}

impl TaskSource for OneShotTasks {
    fn assign(&mut self, agv: u32, step: u64) -> Result<Option<Task>, TaskError> {
        self.board.free_slot(agv)?;
        let i = agv as usize;
        if self.handed[i] {
            return Ok(None);
        }
        self.handed[i] = true;
        let task = Task {
            id: agv,
            pickup: None,
            goal: self.goals[i],
        };
        self.board.start(agv, task, step);
        Ok(Some(task))
    }

    fn target(&self, agv: u32) -> Option<GridId> {
        self.board.target(agv)
    }

    fn arrive(&mut self, agv: u32, grid: GridId, step: u64) -> Arrival {
        self.board.arrive(agv, grid, step)
    }

    fn ledger(&self) -> Ledger {
        let remaining = self.handed.iter().filter(|h| !**h).count() as u64;
        self.board.ledger(remaining)
    }

    fn completed(&self) -> &[Completion] {
        &self.board.completions
    }

    fn state(&self) -> Option<SourceState> {
        Some(self.board.state(None))
    }

    fn restore(&mut self, s: &SourceState) -> Result<(), String> {
        self.restore_state(s)
    }

    fn replica(&self) -> Option<Box<dyn TaskSource + Send>> {
        Some(Box::new(self.clone()))
    }
}

/// Configuration of the lifelong stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LifelongConfig {
    /// Tasks to issue in total.
    pub total_tasks: u32,
    /// Seed of the point choice.
    pub seed: u64,
}

impl Default for LifelongConfig {
    /// The paper's warehouse runs: 15,000 tasks.
    fn default() -> Self {
        LifelongConfig {
            total_tasks: 15_000,
            seed: 0,
        }
    }
}

/// Lifelong warehouse stream: each task goes to a pick-up point, then to a
/// drop-off point, chosen at random (seeded). A point targeted by an active
/// task is avoided while another point is free, as a station serves one AGV
/// at a time: pick-ups are busy until reached, drop-offs until delivered.
#[derive(Debug, Clone)]
pub struct LifelongTasks {
    pickups: Vec<GridId>,
    dropoffs: Vec<GridId>,
    /// Active tasks targeting each grid (pick-up or drop-off); a grid is
    /// removed when its count drops to 0, so presence means busy.
    busy: HashMap<GridId, u32>,
    rng: ChaCha8Rng,
    total: u32,
    board: Board,
}

impl LifelongTasks {
    /// A stream over the given points for a fleet of `n_agents` AGVs
    /// (ids `0..n_agents`).
    pub fn new(
        map: &CoarseMap,
        pickups: &[GridId],
        dropoffs: &[GridId],
        n_agents: usize,
        config: LifelongConfig,
    ) -> Result<LifelongTasks, TaskError> {
        if pickups.is_empty() {
            return Err(TaskError::NoPoints("pick-up"));
        }
        if dropoffs.is_empty() {
            return Err(TaskError::NoPoints("drop-off"));
        }
        validate(map, "pick-up", pickups)?;
        validate(map, "drop-off", dropoffs)?;
        Ok(LifelongTasks {
            pickups: pickups.to_vec(),
            dropoffs: dropoffs.to_vec(),
            busy: HashMap::new(),
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            total: config.total_tasks,
            board: Board::new(n_agents),
        })
    }

    /// Keeps only each AGV's first completion (see [`Retain`]): bounded
    /// memory over a lifelong run.
    pub fn retain_first_completions(&mut self) {
        self.board.retain_first();
    }

    /// True while an active task targets `grid`.
    pub fn is_busy(&self, grid: GridId) -> bool {
        self.busy.contains_key(&grid)
    }

    fn mark(&mut self, grid: GridId) {
        *self.busy.entry(grid).or_insert(0) += 1;
    }

    fn release(&mut self, grid: GridId) {
        if let Some(n) = self.busy.get_mut(&grid) {
            *n = n.saturating_sub(1);
            if *n == 0 {
                self.busy.remove(&grid);
            }
        }
    }

    fn choose(&mut self, dropoff: bool) -> GridId {
        let points = if dropoff {
            &self.dropoffs
        } else {
            &self.pickups
        };
        choose_point(points, &self.busy, &mut self.rng)
    }
}

/// A uniformly random point no active task targets, or any random point if
/// all are targeted. `points` is non-empty (checked at construction).
fn choose_point(points: &[GridId], busy: &HashMap<GridId, u32>, rng: &mut ChaCha8Rng) -> GridId {
    let is_free = |g: &&GridId| !busy.contains_key(*g);
    let free = points.iter().filter(is_free).count();
    if free == 0 {
        return points[rng.random_range(0..points.len())];
    }
    let k = rng.random_range(0..free);
    points
        .iter()
        .filter(is_free)
        .nth(k)
        .copied()
        .unwrap_or(points[0])
}

impl TaskSource for LifelongTasks {
    fn assign(&mut self, agv: u32, step: u64) -> Result<Option<Task>, TaskError> {
        self.board.free_slot(agv)?;
        if self.board.issued >= self.total as u64 {
            return Ok(None);
        }
        let pickup = self.choose(false);
        self.mark(pickup);
        let goal = self.choose(true);
        self.mark(goal);
        let task = Task {
            id: self.board.issued as u32,
            pickup: Some(pickup),
            goal,
        };
        self.board.start(agv, task, step);
        Ok(Some(task))
    }

    fn target(&self, agv: u32) -> Option<GridId> {
        self.board.target(agv)
    }

    fn arrive(&mut self, agv: u32, grid: GridId, step: u64) -> Arrival {
        let arrival = self.board.arrive(agv, grid, step);
        match arrival {
            Arrival::PickedUp(t) => t.pickup.into_iter().for_each(|p| self.release(p)),
            Arrival::Completed(t) => self.release(t.goal),
            Arrival::NotTarget | Arrival::Idle => {}
        }
        arrival
    }

    fn ledger(&self) -> Ledger {
        let remaining = (self.total as u64).saturating_sub(self.board.issued);
        self.board.ledger(remaining)
    }

    fn completed(&self) -> &[Completion] {
        &self.board.completions
    }

    fn state(&self) -> Option<SourceState> {
        Some(self.board.state(Some(self.rng_state())))
    }

    fn restore(&mut self, s: &SourceState) -> Result<(), String> {
        self.restore_state(s)
    }

    fn replica(&self) -> Option<Box<dyn TaskSource + Send>> {
        Some(Box::new(self.clone()))
    }
}
