//! HiRAD decision core: states of one HR-step in, commands for the next
//! out. The HR model it reads (maps, velocity modes, decoded states) is
//! [`hr_model`]; the real-time loop around it is `hirad-runtime`.
//!
//! The pieces, each named after the paper's concept:
//! - [`claims`]: exclusive grid claims, the safety invariant.
//! - [`grants`]: outstanding grants, tolerance of late commands.
//! - [`follow`]: platoon following, grids a follower may share.
//! - [`exclusion`]: exclusion zones, potential collisions, the grid index.
//! - [`priority`]: velocity, obstacle awareness, local flexibility.
//! - [`micro`]: velocity-mode selection and active deceleration.
//! - [`observe`]: macro observations (W, u) and action masks.
//! - [`policy`]: the macro policy seam, its actions and its implementations.
//! - [`guidance`]: shortest-path distance fields to goals.
//! - [`pibt`]: priority inheritance with backtracking over AGVs at rest.
//! - [`dead_ends`]: goals in dead ends, filled deepest first.
//! - [`untangle`]: knots PIBT cannot resolve, solved by joint search.
//! - [`door_flow`]: crossings of 1-wide grids batched by direction.
//! - [`parked`]: AGVs held for long as walls for routing.
//! - [`waiting`]: waiting and stall times (aging, the learned fallback).
//! - [`dvc`]: the control step, Alt-DVC and Asy-DVC.
#![warn(missing_docs)]

pub mod aisles;
pub mod claims;
pub mod dead_ends;
pub mod door_flow;
pub mod dvc;
pub mod exclusion;
pub mod follow;
pub mod grants;
pub mod guidance;
pub mod huge;
pub mod micro;
pub mod observe;
pub mod occupancy;
pub mod parked;
pub mod pibt;
pub mod policy;
pub mod priority;
pub mod untangle;
pub mod waiting;
pub mod workers;
