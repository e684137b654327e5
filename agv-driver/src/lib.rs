//! Simulated AGVs and the vehicle-driver process of HiRAD (paper, "Micro
//! Velocity-Control Layer": what a vehicle does with a command).
//!
//! - [`vehicle`]: the vehicle integrator, one AGV advancing one HR-step
//!   under its own physics, watchdog and claim limit.
//! - [`faults`]: the fault layer over a fleet of vehicles (halts, delayed
//!   starts, late commands).
//! - [`state_file`]: a driver's vehicles on disk, for a restart.
//! - [`driver`]: the `agv-driver` process: a range of vehicles behind the
//!   iceoryx2 link ([`shm_types::link`]).
//!
//! This crate links the wire and the HR model only; a vendor's driver for
//! real vehicles takes [`driver`] as the example of the protocol.
#![warn(missing_docs)]

pub mod driver;
pub mod faults;
pub mod state_file;
pub mod vda5050;
pub mod vehicle;
