//! `agv-sim demo`: the multi-process demo. It starts `agv-sim control`
//! ([`crate::control`]) and `--drivers` `agv-sim drive` processes (this same
//! executable, `std::env::current_exe()`) under a fresh iceoryx2 prefix,
//! shows a progress bar, prints the report, stops every process it started
//! (also on Ctrl-C or error) and removes the run's iceoryx2 files.
//!
//! Chaos for soak runs: `--kill-controller-every N` / `--kill-driver-every
//! N` SIGKILL the controller / a driver (round-robin) each N HR-steps of
//! progress and restart it with the same arguments (drivers resume from
//! `--vehicle-state`, the controller from the journal); the run ends when
//! the requested steps ran in total. The report sums the monitor totals of
//! every controller run (a killed run's from its last
//! [`crate::checkpoint::Checkpoint`]) and carries VmRSS of the controller
//! and drivers at start and end, plus a timeline of RSS and journal size
//! (`timeline.rs`). `--operator-every N` adds operator blocks and pauses
//! on a timer (`operator.rs`). `--vehicles vda5050` puts a VDA 5050
//! adapter, simulated VDA 5050 vehicles and an MQTT broker in place of the
//! drivers (`vda.rs`).

pub mod broker;
mod operator;
mod procs;
mod report;
mod runs;
mod timeline;
mod vda;

use crate::checkpoint::MonitorTotals;
use crate::control::{self, ControlArgs};
use clap::Args;
use hirad_config::log::LogArgs;
use hirad_runtime::RuntimeConfig;
use hirad_runtime::cli::ControllerArgs;
use hr_model::fleet_args::FleetArgs;
use iceoryx2::prelude::{Node, ipc};
use procs::{Children, DemoFiles, FileError, SpawnError};
use runs::{Chaos, ControllerRun, Strike};
use shm_types::link::LinkArgs;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Options of `agv-sim demo`.
#[derive(Args, Debug, Clone)]
#[command(mut_args(crate::control::demo_defaults))]
pub struct DemoArgs {
    /// Map, scenario, fleet size and seed.
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// Driver processes.
    #[arg(long)]
    pub drivers: u32,
    /// HR-steps (in total, across controller restarts).
    #[arg(long, default_value_t = 3_000)]
    pub steps: u64,
    /// Clock, deadline, scheduler, policy, vehicle latency, clearance,
    /// live view and metrics of the controller process.
    #[command(flatten)]
    pub controller: ControllerArgs,
    /// Record the run to FILE (view it with `agv-sim view FILE`).
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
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
    /// Every N HR-steps an operator request (block a grid, pause an AGV,
    /// pause all; undone N steps later) goes to the controller (0: never).
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub operator_every: u64,
    /// The vehicles: `shm` (driver processes on the iceoryx2 link) or
    /// `vda5050` (simulated VDA 5050 vehicles through an MQTT broker and
    /// one VDA 5050 adapter, which replaces the `--drivers`; the clock
    /// becomes `wall` unless given, following is off).
    #[arg(long, value_enum, default_value_t = Vehicles::Shm)]
    pub vehicles: Vehicles,
    /// With `--vehicles vda5050`: use this MQTT broker instead of the
    /// embedded one.
    #[arg(long, value_name = "HOST:PORT")]
    pub broker: Option<String>,
}

/// How the demo's vehicles are connected.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Vehicles {
    /// Driver processes on the shared-memory link.
    Shm,
    /// VDA 5050 vehicles over MQTT, through the adapter.
    Vda5050,
}

/// Parses a probability in 0..=1.
fn probability(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
        _ => Err(format!("`{text}` is not a probability in 0..1")),
    }
}

