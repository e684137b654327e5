//! In-process lockstep episode runner: controller + vehicles + safety monitor
//! + task source, with the paper's metrics (section "Experiment Setup",
//! "Metrics"): makespan MS (HR-steps until the last AGV first reaches its
//! goal), flow path FP (grids travelled until then), flow time FT (sum of
//! arrival steps; for lifelong tasks, of task durations), success SN within
//! the endurance limit, collisions CA from the monitor, runtime RT, and the
//! per-step latency of the controller.

use crate::monitor::{Counts, SafetyMonitor};
use crate::tasks::{Arrival, TaskError, TaskSource};
use crate::vehicle::{integrate, rest_state};
use controller::dvc::{Controller, StepError, StepStats};
use controller::map::{CoarseMap, GridId};
use hdrhistogram::Histogram;
use shm_types::{AgvCommand, AgvState, HR_RESOLUTION, heading};
use std::time::Instant;

/// Limits of one episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeLimits {
    /// Hard cap on HR-steps.
    pub max_steps: u64,
    /// Endurance limit: stop when no AGV reached a goal (or finished a task)
    /// for this many HR-steps.
    pub endurance_steps: u64,
}

impl Default for EpisodeLimits {
    fn default() -> Self {
        EpisodeLimits {
            max_steps: 200_000,
            endurance_steps: 3_000,
        }
    }
}

