//! The multi-process demo and its controller process.
//!
//! - `agv-sim control`: the controller process of a simulated run. It is
//!   the library loop [`hirad_runtime::run`] with a [`SimHook`] that
//!   owns the scenario's task source (lifelong warehouse stream or one-shot
//!   goals), dispatches goals exactly like the in-process
//!   [`crate::runner::Episode`] (one HR-step later: the hook runs after the
//!   commands are published, outside the latency window), and runs the
//!   [`SafetyMonitor`] over every HR-step transition of the whole fleet. It
//!   prints `progress <step>` lines, `checkpoint step=.. collisions=..`
//!   lines (at every progress line and whenever a monitor total changes)
//!   and, last, one JSON report.
//!   With `--ledger FILE` every change of the task source is journaled
//!   ([`crate::journal`]); an existing journal is replayed first, so a
//!   restarted controller continues the task stream where it ended, and the
//!   runtime takes over the running drivers at their step. The monitor
//!   starts at that step; the one transition between the killed
//!   predecessor's last check and the new start is not observed.
//! - `agv-sim demo`: the orchestrator. It starts `control` and `--drivers`
//!   `drive` processes (this same executable, `std::env::current_exe()`)
//!   under a fresh iceoryx2 prefix, shows a progress bar, prints the
//!   report, stops every process it started (also on Ctrl-C or error) and
//!   removes the run's iceoryx2 files. Chaos for soak runs:
//!   `--kill-controller-every N` / `--kill-driver-every N` SIGKILL the
//!   controller / a driver (round-robin) each N HR-steps of progress and
//!   restart it with the same arguments (drivers resume from
//!   `--vehicle-state`, the controller from the journal); the run ends when
//!   the requested steps ran in total. The report sums the monitor totals
//!   of every controller run (a killed run's from its last checkpoint) and
//!   carries VmRSS of the controller and drivers at start and end.
//!
//! The controller crate cannot depend on the simulator, hence this split:
//! `hirad run` serves static one-shot goals, `agv-sim control` everything
//! that needs the simulator's task sources and monitor.

use crate::journal::{self, JournalError, JournalEvent, JournalHeader, JournalWriter, Recovered};
use crate::monitor::SafetyMonitor;
use crate::scenario::{self, Workload};
use crate::tasks::{Arrival, TaskSource};
use controller::dvc::{Controller, ControllerConfig, Scheduler};
use hirad_runtime::{Clock, Flow, HookError, RuntimeConfig, StepHook, StepView};
use hr_model::map::CoarseMap;
use hr_model::map::spec::MapSpec;
use shm_types::AgvState;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Options of `agv-sim control`.
#[derive(clap::Args, Debug, Clone)]
pub struct ControlArgs {
    /// iceoryx2 prefix of the run.
    #[arg(long, default_value = "hirad_")]
    pub prefix: String,
    /// random:SIZE:DENSITY, warehouse-a:g1, warehouse-a:g2, or a .map file.
    #[arg(long, default_value = "warehouse-a:g1")]
    pub map: MapSpec,
    /// Scenario for a .map file.
    #[arg(long)]
    pub scen: Option<PathBuf>,
    /// Fleet size.
    #[arg(long, default_value_t = 200)]
    pub agents: usize,
    /// Driver processes.
    #[arg(long, default_value_t = 4)]
    pub drivers: u32,
    /// Seed of map, starts, goals and tasks.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// HR-steps to run (one-shot runs stop when every AGV arrived).
    #[arg(long, default_value_t = 3_000)]
    pub steps: u64,
    /// Lifelong tasks in the stream.
    #[arg(long, default_value_t = 1_000_000)]
    pub tasks: u32,
    /// lockstep, wall (100 ms) or wall:<ms>.
    #[arg(long, default_value = "lockstep")]
    pub clock: Clock,
    /// asy (Asy-DVC) or alt (Alt-DVC).
    #[arg(long, default_value = "asy")]
    pub mode: Scheduler,
    /// Seconds a silent driver is waited for before it is held as lost.
    #[arg(long, default_value_t = 2.0)]
    pub driver_timeout: f64,
    /// Print `progress <steps>` every this many steps (0: never).
    #[arg(long, default_value_t = 0)]
    pub progress_every: u64,
    /// Macro policy: learned (default), learned-only or greedy.
    #[arg(long, default_value = "learned")]
    pub policy: crate::cli::PolicyName,
    /// Task journal: replayed on start if it exists (the run continues
    /// where the journal ends), appended to while running.
    #[arg(long)]
    pub ledger: Option<PathBuf>,
    /// HR-steps a vehicle may execute a command late
    /// (`ControllerConfig::command_latency_steps`).
    #[arg(long, default_value_t = ControllerConfig::default().command_latency_steps)]
    pub command_latency: u32,
}

