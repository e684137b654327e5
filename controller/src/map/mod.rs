//! Coarse grid maps and their HR view (paper, "High-Resolution Spatiotemporal
//! Modeling", Definition HR-Map).
//!
//! Sources: MovingAI `.map`/`.scen` files ([`movingai`]), the paper's random
//! worlds ([`random`]) and Warehouse Layout-A ([`warehouse`]).

mod grid;

pub use grid::{CoarseMap, Dir, GridId, HrView, MapError};
