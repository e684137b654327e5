//! The multi-process demo and its controller process.
//!
//! - `agv-sim control`: the controller process of a simulated run. It is
//!   the library loop [`controller::runtime::run`] with a [`SimHook`] that
//!   owns the scenario's task source (lifelong warehouse stream or one-shot
//!   goals), dispatches goals exactly like the in-process
//!   [`crate::runner::Episode`] (one HR-step later: the hook runs after the
//!   commands are published, outside the latency window), and runs the
//!   [`SafetyMonitor`] over every HR-step transition of the whole fleet. It
//!   prints `progress <steps>` lines and, last, one JSON report.
//! - `agv-sim demo`: the orchestrator. It starts `control` and `--drivers`
//!   `drive` processes (this same executable, `std::env::current_exe()`)
//!   under a fresh iceoryx2 prefix, shows a progress bar, prints the
//!   report, stops every process it started (also on Ctrl-C or error) and
//!   removes the run's iceoryx2 files.
//!
//! The controller crate cannot depend on the simulator, hence this split:
//! `hirad run` serves static one-shot goals, `agv-sim control` everything
//! that needs the simulator's task sources and monitor.

use crate::monitor::SafetyMonitor;
use crate::scenario::{self, Workload};
use crate::tasks::{Arrival, TaskSource};
use controller::dvc::{Controller, ControllerConfig, Scheduler};
use controller::map::CoarseMap;
use controller::map::spec::MapSpec;
use controller::runtime::{self, Clock, Flow, HookError, RuntimeConfig, StepHook, StepView};
use shm_types::AgvState;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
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
}

