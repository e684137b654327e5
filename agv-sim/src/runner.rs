//! In-process lockstep episode runner: controller + vehicles + safety monitor
//! and task source, with the paper's metrics (section "Experiment Setup",
//! "Metrics"): makespan MS (HR-steps until the last AGV first reaches its
//! goal), flow path FP (grids travelled until then), flow time FT (sum of
//! arrival steps; for lifelong tasks, of task durations), success SN within
//! the endurance limit, collisions CA from the monitor, runtime RT, and the
//! per-step latency of the controller.
//!
//! The fleet controller is anything implementing [`FleetControl`] (HiRAD's
//! [`Controller`], or the PIBT baseline of "Random Map Testing"); tasks are
//! handed out by the [`Dispatcher`] the controller process uses too; an
//! optional fault layer ([`agv_driver::faults`], the paper's OHSMD-10% setting)
//! sits between command and vehicle integration.

use crate::bounds::{Bounds, Ratios};
use crate::dispatch::{DispatchError, Dispatcher};
use crate::fleet::FleetControl;
use crate::journal::{JournalEvent, Reached};
use crate::monitor::{Counts, SafetyMonitor};
use crate::replay::{ReplayEvent, ReplaySink, event_kind};
use crate::tasks::{Task, TaskSource};
use agv_driver::faults::{FaultConfig, FaultLayer};
use agv_driver::vehicle::{integrate, rest_state};
use controller::dvc::{Controller, StepError, StepStats};
use hdrhistogram::Histogram;
use hr_model::map::{CoarseMap, GridId};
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
    /// The controller rejected HR-step `step`.
    #[error("controller step {step} failed: {source}")]
    Step {
        /// The HR-step.
        step: u64,
        /// Why.
        source: StepError,
    },
    /// Task dispatch failed.
    #[error(transparent)]
    Dispatch(#[from] DispatchError),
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
    /// Of those, rows that ran the network.
    pub network_rows: u64,
    /// Requests cut short by priority or claims.
    pub yielded: u64,
    /// Grids granted by platoon following.
    pub followed: u64,
    /// Of those, grids entered at right angles to the leader's way.
    pub turned_in: u64,
    /// Overlapping claims the controller found (0 unless a vehicle
    /// disobeyed).
    pub claim_conflicts: u64,
    /// States the controller rejected.
    pub invalid_states: u64,
    /// Most AGVs in one step routing by Manhattan distance because the
    /// guidance memory was spent (0: every AGV had its exact field).
    pub guidance_degraded_max: u64,
    /// True when every task finished (or every AGV arrived) before a limit.
    pub finished: bool,
    /// What the fault layer did (all zero without one).
    pub faults: agv_driver::faults::FaultStats,
    /// The kinematic bounds MS, FT and the throughput are measured against.
    pub bounds: Bounds,
}

impl EpisodeReport {
    /// Tasks finished per 1,000 HR-steps.
    pub fn throughput_per_1000(&self) -> f64 {
        if self.steps == 0 {
            0.0
        } else {
            self.tasks_completed as f64 * 1000.0 / self.steps as f64
        }
    }
    /// MS, FT and the throughput over their bounds.
    pub fn ratios(&self) -> Ratios {
        let (ms, ft) = (self.makespan_steps, self.flowtime_steps);
        self.bounds.ratios(ms, ft, self.throughput_per_1000())
    }
}

/// One lockstep simulation of a fleet.
pub struct Episode<'a, C: FleetControl = Controller> {
    map: CoarseMap,
    ctl: C,
    faults: Option<FaultLayer>,
    tasks: &'a mut dyn TaskSource,
    states: Vec<AgvState>,
    next: Vec<AgvState>,
    cmds: Vec<AgvCommand>,
    monitor: SafetyMonitor,
    dispatcher: Dispatcher,
    cells_moved: Vec<u64>,
    latency: Histogram<u64>,
    last_step_us: u64,
    report: EpisodeReport,
    t: u64,
    last_progress: u64,
    one_shot: bool,
    recorder: Option<&'a mut ReplaySink>,
    /// Every issued task with its AGV's grid at issue, by task id.
    issues: Vec<(GridId, Task)>,
    /// The report's bounds came from [`Episode::with_bounds`].
    bounds_given: bool,
}

