//! Shortest-path distance fields to goal grids, kept in a pool sized at
//! start-up. Used by the active-deceleration rule (d_x vs d_xx, paper
//! "Alternating Decision-Velocity Control") and by the heuristic macro policy.
//!
//! A field is computed (BFS over the static map, allocation free) when a goal
//! is first acquired; goals without a field fall back to Manhattan distance.

use hr_model::map::{CoarseMap, GridId};

const NO_SLOT: u32 = u32::MAX;

/// Pool of BFS distance fields, one per goal in use.
pub struct GuidanceFields {
    grids: usize,
    fields: Vec<u16>,
    slot_goal: Vec<GridId>,
    slot_refs: Vec<u32>,
    goal_slot: Vec<u32>,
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
        let field = &mut self.fields[s * self.grids..(s + 1) * self.grids];
        map.bfs_distances(goal, field, &mut self.queue);
        self.slot_goal[s] = goal;
        self.slot_refs[s] = 1;
        self.goal_slot[goal as usize] = s as u32;
        true
    }

    /// Drops a reference taken by [`acquire`](Self::acquire). The field stays
    /// cached until its slot is needed.
    pub fn release(&mut self, goal: GridId) {
        let s = self.goal_slot[goal as usize];
        if s != NO_SLOT && self.slot_refs[s as usize] > 0 {
            self.slot_refs[s as usize] -= 1;
        }
    }

    /// Recomputes every cached field (after the static map changed).
    pub fn rebuild(&mut self, map: &CoarseMap) {
        for s in 0..self.capacity() {
            let g = self.slot_goal[s];
            if g != GridId::MAX {
                let field = &mut self.fields[s * self.grids..(s + 1) * self.grids];
                map.bfs_distances(g, field, &mut self.queue);
            }
        }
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
}
