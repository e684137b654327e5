//! HiRAD fleet controller.
//!
//! Data flows one way: AGV states in, commands out. The pieces, each named
//! after the paper's concept:
//! - [`map`]: coarse map M and HR-Map M_c, loaders and generators.
//! - [`velocity_modes`]: the Mvx, Mvv, Mvz, Mxx profiles.
#![warn(missing_docs)]

pub mod map;
pub mod velocity_modes;
