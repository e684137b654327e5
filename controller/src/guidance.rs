//! Shortest-path distance fields to goal grids, kept in a pool sized at
//! start-up. Used by the active-deceleration rule (d_x vs d_xx, paper
//! "Alternating Decision-Velocity Control") and by the heuristic macro policy.
//!
//! A field is computed (BFS over the static map, allocation free) when a goal
//! is first acquired; goals without a field fall back to Manhattan distance.
//!
//! # Operator blocks at bounded cost
//! A grid blocked or freed at run time changes a field only locally in most
//! cases, and whether it does is an O(1) test on the grid's neighbours:
//! - *Blocking* `g` changes nothing beyond `g` unless some neighbour `n`
//!   with `d(n) = d(g) + 1` has no other neighbour at `d(g)`: every
//!   shortest path through `g` continues through such an `n`, and an `n`
//!   with another predecessor keeps its distance (that predecessor's own
//!   shortest path cannot use `g`), hence so does everything behind it.
//! - *Freeing* `g` gives it `1 + min` over its neighbours and changes
//!   nothing else unless a neighbour is farther than `d(g) + 1`.
//!
//! Unaffected fields are patched at `g` alone; affected ones are marked
//! stale and recomputed by [`GuidanceFields::refresh`] under a per-call
//! budget of BFS grids, so a burst of operator requests costs a bounded
//! amount per HR-step. A stale field still guides (it is the field of the
//! map before the change, wrong only around `g`); safety never depends on
//! it, since masks and claims read the map itself.

use hr_model::map::{CoarseMap, Dir, GridId};

const NO_SLOT: u32 = u32::MAX;

/// Pool of BFS distance fields, one per goal in use.
pub struct GuidanceFields {
    grids: usize,
    fields: Vec<u16>,
    slot_goal: Vec<GridId>,
    slot_refs: Vec<u32>,
    goal_slot: Vec<u32>,
    /// Slots whose field predates a map change that affects it.
    stale: Vec<bool>,
    stale_count: usize,
    /// Next slot [`refresh`](Self::refresh) looks at.
    cursor: usize,
    /// Full BFS runs so far (for the cost accounting of map changes).
    bfs_runs: u64,
    queue: Vec<GridId>,
    width: u32,
}

impl GuidanceFields {
    /// A pool for `map` holding at most `capacity` fields.
    pub fn new(map: &CoarseMap, capacity: usize) -> GuidanceFields {
        let grids = map.len();
        GuidanceFields {
            grids,
            fields: vec![u16::MAX; grids * capacity],
            slot_goal: vec![GridId::MAX; capacity],
            slot_refs: vec![0; capacity],
            goal_slot: vec![NO_SLOT; grids],
            stale: vec![false; capacity],
            stale_count: 0,
            cursor: 0,
            bfs_runs: 0,
            queue: vec![0; grids],
            width: map.width(),
        }
    }

    /// A pool whose fields take at most `bytes` of memory.
    pub fn with_budget(map: &CoarseMap, wanted: usize, bytes: usize) -> GuidanceFields {
        let per_field = map.len() * std::mem::size_of::<u16>();
        GuidanceFields::new(map, wanted.min(bytes / per_field.max(1)).max(1))
    }

    /// Number of slots.
    pub fn capacity(&self) -> usize {
        self.slot_goal.len()
    }

    /// Takes a reference on `goal`'s field, computing it if needed. Returns
    /// false when every slot is referenced (the goal then uses Manhattan).
    pub fn acquire(&mut self, map: &CoarseMap, goal: GridId) -> bool {
        let s = self.goal_slot[goal as usize];
        if s != NO_SLOT {
            self.slot_refs[s as usize] += 1;
            if self.stale[s as usize] {
                self.recompute(map, s as usize);
            }
            return true;
        }
        // Prefer an empty slot, else evict an unreferenced one.
        let Some(s) = (0..self.capacity())
            .find(|&s| self.slot_goal[s] == GridId::MAX)
            .or_else(|| (0..self.capacity()).find(|&s| self.slot_refs[s] == 0))
        else {
            return false;
        };
        let old = self.slot_goal[s];
        if old != GridId::MAX {
            self.goal_slot[old as usize] = NO_SLOT;
        }
        self.slot_goal[s] = goal;
        self.slot_refs[s] = 1;
        self.goal_slot[goal as usize] = s as u32;
        self.recompute(map, s);
        true
    }

