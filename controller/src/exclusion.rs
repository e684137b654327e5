//! Exclusion zones and potential collisions (paper, "Macro-RL-Routing Layer",
//! Definition "Exclusion Zone", and "Alternating Decision-Velocity Control",
//! Definition "Potential Collisions Condition").
//!
//! The zone of an AGV heading h on grid g: the two grids ahead (active zone)
//! and the grids to its left, right and rear (passive zones). A potential
//! collision exists when one AGV's active zone meets another AGV's zone; the
//! priority rules ([`crate::priority`]) decide who yields.
//!
//! Zones are soft: they make lower-priority AGVs slow down early. Hard safety
//! comes from exclusive grid claims ([`crate::claims`]).
//!
//! [`ZoneIndex`] is the map-oriented side of zones (paper, "Inference
//! Efficiency Optimization", "Map-Oriented Priority"): per grid, the
//! highest-priority AGV whose zone covers it. Asy-DVC resolves requests
//! against it and the observation reads its channel "zones of
//! higher-priority AGVs" from it.

use crate::priority::PriorityKey;
use fixedbitset::FixedBitSet;
use hr_model::map::{CoarseMap, Dir, GridId};
use shm_types::NONE_ID;

/// Grids of one exclusion zone (off-map and obstacle grids left out).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ExclusionZone {
    /// Up to two grids ahead, nearest first.
    pub active: [Option<GridId>; 2],
    /// Left, right and rear.
    pub passive: [Option<GridId>; 3],
}

impl ExclusionZone {
    /// The zone of an AGV on `g` heading `h`.
    pub fn of(map: &CoarseMap, g: GridId, h: Dir) -> ExclusionZone {
        let a1 = map.free_neighbor(g, h);
        let a2 = a1.and_then(|a| map.free_neighbor(a, h));
        ExclusionZone {
            active: [a1, a2],
            passive: [
                map.free_neighbor(g, h.left()),
                map.free_neighbor(g, h.right()),
                map.free_neighbor(g, h.reverse()),
            ],
        }
    }

    /// The zone with only the active part (passive zones disabled).
    pub fn active_only(mut self) -> ExclusionZone {
        self.passive = [None; 3];
        self
    }

    /// Every grid of the zone.
    pub fn grids(&self) -> impl Iterator<Item = GridId> + '_ {
        self.active
            .iter()
            .chain(self.passive.iter())
            .flatten()
            .copied()
    }

    /// True when `g` lies in the zone.
    pub fn contains(&self, g: GridId) -> bool {
        self.grids().any(|z| z == g)
    }

    /// Potential collision (Definition "Potential Collisions Condition"): the
    /// active zone of `self` meets `other`'s zone.
    pub fn potential_collision(&self, other: &ExclusionZone) -> bool {
        self.active.iter().flatten().any(|&g| other.contains(g))
    }
}

/// Top-priority zone holder per grid, flat by grid id: 4 bytes per grid
/// (the owner; its key is kept per owner), so a 2,000 x 2,000 site needs
/// 16 MB, not 64. A bit per grid says whether any zone covers it, so the
/// common answer (none) is read from 1/32 of that memory.
pub struct ZoneIndex {
    top: Vec<u32>,
    covered: FixedBitSet,
    key_of: Vec<PriorityKey>,
    touched: Vec<GridId>,
}

