//! Coarse map M (m x k grids, static obstacles) and the HR-Map M_c view.
//!
//! Flat storage indexed by grid id (`row * width + col`), as in pibt2/lacam3,
//! so every occupancy test is one array read.

use fixedbitset::FixedBitSet;
use shm_types::{HR_RESOLUTION, heading};

/// Index of a coarse grid: `row * width + col`.
pub type GridId = u32;

/// A move direction on the coarse map, in the order of the macro actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Dir {
    /// Row - 1.
    Up = heading::UP,
    /// Col + 1.
    Right = heading::RIGHT,
    /// Row + 1.
    Down = heading::DOWN,
    /// Col - 1.
    Left = heading::LEFT,
}

impl Dir {
    /// All four directions in action order.
    pub const ALL: [Dir; 4] = [Dir::Up, Dir::Right, Dir::Down, Dir::Left];

    /// Parses a wire heading code.
    pub fn from_code(code: u8) -> Option<Dir> {
        Dir::ALL.get(code as usize).copied()
    }
    /// Wire heading code.
    pub fn code(self) -> u8 {
        self as u8
    }
    /// (d_row, d_col) of one step.
    pub fn delta(self) -> (i32, i32) {
        match self {
            Dir::Up => (-1, 0),
            Dir::Right => (0, 1),
            Dir::Down => (1, 0),
            Dir::Left => (0, -1),
        }
    }
    /// The opposite direction.
    pub fn reverse(self) -> Dir {
        Dir::ALL[(self as usize + 2) % 4]
    }
    /// 90 degrees counter-clockwise (the AGV's left).
    pub fn left(self) -> Dir {
        Dir::ALL[(self as usize + 3) % 4]
    }
    /// 90 degrees clockwise (the AGV's right).
    pub fn right(self) -> Dir {
        Dir::ALL[(self as usize + 1) % 4]
    }
}

/// Errors from building or loading a map.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum MapError {
    /// A file could not be read.
    #[error("{file}: cannot read: {reason}")]
    Io {
        /// The file.
        file: String,
        /// The OS error.
        reason: String,
    },
    /// A file has a malformed line.
    #[error("{file}:{line}: {what}")]
    Parse {
        /// The file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong there.
        what: String,
    },
    /// Parameters that cannot make a map.
    #[error("invalid map parameters: {0}")]
    Invalid(String),
}

/// Coarse grid map with static obstacles.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CoarseMap {
    width: u32,
    height: u32,
    /// One bit per grid, set for an obstacle: 1/8 byte per grid keeps a
    /// big site's mask in cache (every per-AGV check reads it at random).
    blocked: FixedBitSet,
    name: String,
}

impl CoarseMap {
    /// A map of `width` x `height` free grids.
    pub fn new_free(name: &str, width: u32, height: u32) -> Result<CoarseMap, MapError> {
        if width == 0 || height == 0 {
            return Err(MapError::Invalid(format!(
                "map {name}: size {width} x {height} has no grid"
            )));
        }
        let cells = (width as u64) * (height as u64);
        if cells > u32::MAX as u64 / 2 {
            return Err(MapError::Invalid(format!(
                "map {name}: {cells} grids is too many"
            )));
        }
        Ok(CoarseMap {
            width,
            height,
            blocked: FixedBitSet::with_capacity(cells as usize),
            name: name.to_string(),
        })
    }

    /// Builds from a row-major obstacle mask.
    pub fn from_blocked(
        name: &str,
        width: u32,
        height: u32,
        blocked: Vec<bool>,
    ) -> Result<CoarseMap, MapError> {
        let mut m = CoarseMap::new_free(name, width, height)?;
        if blocked.len() != m.len() {
            return Err(MapError::Invalid(format!(
                "map {name}: mask has {} entries, expected {}",
                blocked.len(),
                m.len()
            )));
        }
        for (g, &b) in blocked.iter().enumerate() {
            m.set_blocked(g as GridId, b);
        }
        Ok(m)
    }

