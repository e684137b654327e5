//! Load-time check that every geodesic distance fits a guidance field.
//!
//! Distance fields store one `u16` per grid, `u16::MAX` meaning
//! unreachable, so the longest distance they hold is [`MAX_DISTANCE`]. A
//! maze-like map (a long serpentine aisle) can exceed it; such a map is
//! refused here with the two grids that are too far apart, instead of
//! guiding its AGVs by saturated distances.
//!
//! Per connected component, a double sweep (BFS from any grid to the
//! farthest `a`, from `a` to the farthest `b`) gives a lower bound
//! `d(a, b)` on the diameter; the eccentricity `e` of the grid halfway
//! along that path gives the upper bound `2 e`. On trees, serpentines and
//! open grids both bounds are tight, so only a map whose diameter really is
//! near the limit can be refused without certainty. Three BFS per
//! component: O(grids) at load, never on the real-time path.

use super::grid::{CoarseMap, Dir, GridId, MapError};

/// Longest geodesic distance (grids) a `u16` distance field holds.
pub const MAX_DISTANCE: u32 = u16::MAX as u32 - 1;

/// Ok when every pair of connected grids is at most [`MAX_DISTANCE`] apart.
/// Map sources (files, generators) call it before handing a map out.
pub fn check_distances(map: &CoarseMap) -> Result<(), MapError> {
    let mut sweep = Sweep {
        map,
        dist: vec![u32::MAX; map.len()],
        parent: vec![GridId::MAX; map.len()],
        queue: Vec::with_capacity(map.len()),
    };
    let mut seen = vec![false; map.len()];
    for s in 0..map.len() as GridId {
        if map.is_blocked(s) || seen[s as usize] {
            continue;
        }
        let (a, _) = sweep.farthest(s);
        for &g in &sweep.queue {
            seen[g as usize] = true;
        }
        let (b, lower) = sweep.farthest(a);
        let far = |what: &str| {
            let (ar, ac) = map.row_col(a);
            let (br, bc) = map.row_col(b);
            MapError::Invalid(format!(
                "map {}: grids (row {ar}, col {ac}) and (row {br}, col {bc}) are {lower} grids \
                 apart along free grids{what}; guidance distance fields hold at most \
                 {MAX_DISTANCE} (shorten the longest aisle or split the map)",
                map.name()
            ))
        };
        if lower > MAX_DISTANCE {
            return Err(far(""));
        }
        let mut mid = b;
        for _ in 0..lower / 2 {
            mid = sweep.parent[mid as usize];
        }
        let (_, ecc) = sweep.farthest(mid);
        if 2 * ecc > MAX_DISTANCE {
            return Err(far(&format!(
                ", and distances up to {} cannot be ruled out",
                2 * ecc
            )));
        }
    }
    Ok(())
}

/// BFS scratch over one component at a time.
struct Sweep<'a> {
    map: &'a CoarseMap,
    dist: Vec<u32>,
    parent: Vec<GridId>,
    /// Grids of the last BFS, in visiting order.
    queue: Vec<GridId>,
}

impl Sweep<'_> {
    /// The grid farthest from `from` in its component, and its distance.
    fn farthest(&mut self, from: GridId) -> (GridId, u32) {
        for &g in &self.queue {
            self.dist[g as usize] = u32::MAX;
        }
        self.queue.clear();
        self.dist[from as usize] = 0;
        self.parent[from as usize] = from;
        self.queue.push(from);
        let mut head = 0;
        while let Some(&g) = self.queue.get(head) {
            head += 1;
            for d in Dir::ALL {
                if let Some(n) = self.map.free_neighbor(g, d)
                    && self.dist[n as usize] == u32::MAX
                {
                    self.dist[n as usize] = self.dist[g as usize] + 1;
                    self.parent[n as usize] = g;
                    self.queue.push(n);
                }
            }
        }
        let last = *self.queue.last().expect("the BFS visits its start");
        (last, self.dist[last as usize])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `side` x `side` serpentine: free rows joined alternately at the
    /// right and left ends, one aisle from the top-left to the bottom.
    fn serpentine(side: u32) -> Vec<bool> {
        let mut blocked = vec![false; (side * side) as usize];
        for r in (1..side).step_by(2) {
            let gap = if (r / 2) % 2 == 0 { side - 1 } else { 0 };
            for c in 0..side {
                blocked[(r * side + c) as usize] = c != gap;
            }
        }
        blocked
    }

    #[test]
    fn a_long_serpentine_is_refused_naming_the_limit() {
        let m = CoarseMap::from_blocked("snake", 401, 401, serpentine(401)).unwrap();
        let e = check_distances(&m).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("map snake") && msg.contains("65534"), "{msg}");
        assert!(
            msg.contains("(row 0, col 0)") || msg.contains("(row 400"),
            "{msg}"
        );
    }

    #[test]
    fn a_short_serpentine_and_open_maps_pass() {
        let m = CoarseMap::from_blocked("snake", 101, 101, serpentine(101)).unwrap();
        assert!(check_distances(&m).is_ok());
        let open = CoarseMap::new_free("open", 300, 300).unwrap();
        assert!(check_distances(&open).is_ok());
    }

    #[test]
    fn the_bounds_are_exact_on_a_serpentine() {
        let m = CoarseMap::from_blocked("snake", 21, 21, serpentine(21)).unwrap();
        let mut s = Sweep {
            map: &m,
            dist: vec![u32::MAX; m.len()],
            parent: vec![0; m.len()],
            queue: Vec::new(),
        };
        let (a, _) = s.farthest(0);
        let (_, d) = s.farthest(a);
        // 11 rows of 21 grids plus 10 connectors, minus one.
        assert_eq!(d, 11 * 21 + 10 - 1);
    }
}
