//! Coarse grid maps and their HR view (paper, "High-Resolution Spatiotemporal
//! Modeling", Definition HR-Map).
//!
//! Sources: MovingAI `.map`/`.scen` files ([`movingai`]), the paper's random
//! worlds ([`random`]) and Warehouse Layout-A ([`warehouse`]).

mod bits;
mod diameter;
mod grid;
pub mod movingai;
mod padded_bfs;
pub mod random;
pub mod spec;
pub mod stations;
pub mod warehouse;

pub use bits::{bit_span, low_bits};
pub use diameter::{MAX_DISTANCE, check_distances};
pub use grid::{CoarseMap, Dir, GridId, HrView, MapError};
pub use movingai::{StartGoal, load_map, load_scenario, parse_map, parse_scenario};
pub use padded_bfs::PaddedBfs;
pub use random::{random_map, random_start_goals};
pub use spec::{MapSpec, MapSpecError};
pub use stations::{Stations, load_stations};
pub use warehouse::{WarehouseLayout, WarehouseSize, warehouse_a};
