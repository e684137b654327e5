//! The HR model of HiRAD (paper, "High-Resolution Spatiotemporal
//! Modeling", "Micro Velocity-Control Layer"): what every layer above the
//! wire shares about the world, and nothing about deciding.
//!
//! - [`map`]: coarse map M and HR-Map M_c, MovingAI files, random worlds,
//!   Warehouse Layout-A, map specs.
//! - [`velocity_modes`]: the HR-Step motion, velocity modes Mvx, Mvv, Mvz,
//!   Mxx as exact cell profiles, and braking.
//! - [`view`]: an AGV as decoded from its state ([`view::AgvView`]).
//! - [`validate`]: the checks that turn an `AgvState` into that view, with
//!   the AGV and field named on failure.
//! - [`lower_bound`]: the kinematic lower bounds results are measured by.
//! - [`solvable`]: whether a small instance can be solved at all (tests).
//! - [`placement`]: the fleet's starts (and one-shot goals) from a map spec;
//!   [`fleet_args`]: the command-line options that name them (feature `cli`).
#![warn(missing_docs)]

#[cfg(feature = "cli")]
pub mod fleet_args;
pub mod lower_bound;
pub mod map;
pub mod placement;
pub mod solvable;
pub mod validate;
pub mod velocity_modes;
pub mod view;
