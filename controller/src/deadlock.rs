//! Against deadlock and livelock (not in the paper, which reports endurance
//! limits instead): waiting AGVs age upwards in priority
//! ([`crate::priority::AGING_QUANTUM`]); a resting AGV that blocks another for
//! long steps aside to a free neighbour; the heuristic policy detours after
//! its patience runs out.

use crate::claims::ClaimTable;
use crate::guidance::GuidanceFields;
use hr_model::map::{CoarseMap, Dir, GridId};
use shm_types::NONE_ID;

/// A blocked AGV's claim on a resting AGV's grid: how long it has waited
/// and who it is. Larger `(wait, rank)` wins; rank breaks ties by id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
pub struct Demand {
    /// HR-steps the blocked AGV has waited.
    pub wait: u32,
    /// `u32::MAX - id`: lower ids win ties.
    pub rank: u32,
}

impl Demand {
    /// The demand of AGV `id` that waited `wait` steps.
    pub fn new(wait: u32, id: u32) -> Demand {
        Demand {
            wait,
            rank: u32::MAX - id,
        }
    }
    /// The demanding AGV.
    pub fn from(&self) -> u32 {
        u32::MAX - self.rank
    }
}

/// Per-AGV waiting time, stall time, and how long others have been blocked
/// by it.
///
/// `waited` counts HR-steps at rest short of the goal (reset by any move);
/// `stall` counts HR-steps since the AGV last got closer to its goal than
/// ever before on this task (not reset by detours). Aging and yielding use
/// the stall: it only drops by real progress, so "who yields to whom" is a
/// stable order and the most stalled AGV is never pushed back.
pub struct WaitTracker {
    waited: Vec<u32>,
    stall: Vec<u32>,
    best: Vec<u32>,
    demand: Vec<Demand>,
    demand_next: Vec<Demand>,
}

impl WaitTracker {
    /// For `n` AGVs.
    pub fn new(n: usize) -> WaitTracker {
        WaitTracker {
            waited: vec![0; n],
            stall: vec![0; n],
            best: vec![u32::MAX; n],
            demand: vec![Demand::default(); n],
            demand_next: vec![Demand::default(); n],
        }
    }
    /// HR-steps AGV `i` has waited at rest short of its goal.
    pub fn waited(&self, i: usize) -> u32 {
        self.waited[i]
    }
    /// Strongest demand, last step, of an AGV blocked by `i`.
    pub fn demand(&self, i: usize) -> Demand {
        self.demand[i]
    }
    /// Whether `i` should step aside: the demand is old enough and beats
    /// `i`'s own wait, so of two AGVs blocking each other only one yields.
    pub fn must_yield(&self, i: usize, after: u32) -> bool {
        let d = self.demand[i];
        d.wait >= after && d > Demand::new(self.stall[i], i as u32)
    }
    /// HR-steps since `i` last reached a new best distance to its goal.
    pub fn stall(&self, i: usize) -> u32 {
        self.stall[i]
    }
    /// Updates `i`'s stall from its current goal distance (`u32::MAX` when it
    /// has no goal, 0 at the goal).
    pub fn progress(&mut self, i: usize, dist: u32) {
        if dist == 0 || dist == u32::MAX || dist < self.best[i] {
            self.best[i] = dist;
            self.stall[i] = 0;
        } else {
            self.stall[i] = self.stall[i].saturating_add(1);
        }
    }
    /// Forgets `i`'s waiting and progress (new goal).
    pub fn reset(&mut self, i: usize) {
        self.waited[i] = 0;
        self.stall[i] = 0;
        self.best[i] = u32::MAX;
    }
    /// Records that demand `d` is blocked by `i`.
    pub fn add_demand(&mut self, i: usize, d: Demand) {
        self.demand_next[i] = self.demand_next[i].max(d);
    }
    /// Updates `i` after its command: waiting grows only for an AGV at rest
    /// that did not move and is not exempt (at its goal, no task, moving).
    pub fn record(&mut self, i: usize, moved: bool, exempt: bool) {
        self.waited[i] = if moved || exempt {
            0
        } else {
            self.waited[i].saturating_add(1)
        };
    }
    /// Ends the step: this step's demands become visible.
    pub fn end_step(&mut self) {
        std::mem::swap(&mut self.demand, &mut self.demand_next);
        self.demand_next.fill(Demand::default());
    }
}

