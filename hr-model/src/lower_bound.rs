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

use crate::map::{CoarseMap, Dir, GridId, PaddedBfs};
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
/// reset only where a search wrote. Every run of k grids costs `2k + 5`
/// HR-steps (checked at construction), so a trip of length L in R runs
/// costs `2L + 5R`: the search walks states (grid, heading) one grid at a
/// time, 2 per grid straight on and 5 more to start a run (from rest or
/// after a turn, which needs a stop). The heuristic `2 d(x) + 5 r`, with d
/// the grid distance to the goal (one BFS per goal) and r = 0 when the goal
/// lies straight ahead, else 1, is admissible and consistent; the costs
/// are small integers, so the open list is a bucket queue by estimate. A
/// search touches a band around the best trip, not the map (the
/// best-first field [`steps_to`] takes minutes on a 2,000 x 2,000 map).
pub struct PairBound {
    /// Best cost per state `4 grid + heading` (`u32::MAX`: unseen).
    best: Vec<u32>,
    touched: Vec<u32>,
    /// Open states by estimate, from `base` on.
    buckets: Vec<Vec<u32>>,
    field: Vec<u16>,
    field_goal: Option<GridId>,
    bfs: PaddedBfs,
    width: u32,
}

/// HR-steps per grid of a run, and to start one.
const PER_GRID: u32 = 2;
const PER_RUN: u32 = 5;

impl PairBound {
    /// Scratch for searches on `map`.
    pub fn new(map: &CoarseMap) -> PairBound {
        // What the search's costs are.
        assert!(
            run_costs(map)
                .iter()
                .enumerate()
                .skip(1)
                .all(|(k, &c)| c == PER_GRID * k as u32 + PER_RUN)
        );
        PairBound {
            best: vec![u32::MAX; 4 * map.len()],
            touched: Vec::new(),
            buckets: Vec::new(),
            field: vec![u16::MAX; map.len()],
            field_goal: None,
            bfs: PaddedBfs::for_map(map),
            width: map.width(),
        }
    }

    /// Estimate at `g` heading `d`.
    fn heuristic(&self, g: GridId, d: Dir, goal: GridId) -> u32 {
        if g == goal {
            return 0;
        }
        let (r, c) = ((g / self.width) as i64, (g % self.width) as i64);
        let (gr, gc) = ((goal / self.width) as i64, (goal % self.width) as i64);
        let (dr, dc) = d.delta();
        let (dr, dc) = (i64::from(dr), i64::from(dc));
        // On the ray from g in d: same line, positive multiple.
        let ahead = (gr - r) * dc == (gc - c) * dr && (gr - r) * dr + (gc - c) * dc > 0;
        PER_GRID * self.field[g as usize] as u32 + if ahead { 0 } else { PER_RUN }
    }

    /// Fewest HR-steps from rest on `start` to rest on `goal`, None when
    /// either is an obstacle or off the map, or the goal is unreachable.
    /// Consecutive searches towards one goal share its BFS. `map` is the
    /// map this search was made for.
    pub fn steps(&mut self, map: &CoarseMap, start: GridId, goal: GridId) -> Option<u32> {
        let valid = |g: GridId| (g as usize) < map.len() && !map.is_blocked(g);
        if !valid(start) || !valid(goal) {
            return None;
        }
        if self.field_goal != Some(goal) {
            self.bfs.run(goal, &mut self.field);
            self.field_goal = Some(goal);
        }
        if self.field[start as usize] == u16::MAX {
            return None;
        }
        if start == goal {
            return Some(0);
        }
        for &s in &self.touched {
            self.best[s as usize] = u32::MAX;
        }
        self.touched.clear();
        for b in &mut self.buckets {
            b.clear();
        }
        // At rest off the goal a run must start.
        let base = PER_GRID * self.field[start as usize] as u32 + PER_RUN;
        let (mut at, mut open) = (0usize, 0usize);
        for d in Dir::ALL {
            if let Some(n) = map.free_neighbor(start, d) {
                open += self.relax(n, d, PER_GRID + PER_RUN, base, goal);
            }
        }
        while open > 0 {
            // The lowest estimate first (consistent: never below `at`).
            while self.buckets[at].is_empty() {
                at += 1;
            }
            let state = self.buckets[at].pop().unwrap_or_default();
            open -= 1;
            let (g, d) = (state / 4, Dir::ALL[(state % 4) as usize]);
            let cost = self.best[state as usize];
            if cost + self.heuristic(g, d, goal) != base + at as u32 {
                continue; // a stale entry: this state was reached cheaper
            }
            if g == goal {
                return Some(cost);
            }
            for nd in Dir::ALL {
                if let Some(n) = map.free_neighbor(g, nd) {
                    let step = PER_GRID + if nd == d { 0 } else { PER_RUN };
                    open += self.relax(n, nd, cost + step, base, goal);
                }
            }
        }
        None
    }

