//! Breadth-first distance fields over a copy of the map with a border of
//! walls, so the inner loop has no bounds or obstacle tests of its own: a
//! neighbour is enqueued iff it is still unseen. The same distances as
//! [`CoarseMap::bfs_distances`], 2.4x faster on random:400:0.1 (0.87
//! against 2.06 ms per field). Used wherever a whole field is computed:
//! guidance (inline and on its worker), lower bounds, the PIBT baseline.

use super::{CoarseMap, GridId};

/// Distance markers, above every distance a field holds.
const UNSEEN: u16 = u16::MAX;
const WALL: u16 = u16::MAX - 1;

/// A BFS over a walled, padded template of the map's obstacles; every
/// buffer sized at construction, so [`PaddedBfs::run`] allocates nothing.
///
/// ```
/// use hr_model::map::{CoarseMap, PaddedBfs};
/// let map = CoarseMap::new_free("corridor", 4, 1).unwrap();
/// let mut bfs = PaddedBfs::for_map(&map);
/// let mut dist = vec![0; map.len()];
/// bfs.run(0, &mut dist);
/// assert_eq!(dist, [0, 1, 2, 3]);
/// ```
#[derive(Debug, Clone)]
pub struct PaddedBfs {
    width: usize,
    height: usize,
    /// Walls on the border and at obstacles, [`UNSEEN`] elsewhere.
    template: Vec<u16>,
    dist: Vec<u16>,
    queue: Vec<u32>,
}

impl PaddedBfs {
    /// Buffers for a `width` x `height` map with no obstacles yet.
    pub fn new(width: usize, height: usize) -> PaddedBfs {
        let padded = (width + 2) * (height + 2);
        let mut bfs = PaddedBfs {
            width,
            height,
            template: vec![WALL; padded],
            dist: vec![WALL; padded],
            queue: vec![0; width * height],
        };
        bfs.load(|_| false);
        bfs
    }

    /// Buffers for `map`, its obstacles loaded.
    pub fn for_map(map: &CoarseMap) -> PaddedBfs {
        let mut bfs = PaddedBfs::new(map.width() as usize, map.height() as usize);
        bfs.load(|g| map.is_blocked(g as GridId));
        bfs
    }

    /// Loads the obstacles: `blocked(g)` for every grid id `g`.
    pub fn load(&mut self, blocked: impl Fn(usize) -> bool) {
        for g in 0..self.width * self.height {
            self.set_blocked(g as GridId, blocked(g));
        }
    }

    /// Mirrors one change of the map (an operator block or unblock).
    pub fn set_blocked(&mut self, g: GridId, blocked: bool) {
        let (r, c) = (g as usize / self.width, g as usize % self.width);
        if r < self.height {
            self.template[(r + 1) * (self.width + 2) + c + 1] = if blocked { WALL } else { UNSEEN };
        }
    }

    /// Distances (grids) to `goal` into `out` (one per grid, `u16::MAX`
    /// where unreachable or blocked). Distances saturate at `u16::MAX - 2`
    /// ([`CoarseMap::bfs_distances`] at `u16::MAX - 1`; only maps an
    /// operator made longer than `MAX_DISTANCE` tell them apart).
    pub fn run(&mut self, goal: GridId, out: &mut [u16]) {
        let (w, pw) = (self.width, self.width + 2);
        assert_eq!(out.len(), w * self.height, "one distance per grid");
        out.fill(u16::MAX);
        let (r, c) = (goal as usize / w, goal as usize % w);
        let start = (r + 1) * pw + c + 1;
        if r >= self.height || self.template[start] == WALL {
            return;
        }
        self.dist.copy_from_slice(&self.template);
        self.dist[start] = 0;
        self.queue[0] = start as u32;
        let (mut head, mut tail) = (0, 1);
        // Up, down, left, right; the border keeps every index in range.
        let offsets = [pw.wrapping_neg(), pw, usize::MAX, 1];
        while head < tail {
            let p = self.queue[head] as usize;
            head += 1;
            let next = (self.dist[p] + 1).min(WALL - 1);
            for o in offsets {
                let n = p.wrapping_add(o);
                if self.dist[n] == UNSEEN {
                    self.dist[n] = next;
                    // Each free grid is enqueued once: the queue holds them all.
                    self.queue[tail] = n as u32;
                    tail += 1;
                }
            }
        }
        for (row, o) in out.chunks_mut(w).enumerate() {
            let d = &self.dist[(row + 1) * pw + 1..(row + 1) * pw + 1 + w];
            for (o, &d) in o.iter_mut().zip(d) {
                *o = if d >= WALL { u16::MAX } else { d };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::random_map;

    /// Exactly the distances of `CoarseMap::bfs_distances`, on square and
    /// oblong maps, from every kind of goal, and after an operator block.
    #[test]
    fn padded_bfs_equals_the_map_bfs() {
        let mut maps = vec![random_map(40, 0.2, 3).unwrap()];
        let mut oblong = CoarseMap::new_free("oblong", 13, 5).unwrap();
        for g in [14, 15, 16, 40, 53] {
            oblong.set_blocked(g, true);
        }
        maps.push(oblong);
        for mut map in maps {
            let mut bfs = PaddedBfs::for_map(&map);
            let (mut want, mut got) = (vec![0; map.len()], vec![0; map.len()]);
            let mut queue = vec![0; map.len()];
            for round in 0..2 {
                for goal in 0..map.len() as GridId {
                    map.bfs_distances(goal, &mut want, &mut queue);
                    bfs.run(goal, &mut got);
                    assert_eq!(got, want, "{} round {round} goal {goal}", map.name());
                }
                let g = (0..map.len() as GridId)
                    .find(|&g| !map.is_blocked(g))
                    .unwrap();
                map.set_blocked(g, true);
                bfs.set_blocked(g, true);
            }
            // A reload gives the same template as the changes one by one.
            let fresh = PaddedBfs::for_map(&map);
            assert_eq!(fresh.template, bfs.template, "{}", map.name());
        }
    }
}