    /// Name (file stem or generator spec).
    pub fn name(&self) -> &str {
        &self.name
    }
    /// Number of columns k.
    #[inline]
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Number of rows m.
    #[inline]
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Number of grids.
    #[inline]
    pub fn len(&self) -> usize {
        self.blocked.len()
    }
    /// Never true: a map has at least one grid.
    pub fn is_empty(&self) -> bool {
        self.blocked.is_empty()
    }
    /// Grid id of (row, col), or None off the map.
    #[inline]
    pub fn id(&self, row: i32, col: i32) -> Option<GridId> {
        if row < 0 || col < 0 || row >= self.height as i32 || col >= self.width as i32 {
            None
        } else {
            Some(row as u32 * self.width + col as u32)
        }
    }
    /// (row, col) of a grid id.
    #[inline]
    pub fn row_col(&self, g: GridId) -> (i32, i32) {
        ((g / self.width) as i32, (g % self.width) as i32)
    }
    /// True for a static obstacle.
    #[inline]
    pub fn is_blocked(&self, g: GridId) -> bool {
        let g = g as usize;
        assert!(
            g < self.len(),
            "grid {g} is off a map of {} grids",
            self.len()
        );
        self.blocked.contains(g)
    }
    /// Static obstacles among the `len` (at most 64) grids from `g`: bit i
    /// for grid `g + i`, 0 past the map's end.
    #[inline]
    pub fn blocked_bits(&self, g: GridId, len: usize) -> u64 {
        super::bit_span(&self.blocked, g as usize, len)
    }
    /// True for an on-map, obstacle-free grid.
    #[inline]
    pub fn is_free(&self, row: i32, col: i32) -> bool {
        self.id(row, col).is_some_and(|g| !self.is_blocked(g))
    }
    /// Marks or clears a static obstacle.
    pub fn set_blocked(&mut self, g: GridId, blocked: bool) {
        self.blocked.set(g as usize, blocked);
    }
    /// Neighbour of `g` in direction `d`, if on the map.
    #[inline]
    pub fn neighbor(&self, g: GridId, d: Dir) -> Option<GridId> {
        let (r, c) = self.row_col(g);
        let (dr, dc) = d.delta();
        self.id(r + dr, c + dc)
    }
    /// The grid `k` steps from `g` along `d` (obstacles ignored), if on the map.
    #[inline]
    pub fn grid_ahead(&self, g: GridId, d: Dir, k: u32) -> Option<GridId> {
        let (r, c) = self.row_col(g);
        let (dr, dc) = d.delta();
        self.id(r + dr * k as i32, c + dc * k as i32)
    }
    /// The direction from `a` to its 4-neighbour `b` (None if not adjacent).
    pub fn dir_between(&self, a: GridId, b: GridId) -> Option<Dir> {
        Dir::ALL
            .into_iter()
            .find(|&d| self.neighbor(a, d) == Some(b))
    }
    /// Free (on-map, non-obstacle) neighbour of `g` in direction `d`.
    #[inline]
    pub fn free_neighbor(&self, g: GridId, d: Dir) -> Option<GridId> {
        self.neighbor(g, d).filter(|&n| !self.is_blocked(n))
    }
    /// Count of free grids.
    pub fn free_count(&self) -> usize {
        self.len() - self.blocked.count_ones(..)
    }
    /// Row-major obstacle mask, one entry per grid (a copy: for start-up
    /// and file headers).
    pub fn blocked_mask(&self) -> Vec<bool> {
        (0..self.len() as GridId)
            .map(|g| self.is_blocked(g))
            .collect()
    }
    /// The HR view with resolution c = [`HR_RESOLUTION`].
    pub fn hr(&self) -> HrView<'_> {
        HrView { map: self }
    }

    /// BFS distances (in grids) from `goal` over free grids into `out`
    /// (`u16::MAX` = unreachable). `queue` is scratch of at least `len()`.
    /// Allocation free, so it may run on the real-time thread. Maps are
    /// checked at load to keep distances within
    /// `MAX_DISTANCE` (`diameter.rs`); should an operator's blocks
    /// lengthen them beyond it, they saturate there (every grid is still
    /// visited once, so the queue cannot overrun).
    pub fn bfs_distances(&self, goal: GridId, out: &mut [u16], queue: &mut [GridId]) {
        out.fill(u16::MAX);
        if self.is_blocked(goal) {
            return;
        }
        let (mut head, mut tail) = (0usize, 0usize);
        out[goal as usize] = 0;
        queue[tail] = goal;
        tail += 1;
        while head < tail {
            let g = queue[head];
            head += 1;
            let next = out[g as usize].saturating_add(1).min(u16::MAX - 1);
            for d in Dir::ALL {
                if let Some(n) = self.free_neighbor(g, d)
                    && out[n as usize] == u16::MAX
                {
                    out[n as usize] = next;
                    queue[tail] = n;
                    tail += 1;
                }
            }
        }
    }

    /// Connected-component label of every grid (`u32::MAX` for obstacles).
    pub fn components(&self) -> Vec<u32> {
        let mut label = vec![u32::MAX; self.len()];
        let mut stack = Vec::new();
        let mut next = 0;
        for s in 0..self.len() as u32 {
            if self.is_blocked(s) || label[s as usize] != u32::MAX {
                continue;
            }
            label[s as usize] = next;
            stack.push(s);
            while let Some(g) = stack.pop() {
                for d in Dir::ALL {
                    if let Some(n) = self.free_neighbor(g, d)
                        && label[n as usize] == u32::MAX
                    {
                        label[n as usize] = next;
                        stack.push(n);
                    }
                }
            }
            next += 1;
        }
        label
    }
}