/// Errors of the controller process and the demo.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// Late vehicles beyond what the controller is told to tolerate.
    #[error(transparent)]
    Latency(#[from] agv_driver::faults::FaultError),
    /// Scenario.
    #[error("scenario: {0}")]
    Scenario(#[from] scenario::ScenarioError),
    /// Run configuration.
    #[error(transparent)]
    Config(#[from] hirad_runtime::RuntimeConfigError),
    /// Controller construction.
    #[error(transparent)]
    Build(#[from] controller::dvc::BuildError),
    /// The real-time loop.
    #[error(transparent)]
    Run(#[from] hirad_runtime::RunError),
    /// The macro policy could not be loaded.
    #[error("macro policy: {0}")]
    Policy(String),
    /// Bad timing value.
    #[error("--driver-timeout {0} is not a positive number of seconds")]
    Timeout(f64),
    /// A child process could not be started.
    #[error("starting {what}: {source}")]
    Spawn {
        /// Which process.
        what: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The controller process failed or printed no report.
    #[error("controller process: {0}")]
    Controller(String),
    /// Ports for signal handling could not be opened.
    #[error(transparent)]
    Open(#[from] shm_types::link::OpenError),
    /// Interrupted by SIGINT/SIGTERM.
    #[error("interrupted; every started process was stopped")]
    Interrupted,
    /// The task journal is unusable.
    #[error(transparent)]
    Journal(#[from] JournalError),
    /// A demo file or directory could not be created.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// Cause.
        source: std::io::Error,
    },
}

/// The controller-side hook of a simulated run: task dispatch + monitor.
pub struct SimHook {
    map: CoarseMap,
    workload: Workload,
    one_shot: bool,
    monitor: SafetyMonitor,
    prev: Vec<AgvState>,
    cur: Vec<AgvState>,
    arrived_at: Vec<Option<u64>>,
    /// Cells moved by non-held AGVs while some AGV was held.
    pub moved_while_held: u64,
    /// Which AGVs were held at the previous step.
    prev_held: Vec<bool>,
    /// Per AGV: its motion this step was observed (kinematics checkable).
    observed: Vec<bool>,
    /// AGVs that came back from a hold (lost driver, rejected element,
    /// driver behind at start): their unobserved transition is checked
    /// for collisions at the new place only, not for kinematics.
    pub rejoins: u64,
    progress_every: u64,
    journal: Option<JournalWriter>,
    recovered: Recovered,
    /// Step the run started at (the drivers' step after a restart).
    start_step: u64,
    /// Monitor totals of the last `checkpoint` line.
    last_checkpoint: [u64; 4],
}

impl SimHook {
    /// A hook over `workload` on `map` for `agents` AGVs.
    pub fn new(map: CoarseMap, workload: Workload, agents: usize, progress_every: u64) -> SimHook {
        SimHook {
            monitor: SafetyMonitor::new(&map, agents),
            one_shot: workload.is_one_shot(),
            prev: Vec::with_capacity(agents),
            cur: Vec::with_capacity(agents),
            arrived_at: vec![None; agents],
            moved_while_held: 0,
            prev_held: vec![false; agents],
            observed: vec![true; agents],
            rejoins: 0,
            map,
            workload,
            progress_every,
            journal: None,
            recovered: Recovered::default(),
            start_step: 0,
            last_checkpoint: [0; 4],
        }
    }

    /// Journals the task source to `path`; an existing journal is
    /// replayed first, so the source continues where it ended.
    pub fn with_journal(
        mut self,
        path: &Path,
        header: &JournalHeader,
    ) -> Result<SimHook, JournalError> {
        let (w, r) = journal::open(path, header, self.workload.source())?;
        for c in self.workload.source().completed() {
            let first = &mut self.arrived_at[c.agv as usize];
            first.get_or_insert(c.completed_at);
        }
        self.journal = Some(w);
        self.recovered = r;
        Ok(self)
    }

    /// What the journal replay rebuilt (all zero without a journal).
    pub fn recovered(&self) -> Recovered {
        self.recovered
    }

    /// Step the run started at.
    pub fn start_step(&self) -> u64 {
        self.start_step
    }

    /// The task source's ledger (journal history included).
    pub fn ledger(&self) -> crate::tasks::Ledger {
        match &self.workload {
            Workload::OneShot(t) => t.ledger(),
            Workload::Lifelong(t) => t.ledger(),
        }
    }

    /// Ends journaling: drains, fsyncs and returns the writer's totals.
    pub fn finish_journal(&mut self) -> Option<journal::WriterStats> {
        self.journal.take().map(JournalWriter::finish)
    }

    fn record(&mut self, ev: Option<JournalEvent>) {
        if let (Some(w), Some(ev)) = (self.journal.as_mut(), ev) {
            w.push(ev);
        }
    }

    /// Prints `checkpoint` at progress lines and whenever a monitor total
    /// changes, so that the demo can account for a run that gets killed.
    fn checkpoint(&mut self, done: u64, progress: bool) {
        let c = self.monitor.totals();
        let counts = [
            c.collisions,
            c.kinematic_violations,
            c.obstacle_hits,
            c.off_map,
        ];
        if progress || counts != self.last_checkpoint {
            println!(
                "checkpoint step={done} collisions={} kinematic={} obstacle={} off_map={} completed={}",
                counts[0],
                counts[1],
                counts[2],
                counts[3],
                self.tasks_completed()
            );
            self.last_checkpoint = counts;
        }
    }

    /// Safety monitor totals.
    pub fn monitor(&self) -> &SafetyMonitor {
        &self.monitor
    }
    /// Tasks completed.
    pub fn tasks_completed(&self) -> u64 {
        self.ledger().completed
    }
    /// AGVs that reached their (first) goal.
    pub fn arrived(&self) -> usize {
        self.arrived_at.iter().flatten().count()
    }
    /// One-shot: the AGVs that have not reached their goal (at most 32).
    pub fn not_arrived(&self) -> Vec<u32> {
        if !self.one_shot {
            return Vec::new();
        }
        (0..self.arrived_at.len() as u32)
            .filter(|&i| self.arrived_at[i as usize].is_none())
            .take(32)
            .collect()
    }

    /// Mirrors `Episode::dispatch`, skipping AGVs held as obstacles;
    /// journals every change of the task source.
    fn dispatch(&mut self, view: &StepView<'_>, ctl: &mut Controller) -> Result<(), HookError> {
        let t = view.step;
        for (i, s) in view.states.iter().enumerate() {
            if view.held[i] || s.velocity != 0 || !s.at_grid_center() {
                continue;
            }
            let Some(g) = self.map.hr().grid_at_center(s.x_cells, s.y_cells) else {
                continue;
            };
            let agv = i as u32;
            let arrival = self.workload.source().arrive(agv, g, t);
            self.record(JournalEvent::of_arrival(arrival, agv, g, t));
            if let Arrival::Completed(_) = arrival {
                if self.arrived_at[i].is_none() {
                    self.arrived_at[i] = Some(t);
                }
                if !self.one_shot {
                    ctl.clear_goal(agv);
                }
            }
            let tasks = self.workload.source();
            if tasks.target(agv).is_none() && (!self.one_shot || self.arrived_at[i].is_none()) {
                let issued = tasks.assign(agv, t)?;
                self.record(issued.map(|task| JournalEvent::Issued { step: t, agv, task }));
            }
            self.steer(agv, ctl)?;
        }
        Ok(())
    }

    /// Points the controller at `agv`'s current target.
    fn steer(&mut self, agv: u32, ctl: &mut Controller) -> Result<(), HookError> {
        if let Some(target) = self.workload.source().target(agv)
            && ctl.goal(agv) != Some(target)
        {
            ctl.set_goal(agv, target)?;
        }
        Ok(())
    }
}

impl StepHook for SimHook {
    fn on_start(&mut self, view: &StepView<'_>, ctl: &mut Controller) -> Result<Flow, HookError> {
        self.start_step = view.step;
        self.prev.clear();
        self.prev.extend_from_slice(view.states);
        self.prev_held.copy_from_slice(view.held);
        // After a restart AGVs may be under way with a replayed task:
        // steer them at once, not only when they next come to rest.
        for agv in 0..view.states.len() as u32 {
            self.steer(agv, ctl)?;
        }
        self.dispatch(view, ctl)?;
        Ok(Flow::Continue)
    }

    fn after_step(&mut self, view: &StepView<'_>, ctl: &mut Controller) -> Result<Flow, HookError> {
        // States of the start step were seen at start; the monitor checks
        // t-1 -> t.
        if view.step > self.start_step {
            self.cur.clear();
            self.cur.extend_from_slice(view.states);
            let mut any_held = false;
            for i in 0..self.cur.len() {
                self.observed[i] = true;
                if self.prev_held[i] && !view.held[i] {
                    // Steps passed unseen since the last known state.
                    self.rejoins += 1;
                    self.prev[i] = self.cur[i];
                    self.observed[i] = false;
                }
                if view.held[i] {
                    // Held at its last known place: a parked disc, still
                    // checked for collisions with everybody else, but its
                    // motion is not observed (no kinematic rules).
                    any_held = true;
                    self.prev[i] = self.cur[i];
                    self.observed[i] = false;
                }
            }
            self.monitor
                .check_observed(&self.prev, &self.cur, &self.observed);
            if any_held {
                self.moved_while_held += view
                    .states
                    .iter()
                    .zip(view.held)
                    .filter(|(_, h)| !**h)
                    .map(|(s, _)| s.velocity as u64)
                    .sum::<u64>();
            }
            std::mem::swap(&mut self.prev, &mut self.cur);
            self.prev_held.copy_from_slice(view.held);
        }
        self.dispatch(view, ctl)?;
        let done = view.step + 1;
        let progress = self.progress_every > 0 && done.is_multiple_of(self.progress_every);
        self.checkpoint(done, progress);
        if progress {
            println!("progress {done}");
        }
        if self.one_shot
            && self
                .arrived_at
                .iter()
                .zip(view.held)
                .all(|(a, h)| a.is_some() || *h)
        {
            return Ok(Flow::Stop);
        }
        Ok(Flow::Continue)
    }
}

/// Runs the controller process and prints its report (JSON last line).
pub fn control_main(a: &ControlArgs) -> Result<ExitCode, DemoError> {
    if !(a.driver_timeout.is_finite() && a.driver_timeout > 0.0) {
        return Err(DemoError::Timeout(a.driver_timeout));
    }
    let sc = scenario::build(&a.map, a.scen.as_deref(), a.agents, a.seed, a.tasks)?;
    let cfg = RuntimeConfig::builder(a.agents, a.drivers)
        .prefix(&a.prefix)
        .clock(a.clock)
        .max_steps(a.steps)
        .driver_timeout(Duration::from_secs_f64(a.driver_timeout))
        .build()?;
    let mut ctl = Controller::builder(sc.map.clone(), a.agents)
        .config(ControllerConfig {
            scheduler: a.mode,
            command_latency_steps: a.command_latency,
            ..ControllerConfig::default()
        })
        .policy(
            a.policy
                .make(a.agents)
                .map_err(|e| DemoError::Policy(e.to_string()))?,
        )
        .build()?;
    let header = JournalHeader {
        agents: a.agents,
        seed: a.seed,
        workload: if sc.workload.is_one_shot() {
            "one-shot"
        } else {
            "lifelong"
        }
        .into(),
        tasks: a.tasks,
        map: a.map.to_string(),
    };
    let mut hook = SimHook::new(sc.map, sc.workload, a.agents, a.progress_every);
    if let Some(path) = &a.ledger {
        hook = hook.with_journal(path, &header)?;
    }
    let t0 = Instant::now();
    let run = hirad_runtime::run(&cfg, &mut ctl, &mut hook);
    // Drained and fsynced even if the run failed.
    let journal = hook.finish_journal();
    let r = run?;
    let runtime_s = t0.elapsed().as_secs_f64();
    let safety = hook.monitor().totals();
    let tel = &r.telemetry;
    let ledger = hook.ledger();
    let recovered = hook.recovered();
    let tasks = ledger.completed;
    let this_run = tasks - recovered.completed;
    let throughput = if r.steps > 0 {
        this_run as f64 * 1000.0 / r.steps as f64
    } else {
        0.0
    };
    let journal = journal.unwrap_or_default();
    let base = serde_json::json!({
        "map": a.map.to_string(),
        "agents": a.agents,
        "drivers": a.drivers,
        "clock": a.clock.label(),
        "steps": r.steps,
        "start_step": hook.start_step(),
        "end_step": hook.start_step() + r.steps,
        "end": format!("{:?}", r.end),
        "tasks_completed": tasks,
    });
    let ledger_j = serde_json::json!({
        "completed_this_run": this_run,
        "tasks_issued": ledger.issued,
        "tasks_in_progress": ledger.in_progress,
        "ledger_consistent": ledger.is_consistent(),
        "ledger": a.ledger.as_ref().map(|p| p.display().to_string()),
        "recovered_from_journal": recovered.events,
        "recovered_issued": recovered.issued,
        "recovered_completed": recovered.completed,
        "recovered_in_progress": recovered.in_progress,
        "journal_torn_bytes": recovered.torn_bytes,
        "journal_last_step": recovered.last_step,
        "journal_events_written": journal.written,
        "journal_events_dropped": journal.dropped,
        "journal_fsyncs": journal.fsyncs,
        "journal_error": journal.error,
    });
    let mut j = serde_json::json!({
        "throughput_per_1000_steps": throughput,
        "arrived": hook.arrived(),
        "not_arrived": hook.not_arrived(),
        "collisions": safety.collisions,
        "kinematic_violations": safety.kinematic_violations,
        "obstacle_hits": safety.obstacle_hits,
        "off_map": safety.off_map,
        "monitored_steps": hook.monitor().steps_checked(),
        "step_p50_us": tel.step_p50_us,
        "step_p99_us": tel.step_p99_us,
        "step_max_us": tel.step_max_us,
        "control_p50_us": tel.control_p50_us,
        "control_p99_us": tel.control_p99_us,
        "round_trip_p50_us": tel.round_trip_p50_us,
        "round_trip_p99_us": tel.round_trip_p99_us,
        "round_trip_max_us": tel.round_trip_max_us,
        "deadline_misses": tel.deadline_misses,
        "frame_faults": tel.frame_faults,
        "state_faults": tel.state_faults,
        "stale_frames": tel.stale_frames,
        "repeated_frames": tel.repeated_frames,
        "retransmits": tel.retransmits,
        "retransmit_failures": tel.retransmit_failures,
        "drivers_lost": tel.drivers_lost,
        "drivers_joined": tel.drivers_joined,
        "lost_at_end": r.lost_drivers,
        "moved_while_held": hook.moved_while_held,
        "monitor_rejoins": hook.rejoins,
        "dropped_events": tel.dropped_events,
        "first_faults": tel.first_faults,
        "runtime_s": runtime_s,
    });
    merge(&mut j, base);
    merge(&mut j, ledger_j);
    println!("{j}");
    let _ = std::io::stdout().flush();
    Ok(ExitCode::SUCCESS)
}

/// Adds the keys of object `extra` to object `j`.
fn merge(j: &mut serde_json::Value, extra: serde_json::Value) {
    if let (Some(j), serde_json::Value::Object(extra)) = (j.as_object_mut(), extra) {
        j.extend(extra);
    }
}

/// Options of `agv-sim demo`.
#[derive(clap::Args, Debug, Clone)]
pub struct DemoArgs {
    /// Map spec.
    #[arg(long, default_value = "warehouse-a:g1")]
    pub map: MapSpec,
    /// Fleet size.
    #[arg(long, default_value_t = 200)]
    pub agents: usize,
    /// Driver processes.
    #[arg(long, default_value_t = 4)]
    pub drivers: u32,
    /// HR-steps (in total, across controller restarts).
    #[arg(long, default_value_t = 3_000)]
    pub steps: u64,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// lockstep, wall (100 ms) or wall:<ms>.
    #[arg(long, default_value = "lockstep")]
    pub clock: Clock,
    /// asy (Asy-DVC) or alt (Alt-DVC).
    #[arg(long, default_value = "asy")]
    pub mode: Scheduler,
    /// Macro policy: learned (default), learned-only or greedy.
    #[arg(long, default_value = "learned")]
    pub policy: crate::cli::PolicyName,
    /// iceoryx2 prefix (default: unique per run).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Print one JSON object as the last line.
    #[arg(long)]
    pub json: bool,
    /// Task journal of the controller (default: a temp file of this run,
    /// removed at the end). An existing FILE is continued.
    #[arg(long, value_name = "FILE")]
    pub ledger: Option<PathBuf>,
    /// SIGKILL the controller every N HR-steps and restart it with the
    /// same journal and prefix (0: never).
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub kill_controller_every: u64,
    /// SIGKILL a driver (round-robin) every N HR-steps and restart it with
    /// the same arguments; it resumes its vehicles (0: never).
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub kill_driver_every: u64,
    /// Faulty AGVs per driver, `10%` or `0.1` (passed to every driver).
    #[arg(long, value_parser = agv_driver::faults::parse_fraction)]
    pub faults: Option<f64>,
    /// With --faults: late vehicles execute commands K HR-steps late.
    #[arg(long, default_value_t = 0, value_name = "K")]
    pub late: u32,
    /// Probability that a driver does not publish a state frame.
    #[arg(long, default_value_t = 0.0, value_parser = probability)]
    pub drop_states: f64,
    /// Probability that a driver publishes a state frame twice.
    #[arg(long, default_value_t = 0.0, value_parser = probability)]
    pub dup_states: f64,
    /// Probability that a driver discards a command frame as lost.
    #[arg(long, default_value_t = 0.0, value_parser = probability)]
    pub drop_commands: f64,
    /// HR-steps a vehicle may execute a command late (to the controller).
    #[arg(long, default_value_t = ControllerConfig::default().command_latency_steps, value_name = "K")]
    pub command_latency: u32,
}

/// Parses a probability in 0..=1.
fn probability(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
        _ => Err(format!("`{text}` is not a probability in 0..1")),
    }
}

/// Child processes, killed (SIGKILL) and reaped on drop unless they
/// exited. Index 0 is the controller, 1 + d driver d.
struct Children(Vec<(String, Child)>);

impl Children {
    fn spawn(&mut self, what: String, cmd: &mut Command) -> Result<(), DemoError> {
        let child = cmd.spawn().map_err(|source| DemoError::Spawn {
            what: what.clone(),
            source,
        })?;
        self.0.push((what, child));
        Ok(())
    }
    /// SIGKILLs child `i`, reaps it and starts `cmd` in its place.
    fn restart(&mut self, i: usize, cmd: &mut Command) -> Result<(), DemoError> {
        let (what, c) = &mut self.0[i];
        let _ = c.kill();
        let _ = c.wait();
        *c = cmd.spawn().map_err(|source| DemoError::Spawn {
            what: format!("restarting {what}"),
            source,
        })?;
        Ok(())
    }
    fn pids(&self) -> Vec<u32> {
        self.0.iter().map(|(_, c)| c.id()).collect()
    }
    /// Waits up to `grace` for every child to exit, then kills the rest.
    fn stop(&mut self, grace: Duration) {
        let until = Instant::now() + grace;
        while Instant::now() < until
            && self
                .0
                .iter_mut()
                .any(|(_, c)| matches!(c.try_wait(), Ok(None)))
        {
            std::thread::sleep(Duration::from_millis(20));
        }
        for (what, c) in &mut self.0 {
            if let Ok(None) = c.try_wait() {
                eprintln!("demo: killing {what} (pid {})", c.id());
                let _ = c.kill();
            }
            let _ = c.wait();
        }
        self.0.clear();
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.stop(Duration::ZERO);
    }
}

/// Files and directories of the iceoryx2 prefix `prefix` left in /dev/shm
/// and under the iceoryx2 root (/tmp/iceoryx2).
pub fn run_files(prefix: &str) -> Vec<PathBuf> {
    let mut found = Vec::new();
    fn walk(dir: &Path, prefix: &str, found: &mut Vec<PathBuf>, depth: u32) {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        for e in rd.flatten() {
            let p = e.path();
            if e.file_name().to_string_lossy().starts_with(prefix) {
                found.push(p);
            } else if depth > 0 && p.is_dir() {
                walk(&p, prefix, found, depth - 1);
            }
        }
    }
    walk(Path::new("/dev/shm"), prefix, &mut found, 0);
    walk(Path::new("/tmp/iceoryx2"), prefix, &mut found, 4);
    found
}

/// Removes what [`run_files`] finds (call only when every process of the
/// run has ended).
pub fn remove_run_files(prefix: &str) -> usize {
    let files = run_files(prefix);
    for f in &files {
        let _ = if f.is_dir() {
            std::fs::remove_dir_all(f)
        } else {
            std::fs::remove_file(f)
        };
    }
    files.len()
}

/// Runs the multi-process demo.
pub fn demo_main(a: &DemoArgs) -> Result<ExitCode, DemoError> {
    agv_driver::faults::check_tolerated(a.late, a.command_latency)?;
    let prefix = a
        .prefix
        .clone()
        .unwrap_or_else(|| format!("hirad_demo_{}_", std::process::id()));
    // Validates fleet/drivers/prefix before anything is started.
    let cfg = RuntimeConfig::builder(a.agents, a.drivers)
        .prefix(&prefix)
        .build()?;
    let result = demo_run(a, &cfg);
    let removed = remove_run_files(&prefix);
    if removed > 0 && !a.json {
        eprintln!("demo: removed {removed} iceoryx2 files of prefix {prefix}");
    }
    result
}

/// The demo's files: a temp directory (removed on drop) for the drivers'
/// vehicle states and, unless `--ledger` names one, the task journal.
struct DemoFiles {
    dir: PathBuf,
    ledger: PathBuf,
}

impl DemoFiles {
    fn new(a: &DemoArgs) -> Result<DemoFiles, DemoError> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let dir = std::env::temp_dir().join(format!("hirad-demo-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|source| DemoError::Io {
            what: format!("creating {}", dir.display()),
            source,
        })?;
        let ledger = a
            .ledger
            .clone()
            .unwrap_or_else(|| dir.join("tasks.journal"));
        Ok(DemoFiles { dir, ledger })
    }
    fn vehicle_state(&self, d: u32) -> PathBuf {
        self.dir.join(format!("driver-{d}.state"))
    }
}

impl Drop for DemoFiles {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// What the demo learned about one controller process.
#[derive(Debug, Clone, Default)]
struct ControllerRun {
    pid: u32,
    /// SIGKILLed by the demo (its totals come from `checkpoint` lines).
    killed: bool,
    first_progress: Option<u64>,
    last_progress: u64,
    /// Last `checkpoint`: collisions, kinematic, obstacle, off-map.
    counts: [u64; 4],
    completed: u64,
    report: Option<serde_json::Value>,
}

impl ControllerRun {
    /// Takes in one stdout line; returns the step of a progress line.
    fn line(&mut self, line: &str) -> Option<u64> {
        if let Some(n) = line.strip_prefix("progress ") {
            let n = n.trim().parse::<u64>().ok()?;
            self.first_progress.get_or_insert(n);
            self.last_progress = n;
            return Some(n);
        }
        if let Some(rest) = line.strip_prefix("checkpoint ") {
            for kv in rest.split(' ') {
                let Some((k, v)) = kv.split_once('=') else {
                    continue;
                };
                let v = v.parse::<u64>().unwrap_or(0);
                match k {
                    "collisions" => self.counts[0] = v,
                    "kinematic" => self.counts[1] = v,
                    "obstacle" => self.counts[2] = v,
                    "off_map" => self.counts[3] = v,
                    "completed" => self.completed = v,
                    _ => {}
                }
            }
        } else if line.starts_with('{') {
            self.report = serde_json::from_str(line).ok();
        }
        None
    }

    /// Monitor totals: the report's for a run that ended, else the last
    /// checkpoint's.
    fn totals(&self) -> [u64; 4] {
        match &self.report {
            Some(r) => [
                "collisions",
                "kinematic_violations",
                "obstacle_hits",
                "off_map",
            ]
            .map(|k| r[k].as_u64().unwrap_or(0)),
            None => self.counts,
        }
    }

    fn json(&self) -> serde_json::Value {
        let c = self.totals();
        serde_json::json!({
            "pid": self.pid,
            "killed": self.killed,
            "first_progress": self.first_progress,
            "last_progress": self.last_progress,
            "start_step": self.report.as_ref().map(|r| r["start_step"].clone()),
            "collisions": c[0],
            "kinematic_violations": c[1],
            "obstacle_hits": c[2],
            "off_map": c[3],
            "tasks_completed": self.report.as_ref().and_then(|r| r["tasks_completed"].as_u64()).unwrap_or(self.completed),
        })
    }
}

/// Resident set size of `pid` in kB (VmRSS of /proc/<pid>/status).
fn rss_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// VmRSS of every child (controller first), kB.
fn sample_rss(kids: &Children) -> Vec<Option<u64>> {
    kids.pids().into_iter().map(rss_kb).collect()
}

/// Spawns and restarts the demo's processes.
struct Launcher<'a> {
    a: &'a DemoArgs,
    cfg: &'a RuntimeConfig,
    exe: PathBuf,
    files: &'a DemoFiles,
    progress_every: u64,
    lines: std::sync::mpsc::Sender<(usize, String)>,
}

impl Launcher<'_> {
    fn common(&self, c: &mut Command) {
        let a = self.a;
        c.arg("--prefix")
            .arg(&self.cfg.link.prefix)
            .arg("--map")
            .arg(a.map.to_string())
            .arg("--agents")
            .arg(a.agents.to_string())
            .arg("--drivers")
            .arg(a.drivers.to_string())
            .arg("--seed")
            .arg(a.seed.to_string());
    }

    fn controller(&self) -> Command {
        let a = self.a;
        let mut c = Command::new(&self.exe);
        c.arg("control");
        self.common(&mut c);
        c.arg("--steps")
            .arg(a.steps.to_string())
            .arg("--clock")
            .arg(a.clock.label())
            .arg("--mode")
            .arg(match a.mode {
                Scheduler::Alt => "alt",
                Scheduler::Asy => "asy",
            })
            .arg("--progress-every")
            .arg(self.progress_every.to_string())
            .arg("--policy")
            .arg(a.policy.label())
            .arg("--ledger")
            .arg(&self.files.ledger)
            .arg("--command-latency")
            .arg(a.command_latency.to_string())
            .stdout(Stdio::piped());
        c
    }

    fn driver(&self, d: u32) -> Command {
        let a = self.a;
        let mut c = Command::new(&self.exe);
        c.arg("drive");
        self.common(&mut c);
        c.arg("--driver").arg(d.to_string());
        if a.kill_driver_every > 0 {
            // Only a restarted driver needs its vehicles' last states; the
            // file costs a write per HR-step.
            c.arg("--vehicle-state").arg(self.files.vehicle_state(d));
        }
        if let Some(f) = a.faults {
            c.arg("--faults").arg(f.to_string());
        }
        for (flag, p) in [
            ("--drop-states", a.drop_states),
            ("--dup-states", a.dup_states),
            ("--drop-commands", a.drop_commands),
        ] {
            if p > 0.0 {
                c.arg(flag).arg(p.to_string());
            }
        }
        if a.late > 0 {
            c.arg("--late").arg(a.late.to_string());
        }
        c.stdout(Stdio::null());
        c
    }

    /// Forwards the stdout lines of controller run `run` to the channel.
    fn read_stdout(&self, kids: &mut Children, run: usize) -> Result<JoinHandle<()>, DemoError> {
        let stdout = kids.0[0]
            .1
            .stdout
            .take()
            .ok_or_else(|| DemoError::Controller("no stdout pipe".into()))?;
        let tx = self.lines.clone();
        Ok(std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send((run, line)).is_err() {
                    break;
                }
            }
        }))
    }
}

