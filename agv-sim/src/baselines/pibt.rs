//! PIBT, Priority Inheritance with Backtracking (Okumura et al. 2022,
//! "Priority inheritance with backtracking for iterative multi-agent path
//! finding"), the classical planner baseline of the paper's "Random Map
//! Testing" and "Warehouse Lifelong Task Testing" comparisons.
//!
//! One call plans one discrete step on the coarse 4-connected grid. Each
//! agent ranks its candidates (stay + free neighbours) by BFS distance to its
//! goal (random tie-break); agents are served in descending dynamic priority
//! (steps since the last goal arrival + a fixed random tie-break in [0, 1)).
//! An agent entering a vertex still occupied by an unplanned agent pushes it
//! (priority inheritance); a pushed agent that cannot move makes the pusher
//! try its next candidate (backtracking).
//!
//! Continuous-execution constraint (the moves run as simultaneous Mvx
//! motions): entering a vertex that is vacated in the same step is allowed
//! only when the occupant leaves in the *same direction* as the follower;
//! a turn while following cuts the corner and swaps or rotations collide.
//! So a vertex vacated by a non-colinear mover counts as occupied for this
//! step: a pushed agent may step aside in any direction, but if it does not
//! leave straight on along the pusher's direction, the pusher waits one
//! step (and tries its other candidates). Swaps and rotations are thereby
//! excluded too (their moves are never colinear).

use hr_model::map::{CoarseMap, Dir, GridId, PaddedBfs};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::NONE_ID;
use std::collections::HashMap;

/// The PIBT planner for one fleet on one map.
pub struct Pibt {
    map: CoarseMap,
    fields: HashMap<GridId, Vec<u16>>,
    bfs: PaddedBfs,
    priority: Vec<f64>,
    rng: ChaCha8Rng,
    // Scratch of one plan() call.
    pos: Vec<GridId>,
    goal: Vec<GridId>,
    next: Vec<GridId>,
    occ_now: Vec<u32>,
    owner_next: Vec<u32>,
}