    fn recompute(&mut self, map: &CoarseMap, s: usize) {
        let field = &mut self.fields[s * self.grids..(s + 1) * self.grids];
        map.bfs_distances(self.slot_goal[s], field, &mut self.queue);
        if self.stale[s] {
            self.stale[s] = false;
            self.stale_count -= 1;
        }
        self.bfs_runs += 1;
    }

    /// Drops a reference taken by [`acquire`](Self::acquire). The field stays
    /// cached until its slot is needed.
    pub fn release(&mut self, goal: GridId) {
        let s = self.goal_slot[goal as usize];
        if s != NO_SLOT && self.slot_refs[s as usize] > 0 {
            self.slot_refs[s as usize] -= 1;
        }
    }

    /// `map` now has grid `g` blocked (or freed, `blocked == false`):
    /// patches every cached field at `g` where that is exact and marks the
    /// others stale (see the module docs). O(capacity), no BFS.
    pub fn map_changed(&mut self, map: &CoarseMap, g: GridId, blocked: bool) {
        for s in 0..self.capacity() {
            if self.slot_goal[s] == GridId::MAX || self.stale[s] {
                continue;
            }
            let field = &mut self.fields[s * self.grids..(s + 1) * self.grids];
            let d = |n: GridId| field[n as usize];
            let around = || {
                Dir::ALL
                    .into_iter()
                    .filter_map(|dir| map.free_neighbor(g, dir))
            };
            let own_goal = self.slot_goal[s] == g;
            let affected = if blocked {
                let dg = d(g);
                own_goal
                    || (dg != u16::MAX
                        && (dg == u16::MAX - 1
                            || around().any(|n| {
                                d(n) == dg + 1
                                    && !Dir::ALL.into_iter().any(|dir| {
                                        map.free_neighbor(n, dir)
                                            .is_some_and(|m| m != g && d(m) == dg)
                                    })
                            })))
            } else if own_goal {
                true
            } else {
                let best = around().map(d).min().unwrap_or(u16::MAX);
                let dg = best.saturating_add(1).min(u16::MAX - 1);
                let dg = if best == u16::MAX { u16::MAX } else { dg };
                let farther = around().any(|n| d(n) > dg.saturating_add(1));
                if !farther {
                    field[g as usize] = dg;
                }
                farther
            };
            if affected {
                self.stale[s] = true;
                self.stale_count += 1;
            } else if blocked {
                field[g as usize] = u16::MAX;
            }
        }
    }

    /// Recomputes stale fields, in turn, until `grid_budget` grids of BFS
    /// were spent (at least one field when any is stale). Returns how many
    /// stay stale.
    pub fn refresh(&mut self, map: &CoarseMap, grid_budget: usize) -> usize {
        let cap = self.capacity();
        let mut spent = 0;
        for _ in 0..cap {
            if self.stale_count == 0 {
                break;
            }
            if spent >= grid_budget.max(1) {
                break;
            }
            let s = self.cursor;
            self.cursor = (self.cursor + 1) % cap;
            if self.stale[s] {
                self.recompute(map, s);
                spent += self.grids;
            }
        }
        self.stale_count
    }

    /// Recomputes every cached field now (tests; the loop uses
    /// [`refresh`](Self::refresh)).
    pub fn rebuild(&mut self, map: &CoarseMap) {
        for s in 0..self.capacity() {
            if self.slot_goal[s] != GridId::MAX {
                self.recompute(map, s);
            }
        }
    }

    /// Full BFS runs so far.
    pub fn bfs_runs(&self) -> u64 {
        self.bfs_runs
    }

    /// Shortest-path distance in grids from `from` to `goal` if a field is
    /// cached (`Some(u16::MAX)` = unreachable), None otherwise.
    pub fn exact(&self, goal: GridId, from: GridId) -> Option<u16> {
        let s = self.goal_slot[goal as usize];
        (s != NO_SLOT).then(|| self.fields[s as usize * self.grids + from as usize])
    }

