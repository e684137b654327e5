//! Goals in dead ends, filled deepest first (not in the paper; what a bay
//! of stations needs). A dead end is a tree of grids hanging off the map's
//! 2-core (what is left after peeling grids with one free neighbour until
//! none is left). An AGV whose goal lies on the way to a deeper goal of
//! another AGV that is not home yet would, once on its goal, close the way
//! in for good: priority inheritance can push it deeper but never past the
//! other. Such an AGV is *deferred*: it may not move deeper along the way
//! to its goal nor below it, it leaves it towards the core, and it waits
//! outside with the lowest priority until every deeper goal on its way is
//! reached. The dead end's mouth (the core grid it hangs off) is on the
//! way too: an AGV whose goal is the mouth of a one-grid pocket that is
//! another's goal was pushed into the pocket and shuttled there (seen on
//! random-32-32-20 with 200 AGVs: makespan 1,599, 998 with the mouth).
//!
//! Built once from the base map (operator blocks do not reshape dead ends:
//! a blocked grid is only an obstacle inside one). Flat arrays by grid id:
//! parent towards the core, depth, Euler-tour interval (so "g is on the way
//! to G" is two comparisons), and per grid the AGVs not home whose goal lies
//! strictly deeper below it. An AGV's count changes only when it reaches or
//! leaves its goal or gets a new one, at O(depth) each; reads are O(1).
//! Components that are trees as a whole (no core: a bare corridor) have no
//! inside and outside, and are left out.

use hr_model::map::{CoarseMap, Dir, GridId};
use shm_types::NONE_ID;

/// Dead ends of one map and the goals pending in them.
pub struct DeadEnds {
    /// Neighbour towards the core per grid; [`NONE_ID`] in the core, on
    /// obstacles and in tree components.
    parent: Vec<GridId>,
    /// Grids to the core (0 in the core).
    depth: Vec<u32>,
    /// Euler-tour entry and exit of each dead-end grid.
    tin: Vec<u32>,
    tout: Vec<u32>,
    /// AGVs not home whose goal lies strictly below each grid.
    pending_below: Vec<u32>,
    /// The goal each AGV was last tracked with, inside a dead end or not
    /// ([`NONE_ID`]: none): the O(1) case reads only this per-AGV entry,
    /// not the map-wide `parent` (at 10,000 AGVs on 400 x 400 grids, a
    /// cache miss per AGV and HR-step).
    tracked: Vec<GridId>,
}

