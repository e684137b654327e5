//! Options of the vehicle-driver process, checked before anything opens,
//! and the errors of a driver run.

use crate::faults::{FaultConfig, FaultError, parse_fraction};
use crate::state_file::StateFileError;
use hr_model::fleet_args::FleetArgs;
use hr_model::placement::PlacementError;
use shm_types::link::{LinkArgs, LinkConfigError, OpenError, SendFrameError};
use std::path::PathBuf;

/// Options of `agv-driver` (and `agv-sim drive`).
#[derive(clap::Args, Debug, Clone)]
pub struct DriveArgs {
    /// Prefix and drivers of the run (the controller's).
    #[command(flatten)]
    pub link: LinkArgs,
    /// Map, scenario, fleet and seed (the controller's).
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// This driver's id (0..drivers).
    #[arg(long)]
    pub driver: u32,
    /// Site config file (hirad.toml): its keys are taken as if written
    /// first on the command line, so flags override single keys.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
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
    /// Fraction of this driver's AGVs that are faulty (halt, start late,
    /// or with --late execute commands late): `10%` or `0.1`.
    #[arg(long, value_parser = parse_fraction)]
    pub faults: Option<f64>,
    /// Seed of the vehicle and link faults (default: --seed).
    #[arg(long)]
    pub fault_seed: Option<u64>,
    /// With --faults: a third of the faulty AGVs execute every command K
    /// HR-steps late (the controller needs --command-latency >= K).
    #[arg(long, default_value_t = 0)]
    pub late: u32,
    /// Probability (0..1) that a state frame is not published.
    #[arg(long, default_value_t = 0.0, value_parser = parse_probability)]
    pub drop_states: f64,
    /// Probability (0..1) that a state frame is published twice.
    #[arg(long, default_value_t = 0.0, value_parser = parse_probability)]
    pub dup_states: f64,
    /// Probability (0..1) that a command frame is discarded as lost.
    #[arg(long, default_value_t = 0.0, value_parser = parse_probability)]
    pub drop_commands: f64,
    /// Persist the vehicles' states in FILE every step; resume from FILE
    /// when it exists (driver restart).
    #[arg(long, value_name = "FILE")]
    pub vehicle_state: Option<PathBuf>,
    /// Also print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Parses a probability in 0..=1.
fn parse_probability(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
        _ => Err(format!("`{text}` is not a probability in 0..1")),
    }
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
        source: LinkConfigError,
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
        source: PlacementError,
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
    /// Bad fault parameters.
    #[error("driver {driver}: --faults/--late: {source}")]
    Faults {
        /// Driver id.
        driver: u32,
        /// Cause.
        source: FaultError,
    },
    /// `--late` without `--faults`: nobody would be late.
    #[error(
        "driver {driver}: --late {late} needs --faults (late vehicles are a share of the faulty ones)"
    )]
    LateWithoutFaults {
        /// Driver id.
        driver: u32,
        /// The value.
        late: u32,
    },
    /// The vehicle state file is unusable.
    #[error("driver {driver}: {source}")]
    StateFile {
        /// Driver id.
        driver: u32,
        /// Cause.
        source: StateFileError,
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

/// Option checks that need no scenario.
pub(super) fn check_args(a: &DriveArgs) -> Result<(), DriveError> {
    let d = a.driver;
    if d >= a.link.drivers {
        return Err(DriveError::DriverId {
            driver: d,
            drivers: a.link.drivers,
        });
    }
    if !(a.idle_exit.is_finite() && a.idle_exit > 0.0) {
        return Err(DriveError::IdleExit {
            driver: d,
            value: a.idle_exit,
        });
    }
    match a.faults {
        None if a.late > 0 => Err(DriveError::LateWithoutFaults {
            driver: d,
            late: a.late,
        }),
        None => Ok(()),
        Some(fraction) => FaultConfig {
            late_steps: a.late,
            ..FaultConfig::with_fraction(fraction, 0)
        }
        .validate()
        .map_err(|source| DriveError::Faults { driver: d, source }),
    }
}

/// Per-driver seed: the drivers of a run must not pick the same vehicles.
pub(super) fn driver_seed(seed: u64, d: u32) -> u64 {
    seed ^ (u64::from(d) + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}
