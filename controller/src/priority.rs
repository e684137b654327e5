//! AGV scheduling priority (paper, "Alternating Decision-Velocity Control",
//! paragraph "AGV Scheduling Priority"): (a) velocity, (b) obstacle awareness
//! (fewer obstacles in the observation window ranks higher), (c) local
//! flexibility (shrink the window until one has fewer), then a deterministic
//! tie-break. Waiting AGVs age upwards (below velocity) so none starves.
//!
//! Every key is one `u64`, so a comparison is one instruction; the window
//! counts come from a summed-area table of the occupancy grid (static
//! obstacles, off-map, AGV-held grids) rebuilt once per HR-step.

use hr_model::map::{CoarseMap, GridId};

/// Half-widths of the windows compared, outermost (the observation window,
/// b = 11) first.
pub const RADII: [i32; 5] = [5, 4, 3, 2, 1];
/// HR-steps of waiting per aging level.
pub const AGING_QUANTUM: u32 = 8;
/// Largest aging level.
pub const MAX_AGE_LEVEL: u32 = 15;

/// Summed-area table of the occupancy grid.
pub struct OccupancySat {
    w: usize,
    h: usize,
    sat: Vec<u32>,
    occ: Vec<u8>,
}

impl OccupancySat {
    /// Tables for `map`, sized once.
    pub fn new(map: &CoarseMap) -> OccupancySat {
        let (w, h) = (map.width() as usize, map.height() as usize);
        OccupancySat {
            w,
            h,
            sat: vec![0; (w + 1) * (h + 1)],
            occ: vec![0; w * h],
        }
    }

    /// Starts a new HR-step: occupancy = static obstacles.
    pub fn reset(&mut self, map: &CoarseMap) {
        for (o, &b) in self.occ.iter_mut().zip(map.blocked_mask()) {
            *o = b as u8;
        }
    }

    /// Marks a grid held by an AGV.
    pub fn mark(&mut self, g: GridId) {
        self.occ[g as usize] = 1;
    }

    /// Builds the summed-area table; call after the marks of a step.
    pub fn build(&mut self) {
        let w1 = self.w + 1;
        for r in 0..self.h {
            let mut row = 0u32;
            for c in 0..self.w {
                row += self.occ[r * self.w + c] as u32;
                self.sat[(r + 1) * w1 + c + 1] = self.sat[r * w1 + c + 1] + row;
            }
        }
    }

    /// Obstacles in the (2r+1)^2 window around (row, col), off-map grids
    /// counted as obstacles, the center grid itself excluded.
    pub fn window_count(&self, row: i32, col: i32, r: i32) -> u32 {
        let (r0, r1) = ((row - r).max(0), (row + r).min(self.h as i32 - 1));
        let (c0, c1) = ((col - r).max(0), (col + r).min(self.w as i32 - 1));
        let w1 = self.w + 1;
        let at = |rr: i32, cc: i32| self.sat[rr as usize * w1 + cc as usize];
        let inside = at(r1 + 1, c1 + 1) + at(r0, c0) - at(r0, c1 + 1) - at(r1 + 1, c0);
        let area = ((2 * r + 1) * (2 * r + 1)) as u32;
        let in_map = ((r1 - r0 + 1) * (c1 - c0 + 1)) as u32;
        let own = self.occ[row as usize * self.w + col as usize] as u32;
        inside - own + (area - in_map)
    }
}

/// Priority key: larger is higher priority.
pub type PriorityKey = u64;

/// The key of an AGV with velocity `v` waiting `waited` steps on (row, col).
pub fn priority_key(
    sat: &OccupancySat,
    v: u8,
    waited: u32,
    row: i32,
    col: i32,
    id: u32,
) -> PriorityKey {
    let age = (waited / AGING_QUANTUM).min(MAX_AGE_LEVEL) as u64;
    let mut key = ((v.min(15) as u64) << 60) | (age << 56);
    for (i, &r) in RADII.iter().enumerate() {
        let free = 127 - sat.window_count(row, col, r).min(127) as u64;
        key |= free << (49 - 7 * i);
    }
    // Lower id wins the final tie; 21 bits hold ids up to 2 million.
    key | ((1u64 << 21) - 1 - (id as u64 & ((1 << 21) - 1)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sat_with(map: &CoarseMap, agvs: &[GridId]) -> OccupancySat {
        let mut s = OccupancySat::new(map);
        s.reset(map);
        for &g in agvs {
            s.mark(g);
        }
        s.build();
        s
    }

    #[test]
    fn window_counts_match_brute_force() {
        let mut m = CoarseMap::new_free("t", 9, 7).unwrap();
        for g in [3, 10, 22, 40, 41, 55] {
            m.set_blocked(g, true);
        }
        let s = sat_with(&m, &[5, 30]);
        for row in 0..7 {
            for col in 0..9 {
                for r in 1..=5 {
                    let mut n = 0;
                    for rr in row - r..=row + r {
                        for cc in col - r..=col + r {
                            if (rr, cc) == (row, col) {
                                continue;
                            }
                            n += match m.id(rr, cc) {
                                None => 1,
                                Some(g) => (m.is_blocked(g) || g == 5 || g == 30) as u32,
                            };
                        }
                    }
                    assert_eq!(s.window_count(row, col, r), n, "({row},{col}) r={r}");
                }
            }
        }
    }

    #[test]
    fn velocity_first_then_obstacles_then_flexibility_then_id() {
        let m = CoarseMap::new_free("t", 20, 20).unwrap();
        let s = sat_with(&m, &[m.id(10, 12).unwrap()]);
        let fast = priority_key(&s, 5, 0, 1, 1, 9);
        let slow_open = priority_key(&s, 0, 0, 10, 5, 1);
        assert!(fast > slow_open, "velocity ranks first even near the edge");
        // (10,10) sees the AGV at (10,12) within radius 2; (10,5) does not.
        let crowded = priority_key(&s, 0, 0, 10, 10, 1);
        assert!(slow_open > crowded);
        // Local flexibility: same outer count, the one whose obstacle is farther wins.
        let near = priority_key(&s, 0, 0, 10, 11, 1); // AGV 1 away
        let far = priority_key(&s, 0, 0, 10, 14, 1); // AGV 2 away
        assert!(far > near);
        assert!(priority_key(&s, 0, 0, 5, 5, 1) > priority_key(&s, 0, 0, 5, 5, 2));
    }

    #[test]
    fn aging_beats_obstacle_awareness_but_not_velocity() {
        let m = CoarseMap::new_free("t", 20, 20).unwrap();
        let s = sat_with(&m, &[]);
        let old = priority_key(&s, 0, 5 * AGING_QUANTUM, 0, 0, 3);
        assert!(old > priority_key(&s, 0, 0, 10, 10, 1));
        assert!(priority_key(&s, 1, 0, 0, 0, 4) > old);
    }
}