impl<'a, C: FleetControl> Episode<'a, C> {
    /// AGV i starts at rest on `starts[i]`; `one_shot` selects the metrics
    /// (first arrival per AGV) rather than lifelong task accounting.
    pub fn new(
        ctl: C,
        starts: &[GridId],
        tasks: &'a mut dyn TaskSource,
        one_shot: bool,
    ) -> Result<Episode<'a, C>, EpisodeError> {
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
            dispatcher: Dispatcher::new(n, one_shot),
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
            faults: None,
            tasks,
            t: 0,
            last_progress: 0,
            one_shot,
            recorder: None,
            issues: Vec::new(),
            bounds_given: false,
        };
        ep.dispatch()?;
        Ok(ep)
    }

    /// The monitor also counts pairs inside a clearance margin of `grids`.
    pub fn with_clearance(mut self, grids: u32) -> Self {
        self.monitor = self.monitor.with_clearance(grids * HR_RESOLUTION as u32);
        self
    }

    /// One-shot bounds computed beforehand (before the controller's buffers
    /// exist, so their scratch does not add to the peak memory); `run`
    /// then does not compute them again.
    pub fn with_bounds(mut self, bounds: Bounds) -> Self {
        self.report.bounds = bounds;
        self.bounds_given = true;
        self
    }

    /// Adds the seeded fault layer (halts and delays of some AGVs).
    pub fn with_faults(mut self, config: FaultConfig) -> Self {
        self.faults = Some(FaultLayer::new(config, self.states.len()));
        self
    }

    /// The controller (e.g. to inspect goals).
    pub fn controller(&self) -> &C {
        &self.ctl
    }
    /// The controller, for operator controls between steps.
    pub fn controller_mut(&mut self) -> &mut C {
        &mut self.ctl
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

    /// Records the current states, then every step's states, latency and
    /// task completions into `sink` (finish the sink after the run).
    pub fn with_recorder(mut self, sink: &'a mut ReplaySink) -> Self {
        // A wrong fleet size is counted by the sink and reported by finish.
        let _ = sink.push_states(self.t, 0, &self.states);
        self.recorder = Some(sink);
        self
    }

    /// Runs until every AGV arrived / every task finished, or a limit.
    pub fn run(mut self, limits: EpisodeLimits) -> Result<EpisodeReport, EpisodeError> {
        if self.one_shot && !self.bounds_given {
            // Every AGV got its one task at rest on its start in `new`.
            let pairs = self.issues.iter().map(|&(start, task)| (start, task.goal));
            self.report.bounds = Bounds::one_shot(&self.map, pairs);
        }
        // Started after the bounds: RT is the episode's own time.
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
        let step = self.t;
        let stats = self
            .ctl
            .step(step, &self.states, &mut self.cmds)
            .map_err(|source| EpisodeError::Step { step, source })?;
        let us = t0.elapsed().as_micros() as u64;
        self.last_step_us = us;
        self.latency.saturating_record(us.max(1));
        if let Some(f) = self.faults.as_mut() {
            f.filter_commands(self.t + 1, &self.states, &mut self.cmds);
        }
        for i in 0..self.states.len() {
            self.next[i] = integrate(&self.map, &self.states[i], Some(&self.cmds[i]), self.t + 1);
            if self.dispatcher.arrived_at()[i].is_none() || !self.one_shot {
                self.cells_moved[i] += self.next[i].velocity as u64;
            }
        }
        if let Some(f) = self.faults.as_mut() {
            f.mark_states(&mut self.next);
        }
        self.monitor.check(&self.states, &self.next);
        std::mem::swap(&mut self.states, &mut self.next);
        self.t += 1;
        self.report.inferences += stats.inferences as u64;
        self.report.network_rows += stats.network_rows as u64;
        self.report.yielded += stats.yielded as u64;
        self.report.followed += stats.followed as u64;
        self.report.turned_in += stats.turned_in as u64;
        self.report.claim_conflicts += stats.claim_conflicts as u64;
        self.report.invalid_states += stats.invalid_states as u64;
        self.report.guidance_degraded_max =
            (self.report.guidance_degraded_max).max(stats.guidance_degraded as u64);
        self.dispatch()?;
        if let Some(rec) = self.recorder.as_deref_mut() {
            // Drops and fleet-size errors are counted inside the sink.
            let _ = rec.push_states(self.t, us, &self.states);
        }
        Ok(stats)
    }

    /// Arrivals, completions and new tasks for AGVs at rest on a center.
    fn dispatch(&mut self) -> Result<(), EpisodeError> {
        let (t, last_progress) = (self.t, &mut self.last_progress);
        let mut recorder = self.recorder.as_deref_mut();
        let (states, issues) = (&self.states, &mut self.issues);
        let changed = |ev: JournalEvent| match ev {
            JournalEvent::Completed(Reached { agv, task, .. }) => {
                *last_progress = t;
                if let Some(rec) = recorder.as_deref_mut() {
                    rec.push_event(ReplayEvent {
                        step: t,
                        kind: event_kind::TASK_DONE,
                        agv,
                        value: task,
                    });
                }
            }
            JournalEvent::PickedUp(_) => *last_progress = t,
            // Task ids count the issues from 0; the AGV is at rest on a center.
            JournalEvent::Issued { agv, task, .. } => {
                issues.push((states[agv as usize].last_node_id, task));
            }
        };
        let tasks = &mut *self.tasks;
        Ok(self
            .dispatcher
            .dispatch(t, states, &[], tasks, &mut self.ctl, changed)?)
    }

    fn done(&self) -> bool {
        if self.one_shot {
            self.dispatcher.arrived_at().iter().all(Option::is_some)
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
        r.faults = self
            .faults
            .as_ref()
            .map(FaultLayer::stats)
            .unwrap_or_default();
        r.step_p50_us = self.latency.value_at_quantile(0.5);
        r.step_p99_us = self.latency.value_at_quantile(0.99);
        r.step_max_us = self.latency.max();
        r.tasks_completed = self.tasks.ledger().completed;
        let cells: u64 = self.cells_moved.iter().sum();
        r.flowpath_grids = cells / HR_RESOLUTION as u64;
        if self.one_shot {
            let arrivals = self.dispatcher.arrived_at().iter().flatten();
            r.success = arrivals.clone().count();
            r.makespan_steps = arrivals.clone().copied().max().unwrap_or(0);
            r.flowtime_steps = arrivals.sum();
        } else {
            let done = self.tasks.completed();
            r.makespan_steps = done.iter().map(|c| c.completed_at).max().unwrap_or(0);
            r.flowtime_steps = done.iter().map(|c| c.completed_at - c.issued_at).sum();
            let issues = &self.issues;
            let tasks: Option<Vec<_>> = done
                .iter()
                .map(|c| match issues.get(c.task.id as usize) {
                    Some(&(from, t)) if t == c.task => Some((from, t.pickup, t.goal)),
                    _ => None,
                })
                .collect();
            if let Some(tasks) = tasks {
                r.bounds = Bounds::lifelong(&self.map, r.agents, tasks);
            }
        }
        self.report
    }
}
