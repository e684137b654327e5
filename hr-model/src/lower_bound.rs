//! Kinematic lower bounds: the fewest HR-steps in which one AGV alone on
//! the empty map can go from rest on its start to rest on its goal, with
//! the velocity modes of the paper ("Micro Velocity-Control Layer") and
//! turning only at rest, as the vehicles do. Results are measured against
//! these bounds (MS/LB, FT/LB), never against another method.
//!
//! A trip is a sequence of straight runs, each from rest on a grid center
//! to rest k grids on: Mvx for one grid, Mxx for two, and for k >= 3 Mvv
//! (accelerate to the first center, cruise at 0.5 grid per HR-step) ending
//! in Mvz. [`run_steps`] is the exact duration of such a run, found by
//! stepping [`Motion::next`]; a Dijkstra search over grids with one edge per
//! straight free run gives the bound of every start towards one goal, and
//! an A* search ([`PairBound`]) the bound of one pair.
//!

use crate::map::{CoarseMap, Dir, GridId};
use crate::velocity_modes::{DecisionPoint, ModeChoice, Motion};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// HR-steps of a straight run of `k >= 1` grids from rest to rest: from
/// the first command until the AGV stands on the k-th grid center.
pub fn run_steps(k: u32) -> u32 {
    assert!(k >= 1, "a run covers at least one grid");
    let first = match k {
        1 => ModeChoice::Mvx,
        2 => ModeChoice::Mxx,
        _ => ModeChoice::Mvv,
    };
    let mut m = Motion::REST.next(first);
    let (mut cells, mut steps) = (m.velocity as u32, 1);
    while m.velocity > 0 {
        // At a cruise center: keep going unless the next center is the k-th.
        let choice = if m.decision_point() == DecisionPoint::Cruising {
            let centers = cells / crate::velocity_modes::GRID_CELLS;
            if centers + 1 < k {
                ModeChoice::Mvv
            } else {
                ModeChoice::Stop
            }
        } else {
            ModeChoice::Hold
        };
        m = m.next(choice);
        cells += m.velocity as u32;
        steps += 1;
    }
    debug_assert_eq!(cells, k * crate::velocity_modes::GRID_CELLS);
    steps
}

/// `run_steps(k)` for every run length k a straight line on `map` can
/// have (0 for k = 0).
fn run_costs(map: &CoarseMap) -> Vec<u32> {
    let longest = map.width().max(map.height());
    (0..=longest)
        .map(|k| if k == 0 { 0 } else { run_steps(k) })
        .collect()
}

/// Fewest HR-steps from every grid to `goal` (`u32::MAX`: unreachable or
/// an obstacle), written into `out` (one entry per grid).
pub fn steps_to(map: &CoarseMap, goal: GridId, out: &mut [u32]) {
    assert_eq!(out.len(), map.len(), "one entry per grid");
    out.fill(u32::MAX);
    if goal as usize >= map.len() || map.is_blocked(goal) {
        return;
    }
    let cost = run_costs(map);
    // Runs are reversible, so searching from the goal gives every start.
    let mut heap = BinaryHeap::new();
    out[goal as usize] = 0;
    heap.push(Reverse((0u32, goal)));
    while let Some(Reverse((d, g))) = heap.pop() {
        if d > out[g as usize] {
            continue;
        }
        for dir in Dir::ALL {
            let mut at = g;
            let mut k = 0;
            while let Some(n) = map.free_neighbor(at, dir) {
                k += 1;
                at = n;
                let nd = d + cost[k as usize];
                if nd < out[n as usize] {
                    out[n as usize] = nd;
                    heap.push(Reverse((nd, n)));
                }
            }
        }
    }
}

/// A* search for the bound of single (start, goal) pairs, its scratch
/// reset only where a search wrote. Every run of k
/// grids costs `2k + 5` HR-steps, so a trip of length L in R runs costs
/// `2L + 5R`; the heuristic `2 d(x) + 5 r(x)`, with d the grid distance to
/// the goal (one BFS per goal) and r the fewest runs ignoring obstacles
/// (0, 1 on the goal's row or column, else 2), is admissible and
/// consistent, and tight enough that a search touches a band around the
/// best trip, not the map (the best-first field [`steps_to`] takes
/// minutes on a 2,000 x 2,000 map).
pub struct PairBound {
    cost: Vec<u32>,
    best: Vec<u32>,
    touched: Vec<GridId>,
    heap: BinaryHeap<Reverse<(u32, u32, GridId)>>,
    field: Vec<u16>,
    field_goal: Option<GridId>,
    queue: Vec<GridId>,
    width: u32,
}

impl PairBound {
    /// Scratch for searches on `map`.
    pub fn new(map: &CoarseMap) -> PairBound {
        let cost = run_costs(map);
        // What makes the heuristic admissible.
        assert!(
            cost.iter()
                .enumerate()
                .skip(1)
                .all(|(k, &c)| c >= 2 * k as u32 + 5)
        );
        PairBound {
            cost,
            best: vec![u32::MAX; map.len()],
            touched: Vec::new(),
            heap: BinaryHeap::new(),
            field: vec![u16::MAX; map.len()],
            field_goal: None,
            queue: vec![0; map.len()],
            width: map.width(),
        }
    }

    fn heuristic(&self, a: GridId, goal: GridId) -> u32 {
        let d = self.field[a as usize] as u32;
        let (ra, ca) = (a / self.width, a % self.width);
        let (rb, cb) = (goal / self.width, goal % self.width);
        let runs = u32::from(ra != rb) + u32::from(ca != cb);
        2 * d + 5 * runs
    }

