//! Obstacle counts of the priority windows (paper, "AGV Scheduling
//! Priority", (b) obstacle awareness and (c) local flexibility): for each
//! AGV, the occupied grids (static obstacles, operator blocks, off-map,
//! claimed grids) in the (2r+1)^2 windows of [`RADII`] around it.
//!
//! The occupancy grid is kept as one bit per grid, rows padded by the
//! outer radius with set bits (off-map counts as occupied). Each HR-step
//! sets the bits of the claimed grids and clears last step's, so the cost
//! is O(claimed grids), never O(map area); a window is 11 unaligned word
//! reads and table lookups, all five radii at once. The map's bits take
//! 1/8 byte per grid and stay in cache where a byte grid would not.
//!
//! A *summed-area table* rebuilt from scratch every HR-step (O(map area))
//! is kept as [`Counting::Table`]: the reference the bits are tested
//! against, tests and decisions alike.

use crate::claims::ClaimTable;
use hr_model::map::{CoarseMap, GridId};

/// Half-widths of the windows the priority compares, outermost (the
/// observation window, b = 11) first.
pub const RADII: [i32; 5] = [5, 4, 3, 2, 1];
/// Grids in the outermost window (b = 11).
pub const WINDOW_GRIDS: usize = 121;
const OUTER: i32 = RADII[0];
/// Bits of a window row.
const SIDE: u32 = 2 * OUTER as u32 + 1;

/// How the counts are made (the same counts either way).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Counting {
    /// Bit grid updated at the claimed grids: O(claims) per HR-step.
    #[default]
    Bits,
    /// Summed-area table rebuilt every HR-step: O(map area), the
    /// from-scratch reference.
    Table,
}

/// Occupied-grid counts per radius of [`RADII`], outermost first.
pub type WindowCounts = [u32; RADII.len()];

/// The counter of a controller, sized at start-up.
pub struct Occupancy {
    way: Way,
}

enum Way {
    Bits(BitGrid),
    Table(SummedArea),
}

impl Occupancy {
    /// Counting on `map` for the claims of `claims` (its capacity sizes
    /// the bookkeeping).
    pub fn new(map: &CoarseMap, claims: &ClaimTable, counting: Counting) -> Occupancy {
        let way = match counting {
            Counting::Bits => Way::Bits(BitGrid::new(map, claims.capacity())),
            Counting::Table => Way::Table(SummedArea::new(map)),
        };
        Occupancy { way }
    }

    /// Whether the summed-area table is in use.
    pub fn uses_table(&self) -> bool {
        matches!(self.way, Way::Table(_))
    }

    /// Takes this HR-step's claims.
    pub fn prepare(&mut self, map: &CoarseMap, claims: &ClaimTable) {
        match &mut self.way {
            Way::Bits(b) => b.mark(map, claims.claimed()),
            Way::Table(t) => t.build(map, claims.claimed()),
        }
    }

    /// An operator blocked or freed `g` (between steps).
    pub fn map_changed(&mut self, g: GridId, blocked: bool) {
        if let Way::Bits(b) = &mut self.way {
            b.set(g, blocked);
        }
    }

    /// Counts around (row, col), the center grid itself excluded.
    pub fn counts(&self, row: i32, col: i32) -> WindowCounts {
        match &self.way {
            Way::Bits(b) => b.window(row, col),
            Way::Table(t) => RADII.map(|r| t.window_count(row, col, r)),
        }
    }
}

/// One bit per grid, padded by [`OUTER`] set bits on every side.
struct BitGrid {
    w: usize,
    /// Bytes per padded row.
    stride: usize,
    bits: Vec<u8>,
    /// Grids whose bits this step's claims set (cleared at the next).
    marked: Vec<GridId>,
}

impl BitGrid {
    fn new(map: &CoarseMap, claims: usize) -> BitGrid {
        let (w, h) = (map.width() as usize, map.height() as usize);
        let pad = OUTER as usize;
        let stride = (w + 2 * pad).div_ceil(8);
        // 8 bytes of slack: a window row is read as one unaligned u64.
        let mut bits = vec![0xff; stride * (h + 2 * pad) + 8];
        for r in 0..h {
            for c in 0..w {
                let (byte, bit) = Self::at(stride, r, c);
                if !map.is_blocked((r * w + c) as GridId) {
                    bits[byte] &= !(1 << bit);
                }
            }
        }
        BitGrid {
            w,
            stride,
            bits,
            marked: Vec::with_capacity(claims),
        }
    }

    /// Byte and bit of map grid (r, c).
    fn at(stride: usize, r: usize, c: usize) -> (usize, u32) {
        let (pr, pc) = (r + OUTER as usize, c + OUTER as usize);
        (pr * stride + pc / 8, (pc % 8) as u32)
    }

