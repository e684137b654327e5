//! `agv-sim drive`: one vehicle-driver process of the multi-process loop
//! (see [`controller::runtime`]). It owns the contiguous AGV range
//! `driver_range(agents, drivers, d)`, starts them at rest on the
//! scenario's start grids (the same seeded scenario the controller
//! builds), publishes their states as one `[AgvState]` slice per HR-step
//! and notifies the controller; on each command frame it advances every
//! vehicle with [`crate::vehicle::integrate`], whose watchdog brakes a
//! vehicle whose command is missing, stale or foreign.
//!
//! Step protocol: the first frame (step 0, "hello") is repeated every
//! second until the first command arrives; the driver then adopts the
//! controller's step (this is also how a restarted driver rejoins). A
//! command frame for step `s` advances the vehicles to `s`; if steps were
//! skipped (wall clock), the skipped ones run under the watchdog. An
//! end-of-run frame ends the process; so do SIGINT/SIGTERM and a silent
//! controller (`--idle-exit`).
//!
//! Fault injection for tests: `--inject-garbage AGV@STEP` publishes an
//! invalid heading for that AGV at that step, `--inject-foreign-id AGV@STEP`
//! publishes another driver's AGV id in that AGV's slot (the vehicles
//! themselves are unaffected).

use crate::scenario;
use crate::vehicle::{integrate, rest_state};
use controller::map::spec::MapSpec;
use controller::runtime::frames::check_header;
use controller::runtime::ports::{DriverPorts, OpenError, SendFrameError};
use controller::runtime::{END_OF_RUN, RuntimeConfig, RuntimeConfigError};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use shm_types::{AgvCommand, AgvState, heading};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Options of `agv-sim drive`.
#[derive(clap::Args, Debug, Clone)]
pub struct DriveArgs {
    /// iceoryx2 prefix of the run (same as the controller's).
    #[arg(long, default_value = "hirad_")]
    pub prefix: String,
    /// Map spec (same as the controller's).
    #[arg(long, default_value = "random:40:0.1")]
    pub map: MapSpec,
    /// Scenario for a .map file.
    #[arg(long)]
    pub scen: Option<PathBuf>,
    /// Fleet size.
    #[arg(long, default_value_t = 64)]
    pub agents: usize,
    /// Driver processes in the run.
    #[arg(long, default_value_t = 2)]
    pub drivers: u32,
    /// This driver's id (0..drivers).
    #[arg(long)]
    pub driver: u32,
    /// Seed of map and starts (same as the controller's).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Exit after this many seconds without a command frame.
    #[arg(long, default_value_t = 10.0)]
    pub idle_exit: f64,
    /// Simulated vehicle-link delay before each state frame, milliseconds.
    #[arg(long, default_value_t = 0)]
    pub delay_ms: u64,
    /// Publish an invalid heading for AGV at STEP (AGV@STEP).
    #[arg(long)]
    pub inject_garbage: Option<Injection>,
    /// Publish a foreign AGV id in AGV's slot at STEP (AGV@STEP).
    #[arg(long)]
    pub inject_foreign_id: Option<Injection>,
}

/// A fault to inject: AGV id and HR-step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Injection {
    /// Fleet AGV id.
    pub agv: u32,
    /// HR-step of the published frame.
    pub step: u64,
}

impl std::str::FromStr for Injection {
    type Err = String;
    fn from_str(s: &str) -> Result<Injection, String> {
        let bad = || format!("bad injection {s:?}: expected AGV@STEP");
        let (a, t) = s.split_once('@').ok_or_else(bad)?;
        Ok(Injection {
            agv: a.parse().map_err(|_| bad())?,
            step: t.parse().map_err(|_| bad())?,
        })
    }
}