/// Errors that end an episode early.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// The controller rejected the step.
    #[error("controller step failed: {0}")]
    Step(#[from] StepError),
    /// The task source failed.
    #[error("task source: {0}")]
    Task(#[from] TaskError),
    /// A start or goal the controller refused.
    #[error("{0}")]
    Goal(#[from] controller::dvc::GoalError),
    /// Starts and fleet size disagree.
    #[error("{starts} start grids for a fleet of {agents}")]
    Starts {
        /// Starts given.
        starts: usize,
        /// Fleet size.
        agents: usize,
    },
}

/// Everything measured in one episode.
#[derive(Debug, Clone, Default)]
pub struct EpisodeReport {
    /// AGVs.
    pub agents: usize,
    /// HR-steps run.
    pub steps: u64,
    /// MS: HR-step at which the last successful AGV first reached its goal
    /// (one-shot), or at which the last task finished (lifelong).
    pub makespan_steps: u64,
    /// FP: grids travelled by all AGVs until their (first) arrival, or in
    /// the whole run for lifelong tasks.
    pub flowpath_grids: u64,
    /// FT: sum over AGVs of their arrival step (one-shot), or sum of task
    /// durations (lifelong).
    pub flowtime_steps: u64,
    /// SN: AGVs that reached their goal (one-shot).
    pub success: usize,
    /// Tasks finished.
    pub tasks_completed: u64,
    /// Safety monitor totals.
    pub safety: Counts,
    /// Wall time of the whole episode, seconds.
    pub runtime_s: f64,
    /// Controller step latency percentiles, microseconds.
    pub step_p50_us: u64,
    /// 99th percentile.
    pub step_p99_us: u64,
    /// Maximum.
    pub step_max_us: u64,
    /// Macro inferences in total.
    pub inferences: u64,
    /// Requests cut short by priority or claims.
    pub yielded: u64,
    /// States the controller rejected.
    pub invalid_states: u64,
    /// True when every task finished (or every AGV arrived) before a limit.
    pub finished: bool,
}

/// One lockstep simulation of a fleet.
pub struct Episode<'a> {
    map: CoarseMap,
    ctl: Controller,
    tasks: &'a mut dyn TaskSource,
    states: Vec<AgvState>,
    next: Vec<AgvState>,
    cmds: Vec<AgvCommand>,
    monitor: SafetyMonitor,
    arrived_at: Vec<Option<u64>>,
    cells_moved: Vec<u64>,
    latency: Histogram<u64>,
    last_step_us: u64,
    report: EpisodeReport,
    t: u64,
    last_progress: u64,
    one_shot: bool,
}

impl<'a> Episode<'a> {
    /// AGV i starts at rest on `starts[i]`; `one_shot` selects the metrics
    /// (first arrival per AGV) rather than lifelong task accounting.
    pub fn new(
        ctl: Controller,
        starts: &[GridId],
        tasks: &'a mut dyn TaskSource,
        one_shot: bool,
    ) -> Result<Episode<'a>, EpisodeError> {
        let n = ctl.agents();
        if starts.len() != n {
            return Err(EpisodeError::Starts {
                starts: starts.len(),
                agents: n,
            });
        }
        let map = ctl.map().clone();
        let states: Vec<AgvState> = starts
            .iter()
            .enumerate()
            .map(|(i, &g)| rest_state(&map, i as u32, g, heading::UP, 0))
            .collect();
        let mut ep = Episode {
            monitor: SafetyMonitor::new(&map, n),
            next: states.clone(),
            cmds: vec![AgvCommand::default(); n],
            arrived_at: vec![None; n],
            cells_moved: vec![0; n],
            last_step_us: 0,
            latency: Histogram::new_with_bounds(1, 60_000_000, 3).expect("static histogram bounds"),
            report: EpisodeReport {
                agents: n,
                ..Default::default()
            },
            states,
            map,
            ctl,
            tasks,
            t: 0,
            last_progress: 0,
            one_shot,
        };
        ep.dispatch()?;
        Ok(ep)
    }

    /// The controller (e.g. to inspect goals).
    pub fn controller(&self) -> &Controller {
        &self.ctl
    }
    /// Current states.
    pub fn states(&self) -> &[AgvState] {
        &self.states
    }
    /// Current HR-step.
    pub fn step_no(&self) -> u64 {
        self.t
    }
    /// Controller time of the last step, microseconds.
    pub fn last_step_us(&self) -> u64 {
        self.last_step_us
    }

    /// Runs until every AGV arrived / every task finished, or a limit.
    pub fn run(mut self, limits: EpisodeLimits) -> Result<EpisodeReport, EpisodeError> {
        let start = Instant::now();
        while !self.done() {
            if self.t >= limits.max_steps || self.t - self.last_progress >= limits.endurance_steps {
                break;
            }
            self.step()?;
        }
        self.report.runtime_s = start.elapsed().as_secs_f64();
        Ok(self.finish())
    }

    /// One HR-step: controller, vehicles, monitor, then task dispatch.
    pub fn step(&mut self) -> Result<StepStats, EpisodeError> {
        let t0 = Instant::now();
        let stats = self.ctl.step(self.t, &self.states, &mut self.cmds)?;
        let us = t0.elapsed().as_micros() as u64;
        self.last_step_us = us;
        self.latency.saturating_record(us.max(1));
        for i in 0..self.states.len() {
            self.next[i] = integrate(&self.map, &self.states[i], Some(&self.cmds[i]), self.t + 1);
            if self.arrived_at[i].is_none() || !self.one_shot {
                self.cells_moved[i] += self.next[i].velocity as u64;
            }
        }
        self.monitor.check(&self.states, &self.next);
        std::mem::swap(&mut self.states, &mut self.next);
        self.t += 1;
        self.report.inferences += stats.inferences as u64;
        self.report.yielded += stats.yielded as u64;
        self.report.invalid_states += stats.invalid_states as u64;
        self.dispatch()?;
        Ok(stats)
    }

    /// Arrivals, completions and new tasks for AGVs at rest on a center.
    fn dispatch(&mut self) -> Result<(), EpisodeError> {
        for i in 0..self.states.len() {
            let s = self.states[i];
            if s.velocity != 0 || !s.at_grid_center() {
                continue;
            }
            let Some(g) = self.map.hr().grid_at_center(s.x_cells, s.y_cells) else {
                continue;
            };
            let agv = i as u32;
            match self.tasks.arrive(agv, g, self.t) {
                Arrival::Completed(_) => {
                    self.last_progress = self.t;
                    if self.arrived_at[i].is_none() {
                        self.arrived_at[i] = Some(self.t);
                    }
                    if !self.one_shot {
                        self.ctl.clear_goal(agv);
                    }
                }
                Arrival::PickedUp(_) => self.last_progress = self.t,
                Arrival::NotTarget | Arrival::Idle => {}
            }
            if self.tasks.target(agv).is_none() && (!self.one_shot || self.arrived_at[i].is_none())
            {
                self.tasks.assign(agv, self.t)?;
            }
            if let Some(target) = self.tasks.target(agv)
                && self.ctl.goal(agv) != Some(target)
            {
                self.ctl.set_goal(agv, target)?;
            }
        }
        Ok(())
    }

    fn done(&self) -> bool {
        if self.one_shot {
            self.arrived_at.iter().all(Option::is_some)
        } else {
            self.tasks.is_finished()
        }
    }

    fn finish(mut self) -> EpisodeReport {
        let finished = self.done();
        let r = &mut self.report;
        r.steps = self.t;
        r.safety = self.monitor.totals();
        r.finished = finished;
        r.step_p50_us = self.latency.value_at_quantile(0.5);
        r.step_p99_us = self.latency.value_at_quantile(0.99);
        r.step_max_us = self.latency.max();
        r.tasks_completed = self.tasks.ledger().completed;
        let cells: u64 = self.cells_moved.iter().sum();
        r.flowpath_grids = cells / HR_RESOLUTION as u64;
        if self.one_shot {
            let arrivals = self.arrived_at.iter().flatten();
            r.success = arrivals.clone().count();
            r.makespan_steps = arrivals.clone().copied().max().unwrap_or(0);
            r.flowtime_steps = arrivals.sum();
        } else {
            let done = self.tasks.completed();
            r.makespan_steps = done.iter().map(|c| c.completed_at).max().unwrap_or(0);
            r.flowtime_steps = done.iter().map(|c| c.completed_at - c.issued_at).sum();
        }
        self.report
    }
}