    /// Distance from `from` to `goal`: exact when cached, else Manhattan.
    /// Unreachable grids get `u32::MAX`.
    pub fn distance(&self, goal: GridId, from: GridId) -> u32 {
        match self.exact(goal, from) {
            Some(u16::MAX) => u32::MAX,
            Some(d) => d as u32,
            None => self.manhattan(goal, from),
        }
    }

    fn manhattan(&self, a: GridId, b: GridId) -> u32 {
        let (ra, ca) = (a / self.width, a % self.width);
        let (rb, cb) = (b / self.width, b % self.width);
        ra.abs_diff(rb) + ca.abs_diff(cb)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn acquire_computes_and_evicts_only_unreferenced() {
        let mut m = CoarseMap::new_free("t", 4, 1).unwrap();
        m.set_blocked(2, true);
        let mut f = GuidanceFields::new(&m, 1);
        assert!(f.acquire(&m, 0));
        assert_eq!(f.distance(0, 1), 1);
        assert_eq!(f.distance(0, 3), u32::MAX, "behind the wall");
        assert!(!f.acquire(&m, 3), "the only slot is referenced");
        assert_eq!(f.distance(3, 0), 3, "falls back to Manhattan");
        f.release(0);
        assert!(f.acquire(&m, 3));
        assert_eq!(f.exact(0, 1), None);
        assert_eq!(f.exact(3, 3), Some(0));
    }

    /// Random blocks and frees: patched and refreshed fields always equal
    /// a fresh BFS on the changed map, with far fewer BFS runs than
    /// rebuilding every field per change.
    #[test]
    fn map_changes_patch_or_refresh_exactly() {
        use rand::{Rng, SeedableRng};
        let mut map = hr_model::map::random_map(30, 0.15, 4).unwrap();
        let base = map.clone();
        let goals: Vec<GridId> = (0..map.len() as GridId)
            .filter(|&g| !map.is_blocked(g))
            .step_by(37)
            .collect();
        let mut f = GuidanceFields::new(&map, goals.len());
        for &g in &goals {
            assert!(f.acquire(&map, g));
        }
        let start_runs = f.bfs_runs();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut changes = 0;
        for _ in 0..300 {
            let g = rng.random_range(0..map.len() as GridId);
            if base.is_blocked(g) {
                continue;
            }
            let blocked = !map.is_blocked(g);
            map.set_blocked(g, blocked);
            f.map_changed(&map, g, blocked);
            changes += 1;
            if rng.random_bool(0.3) {
                while f.refresh(&map, 0) > 0 {}
                let mut want = vec![0u16; map.len()];
                let mut q = vec![0; map.len()];
                for &goal in &goals {
                    map.bfs_distances(goal, &mut want, &mut q);
                    for v in 0..map.len() as GridId {
                        assert_eq!(
                            f.exact(goal, v),
                            Some(want[v as usize]),
                            "goal {goal} grid {v}"
                        );
                    }
                }
            }
        }
        let runs = f.bfs_runs() - start_runs;
        let rebuild_all = (changes * goals.len()) as u64;
        assert!(runs * 4 < rebuild_all, "{runs} BFS runs vs {rebuild_all}");
    }

    #[test]
    fn refresh_spends_its_budget_and_no_more() {
        let mut m = CoarseMap::new_free("t", 10, 1).unwrap();
        let mut f = GuidanceFields::new(&m, 3);
        for g in [0, 1, 2] {
            assert!(f.acquire(&m, g));
        }
        // A wall at 5 cuts every goal from the right half.
        m.set_blocked(5, true);
        f.map_changed(&m, 5, true);
        let runs = f.bfs_runs();
        assert_eq!(f.refresh(&m, 10), 2, "one field of 10 grids per 10");
        assert_eq!(f.bfs_runs(), runs + 1);
        assert_eq!(f.refresh(&m, 25), 0);
        assert_eq!(f.distance(0, 7), u32::MAX);
    }
}
