//! AGV scheduling priority (paper, "Alternating Decision-Velocity Control",
//! paragraph "AGV Scheduling Priority"): (a) velocity, (b) obstacle awareness
//! (fewer obstacles in the observation window ranks higher), (c) local
//! flexibility (shrink the window until one has fewer), then a deterministic
//! tie-break. Waiting AGVs age upwards (below velocity) so none starves.
//!
//! Every key is one `u64`, so a comparison is one instruction; the window
//! counts (static obstacles, off-map, AGV-held grids) come from
//! [`crate::occupancy`].

pub use crate::occupancy::RADII;
use crate::occupancy::WindowCounts;

/// HR-steps of waiting per aging level.
pub const AGING_QUANTUM: u32 = 8;
/// Largest aging level.
pub const MAX_AGE_LEVEL: u32 = 15;

/// Priority key: larger is higher priority.
pub type PriorityKey = u64;

/// The key of AGV `id` with velocity `v`, waiting `waited` steps, with
/// `counts` occupied grids in the windows around it.
pub fn priority_key(counts: WindowCounts, v: u8, waited: u32, id: u32) -> PriorityKey {
    let age = (waited / AGING_QUANTUM).min(MAX_AGE_LEVEL) as u64;
    let mut key = ((v.min(15) as u64) << 60) | (age << 56);
    for (i, &n) in counts.iter().enumerate() {
        let free = 127 - n.min(127) as u64;
        key |= free << (49 - 7 * i);
    }
    // Lower id wins the final tie; 21 bits hold ids up to 2 million.
    key | ((1u64 << 21) - 1 - (id as u64 & ((1 << 21) - 1)))
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::claims::ClaimTable;
    use crate::occupancy::{Counting, Occupancy};
    use hr_model::map::{CoarseMap, GridId};

    /// Keys on `map` with AGVs claiming `agvs`: key(v, waited, row, col, id).
    fn keys_with(
        map: &CoarseMap,
        agvs: &[GridId],
    ) -> impl Fn(u8, u32, i32, i32, u32) -> PriorityKey + use<> {
        let mut claims = ClaimTable::new(map, agvs.len().max(1));
        for (i, &g) in agvs.iter().enumerate() {
            claims.claim(g, i as u32);
        }
        let mut occ = Occupancy::new(map, &claims, Counting::Bits);
        occ.prepare(map, &claims);
        move |v, waited, row, col, id| priority_key(occ.counts(row, col), v, waited, id)
    }

    #[test]
    fn velocity_first_then_obstacles_then_flexibility_then_id() {
        let m = CoarseMap::new_free("t", 20, 20).unwrap();
        let key = keys_with(&m, &[m.id(10, 12).unwrap()]);
        let fast = key(5, 0, 1, 1, 9);
        let slow_open = key(0, 0, 10, 5, 1);
        assert!(fast > slow_open, "velocity ranks first even near the edge");
        // (10,10) sees the AGV at (10,12) within radius 2; (10,5) does not.
        let crowded = key(0, 0, 10, 10, 1);
        assert!(slow_open > crowded);
        // Local flexibility: same outer count, the one whose obstacle is farther wins.
        let near = key(0, 0, 10, 11, 1); // AGV 1 away
        let far = key(0, 0, 10, 14, 1); // AGV 2 away
        assert!(far > near);
        assert!(key(0, 0, 5, 5, 1) > key(0, 0, 5, 5, 2));
    }

    #[test]
    fn aging_beats_obstacle_awareness_but_not_velocity() {
        let m = CoarseMap::new_free("t", 20, 20).unwrap();
        let key = keys_with(&m, &[]);
        let old = key(0, 5 * AGING_QUANTUM, 0, 0, 3);
        assert!(old > key(0, 0, 10, 10, 1));
        assert!(key(1, 0, 0, 0, 4) > old);
    }
}