/// Errors of the demo.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// Late vehicles beyond what the controller is told to tolerate.
    #[error(transparent)]
    Latency(#[from] agv_driver::faults::FaultError),
    /// Run configuration.
    #[error(transparent)]
    Config(#[from] hirad_runtime::RuntimeConfigError),
    /// A child process could not be started.
    #[error(transparent)]
    Spawn(#[from] SpawnError),
    /// The controller process failed or printed no report.
    #[error("controller process: {0}")]
    Controller(String),
    /// Ports for signal handling could not be opened.
    #[error(transparent)]
    Open(#[from] shm_types::link::OpenError),
    /// The map or fleet cannot be placed.
    #[error("map: {0}")]
    Placement(#[from] hr_model::placement::PlacementError),
    /// Interrupted by SIGINT/SIGTERM.
    #[error("interrupted; every started process was stopped")]
    Interrupted,
    /// A demo file or directory could not be created.
    #[error(transparent)]
    Files(#[from] FileError),
    /// The embedded MQTT broker did not start.
    #[error("MQTT broker: {0}")]
    Broker(String),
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

/// Runs the multi-process demo; its processes log as `log` says.
pub fn demo_main(a: &DemoArgs, log: LogArgs) -> Result<ExitCode, DemoError> {
    agv_driver::faults::check_tolerated(a.late, a.controller.command_latency)?;
    let link = LinkArgs {
        prefix: a
            .prefix
            .clone()
            .unwrap_or_else(|| format!("hirad_demo_{}_", std::process::id())),
        // The VDA 5050 adapter owns the whole fleet.
        drivers: if a.vehicles == Vehicles::Vda5050 {
            1
        } else {
            a.drivers
        },
    };
    // Validates fleet/drivers/prefix before anything is started.
    let cfg = RuntimeConfig::builder(a.fleet.agents, link.drivers)
        .prefix(&link.prefix)
        .build()?;
    let result = demo_run(a, &cfg, link.clone(), log);
    let removed = remove_run_files(&link.prefix);
    if removed > 0 {
        tracing::debug!(removed, prefix = %link.prefix, "demo: removed the run's iceoryx2 files");
    }
    result
}

/// The demo's processes: how each is started, and the running ones.
struct Processes<'a> {
    exe: PathBuf,
    control: ControlArgs,
    /// Options of every driver (their `--driver` and state file aside).
    drive: Vec<String>,
    /// Log format of every child.
    log: LogArgs,
    /// Drivers keep a vehicle-state file (only needed when they are
    /// killed: it costs a write per HR-step).
    resumable: bool,
    files: &'a DemoFiles,
    lines: Sender<(usize, String)>,
    kids: Children,
    /// VDA 5050 vehicles instead of drivers.
    vda: Option<vda::VdaRun>,
    /// Forwards the current controller run's stdout to `lines`.
    reader: Option<JoinHandle<()>>,
}

impl Processes<'_> {
    fn controller(&self) -> Command {
        let mut c = Command::new(&self.exe);
        c.arg("control")
            .args(self.control.to_args())
            .arg("--log-format")
            .arg(self.log.log_format.label())
            .stdout(Stdio::piped());
        c
    }

    fn driver(&self, d: u32) -> Command {
        if let Some(v) = &self.vda {
            let mut c = v.adapter(&self.exe, &self.control.link.to_args(), self.files);
            c.arg("--log-format").arg(self.log.log_format.label());
            return c;
        }
        let mut c = Command::new(&self.exe);
        c.arg("drive")
            .args(&self.drive)
            .arg("--log-format")
            .arg(self.log.log_format.label())
            .arg("--driver")
            .arg(d.to_string());
        if self.resumable {
            c.arg("--vehicle-state").arg(self.files.vehicle_state(d));
        }
        c.stdout(Stdio::null());
        c
    }

    /// Starts the controller (run 0) and `drivers` drivers; returns the
    /// controller's pid.
    fn start(&mut self, drivers: u32) -> Result<u32, DemoError> {
        self.kids
            .spawn("controller".into(), &mut self.controller())?;
        self.read_stdout(0)?;
        if let Some(v) = &self.vda {
            let mut adapter = self.driver(0);
            self.kids.spawn("VDA 5050 adapter".into(), &mut adapter)?;
            let mut vehicles = v.vehicles(&self.exe, self.files);
            vehicles
                .arg("--log-format")
                .arg(self.log.log_format.label());
            self.kids.spawn("VDA 5050 vehicles".into(), &mut vehicles)?;
            return Ok(self.kids.controller_pid());
        }
        for d in 0..drivers {
            self.kids
                .spawn(format!("driver {d}"), &mut self.driver(d))?;
        }
        Ok(self.kids.controller_pid())
    }

    /// Kills the controller and starts it again as run `run`; returns the
    /// new pid.
    fn restart_controller(&mut self, run: usize) -> Result<u32, DemoError> {
        self.kids.restart(0, &mut self.controller())?;
        self.join_reader();
        self.read_stdout(run)?;
        Ok(self.kids.controller_pid())
    }

    fn restart_driver(&mut self, d: u32) -> Result<(), DemoError> {
        Ok(self.kids.restart(1 + d as usize, &mut self.driver(d))?)
    }

    fn join_reader(&mut self) {
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
    }

    /// Forwards the stdout lines of controller run `run` to the channel.
    fn read_stdout(&mut self, run: usize) -> Result<(), DemoError> {
        let stdout = self
            .kids
            .controller_stdout()
            .ok_or_else(|| DemoError::Controller("no stdout pipe".into()))?;
        let tx = self.lines.clone();
        self.reader = Some(std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send((run, line)).is_err() {
                    break;
                }
            }
        }));
        Ok(())
    }
}

/// The options every driver of the demo gets.
fn drive_args(a: &DemoArgs, link: &LinkArgs) -> Vec<String> {
    let mut v = link.to_args();
    if let Some(c) = &a.controller.config {
        v.extend(["--config".to_string(), c.display().to_string()]);
    }
    v.extend(a.fleet.to_args());
    if let Some(f) = a.faults {
        v.extend(["--faults".to_string(), f.to_string()]);
    }
    for (flag, p) in [
        ("--drop-states", a.drop_states),
        ("--dup-states", a.dup_states),
        ("--drop-commands", a.drop_commands),
    ] {
        if p > 0.0 {
            v.extend([flag.to_string(), p.to_string()]);
        }
    }
    if a.late > 0 {
        v.extend(["--late".to_string(), a.late.to_string()]);
    }
    v
}

/// Progress lines often enough for the bar and for chaos kills.
fn progress_every(a: &DemoArgs) -> u64 {
    let mut every = a.steps / 200;
    for n in [a.kill_controller_every, a.kill_driver_every] {
        if n > 0 {
            every = every.min(n / 10);
        }
    }
    every.max(1)
}

fn demo_run(
    a: &DemoArgs,
    cfg: &RuntimeConfig,
    link: LinkArgs,
    log: LogArgs,
) -> Result<ExitCode, DemoError> {
    let exe = std::env::current_exe().map_err(|source| SpawnError {
        what: "locating the agv-sim executable".into(),
        source,
    })?;
    // A node of our own only for SIGINT/SIGTERM handling while we wait.
    let signals = shm_types::link::open_node(&cfg.link, "hirad-demo")?;
    let files = DemoFiles::new(a.ledger.as_deref())?;
    let (tx, rx) = std::sync::mpsc::channel::<(usize, String)>();
    let vda = match a.vehicles {
        Vehicles::Vda5050 => Some(vda::VdaRun::start(a)?),
        Vehicles::Shm => None,
    };
    let mut controller = a.controller.clone();
    if vda.is_some() {
        controller.clock = vda::clock(a);
        controller.no_following = true;
    }
    let mut procs = Processes {
        exe,
        drive: drive_args(a, &link),
        control: ControlArgs {
            link,
            fleet: a.fleet.clone(),
            controller,
            steps: a.steps,
            progress_every: progress_every(a),
            ledger: Some(files.ledger.clone()),
            record: a.record.clone(),
            ..ControlArgs::default()
        },
        log,
        resumable: a.kill_driver_every > 0,
        files: &files,
        lines: tx,
        kids: Children::default(),
        reader: None,
        vda,
    };
    let placed = a.fleet.place()?;
    let mut soak = Soak {
        operator: operator::OperatorTimer::new(
            a.operator_every,
            &cfg.link,
            &placed.map,
            a.fleet.agents,
            a.fleet.seed,
        ),
        timeline: timeline::Timeline::default(),
        journal: files.ledger.clone(),
    };
    let mut runs = vec![ControllerRun::new(procs.start(a.drivers)?)];
    let mut chaos = Chaos::new(
        a.kill_controller_every,
        a.kill_driver_every,
        a.steps,
        a.drivers,
    );
    let watched = watch(
        a, &mut procs, &mut runs, &mut chaos, &mut soak, &rx, &signals,
    )?;
    let last = runs.len() - 1;
    while let Ok((run, line)) = rx.try_recv() {
        runs[run].line(&line);
    }
    // Drivers (and the adapter) end on the end-of-run frame; VDA 5050
    // vehicles on SIGTERM. Give them a moment.
    if procs.vda.is_some() {
        procs.kids.terminate_rest();
    }
    procs.kids.stop(Duration::from_secs(5));
    drop(signals);
    let Some(mut r) = runs[last]
        .report
        .clone()
        .filter(|_| watched.status.success())
    else {
        return Err(DemoError::Controller(format!(
            "exited with {} without a report",
            watched.status
        )));
    };
    let totals: MonitorTotals = runs.iter().map(ControllerRun::totals).sum();
    // Every task issued is completed or still in progress, across restarts.
    let n = |k: &str| r[k].as_u64().unwrap_or(0);
    let tasks_lost =
        n("tasks_issued").saturating_sub(n("tasks_completed") + n("tasks_in_progress"));
    let rss =
        |v: &[Option<u64>]| serde_json::json!({"controller": v.first(), "drivers": v.get(1..)});
    control::merge(
        &mut r,
        serde_json::json!({
            "controller_restarts": chaos.controller_restarts,
            "driver_restarts": chaos.driver_restarts,
            "controller_runs": runs.iter().map(ControllerRun::json).collect::<Vec<_>>(),
            "collisions_all_runs": totals.collisions,
            "kinematic_violations_all_runs": totals.kinematic_violations,
            "obstacle_hits_all_runs": totals.obstacle_hits,
            "off_map_all_runs": totals.off_map,
            "rss_start_kb": rss(watched.rss_start.as_deref().unwrap_or_default()),
            "rss_warm_kb": rss(watched.rss_warm.as_deref().unwrap_or_default()),
            "rss_end_kb": rss(&watched.rss_end),
            "ledger_kept": a.ledger.is_some(),
            "tasks_lost": tasks_lost,
            "operator": soak.operator.json(),
            "timeline": soak.timeline.json(),
            "journal_max_bytes": soak.timeline.journal_max(),
            "journal_end_bytes": std::fs::metadata(&soak.journal).map_or(0, |m| m.len()),
        }),
    );
    if let Some(v) = &procs.vda {
        control::merge(&mut r, v.json(&files));
    }
    report::print(&r, a.json);
    Ok(if totals.collisions == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

/// What watching the run until the controller exited found.
struct Watched {
    status: std::process::ExitStatus,
    rss_start: Option<Vec<Option<u64>>>,
    /// After a tenth of the run: lazily grown pools (guidance fields, task
    /// stations) have settled; growth after this point would be a leak.
    rss_warm: Option<Vec<Option<u64>>>,
    rss_end: Vec<Option<u64>>,
}

/// What a soak run adds to watching: operator requests and the timeline.
struct Soak {
    operator: operator::OperatorTimer,
    timeline: timeline::Timeline,
    journal: PathBuf,
}

/// Follows the controller's lines until it exits: progress bar, RSS
/// samples, operator requests, and the chaos kills and restarts.
fn watch(
    a: &DemoArgs,
    procs: &mut Processes<'_>,
    runs: &mut Vec<ControllerRun>,
    chaos: &mut Chaos,
    soak: &mut Soak,
    rx: &Receiver<(usize, String)>,
    signals: &Node<ipc::Service>,
) -> Result<Watched, DemoError> {
    let bar = indicatif::ProgressBar::new(a.steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} HR-steps ({per_sec}) {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let (mut rss_start, mut rss_end, mut rss_at) = (None, Vec::new(), Instant::now());
    let mut rss_warm = None;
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
                let ending = runs[cur].report.is_some() || procs.kids.controller_exited();
                if !fresh || ending {
                    continue;
                }
                if rss_start.is_none() || rss_at.elapsed() > Duration::from_millis(500) {
                    rss_end = procs.kids.rss();
                    rss_start.get_or_insert_with(|| rss_end.clone());
                    if step >= a.steps / 10 {
                        rss_warm.get_or_insert_with(|| rss_end.clone());
                    }
                    soak.timeline.offer(step, &rss_end, &soak.journal);
                    rss_at = Instant::now();
                }
                soak.operator.tick(step);
                match chaos.strike(step) {
                    Some(Strike::Controller) => {
                        runs[cur].killed = true;
                        let pid = procs.restart_controller(runs.len())?;
                        runs.push(ControllerRun::new(pid));
                        bar.set_message(format!(
                            "controller restarts {}",
                            chaos.controller_restarts
                        ));
                    }
                    Some(Strike::Driver(d)) => {
                        procs.restart_driver(d)?;
                    }
                    None => {}
                }
                continue;
            }
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => {}
        }
        if signals.wait(Duration::ZERO).is_err() {
            bar.abandon();
            procs.kids.stop(Duration::ZERO);
            return Err(DemoError::Interrupted);
        }
        match procs.kids.controller_status() {
            Ok(Some(s)) => break s,
            Ok(None) => {}
            Err(e) => return Err(DemoError::Controller(e.to_string())),
        }
    };
    procs.join_reader();
    bar.finish_and_clear();
    Ok(Watched {
        status,
        rss_start,
        rss_warm,
        rss_end,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use agv_driver::driver::DriveArgs;
    use clap::FromArgMatches;
    use controller::dvc::Scheduler;

    fn parse<A: Args + FromArgMatches>(args: &[String]) -> A {
        let cmd = A::augment_args(clap::Command::new("t").no_binary_name(true));
        A::from_arg_matches(&cmd.try_get_matches_from(args).unwrap()).unwrap()
    }

    fn strings(a: &[&str]) -> Vec<String> {
        a.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn defaults_are_the_demos() {
        let a: DemoArgs = parse(&[]);
        assert_eq!(a.fleet.map.to_string(), "warehouse-a:g1");
        assert_eq!((a.fleet.agents, a.drivers, a.steps), (200, 4, 3_000));
        assert_eq!((a.prefix, a.controller.scheduler), (None, Scheduler::Asy));
    }

    #[test]
    fn drivers_get_the_demos_world_link_and_faults() {
        let a: DemoArgs = parse(&strings(&[
            "--agents",
            "30",
            "--seed",
            "5",
            "--faults",
            "10%",
            "--late",
            "2",
            "--drop-states",
            "0.25",
        ]));
        let link = LinkArgs {
            prefix: "hirad_t_".into(),
            drivers: a.drivers,
        };
        let mut args = drive_args(&a, &link);
        args.extend(strings(&["--driver", "1"]));
        let d: DriveArgs = parse(&args);
        assert_eq!((d.link, d.fleet), (link, a.fleet));
        assert_eq!((d.faults, d.late, d.drop_states), (Some(0.1), 2, 0.25));
        assert_eq!((d.dup_states, d.drop_commands), (0.0, 0.0));
    }
}
