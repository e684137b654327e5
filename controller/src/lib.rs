//! HiRAD fleet controller.
//!
//! Data flows one way: AGV states in, commands out. The pieces, each named
//! after the paper's concept:
//! - [`map`]: coarse map M and HR-Map M_c, loaders and generators.
//! - [`velocity_modes`]: the Mvx, Mvv, Mvz, Mxx profiles.
//! - [`validate`]: incoming states checked and decoded.
//! - [`claims`]: exclusive grid claims, the safety invariant.
//! - [`grants`]: outstanding grants, tolerance of late commands.
//! - [`exclusion`]: exclusion zones and potential collisions.
//! - [`priority`]: velocity, obstacle awareness, local flexibility.
//! - [`micro`]: velocity-mode selection and active deceleration.
//! - [`observe`]: macro observations (W, u) and action masks.
//! - [`policy`]: the macro policy seam and its implementations.
//! - [`guidance`]: shortest-path distance fields to goals.
//! - [`deadlock`]: aging, yielding.
//! - [`dvc`]: the control step, Alt-DVC and Asy-DVC.
//! - [`runtime`]: the real-time loop over iceoryx2 with driver processes.
#![warn(missing_docs)]

pub mod claims;
pub mod deadlock;
pub mod dvc;
pub mod exclusion;
pub mod grants;
pub mod guidance;
pub mod map;
pub mod micro;
pub mod observe;
pub mod policy;
pub mod priority;
pub mod runtime;
pub mod validate;
pub mod velocity_modes;

#[cfg(feature = "train")]
pub mod train;