/// Errors of the controller process and the demo.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// Scenario.
    #[error("scenario: {0}")]
    Scenario(#[from] scenario::ScenarioError),
    /// Run configuration.
    #[error(transparent)]
    Config(#[from] runtime::RuntimeConfigError),
    /// Controller construction.
    #[error(transparent)]
    Build(#[from] controller::dvc::BuildError),
    /// The real-time loop.
    #[error(transparent)]
    Run(#[from] runtime::RunError),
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
    Open(#[from] runtime::ports::OpenError),
    /// Interrupted by SIGINT/SIGTERM.
    #[error("interrupted; every started process was stopped")]
    Interrupted,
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
    progress_every: u64,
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
            map,
            workload,
            progress_every,
        }
    }

    /// Safety monitor totals.
    pub fn monitor(&self) -> &SafetyMonitor {
        &self.monitor
    }
    /// Tasks completed.
    pub fn tasks_completed(&self) -> u64 {
        match &self.workload {
            Workload::OneShot(t) => t.ledger().completed,
            Workload::Lifelong(t) => t.ledger().completed,
        }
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

    /// Mirrors `Episode::dispatch`, skipping AGVs held as obstacles.
    fn dispatch(&mut self, view: &StepView<'_>, ctl: &mut Controller) -> Result<(), HookError> {
        let t = view.step;
        let tasks = self.workload.source();
        for (i, s) in view.states.iter().enumerate() {
            if view.held[i] || s.velocity != 0 || !s.at_grid_center() {
                continue;
            }
            let Some(g) = self.map.hr().grid_at_center(s.x_cells, s.y_cells) else {
                continue;
            };
            let agv = i as u32;
            if let Arrival::Completed(_) = tasks.arrive(agv, g, t) {
                if self.arrived_at[i].is_none() {
                    self.arrived_at[i] = Some(t);
                }
                if !self.one_shot {
                    ctl.clear_goal(agv);
                }
            }
            if tasks.target(agv).is_none() && (!self.one_shot || self.arrived_at[i].is_none()) {
                tasks.assign(agv, t)?;
            }
            if let Some(target) = tasks.target(agv)
                && ctl.goal(agv) != Some(target)
            {
                ctl.set_goal(agv, target)?;
            }
        }
        Ok(())
    }
}

impl StepHook for SimHook {
    fn on_start(&mut self, view: &StepView<'_>, ctl: &mut Controller) -> Result<Flow, HookError> {
        self.prev.clear();
        self.prev.extend_from_slice(view.states);
        self.dispatch(view, ctl)?;
        Ok(Flow::Continue)
    }

    fn after_step(&mut self, view: &StepView<'_>, ctl: &mut Controller) -> Result<Flow, HookError> {
        // States of step 0 were seen at start; the monitor checks t-1 -> t.
        if view.step > 0 {
            self.cur.clear();
            self.cur.extend_from_slice(view.states);
            let mut any_held = false;
            for i in 0..self.cur.len() {
                if view.held[i] {
                    // Held at its last known place: a parked disc, still
                    // checked for collisions with everybody else.
                    any_held = true;
                    self.cur[i].velocity = 0;
                    self.prev[i] = self.cur[i];
                }
            }
            self.monitor.check(&self.prev, &self.cur);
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
        }
        self.dispatch(view, ctl)?;
        let done = view.step + 1;
        if self.progress_every > 0 && done.is_multiple_of(self.progress_every) {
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
            ..ControllerConfig::default()
        })
        .policy(
            a.policy
                .make(a.agents)
                .map_err(|e| DemoError::Policy(e.to_string()))?,
        )
        .build()?;
    let mut hook = SimHook::new(sc.map, sc.workload, a.agents, a.progress_every);
    let t0 = Instant::now();
    let r = runtime::run(&cfg, &mut ctl, &mut hook)?;
    let runtime_s = t0.elapsed().as_secs_f64();
    let safety = hook.monitor().totals();
    let tel = &r.telemetry;
    let tasks = hook.tasks_completed();
    let throughput = if r.steps > 0 {
        tasks as f64 * 1000.0 / r.steps as f64
    } else {
        0.0
    };
    let j = serde_json::json!({
        "map": a.map.to_string(),
        "agents": a.agents,
        "drivers": a.drivers,
        "clock": a.clock.label(),
        "steps": r.steps,
        "end": format!("{:?}", r.end),
        "tasks_completed": tasks,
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
        "drivers_lost": tel.drivers_lost,
        "drivers_joined": tel.drivers_joined,
        "lost_at_end": r.lost_drivers,
        "moved_while_held": hook.moved_while_held,
        "dropped_events": tel.dropped_events,
        "first_faults": tel.first_faults,
        "runtime_s": runtime_s,
    });
    println!("{j}");
    let _ = std::io::stdout().flush();
    Ok(ExitCode::SUCCESS)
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
    /// HR-steps.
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
}

/// Child processes, killed (SIGKILL) and reaped on drop unless they exited.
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

fn demo_run(a: &DemoArgs, cfg: &RuntimeConfig) -> Result<ExitCode, DemoError> {
    let exe = std::env::current_exe().map_err(|source| DemoError::Spawn {
        what: "locating the agv-sim executable".into(),
        source,
    })?;
    // A node of our own only for SIGINT/SIGTERM handling while we wait.
    let signals = runtime::ports::open_node(cfg, "hirad-demo")?;
    let map = a.map.to_string();
    let common = |c: &mut Command| {
        c.arg("--prefix")
            .arg(&cfg.prefix)
            .arg("--map")
            .arg(&map)
            .arg("--agents")
            .arg(a.agents.to_string())
            .arg("--drivers")
            .arg(a.drivers.to_string())
            .arg("--seed")
            .arg(a.seed.to_string());
    };
    let mut kids = Children(Vec::new());
    let progress_every = (a.steps / 200).max(1);
    let mut ctl_cmd = Command::new(&exe);
    ctl_cmd.arg("control");
    common(&mut ctl_cmd);
    ctl_cmd
        .arg("--steps")
        .arg(a.steps.to_string())
        .arg("--clock")
        .arg(a.clock.label())
        .arg("--mode")
        .arg(match a.mode {
            Scheduler::Alt => "alt",
            Scheduler::Asy => "asy",
        })
        .arg("--progress-every")
        .arg(progress_every.to_string())
        .arg("--policy")
        .arg(a.policy.label())
        .stdout(Stdio::piped());
    kids.spawn("controller".into(), &mut ctl_cmd)?;
    let stdout = kids.0[0]
        .1
        .stdout
        .take()
        .ok_or_else(|| DemoError::Controller("no stdout pipe".into()))?;
    for d in 0..a.drivers {
        let mut c = Command::new(&exe);
        c.arg("drive");
        common(&mut c);
        c.arg("--driver").arg(d.to_string()).stdout(Stdio::null());
        kids.spawn(format!("driver {d}"), &mut c)?;
    }
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let bar = indicatif::ProgressBar::new(a.steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} HR-steps ({per_sec}) {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut report: Option<serde_json::Value> = None;
    let status = loop {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(line) => {
                if let Some(n) = line.strip_prefix("progress ") {
                    if let Ok(n) = n.trim().parse::<u64>() {
                        bar.set_position(n);
                    }
                } else if line.starts_with('{') {
                    report = serde_json::from_str(&line).ok();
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
    while let Ok(line) = rx.try_recv() {
        if line.starts_with('{') {
            report = serde_json::from_str(&line).ok();
        }
    }
    bar.finish_and_clear();
    // Drivers end on the end-of-run frame; give them a moment.
    kids.stop(Duration::from_secs(5));
    drop(signals);
    let Some(r) = report.filter(|_| status.success()) else {
        return Err(DemoError::Controller(format!(
            "exited with {status} without a report"
        )));
    };
    print_report(a, &r);
    let safe = r["collisions"].as_u64() == Some(0);
    Ok(if safe {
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
        u("steps"),
        r["runtime_s"].as_f64().unwrap_or(0.0)
    );
    println!(
        "tasks completed {}  throughput {:.1} tasks / 1,000 HR-steps",
        u("tasks_completed"),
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
    if a.json {
        println!("{r}");
    }
}