    fn set(&mut self, g: GridId, on: bool) {
        let g = g as usize;
        let (byte, bit) = Self::at(self.stride, g / self.w, g % self.w);
        if on {
            self.bits[byte] |= 1 << bit;
        } else {
            self.bits[byte] &= !(1 << bit);
        }
    }

    fn mark(&mut self, map: &CoarseMap, claimed: &[GridId]) {
        let mut marked = std::mem::take(&mut self.marked);
        for &g in &marked {
            self.set(g, map.is_blocked(g));
        }
        marked.clear();
        for &g in claimed {
            self.set(g, true);
            // Claims are bounded by the table's capacity, which sized this.
            if marked.len() < marked.capacity() {
                marked.push(g);
            }
        }
        self.marked = marked;
    }

    fn window(&self, row: i32, col: i32) -> WindowCounts {
        // Padded row `row` is map row row - OUTER; padded column `col` is
        // the window's first column.
        let mut packed = 0u64;
        for (k, keep) in ROW_KEEPS.iter().enumerate() {
            let first = (row as usize + k) * self.stride * 8 + col as usize;
            let word: [u8; 8] = self.bits[first / 8..first / 8 + 8]
                .try_into()
                .expect("8 bytes");
            let mut line = (u64::from_le_bytes(word) >> (first % 8)) & ((1 << SIDE) - 1);
            if k == OUTER as usize {
                line &= !(1 << OUTER); // the center grid itself
            }
            packed += LINE_COUNTS[line as usize] & keep;
        }
        std::array::from_fn(|i| (packed >> (8 * i) & 0xff) as u32)
    }
}

/// Per 11-bit window row: its occupied grids inside each radius's columns,
/// one byte per radius of [`RADII`] (a sum of 11 rows stays below 256).
const LINE_COUNTS: [u64; 1 << SIDE] = line_counts();
/// Per window row: the bytes of the radii that reach it.
const ROW_KEEPS: [u64; SIDE as usize] = row_keeps();

const fn line_counts() -> [u64; 1 << SIDE] {
    let mut t = [0u64; 1 << SIDE];
    let mut line = 0;
    while line < t.len() {
        let mut i = 0;
        while i < RADII.len() {
            let r = RADII[i];
            let mask = ((1u64 << (2 * r + 1)) - 1) << (OUTER - r);
            t[line] |= ((line as u64 & mask).count_ones() as u64) << (8 * i);
            i += 1;
        }
        line += 1;
    }
    t
}

const fn row_keeps() -> [u64; SIDE as usize] {
    let mut t = [0u64; SIDE as usize];
    let mut k = 0;
    while k < t.len() {
        let dr = (k as i32 - OUTER).unsigned_abs();
        let mut i = 0;
        while i < RADII.len() {
            if dr <= RADII[i] as u32 {
                t[k] |= 0xff << (8 * i);
            }
            i += 1;
        }
        k += 1;
    }
    t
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
        for (g, o) in self.occ.iter_mut().enumerate() {
            *o = map.is_blocked(g as GridId) as u8;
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
    use shm_types::NONE_ID;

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

    /// Random maps (odd and byte-aligned widths), claim sets changing every
    /// "step" and operator blocks between steps: bits, table and brute
    /// force agree at every grid.
    #[test]
    fn bits_table_and_brute_force_agree() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for (seed, side) in [(0, 23), (1, 16), (2, 6), (3, 41)] {
            let mut map = hr_model::map::random_map(side, 0.2, seed).unwrap();
            let agents = 40;
            let mut claims = ClaimTable::new(&map, agents);
            let mut bits = Occupancy::new(&map, &claims, Counting::Bits);
            let mut table = Occupancy::new(&map, &claims, Counting::Table);
            assert!(table.uses_table() && !bits.uses_table());
            for _ in 0..20 {
                let g = rng.random_range(0..map.len() as GridId);
                let blocked = !map.is_blocked(g);
                map.set_blocked(g, blocked);
                bits.map_changed(g, blocked);
                claims.clear();
                for agv in 0..agents as u32 {
                    let g = rng.random_range(0..map.len() as GridId);
                    if !map.is_blocked(g) && claims.owner(g) == NONE_ID {
                        claims.claim(g, agv);
                    }
                }
                bits.prepare(&map, &claims);
                table.prepare(&map, &claims);
                for g in 0..map.len() as GridId {
                    let (r, c) = map.row_col(g);
                    let want = brute(&map, &claims, r, c);
                    assert_eq!(table.counts(r, c), want, "table at {g}");
                    assert_eq!(bits.counts(r, c), want, "bits at {g}");
                }
            }
        }
    }
}