    /// Records `cost` for state (`g`, `d`) if it is the best yet and opens
    /// it: 1 if opened, else 0.
    fn relax(&mut self, g: GridId, d: Dir, cost: u32, base: u32, goal: GridId) -> usize {
        let state = 4 * g + d as u32;
        if cost >= self.best[state as usize] {
            return 0;
        }
        if self.best[state as usize] == u32::MAX {
            self.touched.push(state);
        }
        self.best[state as usize] = cost;
        let k = (cost + self.heuristic(g, d, goal) - base) as usize;
        if self.buckets.len() <= k {
            self.buckets.resize_with(k + 1, Vec::new);
        }
        self.buckets[k].push(state);
        1
    }
}

/// The bounds of a one-shot fleet: the largest (makespan) and the sum
/// (flowtime) of the per-AGV bounds, None if some goal is unreachable.
/// The pairs are split over the host's cores (one search each); the
/// result does not depend on the split.
pub fn fleet_bounds(
    map: &CoarseMap,
    pairs: impl IntoIterator<Item = (GridId, GridId)>,
) -> Option<(u64, u64)> {
    let mut by_goal: Vec<(GridId, GridId)> = pairs.into_iter().map(|(s, g)| (g, s)).collect();
    by_goal.sort_unstable();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    // Small fleets are not worth a thread (a search costs about a BFS).
    let chunk = by_goal.len().div_ceil(threads).max(64);
    let bound = |part: &[(GridId, GridId)]| -> Option<(u64, u64)> {
        let mut search = PairBound::new(map);
        let (mut makespan, mut flowtime) = (0u64, 0u64);
        for &(goal, start) in part {
            let lb = search.steps(map, start, goal)?;
            makespan = makespan.max(lb as u64);
            flowtime += lb as u64;
        }
        Some((makespan, flowtime))
    };
    let parts: Vec<Option<(u64, u64)>> = std::thread::scope(|scope| {
        let handles: Vec<_> = by_goal
            .chunks(chunk)
            .skip(1)
            .map(|part| scope.spawn(move || bound(part)))
            .collect();
        let first = bound(by_goal.chunks(chunk).next().unwrap_or(&[]));
        std::iter::once(first)
            .chain(handles.into_iter().map(|h| h.join().unwrap_or(None)))
            .collect()
    });
    parts.into_iter().try_fold((0u64, 0u64), |(m, f), p| {
        p.map(|(pm, pf)| (m.max(pm), f + pf))
    })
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

    /// A fleet large enough to be split over threads gets the bounds of
    /// its pairs one by one: the largest and the sum.
    #[test]
    fn split_fleet_bounds_equal_the_pairs_one_by_one() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let map = crate::map::random_map(30, 0.1, 1).unwrap();
        let free: Vec<GridId> = (0..map.len() as GridId)
            .filter(|&g| !map.is_blocked(g))
            .collect();
        let pairs: Vec<(GridId, GridId)> = (0..300)
            .map(|_| {
                (
                    free[rng.random_range(0..free.len())],
                    free[rng.random_range(0..free.len())],
                )
            })
            .collect();
        let mut field = vec![0; map.len()];
        let (mut makespan, mut flowtime) = (0u64, 0u64);
        for &(start, goal) in &pairs {
            steps_to(&map, goal, &mut field);
            let lb = field[start as usize];
            assert_ne!(lb, u32::MAX, "{start} -> {goal} on a connected map");
            makespan = makespan.max(lb as u64);
            flowtime += lb as u64;
        }
        assert_eq!(
            fleet_bounds(&map, pairs.iter().copied()),
            Some((makespan, flowtime))
        );
        // One unreachable goal spoils the whole fleet, whichever part has it.
        let mut walled = map.clone();
        let goal = pairs[250].1;
        for d in Dir::ALL {
            if let Some(n) = walled.free_neighbor(goal, d) {
                walled.set_blocked(n, true);
            }
        }
        assert_eq!(fleet_bounds(&walled, pairs.iter().copied()), None);
    }
}