/// When to kill what, in HR-steps as seen in progress lines.
struct Chaos {
    controller_every: u64,
    driver_every: u64,
    steps: u64,
    controller_at: u64,
    driver_at: u64,
    next_driver: u32,
    drivers: u32,
    controller_restarts: u64,
    driver_restarts: u64,
}

/// A kill the demo decided on.
enum Strike {
    Controller,
    Driver(u32),
}

impl Chaos {
    /// At most one kill per progress line; none in the last half period,
    /// so that a run is not killed while it delivers its report.
    fn strike(&mut self, step: u64) -> Option<Strike> {
        let due = |every: u64, at: u64| {
            every > 0 && step >= at + every && self.steps.saturating_sub(step) >= every / 2
        };
        if due(self.controller_every, self.controller_at) {
            self.controller_at = step;
            self.controller_restarts += 1;
            return Some(Strike::Controller);
        }
        if due(self.driver_every, self.driver_at) {
            self.driver_at = step;
            self.driver_restarts += 1;
            let d = self.next_driver;
            self.next_driver = (d + 1) % self.drivers;
            return Some(Strike::Driver(d));
        }
        None
    }
}

fn demo_run(a: &DemoArgs, cfg: &RuntimeConfig) -> Result<ExitCode, DemoError> {
    let exe = std::env::current_exe().map_err(|source| DemoError::Spawn {
        what: "locating the agv-sim executable".into(),
        source,
    })?;
    // A node of our own only for SIGINT/SIGTERM handling while we wait.
    let signals = shm_types::link::open_node(&cfg.link, "hirad-demo")?;
    let files = DemoFiles::new(a)?;
    let mut every = a.steps / 200;
    for n in [a.kill_controller_every, a.kill_driver_every] {
        if n > 0 {
            every = every.min(n / 10);
        }
    }
    let (tx, rx) = std::sync::mpsc::channel::<(usize, String)>();
    let launch = Launcher {
        a,
        cfg,
        exe,
        files: &files,
        progress_every: every.max(1),
        lines: tx,
    };
    let mut kids = Children(Vec::new());
    kids.spawn("controller".into(), &mut launch.controller())?;
    let mut reader = launch.read_stdout(&mut kids, 0)?;
    let mut runs = vec![ControllerRun {
        pid: kids.0[0].1.id(),
        ..ControllerRun::default()
    }];
    for d in 0..a.drivers {
        kids.spawn(format!("driver {d}"), &mut launch.driver(d))?;
    }
    let mut chaos = Chaos {
        controller_every: a.kill_controller_every,
        driver_every: a.kill_driver_every,
        steps: a.steps,
        controller_at: 0,
        driver_at: 0,
        next_driver: 0,
        drivers: a.drivers,
        controller_restarts: 0,
        driver_restarts: 0,
    };
    let bar = indicatif::ProgressBar::new(a.steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} HR-steps ({per_sec}) {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let (mut rss_start, mut rss_end, mut rss_at) = (None, Vec::new(), Instant::now());
    // After a tenth of the run: lazily grown pools (guidance fields, task
    // stations) have settled; growth after this point would be a leak.
    let mut rss_warm: Option<Vec<Option<u64>>> = None;
    let status = loop {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok((run, line)) => {
                let mut fresh = runs[run].line(&line).is_some() && run + 1 == runs.len();
                // Act on the newest progress: take in every line already there.
                while let Ok((run, line)) = rx.try_recv() {
                    fresh |= runs[run].line(&line).is_some() && run + 1 == runs.len();
                }
                let cur = runs.len() - 1;
                let step = runs[cur].last_progress;
                bar.set_position(step);
                // Never kill a controller that is ending (report out or exited).
                let ending =
                    runs[cur].report.is_some() || matches!(kids.0[0].1.try_wait(), Ok(Some(_)));
                if !fresh || ending {
                    continue;
                }
                if rss_start.is_none() || rss_at.elapsed() > Duration::from_millis(500) {
                    rss_end = sample_rss(&kids);
                    rss_start.get_or_insert_with(|| rss_end.clone());
                    if step >= a.steps / 10 {
                        rss_warm.get_or_insert_with(|| rss_end.clone());
                    }
                    rss_at = Instant::now();
                }
                match chaos.strike(step) {
                    Some(Strike::Controller) => {
                        runs[cur].killed = true;
                        kids.restart(0, &mut launch.controller())?;
                        let _ = reader.join();
                        reader = launch.read_stdout(&mut kids, runs.len())?;
                        runs.push(ControllerRun {
                            pid: kids.0[0].1.id(),
                            ..ControllerRun::default()
                        });
                        bar.set_message(format!(
                            "controller restarts {}",
                            chaos.controller_restarts
                        ));
                    }
                    Some(Strike::Driver(d)) => {
                        kids.restart(1 + d as usize, &mut launch.driver(d))?;
                    }
                    None => {}
                }
                continue;
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {}
        }
        if signals.wait(Duration::ZERO).is_err() {
            bar.abandon();
            kids.stop(Duration::ZERO);
            return Err(DemoError::Interrupted);
        }
        match kids.0[0].1.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) => {}
            Err(e) => return Err(DemoError::Controller(e.to_string())),
        }
    };
    let _ = reader.join();
    drop(launch);
    let last = runs.len() - 1;
    while let Ok((run, line)) = rx.try_recv() {
        runs[run].line(&line);
    }
    bar.finish_and_clear();
    // Drivers end on the end-of-run frame; give them a moment.
    kids.stop(Duration::from_secs(5));
    drop(signals);
    let Some(mut r) = runs[last].report.clone().filter(|_| status.success()) else {
        return Err(DemoError::Controller(format!(
            "exited with {status} without a report"
        )));
    };
    let totals = runs
        .iter()
        .map(ControllerRun::totals)
        .fold([0; 4], |acc, c| {
            [acc[0] + c[0], acc[1] + c[1], acc[2] + c[2], acc[3] + c[3]]
        });
    let rss =
        |v: &[Option<u64>]| serde_json::json!({"controller": v.first(), "drivers": v.get(1..)});
    merge(
        &mut r,
        serde_json::json!({
            "controller_restarts": chaos.controller_restarts,
            "driver_restarts": chaos.driver_restarts,
            "controller_runs": runs.iter().map(ControllerRun::json).collect::<Vec<_>>(),
            "collisions_all_runs": totals[0],
            "kinematic_violations_all_runs": totals[1],
            "obstacle_hits_all_runs": totals[2],
            "off_map_all_runs": totals[3],
            "rss_start_kb": rss(rss_start.as_deref().unwrap_or_default()),
            "rss_warm_kb": rss(rss_warm.as_deref().unwrap_or_default()),
            "rss_end_kb": rss(&rss_end),
            "ledger_kept": a.ledger.is_some(),
        }),
    );
    print_report(a, &r);
    Ok(if totals[0] == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

fn print_report(a: &DemoArgs, r: &serde_json::Value) {
    let u = |k: &str| r[k].as_u64().unwrap_or(0);
    println!(
        "HiRAD multi-process demo: {} AGVs on {} over {} driver processes, {} clock, {} HR-steps ({:.1} s)",
        u("agents"),
        r["map"].as_str().unwrap_or("?"),
        u("drivers"),
        r["clock"].as_str().unwrap_or("?"),
        u("end_step"),
        r["runtime_s"].as_f64().unwrap_or(0.0)
    );
    if u("start_step") > 0 {
        println!(
            "last controller run: HR-steps {}..{} (took over at the drivers' step); the figures below are this run's unless marked otherwise",
            u("start_step"),
            u("end_step")
        );
    }
    println!(
        "tasks completed {} in total, {} in this run  throughput {:.1} tasks / 1,000 HR-steps",
        u("tasks_completed"),
        u("completed_this_run"),
        r["throughput_per_1000_steps"].as_f64().unwrap_or(0.0)
    );
    println!(
        "collisions {}  kinematic violations {}  obstacle hits {}  off-map {}  (monitor checked {} HR-steps of the whole fleet)",
        u("collisions"),
        u("kinematic_violations"),
        u("obstacle_hits"),
        u("off_map"),
        u("monitored_steps")
    );
    println!(
        "per-step latency (last state in -> last command out) p50/p99/max {}/{}/{} us; control step alone p50/p99 {}/{} us; deadline misses {}",
        u("step_p50_us"),
        u("step_p99_us"),
        u("step_max_us"),
        u("control_p50_us"),
        u("control_p99_us"),
        u("deadline_misses")
    );
    if r["clock"] == "lockstep" {
        println!(
            "lockstep round trip (commands out -> all states in, drivers integrating) p50/p99/max {}/{}/{} us",
            u("round_trip_p50_us"),
            u("round_trip_p99_us"),
            u("round_trip_max_us")
        );
    }
    println!(
        "frame faults {}  state faults {}  drivers lost {}",
        u("frame_faults"),
        u("state_faults"),
        u("drivers_lost")
    );
    println!(
        "tasks: issued {}  completed {}  in progress {}  (ledger consistent: {}; {} events recovered from the journal, {} journal events dropped)",
        u("tasks_issued"),
        u("tasks_completed"),
        u("tasks_in_progress"),
        r["ledger_consistent"],
        u("recovered_from_journal"),
        u("journal_events_dropped")
    );
    if u("controller_restarts") + u("driver_restarts") > 0 {
        println!(
            "chaos: controller restarts {}  driver restarts {}; over all controller runs: collisions {}  kinematic violations {}  obstacle hits {}  off-map {}",
            u("controller_restarts"),
            u("driver_restarts"),
            u("collisions_all_runs"),
            u("kinematic_violations_all_runs"),
            u("obstacle_hits_all_runs"),
            u("off_map_all_runs")
        );
    }
    println!(
        "RSS kB at start / end: controller {} / {}  drivers {} / {}",
        r["rss_start_kb"]["controller"],
        r["rss_end_kb"]["controller"],
        r["rss_start_kb"]["drivers"],
        r["rss_end_kb"]["drivers"]
    );
    if a.json {
        println!("{r}");
    }
}