/// HR-Map M_c: the same network seen as (m c) x (k c) cells.
#[derive(Debug, Clone, Copy)]
pub struct HrView<'a> {
    map: &'a CoarseMap,
}

impl HrView<'_> {
    /// Cells per grid side.
    pub const C: i32 = HR_RESOLUTION;

    /// Width in cells.
    pub fn width_cells(&self) -> i32 {
        self.map.width as i32 * Self::C
    }
    /// Height in cells.
    pub fn height_cells(&self) -> i32 {
        self.map.height as i32 * Self::C
    }
    /// Cell coordinates (x, y) of the center of grid `g`.
    pub fn center_of(&self, g: GridId) -> (i32, i32) {
        let (r, c) = self.map.row_col(g);
        (c * Self::C + Self::C / 2, r * Self::C + Self::C / 2)
    }
    /// Grid whose center is exactly at cell (x, y), if any.
    pub fn grid_at_center(&self, x: i32, y: i32) -> Option<GridId> {
        let h = Self::C / 2;
        if (x - h).rem_euclid(Self::C) != 0 || (y - h).rem_euclid(Self::C) != 0 {
            return None;
        }
        self.map
            .id((y - h).div_euclid(Self::C), (x - h).div_euclid(Self::C))
    }
    /// True when (x, y) lies inside the map's cell range.
    pub fn contains(&self, x: i32, y: i32) -> bool {
        x >= 0 && y >= 0 && x < self.width_cells() && y < self.height_cells()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_and_neighbors() {
        let m = CoarseMap::new_free("t", 4, 3).unwrap();
        assert_eq!(m.id(2, 3), Some(11));
        assert_eq!(m.id(3, 0), None);
        assert_eq!(m.row_col(6), (1, 2));
        assert_eq!(m.neighbor(0, Dir::Up), None);
        assert_eq!(m.neighbor(0, Dir::Right), Some(1));
        assert_eq!(m.neighbor(0, Dir::Down), Some(4));
        assert_eq!(Dir::Up.left(), Dir::Left);
        assert_eq!(Dir::Up.right(), Dir::Right);
        assert_eq!(Dir::Left.reverse(), Dir::Right);
    }

    #[test]
    fn hr_centers_round_trip() {
        let m = CoarseMap::new_free("t", 5, 5).unwrap();
        let hr = m.hr();
        for g in 0..25 {
            let (x, y) = hr.center_of(g);
            assert_eq!(hr.grid_at_center(x, y), Some(g));
        }
        assert_eq!(hr.grid_at_center(10, 5), None);
    }

    #[test]
    fn bfs_goes_around_obstacles() {
        // . # .
        // . # .
        // . . .
        let mut m = CoarseMap::new_free("t", 3, 3).unwrap();
        m.set_blocked(1, true);
        m.set_blocked(4, true);
        let mut d = vec![0; 9];
        let mut q = vec![0; 9];
        m.bfs_distances(0, &mut d, &mut q);
        assert_eq!(d[2], 6);
        assert_eq!(d[1], u16::MAX);
        assert_eq!(m.components()[1], u32::MAX);
    }

    #[test]
    fn zero_size_is_rejected() {
        assert!(matches!(
            CoarseMap::new_free("z", 0, 3),
            Err(MapError::Invalid(_))
        ));
    }
}
