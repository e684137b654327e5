//! Obstacle counts of the priority windows (paper, "AGV Scheduling
//! Priority", (b) obstacle awareness and (c) local flexibility): for each
//! AGV, the occupied grids (static obstacles, operator blocks, off-map,
//! claimed grids) in the (2r+1)^2 windows of [`RADII`] around it.
//!
//! Two exact ways to count, chosen once from the fleet and the map so the
//! per-step cost is O(min(n * 121, map area)), never O(map area) alone:
//! - a *summed-area table* rebuilt each HR-step (two passes over the map,
//!   then O(1) per window), cheap when AGVs are dense;
//! - a *direct scan* of each AGV's 11 x 11 window (121 reads, every radius
//!   in one pass), when the map is large against the fleet (100 AGVs on a
//!   2000 x 2000 site would otherwise rebuild 4 million entries per step).
//!
//! Both give the same counts (tested against each other and brute force).

use crate::claims::ClaimTable;
use hr_model::map::{CoarseMap, GridId};
use shm_types::NONE_ID;

/// Half-widths of the windows the priority compares, outermost (the
/// observation window, b = 11) first.
pub const RADII: [i32; 5] = [5, 4, 3, 2, 1];
/// Grids in the outermost window (b = 11).
pub const WINDOW_GRIDS: usize = 121;
const OUTER: i32 = RADII[0];

/// How the counts are made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Counting {
    /// Summed-area table when the map has fewer grids than the fleet's
    /// windows, else direct scans.
    #[default]
    Auto,
    /// Always the summed-area table.
    Table,
    /// Always direct scans.
    Scan,
}

/// Occupied-grid counts per radius of [`RADII`], outermost first.
pub type WindowCounts = [u32; RADII.len()];

/// The counter of a controller, sized at start-up.
pub struct Occupancy {
    table: Option<SummedArea>,
}

impl Occupancy {
    /// Counting for `agents` AGVs on `map`.
    pub fn new(map: &CoarseMap, agents: usize, counting: Counting) -> Occupancy {
        let table = match counting {
            Counting::Table => true,
            Counting::Scan => false,
            Counting::Auto => map.len() < agents.saturating_mul(WINDOW_GRIDS),
        };
        Occupancy {
            table: table.then(|| SummedArea::new(map)),
        }
    }

    /// Whether the summed-area table is in use.
    pub fn uses_table(&self) -> bool {
        self.table.is_some()
    }

    /// Takes this HR-step's claims (rebuilds the table, if any).
    pub fn prepare(&mut self, map: &CoarseMap, claims: &ClaimTable) {
        if let Some(t) = &mut self.table {
            t.build(map, claims.claimed());
        }
    }

    /// Counts around (row, col), the center grid itself excluded.
    pub fn counts(&self, map: &CoarseMap, claims: &ClaimTable, row: i32, col: i32) -> WindowCounts {
        match &self.table {
            Some(t) => RADII.map(|r| t.window_count(row, col, r)),
            None => scan(map, claims, row, col),
        }
    }
}

/// One pass over the 11 x 11 window: occupied grids per Chebyshev ring,
/// then the windows as sums of rings.
fn scan(map: &CoarseMap, claims: &ClaimTable, row: i32, col: i32) -> WindowCounts {
    let (w, h) = (map.width() as i32, map.height() as i32);
    let mut ring = [0u32; OUTER as usize + 1];
    for dr in -OUTER..=OUTER {
        let rr = row + dr;
        for dc in -OUTER..=OUTER {
            let cc = col + dc;
            let occupied = if rr < 0 || rr >= h || cc < 0 || cc >= w {
                true
            } else {
                let g = (rr * w + cc) as GridId;
                map.is_blocked(g) || claims.owner(g) != NONE_ID
            };
            ring[dr.unsigned_abs().max(dc.unsigned_abs()) as usize] += occupied as u32;
        }
    }
    RADII.map(|r| ring[1..=r as usize].iter().sum())
}

/// Summed-area table of the occupancy grid.
struct SummedArea {
    w: usize,
    h: usize,
    sat: Vec<u32>,
    occ: Vec<u8>,
}

impl SummedArea {
    fn new(map: &CoarseMap) -> SummedArea {
        let (w, h) = (map.width() as usize, map.height() as usize);
        SummedArea {
            w,
            h,
            sat: vec![0; (w + 1) * (h + 1)],
            occ: vec![0; w * h],
        }
    }

    fn build(&mut self, map: &CoarseMap, claimed: &[GridId]) {
        for (o, &b) in self.occ.iter_mut().zip(map.blocked_mask()) {
            *o = b as u8;
        }
        for &g in claimed {
            self.occ[g as usize] = 1;
        }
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
    fn window_count(&self, row: i32, col: i32, r: i32) -> u32 {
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn brute(map: &CoarseMap, claims: &ClaimTable, row: i32, col: i32) -> WindowCounts {
        RADII.map(|r| {
            let mut n = 0;
            for rr in row - r..=row + r {
                for cc in col - r..=col + r {
                    if (rr, cc) == (row, col) {
                        continue;
                    }
                    n += match map.id(rr, cc) {
                        None => 1,
                        Some(g) => (map.is_blocked(g) || claims.owner(g) != NONE_ID) as u32,
                    };
                }
            }
            n
        })
    }

    /// Random maps and claim sets changing every "step": table, scan and
    /// brute force agree at every grid.
    #[test]
    fn table_scan_and_brute_force_agree() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for seed in 0..3 {
            let map = hr_model::map::random_map(23, 0.2, seed).unwrap();
            let agents = 40;
            let mut claims = ClaimTable::new(&map, agents);
            let mut table = Occupancy::new(&map, agents, Counting::Table);
            let scan = Occupancy::new(&map, agents, Counting::Scan);
            assert!(table.uses_table() && !scan.uses_table());
            for _ in 0..20 {
                claims.clear();
                for agv in 0..agents as u32 {
                    let g = rng.random_range(0..map.len() as GridId);
                    if !map.is_blocked(g) && claims.owner(g) == NONE_ID {
                        claims.claim(g, agv);
                    }
                }
                table.prepare(&map, &claims);
                for g in 0..map.len() as GridId {
                    let (r, c) = map.row_col(g);
                    let want = brute(&map, &claims, r, c);
                    assert_eq!(table.counts(&map, &claims, r, c), want, "table at {g}");
                    assert_eq!(scan.counts(&map, &claims, r, c), want, "scan at {g}");
                }
            }
        }
    }

    #[test]
    fn auto_scans_when_the_map_outgrows_the_fleet() {
        let big = CoarseMap::new_free("t", 200, 200).unwrap();
        assert!(!Occupancy::new(&big, 100, Counting::Auto).uses_table());
        assert!(Occupancy::new(&big, 1000, Counting::Auto).uses_table());
    }
}
