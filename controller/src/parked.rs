//! Vehicles parked for good become walls for routing (not in the paper:
//! what a fleet with a broken vehicle in an aisle needs).
//!
//! Safety never needs this: a held AGV keeps its claims and nobody is
//! granted them. Routing does. The guidance fields are shortest paths on
//! the map, so an AGV whose best way runs through a parked vehicle waits
//! beside it, and a knot ([`crate::untangle`]) finds the way round only
//! inside its region. `agv-sim/tests/parked.rs` had one: an AGV 2 grids
//! from its goal behind a parked AGV's granted run, the way round some 16
//! grids long.
//!
//! An AGV held on its own account for [`PARKED_AFTER`] HR-steps (faulted,
//! a lost driver's, an invalid state, paused or out of service by an
//! operator) has its claimed grids blocked on the routing map. The
//! guidance fields and the guide paths then route around them, as around
//! an operator's maintenance block
//! ([`crate::guidance::GuidanceFields::map_changed`]). Once it is under
//! control again they are freed. Three exceptions:
//! - Grids that are another AGV's goal stay open, since a field to a
//!   blocked goal reaches nobody; a goal set later on a walled grid frees
//!   it.
//! - Fleet-wide holds do not count: walling a whole paused fleet would
//!   recompute every field for nothing.
//! - Fault spells of the paper's OHSMD setting (20-100 HR-steps) end
//!   before [`PARKED_AFTER`].
//!
//! Cost: O(n) per step for the clocks. Walling or freeing a grid costs
//! O(field slots), for at most [`CHANGES_PER_STEP`] AGVs per step, and the
//! fields it makes stale are recomputed within the step's refresh budget.

use crate::claims::ClaimTable;
use hr_model::map::{CoarseMap, GridId};
use shm_types::NONE_ID;

/// HR-steps an AGV must be held on its own account before its grids are
/// walled (20 s at 100 ms HR-steps).
pub const PARKED_AFTER: u64 = 200;

/// AGVs walled or freed per HR-step, at most.
pub const CHANGES_PER_STEP: usize = 4;

/// Grids walled per AGV, at most: its stopping span and granted runs
/// (the rest of a longer claim stays open to routing, never to claims).
pub const WALL_GRIDS: usize = 16;

const NOT_HELD: u64 = u64::MAX;

/// The routing map (the operator's map plus parked AGVs' walls) and who
/// walled what.
#[derive(Debug, Clone)]
pub struct ParkedWalls {
    routing: CoarseMap,
    /// Per AGV: the HR-step it was first held on its own account.
    held_since: Vec<u64>,
    /// Per AGV: whether it is walled (its grids may be none).
    walled: Vec<bool>,
    walls: Vec<heapless::Vec<GridId, WALL_GRIDS>>,
    /// Per grid: the AGV walling it.
    owner: Vec<u32>,
    /// Per AGV its goal, per grid how many AGVs have it as goal.
    goal: Vec<GridId>,
    goals_at: Vec<u32>,
    /// AGVs due to be walled this step (scratch).
    due: heapless::Vec<u32, CHANGES_PER_STEP>,
}

impl ParkedWalls {
    /// No walls, on `map` (the operator's map), for `agents` AGVs.
    pub fn new(map: &CoarseMap, agents: usize) -> ParkedWalls {
        ParkedWalls {
            routing: map.clone(),
            held_since: vec![NOT_HELD; agents],
            walled: vec![false; agents],
            walls: vec![heapless::Vec::new(); agents],
            owner: vec![NONE_ID; map.len()],
            goal: vec![NONE_ID; agents],
            goals_at: vec![0; map.len()],
            due: heapless::Vec::new(),
        }
    }

    /// The operator's map with the walls blocked: what routing plans on.
    pub fn routing(&self) -> &CoarseMap {
        &self.routing
    }

    /// Whether `g` is walled by a parked AGV.
    pub fn is_walled(&self, g: GridId) -> bool {
        self.owner.get(g as usize).is_some_and(|&o| o != NONE_ID)
    }