/// Errors of [`run_drive`].
#[derive(Debug, thiserror::Error)]
pub enum DriveError {
    /// Bad run configuration.
    #[error("driver {driver}: {source}")]
    Config {
        /// Driver id.
        driver: u32,
        /// Cause.
        source: RuntimeConfigError,
    },
    /// `--driver` outside 0..drivers.
    #[error("driver {driver}: not in 0..{drivers}")]
    DriverId {
        /// Driver id.
        driver: u32,
        /// Drivers.
        drivers: u32,
    },
    /// Bad scenario.
    #[error("driver {driver}: scenario: {source}")]
    Scenario {
        /// Driver id.
        driver: u32,
        /// Cause.
        source: scenario::ScenarioError,
    },
    /// An injection names an AGV this driver does not own.
    #[error("driver {driver}: injection names AGV {agv}, which this driver does not own")]
    Injection {
        /// Driver id.
        driver: u32,
        /// The AGV.
        agv: u32,
    },
    /// `--idle-exit` is not a positive number.
    #[error("driver {driver}: --idle-exit {value} is not a positive number of seconds")]
    IdleExit {
        /// Driver id.
        driver: u32,
        /// The value.
        value: f64,
    },
    /// Ports could not be opened.
    #[error("driver {driver}: {source}")]
    Open {
        /// Driver id.
        driver: u32,
        /// Cause.
        source: OpenError,
    },
    /// The WaitSet failed.
    #[error("driver {driver}: waitset: {reason}")]
    WaitSet {
        /// Driver id.
        driver: u32,
        /// iceoryx2's error.
        reason: String,
    },
    /// States could not be published.
    #[error("publishing states: {0}")]
    Send(#[from] SendFrameError),
}

/// How a driver run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveEnd {
    /// The controller sent the end-of-run frame.
    EndOfRun,
    /// SIGINT or SIGTERM.
    Signal,
    /// No command for `--idle-exit` seconds.
    Idle,
}

/// Summary of a driver run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveReport {
    /// How it ended.
    pub end: DriveEnd,
    /// Last HR-step integrated.
    pub step: u64,
    /// Command frames applied.
    pub frames: u64,
    /// Command frames rejected.
    pub rejected: u64,
    /// Vehicle-steps run under the watchdog (no usable command).
    pub watchdog_steps: u64,
}