impl Pibt {
    /// A planner for `agents` agents; `seed` drives the tie-breaks.
    pub fn new(map: CoarseMap, agents: usize, seed: u64) -> Pibt {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9B17);
        let priority = (0..agents).map(|_| rng.random::<f64>()).collect();
        let cells = map.len();
        Pibt {
            bfs: PaddedBfs::for_map(&map),
            occ_now: vec![NONE_ID; cells],
            owner_next: vec![NONE_ID; cells],
            map,
            fields: HashMap::new(),
            priority,
            rng,
            pos: Vec::with_capacity(agents),
            goal: Vec::with_capacity(agents),
            next: vec![NONE_ID; agents],
        }
    }

    /// The map.
    pub fn map(&self) -> &CoarseMap {
        &self.map
    }

    /// Makes sure the BFS field of `goal` exists.
    pub fn prepare_goal(&mut self, goal: GridId) {
        if !self.fields.contains_key(&goal) {
            let mut field = vec![u16::MAX; self.map.len()];
            self.bfs.run(goal, &mut field);
            self.fields.insert(goal, field);
        }
    }

    /// BFS distance from `v` to `goal` (`u16::MAX` when unreachable).
    pub fn distance(&self, goal: GridId, v: GridId) -> u16 {
        self.fields.get(&goal).map_or(u16::MAX, |f| f[v as usize])
    }

    /// Plans one discrete step. `pos[i]` is agent i's vertex, `goals[i]` its
    /// goal (None: stay where it is unless pushed), `fixed[i]` pins it in
    /// place (a halted vehicle). Returns the next vertex of every agent.
    pub fn plan(&mut self, pos: &[GridId], goals: &[Option<GridId>], fixed: &[bool]) -> &[GridId] {
        let n = pos
            .len()
            .min(goals.len())
            .min(fixed.len())
            .min(self.priority.len());
        self.pos.clear();
        self.pos.extend_from_slice(&pos[..n]);
        self.goal.clear();
        self.goal.extend((0..n).map(|i| goals[i].unwrap_or(pos[i])));
        for i in 0..n {
            let g = self.goal[i];
            self.prepare_goal(g);
        }
        self.update_priorities(n);
        self.reset_scratch(n);
        for (i, _) in fixed.iter().enumerate().take(n).filter(|(_, f)| **f) {
            self.assign(i, self.pos[i]);
        }
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| self.priority[b].total_cmp(&self.priority[a]));
        for i in order {
            if self.next[i] == NONE_ID {
                self.solve(i);
            }
        }
        &self.next[..n]
    }

    fn update_priorities(&mut self, n: usize) {
        for i in 0..n {
            let p = &mut self.priority[i];
            if self.pos[i] == self.goal[i] {
                *p = p.fract();
            } else {
                *p += 1.0;
            }
        }
    }

    fn reset_scratch(&mut self, n: usize) {
        for i in 0..n {
            self.next[i] = NONE_ID;
        }
        self.occ_now.fill(NONE_ID);
        self.owner_next.fill(NONE_ID);
        for i in 0..n {
            self.occ_now[self.pos[i] as usize] = i as u32;
        }
    }

    fn assign(&mut self, i: usize, v: GridId) {
        self.next[i] = v;
        self.owner_next[v as usize] = i as u32;
    }

    /// PIBT(i): finds a next vertex for agent i; false when it must stay.
    fn solve(&mut self, i: usize) -> bool {
        let cur = self.pos[i];
        for v in self.candidates(i).into_iter().flatten() {
            if self.owner_next[v as usize] != NONE_ID {
                continue;
            }
            let k = self.occ_now[v as usize];
            if v == cur || k == NONE_ID {
                self.assign(i, v);
                return true;
            }
            if self.enter_occupied(i, v, k as usize) {
                return true;
            }
        }
        self.assign(i, cur);
        false
    }

    /// Agent i tries to enter `v`, held now by agent k: allowed when k
    /// leaves in i's direction. An unplanned k is pushed first (it may step
    /// aside in any direction; a sideways step frees `v` only next step).
    fn enter_occupied(&mut self, i: usize, v: GridId, k: usize) -> bool {
        let dir = self.map.dir_between(self.pos[i], v);
        if self.next[k] == NONE_ID {
            // While k's subtree is planned, both of i's vertices are locked:
            // nobody may follow i into a vertex it might not leave after all.
            let cur = self.pos[i];
            self.owner_next[cur as usize] = i as u32;
            self.assign(i, v);
            let moved = self.solve(k);
            self.next[i] = NONE_ID;
            self.release(cur, i);
            self.release(v, i);
            if !moved {
                return false;
            }
        }
        if self.map.dir_between(v, self.next[k]) == dir && dir.is_some() {
            self.assign(i, v);
            return true;
        }
        false
    }

    fn release(&mut self, v: GridId, i: usize) {
        if self.owner_next[v as usize] == i as u32 {
            self.owner_next[v as usize] = NONE_ID;
        }
    }

    /// Candidate vertices of agent i (neighbours and staying), best first.
    fn candidates(&mut self, i: usize) -> [Option<GridId>; 5] {
        let cur = self.pos[i];
        let goal = self.goal[i];
        let mut scored = [(u16::MAX, u32::MAX, NONE_ID); 5];
        let mut len = 0;
        let around = Dir::ALL.map(|d| self.map.free_neighbor(cur, d));
        for v in around.into_iter().flatten().chain(std::iter::once(cur)) {
            scored[len] = (self.distance(goal, v), self.rng.random::<u32>(), v);
            len += 1;
        }
        scored[..len].sort_unstable();
        let mut out = [None; 5];
        for (slot, &(_, _, v)) in out.iter_mut().zip(&scored[..len]) {
            *slot = Some(v);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn free(w: u32, h: u32) -> CoarseMap {
        CoarseMap::new_free("t", w, h).unwrap()
    }

    /// Checks the continuous-execution rules for one planned step.
    fn check_step(map: &CoarseMap, pos: &[GridId], next: &[GridId]) {
        for i in 0..pos.len() {
            for j in 0..pos.len() {
                if i == j {
                    continue;
                }
                assert_ne!(next[i], next[j], "vertex conflict");
                if next[i] == pos[j] && next[i] != pos[i] {
                    let di = map.dir_between(pos[i], next[i]);
                    let dj = map.dir_between(pos[j], next[j]);
                    assert_eq!(di, dj, "following must be colinear");
                }
            }
            if next[i] != pos[i] {
                assert!(map.dir_between(pos[i], next[i]).is_some());
            }
        }
    }

    fn run(map: &CoarseMap, starts: &[GridId], goals: &[GridId], steps: usize) -> Option<usize> {
        let mut p = Pibt::new(map.clone(), starts.len(), 3);
        let mut pos = starts.to_vec();
        let g: Vec<Option<GridId>> = goals.iter().map(|&g| Some(g)).collect();
        let fixed = vec![false; pos.len()];
        for t in 0..steps {
            if pos == goals {
                return Some(t);
            }
            let next = p.plan(&pos, &g, &fixed).to_vec();
            check_step(map, &pos, &next);
            pos = next;
        }
        (pos == goals).then_some(steps)
    }

    #[test]
    fn single_agent_walks_the_shortest_path() {
        let map = free(6, 6);
        let (s, g) = (map.id(0, 0).unwrap(), map.id(5, 5).unwrap());
        assert_eq!(run(&map, &[s], &[g], 50), Some(10));
    }

    #[test]
    fn two_agents_pass_each_other_in_a_corridor_with_a_bay() {
        // 2 x 5: agents swap ends of the top row; the bottom row is the bay.
        let map = free(5, 2);
        let (a, b) = (map.id(0, 0).unwrap(), map.id(0, 4).unwrap());
        assert!(run(&map, &[a, b], &[b, a], 60).is_some());
    }

    #[test]
    fn solves_a_crowded_random_instance() {
        let map = free(10, 10);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut cells: Vec<GridId> = (0..100).collect();
        use rand::seq::SliceRandom;
        cells.shuffle(&mut rng);
        let starts = cells[..30].to_vec();
        cells.shuffle(&mut rng);
        let goals = cells[..30].to_vec();
        assert!(run(&map, &starts, &goals, 500).is_some());
    }

    /// One plan of agent 0 on grid 0 bound for grid 2 past agent 1, which
    /// rests on its goal, grid 1.
    fn plan_past_a_resting_agent(map: &CoarseMap, fixed: [bool; 2]) -> Vec<GridId> {
        let mut p = Pibt::new(map.clone(), 2, 1);
        p.plan(&[0, 1], &[Some(2), Some(1)], &fixed).to_vec()
    }

    #[test]
    fn pushed_agent_steps_aside_and_pusher_waits() {
        // 2 x 3: pushed, agent 1 steps down (or on), never letting 0 follow
        // a turn.
        let map = free(3, 2);
        let next = plan_past_a_resting_agent(&map, [false, false]);
        check_step(&map, &[0, 1], &next);
        assert_ne!(next[1], 1, "the occupant was pushed");
    }

    #[test]
    fn fixed_agents_never_move() {
        let next = plan_past_a_resting_agent(&free(3, 1), [false, true]);
        assert_eq!(next, vec![0, 1]);
    }
}