    /// The operator blocked or freed `g`; returns whether the routing map
    /// changed (not under a wall, which stays blocked).
    pub fn operator_changed(&mut self, g: GridId, blocked: bool) -> bool {
        if self.is_walled(g) || self.routing.is_blocked(g) == blocked {
            return false;
        }
        self.routing.set_blocked(g, blocked);
        true
    }

    /// AGV `agv` has goal `goal` now (`NONE_ID`: none). A goal on a walled
    /// grid frees it: `change(routing, g, false)` is called for it.
    pub fn goal_changed(
        &mut self,
        agv: usize,
        goal: GridId,
        map: &CoarseMap,
        mut change: impl FnMut(&CoarseMap, GridId, bool),
    ) {
        let old = std::mem::replace(&mut self.goal[agv], goal);
        if old != NONE_ID {
            self.goals_at[old as usize] -= 1;
        }
        if goal == NONE_ID {
            return;
        }
        self.goals_at[goal as usize] += 1;
        let o = self.owner[goal as usize];
        if o != NONE_ID && o as usize != agv {
            self.walls[o as usize].retain(|&g| g != goal);
            self.free(goal, map, &mut change);
        }
    }

    /// One HR-step's clocks, walls and their removal. `held(i)`: AGV i is
    /// held on its own account. `claims`: this step's claims. `change(
    /// routing, g, blocked)` is called for every grid whose routing state
    /// changed, after the change.
    pub fn update(
        &mut self,
        t: u64,
        held: impl Fn(usize) -> bool,
        claims: &ClaimTable,
        map: &CoarseMap,
        mut change: impl FnMut(&CoarseMap, GridId, bool),
    ) {
        let mut budget = CHANGES_PER_STEP;
        self.due.clear();
        for i in 0..self.held_since.len() {
            if !held(i) {
                self.held_since[i] = NOT_HELD;
                if self.walled[i] && budget > 0 {
                    budget -= 1;
                    self.unwall(i, map, &mut change);
                }
                continue;
            }
            if self.held_since[i] == NOT_HELD {
                self.held_since[i] = t;
            }
            if !self.walled[i]
                && t.saturating_sub(self.held_since[i]) >= PARKED_AFTER
                && self.due.len() < budget
            {
                let _ = self.due.push(i as u32);
            }
        }
        if self.due.is_empty() {
            return;
        }
        // One pass over the step's claims for every AGV due.
        for &g in claims.claimed() {
            let o = claims.owner(g);
            if !self.due.contains(&o) {
                continue;
            }
            let i = o as usize;
            let others_goal = self.goals_at[g as usize] > u32::from(self.goal[i] == g);
            if others_goal || self.routing.is_blocked(g) || self.walls[i].is_full() {
                continue;
            }
            let _ = self.walls[i].push(g);
            self.owner[g as usize] = o;
            self.routing.set_blocked(g, true);
            change(&self.routing, g, true);
        }
        for k in 0..self.due.len() {
            self.walled[self.due[k] as usize] = true;
        }
    }

    fn unwall(
        &mut self,
        i: usize,
        map: &CoarseMap,
        change: &mut impl FnMut(&CoarseMap, GridId, bool),
    ) {
        self.walled[i] = false;
        while let Some(g) = self.walls[i].pop() {
            self.free(g, map, change);
        }
    }

    /// Takes the wall off `g`; routing frees it unless the operator
    /// blocked it meanwhile.
    fn free(
        &mut self,
        g: GridId,
        map: &CoarseMap,
        change: &mut impl FnMut(&CoarseMap, GridId, bool),
    ) {
        self.owner[g as usize] = NONE_ID;
        if !map.is_blocked(g) {
            self.routing.set_blocked(g, false);
            change(&self.routing, g, false);
        }
    }