/// Runs one driver until the end of the run.
pub fn run_drive(a: &DriveArgs) -> Result<DriveReport, DriveError> {
    let d = a.driver;
    if d >= a.drivers {
        return Err(DriveError::DriverId {
            driver: d,
            drivers: a.drivers,
        });
    }
    if !(a.idle_exit.is_finite() && a.idle_exit > 0.0) {
        return Err(DriveError::IdleExit {
            driver: d,
            value: a.idle_exit,
        });
    }
    let cfg = RuntimeConfig::builder(a.agents, a.drivers)
        .prefix(&a.prefix)
        .build()
        .map_err(|source| DriveError::Config { driver: d, source })?;
    let sc = scenario::build(&a.map, a.scen.as_deref(), a.agents, a.seed, 1)
        .map_err(|source| DriveError::Scenario { driver: d, source })?;
    let range = cfg.range(d);
    for inj in [a.inject_garbage, a.inject_foreign_id]
        .into_iter()
        .flatten()
    {
        if !range.contains(&(inj.agv as usize)) {
            return Err(DriveError::Injection {
                driver: d,
                agv: inj.agv,
            });
        }
    }
    let map = sc.map;
    let mut states: Vec<AgvState> = range
        .clone()
        .map(|i| rest_state(&map, i as u32, sc.starts[i], heading::UP, 0))
        .collect();
    let mut out = states.clone();
    let ports =
        DriverPorts::open(&cfg, d).map_err(|source| DriveError::Open { driver: d, source })?;
    let ws_err = |e: &dyn std::fmt::Debug| DriveError::WaitSet {
        driver: d,
        reason: format!("{e:?}"),
    };
    let ws = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| ws_err(&e))?;
    let _guard = ws
        .attach_notification(&ports.commands_listener)
        .map_err(|e| ws_err(&e))?;
    let idle = Duration::from_secs_f64(a.idle_exit);
    let delay = Duration::from_millis(a.delay_ms);

    let mut report = DriveReport {
        end: DriveEnd::Idle,
        step: 0,
        frames: 0,
        rejected: 0,
        watchdog_steps: 0,
    };
    let mut own: Option<u64> = None; // None until the first command
    ports.send_states(0, &states)?;
    let mut hello_at = Instant::now();
    let mut last_cmd = Instant::now();
    loop {
        let r = ws
            .wait_and_process_once_with_timeout(
                |_| {
                    let _ = ports.commands_listener.try_wait(|_| {});
                    CallbackProgression::Continue
                },
                Duration::from_millis(200),
            )
            .map_err(|e| ws_err(&e))?;
        if matches!(
            r,
            WaitSetRunResult::Interrupt | WaitSetRunResult::TerminationRequest
        ) {
            report.end = DriveEnd::Signal;
            return Ok(report);
        }
        loop {
            let sample = match ports.commands.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => {
                    eprintln!("driver {d}: receiving commands failed: {e:?}");
                    break;
                }
            };
            let h = *sample.user_header();
            if h.step == END_OF_RUN {
                report.end = DriveEnd::EndOfRun;
                return Ok(report);
            }
            let cmds: &[AgvCommand] = sample.payload();
            if let Err(fault) = check_header(&h, cmds.len(), d, &range) {
                report.rejected += 1;
                eprintln!(
                    "driver {d}: command frame for step {} rejected: {fault}",
                    h.step
                );
                continue;
            }
            last_cmd = Instant::now();
            let s = h.step;
            let cur = *own.get_or_insert(s.saturating_sub(1));
            if s <= cur {
                continue; // stale or repeated frame
            }
            for skipped in cur + 1..s {
                for v in states.iter_mut() {
                    *v = integrate(&map, v, None, skipped);
                }
                report.watchdog_steps += states.len() as u64;
            }
            for (v, c) in states.iter_mut().zip(cmds) {
                let next = integrate(&map, v, Some(c), s);
                if next.has_flag(shm_types::state_flags::WATCHDOG) {
                    report.watchdog_steps += 1;
                }
                *v = next;
            }
            own = Some(s);
            report.step = s;
            report.frames += 1;
            out.copy_from_slice(&states);
            inject(a, &range, s, &mut out);
            if !delay.is_zero() {
                std::thread::sleep(delay);
            }
            ports.send_states(s, &out)?;
        }
        if own.is_none() && hello_at.elapsed() > Duration::from_secs(1) {
            ports.send_states(0, &states)?;
            hello_at = Instant::now();
        }
        if last_cmd.elapsed() > idle {
            eprintln!(
                "driver {d}: no command for {:.1} s, exiting",
                idle.as_secs_f64()
            );
            report.end = DriveEnd::Idle;
            return Ok(report);
        }
    }
}

fn inject(a: &DriveArgs, range: &std::ops::Range<usize>, step: u64, out: &mut [AgvState]) {
    if let Some(inj) = a.inject_garbage.filter(|i| i.step == step) {
        out[inj.agv as usize - range.start].heading = 9;
    }
    if let Some(inj) = a.inject_foreign_id.filter(|i| i.step == step) {
        let foreign = if range.start > 0 { 0 } else { range.end as u32 };
        out[inj.agv as usize - range.start].agv_id = foreign;
    }
}

/// `agv-sim drive` entry: runs and prints a one-line summary.
pub fn drive_main(a: &DriveArgs) -> Result<std::process::ExitCode, DriveError> {
    let r = run_drive(a)?;
    eprintln!(
        "driver {}: {:?} at step {}, {} command frames, {} rejected, {} watchdog vehicle-steps",
        a.driver, r.end, r.step, r.frames, r.rejected, r.watchdog_steps
    );
    Ok(match r.end {
        DriveEnd::EndOfRun | DriveEnd::Signal => std::process::ExitCode::SUCCESS,
        DriveEnd::Idle => std::process::ExitCode::from(3),
    })
}
