//! HiRAD fleet simulator core (paper, "High-Resolution Spatiotemporal
//! Modeling" and "Micro Velocity-Control Layer"; lifelong warehouse tasks
//! of "Warehouse Lifelong Task Testing").
//!
//! The simulation:
//! - [`monitor`]: the safety monitor, checking every HR-step transition of the
//!   whole fleet for collisions (including swaps within a step), obstacle and
//!   map-boundary violations, and kinematic violations.
//! - [`tasks`]: task sources, one-shot (start, goal) scenarios and the
//!   lifelong pick-up -> drop-off stream with an auditable ledger;
//!   [`scenario`] builds one from a map spec, [`dispatch`] hands its tasks
//!   to a [`fleet`] controller, [`journal`] makes it survive a restart.
//! - [`runner`]: the in-process lockstep episode with the paper's metrics
//!   and the [`bounds`] they are measured against; [`baselines`]: PIBT
//!   under the same vehicles and monitor.
//! - [`replay`], [`results`]: what runs leave behind.
//!
//! The work of each `agv-sim` subcommand (the binary only parses and
//! dispatches): [`eval`] and its experiment [`suite`]s, [`policy_eval`],
//! [`control`] (the controller process), [`demo`] (the multi-process demo,
//! following the controller through [`checkpoint`] lines), [`plot`] and
//! [`viewer`]. Vehicles (integrator, faults, the driver process of `agv-sim
//! drive`) are [`agv_driver`].
#![warn(missing_docs)]

pub mod baselines;
pub mod bounds;
pub mod checkpoint;
pub mod control;
pub mod demo;
pub mod dispatch;
pub mod eval;
pub mod fleet;
pub mod journal;
pub mod monitor;
pub mod plot;
pub use hirad_runtime::policy;
pub mod policy_eval;
pub mod replay;
pub mod results;
pub mod runner;
pub mod scenario;
pub mod suite;
pub mod tasks;
pub mod viewer;