impl DeadEnds {
    /// Dead ends of `map` for a fleet of `agents`.
    pub fn new(map: &CoarseMap, agents: usize) -> DeadEnds {
        let n = map.len();
        let neighbors = |g: GridId| {
            Dir::ALL
                .into_iter()
                .filter_map(move |d| map.free_neighbor(g, d))
        };
        let mut degree: Vec<u32> = (0..n as GridId)
            .map(|g| match map.is_blocked(g) {
                true => 0,
                false => neighbors(g).count() as u32,
            })
            .collect();
        let mut parent = vec![NONE_ID; n];
        let mut peeled = vec![false; n];
        let mut order = Vec::new();
        let mut queue: Vec<GridId> = (0..n as GridId)
            .filter(|&g| !map.is_blocked(g) && degree[g as usize] <= 1)
            .collect();
        while let Some(v) = queue.pop() {
            if peeled[v as usize] {
                continue;
            }
            peeled[v as usize] = true;
            order.push(v);
            if let Some(u) = neighbors(v).find(|&u| !peeled[u as usize]) {
                parent[v as usize] = u;
                degree[u as usize] -= 1;
                if degree[u as usize] == 1 {
                    queue.push(u);
                }
            }
        }
        // A peeled grid without a parent is the last grid of a tree
        // component: clear that whole component (parents are peeled after
        // their children, so walk the order backwards).
        let mut treeless = vec![false; n];
        for &v in order.iter().rev() {
            let p = parent[v as usize];
            treeless[v as usize] = p == NONE_ID || treeless[p as usize];
        }
        let mut depth = vec![0u32; n];
        for &v in order.iter().rev() {
            if treeless[v as usize] {
                parent[v as usize] = NONE_ID;
            } else {
                let p = parent[v as usize];
                depth[v as usize] = depth[p as usize] + 1;
            }
        }
        // Euler tour over the children lists (compressed rows by parent).
        let mut start = vec![0u32; n + 1];
        for &v in &order {
            if parent[v as usize] != NONE_ID {
                start[parent[v as usize] as usize + 1] += 1;
            }
        }
        for g in 0..n {
            start[g + 1] += start[g];
        }
        let mut fill = start.clone();
        let mut children = vec![NONE_ID; start[n] as usize];
        for &v in &order {
            let p = parent[v as usize];
            if p != NONE_ID {
                children[fill[p as usize] as usize] = v;
                fill[p as usize] += 1;
            }
        }
        let (mut tin, mut tout) = (vec![0u32; n], vec![0u32; n]);
        let mut clock = 0u32;
        let mut stack: Vec<(GridId, u32)> = Vec::new();
        for root in 0..n as GridId {
            // Roots of dead ends: core grids with children.
            if parent[root as usize] != NONE_ID || start[root as usize] == start[root as usize + 1]
            {
                continue;
            }
            stack.push((root, start[root as usize]));
            tin[root as usize] = clock;
            clock += 1;
            while let Some(&mut (v, ref mut next)) = stack.last_mut() {
                if *next < start[v as usize + 1] {
                    let c = children[*next as usize];
                    *next += 1;
                    tin[c as usize] = clock;
                    clock += 1;
                    stack.push((c, start[c as usize]));
                } else {
                    tout[v as usize] = clock;
                    stack.pop();
                }
            }
        }
        DeadEnds {
            parent,
            depth,
            tin,
            tout,
            pending_below: vec![0; n],
            tracked: vec![NONE_ID; agents],
        }
    }

    /// Whether `g` lies in a dead end.
    pub fn inside(&self, g: GridId) -> bool {
        self.parent[g as usize] != NONE_ID
    }

    /// The neighbour of dead-end grid `g` towards the core.
    pub fn outward(&self, g: GridId) -> Option<GridId> {
        let p = self.parent[g as usize];
        (p != NONE_ID).then_some(p)
    }

    /// Whether `g` is on the way from the core to dead-end grid `goal`
    /// (`goal` itself and its dead-end ancestors; the core root too).
    fn on_way_to(&self, g: GridId, goal: GridId) -> bool {
        let (g, goal) = (g as usize, goal as usize);
        self.tin[g] <= self.tin[goal] && self.tout[goal] <= self.tout[g] && self.tout[g] > 0
    }

    /// Counts `agv` as not home, heading for `goal` ([`NONE_ID`]: home or
    /// without a goal). O(depth) when it changes, O(1) otherwise.
    pub fn track(&mut self, agv: u32, goal: GridId) {
        let was = std::mem::replace(&mut self.tracked[agv as usize], goal);
        if was != goal {
            // A goal outside every dead end has no parent: nothing counts.
            self.walk_up(was, |c| *c -= 1);
            self.walk_up(goal, |c| *c += 1);
        }
    }

    fn walk_up(&mut self, goal: GridId, f: impl Fn(&mut u32)) {
        if goal == NONE_ID {
            return;
        }
        let mut g = self.parent[goal as usize];
        while g != NONE_ID {
            f(&mut self.pending_below[g as usize]);
            g = self.parent[g as usize];
        }
    }

    /// Whether an AGV heading for `goal` is deferred: another AGV not home
    /// has a goal strictly below it (`goal` in a dead end or at its mouth).
    pub fn deferred(&self, goal: GridId) -> bool {
        goal != NONE_ID && self.pending_below[goal as usize] > 0
    }

    /// Whether an AGV heading for `goal` may not move from `from` to its
    /// neighbour `to`: it is deferred and the move is [`closed`](Self::closed).
    pub fn bars(&self, goal: GridId, from: GridId, to: GridId) -> bool {
        self.deferred(goal) && self.closed(goal, from, to)
    }