/// The neighbour a blocking AGV on `at` steps aside to: a free, unclaimed
/// grid, the one nearest its own goal first, keeping its heading on ties.
pub fn pick_yield_move(
    map: &CoarseMap,
    claims: &ClaimTable,
    guidance: &GuidanceFields,
    at: GridId,
    goal: GridId,
    me: u32,
    heading: Dir,
) -> Option<Dir> {
    let score = |d: Dir, n: GridId| {
        let dist = if goal == NONE_ID {
            0
        } else {
            guidance.distance(goal, n)
        };
        (dist, d != heading, d as u8)
    };
    Dir::ALL
        .into_iter()
        .filter_map(|d| {
            map.free_neighbor(at, d)
                .filter(|&n| claims.free_for(n, me))
                .map(|n| (d, n))
        })
        .min_by_key(|&(d, n)| score(d, n))
        .map(|(d, _)| d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waiting_grows_only_when_not_exempt_and_demand_shows_next_step() {
        let mut w = WaitTracker::new(2);
        w.record(0, false, false);
        w.record(0, false, false);
        w.record(1, false, true);
        assert_eq!((w.waited(0), w.waited(1)), (2, 0));
        w.add_demand(1, Demand::new(5, 0));
        w.add_demand(1, Demand::new(3, 0));
        assert_eq!(w.demand(1).wait, 0);
        w.end_step();
        assert_eq!(w.demand(1), Demand::new(5, 0));
        assert_eq!(w.demand(1).from(), 0);
        assert!(w.must_yield(1, 5));
        assert!(!w.must_yield(1, 6));
        w.end_step();
        assert_eq!(w.demand(1).wait, 0);
        w.record(0, true, false);
        assert_eq!(w.waited(0), 0);
    }

    #[test]
    fn stall_counts_from_the_best_distance_and_survives_detours() {
        let mut w = WaitTracker::new(1);
        w.progress(0, 10);
        w.progress(0, 9);
        assert_eq!(w.stall(0), 0);
        w.progress(0, 10); // detour
        w.progress(0, 9); // back, but no new best
        assert_eq!(w.stall(0), 2);
        w.progress(0, 8);
        assert_eq!(w.stall(0), 0);
        w.reset(0);
        w.progress(0, 30);
        assert_eq!(w.stall(0), 0);
    }

    #[test]
    fn of_two_mutual_blockers_only_one_yields() {
        let mut w = WaitTracker::new(2);
        for _ in 0..20 {
            w.progress(0, 5);
            w.progress(1, 5);
        }
        w.add_demand(0, Demand::new(w.stall(1), 1));
        w.add_demand(1, Demand::new(w.stall(0), 0));
        w.end_step();
        assert!(!w.must_yield(0, 10), "AGV 0 wins the tie");
        assert!(w.must_yield(1, 10));
    }

    #[test]
    fn yield_moves_to_a_free_unclaimed_neighbour() {
        let m = CoarseMap::new_free("t", 3, 3).unwrap();
        let mut c = ClaimTable::new(&m, 3);
        let f = GuidanceFields::new(&m, 1);
        c.claim(1, 1); // up of the center is taken
        c.claim(3, 2); // left is taken
        let d = pick_yield_move(&m, &c, &f, 4, NONE_ID, 0, Dir::Up).unwrap();
        assert!(matches!(d, Dir::Right | Dir::Down));
        c.claim(5, 1);
        c.claim(7, 1);
        assert_eq!(pick_yield_move(&m, &c, &f, 4, NONE_ID, 0, Dir::Up), None);
    }
}
