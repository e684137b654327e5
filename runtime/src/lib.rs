//! Real-time loop of the HiRAD controller over iceoryx2 shared memory
//! (paper, "HiRAD AGV Routing Framework": the controller closes the loop
//! with the vehicles once per HR-step).
//!
//! The link (processes, services, ports, frame checks, driver ranges) is
//! [`shm_types::link`]; this crate is the controller's side of it.
//!
//! # One step
//! The controller waits for the state frames of step `t`
//! ([`clock::Clock::Lockstep`]: until every live driver reported `t`;
//! [`clock::Clock::WallClock`]: until the next period tick, taking the
//! newest frame of each driver), validates every frame
//! ([`shm_types::link::frames`]), runs
//! [`Controller::step`](controller::dvc::Controller::step) and publishes the
//! commands for `t + 1`. Between the arrival of the last needed frame and
//! the last `send()` nothing allocates, locks or blocks; telemetry (latency,
//! faults, driver losses) goes over an `rtrb` ring to a non-real-time
//! thread ([`telemetry`]). After publishing, a [`StepHook`] runs (outside
//! the measured window).
//!
//! # Where tasks live
//! The controller crate knows nothing about task streams or simulated
//! vehicles. Goal assignment is the [`StepHook`] seam:
//! [`control_loop::run`] calls it once after the start frames and after
//! every step with the states the controller used. `hirad run` uses a hook
//! that sets one-shot goals from the map spec's start/goal pairs and stops
//! when every AGV is at its goal; `agv-sim control` (the controller process
//! of the demo) uses a hook that drives the lifelong task source and a
//! safety monitor over the whole fleet. Drivers own no tasks.
//!
//! # Liveness
//! A driver is *lost* when its node is reported dead (periodic
//! `Node::list`, followed by `try_cleanup_dead_nodes`) or when it misses
//! the driver timeout. Its AGVs stay where they were last seen, flagged
//! `FAULT`, so the decision core holds them as obstacles; the rest of the
//! fleet keeps moving. Any valid frame from a lost (or restarted) driver
//! makes it rejoin: its states are taken as current and the loop goes on.
//!
//! # Shutdown
//! At the end the controller sends every driver an end-of-run frame
//! (header step [`END_OF_RUN`](shm_types::link::END_OF_RUN), no
//! elements); drivers exit on it.

pub mod alloc_count;
pub mod cli;
pub mod clock;
pub(crate) mod collect;
pub mod config;
pub mod control_loop;
pub mod counters;
pub mod events;
pub mod operator;
pub mod policy;
pub mod rt;
pub mod site;
pub mod telemetry;

pub use clock::Clock;
pub use collect::RESEND_AFTER;
pub use config::{RuntimeConfig, RuntimeConfigBuilder, RuntimeConfigError};
pub use control_loop::{
    Flow, HookError, RunError, RunReport, StepHook, StepView, WindowAllocations, run,
};
pub use counters::{Counters, Rejections};
pub use telemetry::TelemetryReport;