impl ZoneIndex {
    /// Sized for `map` and `agents` zones of at most five grids.
    pub fn new(map: &CoarseMap, agents: usize) -> ZoneIndex {
        ZoneIndex {
            top: vec![NONE_ID; map.len()],
            covered: FixedBitSet::with_capacity(map.len()),
            key_of: vec![0; agents],
            touched: Vec::with_capacity(agents * 5),
        }
    }
    /// Empties the index in O(touched grids).
    pub fn clear(&mut self) {
        for &g in &self.touched {
            self.top[g as usize] = NONE_ID;
            self.covered.remove(g as usize);
        }
        self.touched.clear();
    }
    /// Inserts `owner`'s zone with priority `key` (one zone per owner
    /// between clears); on equal keys the first owner stays on top.
    pub fn insert(&mut self, zone: &ExclusionZone, key: PriorityKey, owner: u32) {
        self.key_of[owner as usize] = key;
        for g in zone.grids() {
            if !self.covered.contains(g as usize) {
                // First zone here: written without reading the slot.
                debug_assert!(self.touched.len() < self.touched.capacity());
                self.touched.push(g);
                self.covered.insert(g as usize);
                self.top[g as usize] = owner;
            } else if key > self.key_of[self.top[g as usize] as usize] {
                self.top[g as usize] = owner;
            }
        }
    }
    /// Grids some zone covers among the `len` (at most 64) from `g`: bit
    /// i for grid `g + i`.
    pub fn covered_bits(&self, g: GridId, len: usize) -> u64 {
        hr_model::map::bit_span(&self.covered, g as usize, len)
    }
    /// Top (key, owner) at `g`, if any zone covers it.
    pub fn top(&self, g: GridId) -> Option<(PriorityKey, u32)> {
        if !self.covered.contains(g as usize) {
            return None;
        }
        let o = self.top[g as usize];
        (o != NONE_ID).then(|| (self.key_of[o as usize], o))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zone_has_two_ahead_and_three_passive() {
        let m = CoarseMap::new_free("t", 5, 5).unwrap();
        let g = m.id(2, 2).unwrap();
        let z = ExclusionZone::of(&m, g, Dir::Right);
        assert_eq!(z.active, [m.id(2, 3), m.id(2, 4)]);
        assert_eq!(z.passive, [m.id(1, 2), m.id(3, 2), m.id(2, 1)]);
        assert!(!z.contains(g));
    }

    #[test]
    fn zone_stops_at_obstacles_and_edges() {
        let mut m = CoarseMap::new_free("t", 3, 3).unwrap();
        m.set_blocked(m.id(1, 1).unwrap(), true);
        let z = ExclusionZone::of(&m, m.id(1, 0).unwrap(), Dir::Right);
        assert_eq!(
            z.active,
            [None, None],
            "obstacle ahead hides the grid behind it"
        );
        assert_eq!(z.passive[2], None, "rear is off the map");
    }

    #[test]
    fn head_on_is_a_potential_collision_side_by_side_is_not() {
        let m = CoarseMap::new_free("t", 6, 3).unwrap();
        let a = ExclusionZone::of(&m, m.id(1, 1).unwrap(), Dir::Right);
        let b = ExclusionZone::of(&m, m.id(1, 4).unwrap(), Dir::Left);
        assert!(a.potential_collision(&b));
        let c = ExclusionZone::of(&m, m.id(0, 1).unwrap(), Dir::Right);
        let d = ExclusionZone::of(&m, m.id(2, 1).unwrap(), Dir::Right);
        assert!(!c.potential_collision(&d));
    }

    #[test]
    fn zone_index_keeps_the_highest_key_per_grid_until_cleared() {
        let m = CoarseMap::new_free("t", 6, 3).unwrap();
        let mut idx = ZoneIndex::new(&m, 3);
        let a = ExclusionZone::of(&m, m.id(1, 1).unwrap(), Dir::Right);
        let b = ExclusionZone::of(&m, m.id(1, 4).unwrap(), Dir::Left);
        let shared = m.id(1, 2).unwrap(); // a's first grid ahead, b's second
        idx.insert(&a, 5, 0);
        idx.insert(&b, 9, 1);
        assert_eq!(idx.top(shared), Some((9, 1)), "higher key wins");
        assert_eq!(idx.top(m.id(0, 1).unwrap()), Some((5, 0)), "a alone");
        assert_eq!(idx.top(m.id(0, 5).unwrap()), None, "no zone there");
        idx.insert(&a, 9, 2);
        assert_eq!(idx.top(shared), Some((9, 1)), "a tie keeps the first");
        idx.clear();
        let cleared = (0..m.len() as GridId).all(|g| idx.top(g).is_none());
        assert!(cleared, "clear empties every grid");
        idx.insert(&a, 1, 0);
        assert_eq!(idx.top(shared), Some((1, 0)), "usable after clear");
    }
}