    /// Grids walled for `agv`.
    pub fn walls(&self, agv: usize) -> &[GridId] {
        self.walls.get(agv).map_or(&[], |w| w.as_slice())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Walls on a line of `len` grids, AGV i claiming `claimed[i]`, and
    /// every routing change logged.
    struct Line {
        w: ParkedWalls,
        claims: ClaimTable,
        map: CoarseMap,
        log: Vec<(GridId, bool)>,
        t: u64,
    }

    impl Line {
        fn new(len: u32, claimed: &[&[GridId]]) -> Line {
            let map = CoarseMap::new_free("line", len, 1).unwrap();
            let mut claims = ClaimTable::new(&map, claimed.len());
            for (i, gs) in claimed.iter().enumerate() {
                gs.iter().for_each(|&g| claims.claim(g, i as u32));
            }
            let w = ParkedWalls::new(&map, claimed.len());
            let log = Vec::new();
            Line {
                w,
                claims,
                map,
                log,
                t: 0,
            }
        }
        /// `steps` HR-steps with `held` AGVs held; the log of the last.
        fn run(&mut self, steps: u64, held: &[bool]) -> Vec<(GridId, bool)> {
            for _ in 0..steps {
                self.log.clear();
                let log = &mut self.log;
                let held = |i| held[i];
                let claims = &self.claims;
                self.w
                    .update(self.t, held, claims, &self.map, |_, g, b| log.push((g, b)));
                self.t += 1;
            }
            self.log.clone()
        }
        fn goal(&mut self, agv: usize, goal: GridId) -> Vec<(GridId, bool)> {
            let mut log = Vec::new();
            self.w
                .goal_changed(agv, goal, &self.map, |_, g, b| log.push((g, b)));
            log
        }
    }

    const FIRST_HELD: [bool; 3] = [true, false, false];
    const NONE_HELD: [bool; 3] = [false; 3];

    #[test]
    fn a_long_held_agv_is_walled_and_freed_when_back() {
        let mut line = Line::new(8, &[&[2, 3], &[6], &[]]);
        assert!(line.run(PARKED_AFTER, &FIRST_HELD).is_empty());
        assert_eq!(line.run(1, &FIRST_HELD), [(2, true), (3, true)]);
        assert!(line.w.routing().is_blocked(2) && line.w.routing().is_blocked(3));
        assert!(!line.w.routing().is_blocked(6), "AGV 1 is not held");
        assert_eq!(line.run(1, &NONE_HELD), [(3, false), (2, false)]);
        assert!(!line.w.routing().is_blocked(2) && !line.w.is_walled(3));
    }

    #[test]
    fn others_goals_stay_open_and_a_new_goal_frees_its_grid() {
        let mut line = Line::new(8, &[&[2, 3], &[6], &[]]);
        line.goal(1, 2);
        // AGV 0's own goal under it is walled all the same.
        line.goal(0, 3);
        assert_eq!(line.run(PARKED_AFTER + 1, &FIRST_HELD), [(3, true)]);
        assert_eq!(line.goal(2, 3), [(3, false)]);
        assert!(line.w.walls(0).is_empty() && !line.w.routing().is_blocked(3));
    }

    #[test]
    fn an_operator_block_outlives_a_wall_and_a_wall_an_unblock() {
        let mut line = Line::new(8, &[&[2, 3], &[6], &[]]);
        line.run(PARKED_AFTER + 1, &FIRST_HELD);
        line.map.set_blocked(2, true);
        assert!(!line.w.operator_changed(2, true), "blocked by the wall");
        line.map.set_blocked(3, true);
        line.map.set_blocked(3, false);
        assert!(!line.w.operator_changed(3, false), "the wall stays");
        assert!(line.w.routing().is_blocked(3));
        assert_eq!(line.run(1, &NONE_HELD), [(3, false)], "2 is the operator's");
        assert!(line.w.routing().is_blocked(2));
    }

    #[test]
    fn at_most_a_few_agvs_change_per_step() {
        let agents = 2 * CHANGES_PER_STEP;
        let claimed: Vec<[GridId; 1]> = (0..agents as GridId).map(|g| [g]).collect();
        let claimed: Vec<&[GridId]> = claimed.iter().map(|c| c.as_slice()).collect();
        let mut line = Line::new(16, &claimed);
        let held = vec![true; agents];
        assert_eq!(line.run(PARKED_AFTER + 1, &held).len(), CHANGES_PER_STEP);
        assert_eq!(line.run(1, &held).len(), CHANGES_PER_STEP);
        assert!((0..agents as GridId).all(|g| line.w.is_walled(g)));
        assert_eq!(line.run(1, &vec![false; agents]).len(), CHANGES_PER_STEP);
    }
}
