//! HiRAD fleet simulator core (paper, "High-Resolution Spatiotemporal
//! Modeling" and "Micro Velocity-Control Layer"; lifelong warehouse tasks
//! of "Warehouse Lifelong Task Testing").
//!
//! - [`monitor`]: the safety monitor, checking every HR-step transition of the
//!   whole fleet for collisions (including swaps within a step), obstacle and
//!   map-boundary violations, and kinematic violations.
//! - [`tasks`]: task sources, one-shot (start, goal) scenarios and the
//!   lifelong pick-up -> drop-off stream with an auditable ledger.
//! - [`demo`]: the controller process with tasks and monitor, and the
//!   multi-process demo.
//!
//! Vehicles (integrator, faults, the driver process) are [`agv_driver`].
#![warn(missing_docs)]

pub mod baselines;
pub mod cli;
pub mod demo;
pub mod journal;
pub mod monitor;
pub mod plot;
pub mod policy_eval;
pub mod replay;
pub mod results;
pub mod runner;
pub mod scenario;
pub mod suite;
pub mod tasks;
pub mod viewer;
