//! An AGV as the HR model sees it after its state was decoded
//! ([`crate::validate::decode`]): the grid whose center it last passed, its
//! heading, how far past that center it is, where it is in its velocity
//! profile, and how far it needs to stop. Every layer above reads AGVs
//! through this view.

use crate::map::{CoarseMap, Dir, GridId};
use crate::velocity_modes::{GRID_CELLS, Motion};

/// A decoded, validated AGV state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AgvView {
    /// Grid whose center the AGV is at or has most recently passed.
    pub rear: GridId,
    /// Heading.
    pub heading: Dir,
    /// Cells travelled past `rear`'s center (0..10).
    pub offset: u32,
    /// Position in the velocity profile.
    pub motion: Motion,
    /// Cells still needed to come to rest on a grid center.
    pub stop_distance: u32,
}

impl AgvView {
    /// Grids from `rear` to the stop grid, inclusive, minus one.
    pub fn span(&self) -> u32 {
        (self.offset + self.stop_distance) / GRID_CELLS
    }
    /// The grid nearest the AGV's center.
    pub fn current(&self, map: &CoarseMap) -> GridId {
        if self.offset * 2 < GRID_CELLS {
            self.rear
        } else {
            map.grid_ahead(self.rear, self.heading, 1)
                .unwrap_or(self.rear)
        }
    }
    /// The grid `k` grids ahead of `rear`.
    pub fn ahead(&self, map: &CoarseMap, k: u32) -> Option<GridId> {
        map.grid_ahead(self.rear, self.heading, k)
    }
}