    /// Whether a deferred AGV heading for `goal` may not move from `from`
    /// to its neighbour `to`: deeper along the way to its goal, or below
    /// it.
    pub fn closed(&self, goal: GridId, from: GridId, to: GridId) -> bool {
        self.inside(to)
            && self.depth[to as usize] > self.depth[from as usize]
            && (self.on_way_to(to, goal) || self.on_way_to(goal, to))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 3 x 3 room (rows 0-2, columns 0-2) with a bay of three grids off
    /// its middle row, columns 3-5.
    fn room_with_bay() -> CoarseMap {
        let mut map = CoarseMap::new_free("t", 6, 3).unwrap();
        for r in [0, 2] {
            for c in 3..6 {
                map.set_blocked(map.id(r, c).unwrap(), true);
            }
        }
        map
    }

    #[test]
    fn the_bay_hangs_off_the_room_and_counts_deeper_goals() {
        let map = room_with_bay();
        let g = |c: i32| map.id(1, c).unwrap();
        let mut d = DeadEnds::new(&map, 3);
        assert!(!d.inside(g(2)), "the room is the core");
        assert_eq!(d.outward(g(3)), Some(g(2)));
        assert_eq!(d.outward(g(5)), Some(g(4)));
        d.track(0, g(5));
        d.track(1, g(4));
        assert!(d.deferred(g(4)) && d.deferred(g(3)), "5 is pending below");
        assert!(!d.deferred(g(5)));
        // AGV 1 may not go deeper towards its goal, may come out.
        assert!(d.closed(g(4), g(2), g(3)) && d.closed(g(4), g(3), g(4)));
        assert!(!d.closed(g(4), g(4), g(3)));
        d.track(0, NONE_ID); // home
        assert!(!d.deferred(g(4)));
        d.track(0, NONE_ID);
        d.track(1, NONE_ID);
        assert!(d.pending_below.iter().all(|&c| c == 0));
    }

    #[test]
    fn the_mouth_of_a_bay_waits_for_the_goals_inside() {
        let map = room_with_bay();
        let g = |c: i32| map.id(1, c).unwrap();
        let mut d = DeadEnds::new(&map, 2);
        d.track(0, g(3)); // the bay's first grid
        d.track(1, g(2)); // its mouth, in the room
        assert!(!d.inside(g(2)) && d.deferred(g(2)), "0 is pending below");
        // AGV 1 may not be pushed into the bay, may move about the room.
        assert!(d.closed(g(2), g(2), g(3)));
        assert!(!d.closed(g(2), g(2), g(1)));
        // A deferred AGV inside may not go below its goal either.
        d.track(0, g(5));
        d.track(1, g(4));
        assert!(d.deferred(g(4)) && d.closed(g(4), g(4), g(5)));
        d.track(0, NONE_ID); // home
        assert!(!d.deferred(g(4)));
    }

    #[test]
    fn tracking_a_goal_again_counts_it_once_and_a_core_goal_never() {
        let map = room_with_bay();
        let g = |c: i32| map.id(1, c).unwrap();
        let mut d = DeadEnds::new(&map, 2);
        for _ in 0..3 {
            d.track(0, g(5)); // every step, until home
        }
        assert_eq!(d.pending_below[g(4) as usize], 1);
        assert_eq!(d.pending_below[g(2) as usize], 1, "the mouth too");
        d.track(1, g(0)); // in the core: never counted
        d.track(1, g(0));
        d.track(0, g(4)); // a new goal, one up
        assert_eq!(d.pending_below[g(4) as usize], 0);
        assert_eq!(d.pending_below[g(3) as usize], 1);
        d.track(0, NONE_ID);
        d.track(0, g(4)); // pushed off it: pending again
        assert_eq!(d.pending_below[g(3) as usize], 1);
        d.track(0, NONE_ID);
        d.track(1, NONE_ID);
        assert!(d.pending_below.iter().all(|&c| c == 0));
    }

    #[test]
    fn a_bare_corridor_has_no_dead_ends() {
        let map = CoarseMap::new_free("t", 5, 1).unwrap();
        let d = DeadEnds::new(&map, 1);
        assert!((0..5).all(|g| !d.inside(g)));
    }
}