    /// Fewest HR-steps from rest on `start` to rest on `goal`, None when
    /// either is an obstacle or off the map, or the goal is unreachable.
    /// Consecutive searches towards one goal share its BFS.
    pub fn steps(&mut self, map: &CoarseMap, start: GridId, goal: GridId) -> Option<u32> {
        let valid = |g: GridId| (g as usize) < map.len() && !map.is_blocked(g);
        if !valid(start) || !valid(goal) {
            return None;
        }
        if self.field_goal != Some(goal) {
            map.bfs_distances(goal, &mut self.field, &mut self.queue);
            self.field_goal = Some(goal);
        }
        if self.field[start as usize] == u16::MAX {
            return None;
        }
        for &g in &self.touched {
            self.best[g as usize] = u32::MAX;
        }
        self.touched.clear();
        self.heap.clear();
        self.best[start as usize] = 0;
        self.touched.push(start);
        // Equal estimates: the deeper state first.
        let key = |f: u32, d: u32, g: GridId| Reverse((f, u32::MAX - d, g));
        self.heap.push(key(self.heuristic(start, goal), 0, start));
        while let Some(Reverse((_, depth, g))) = self.heap.pop() {
            let d = u32::MAX - depth;
            if g == goal {
                return Some(d);
            }
            if d > self.best[g as usize] {
                continue;
            }
            for dir in Dir::ALL {
                let mut at = g;
                let mut k = 0;
                while let Some(n) = map.free_neighbor(at, dir) {
                    k += 1;
                    at = n;
                    let nd = d + self.cost[k as usize];
                    if nd < self.best[n as usize] {
                        if self.best[n as usize] == u32::MAX {
                            self.touched.push(n);
                        }
                        self.best[n as usize] = nd;
                        self.heap.push(key(nd + self.heuristic(n, goal), nd, n));
                    }
                }
            }
        }
        None
    }
}

/// The bounds of a one-shot fleet: the largest (makespan) and the sum
/// (flowtime) of the per-AGV bounds, None if some goal is unreachable.
pub fn fleet_bounds(
    map: &CoarseMap,
    pairs: impl IntoIterator<Item = (GridId, GridId)>,
) -> Option<(u64, u64)> {
    let mut by_goal: Vec<(GridId, GridId)> = pairs.into_iter().map(|(s, g)| (g, s)).collect();
    by_goal.sort_unstable();
    let mut search = PairBound::new(map);
    let (mut makespan, mut flowtime) = (0u64, 0u64);
    for (goal, start) in by_goal {
        let lb = search.steps(map, start, goal)?;
        makespan = makespan.max(lb as u64);
        flowtime += lb as u64;
    }
    Some((makespan, flowtime))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_take_the_profiles_time() {
        // Mvx 7 HR-steps, Mxx 9, then 4 to the first center, 2 per cruised
        // grid and 5 to stop (Mvz).
        assert_eq!(run_steps(1), 7);
        assert_eq!(run_steps(2), 9);
        for k in 3..40 {
            assert_eq!(run_steps(k), 2 * k + 5, "k = {k}");
        }
    }

    #[test]
    fn straight_runs_beat_stops_and_turns_cost_a_stop() {
        let m = CoarseMap::new_free("t", 10, 10).unwrap();
        let mut f = vec![0; m.len()];
        steps_to(&m, m.id(0, 0).unwrap(), &mut f);
        assert_eq!(f[m.id(0, 0).unwrap() as usize], 0);
        assert_eq!(f[m.id(0, 5).unwrap() as usize], run_steps(5));
        // One turn: two runs.
        assert_eq!(f[m.id(3, 5).unwrap() as usize], run_steps(3) + run_steps(5));
    }

    #[test]
    fn walls_force_detours_and_unreachable_is_max() {
        // Row 1 is a wall except column 3.
        let mut blocked = vec![false; 4 * 3];
        for c in 0..3 {
            blocked[4 + c] = true;
        }
        let m = CoarseMap::from_blocked("t", 4, 3, blocked).unwrap();
        let mut f = vec![0; m.len()];
        steps_to(&m, m.id(2, 0).unwrap(), &mut f);
        let from = m.id(0, 0).unwrap() as usize;
        assert_eq!(f[from], run_steps(3) + run_steps(2) + run_steps(3));
        assert_eq!(f[m.id(1, 0).unwrap() as usize], u32::MAX, "obstacle");
        let island = CoarseMap::from_blocked("t", 3, 1, vec![false, true, false]).unwrap();
        assert_eq!(fleet_bounds(&island, [(0, 2)]), None);
        assert_eq!(
            fleet_bounds(&m, [(from as u32, m.id(2, 0).unwrap()), (3, 3)]),
            Some((f[from] as u64, f[from] as u64))
        );
    }

    /// A* gives exactly the Dijkstra field's value on random maps.
    #[test]
    fn pair_search_matches_the_field() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for seed in 0..4 {
            let map = crate::map::random_map(40, 0.2, seed).unwrap();
            let mut search = PairBound::new(&map);
            let mut field = vec![0; map.len()];
            for _ in 0..10 {
                let goal = rng.random_range(0..map.len() as GridId);
                steps_to(&map, goal, &mut field);
                for _ in 0..30 {
                    let start = rng.random_range(0..map.len() as GridId);
                    let want = Some(field[start as usize]).filter(|&s| s != u32::MAX);
                    let want = want.filter(|_| !map.is_blocked(goal));
                    assert_eq!(search.steps(&map, start, goal), want, "{start} -> {goal}");
                }
            }
        }
    }
}
