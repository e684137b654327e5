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

use hr_model::map::{CoarseMap, Dir, GridId};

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
}
