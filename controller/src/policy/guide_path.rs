//! Congestion-aware guide paths (after Chen et al., AAAI 2024, "Traffic Flow
//! Optimisation for Lifelong Multi-Agent Path Finding"): AGVs follow guide
//! paths to their goals, found by A* over (grid, heading) with the HR-Map's
//! costs (a grid at cruise, a stop per turn: AGVs turn only at rest) plus
//! the traffic already planned: the other guide paths through a grid (vertex
//! flow) and those over the same edge the other way (contraflow). The
//! heuristic then ranks the path's next grid first. The free-flow field
//! makes every AGV take the same aisle, and two streams meeting head-on in a
//! 1-wide aisle cost pushes, stop by stop; contraflow sends the second
//! stream down another aisle, and the aisles' direction conventions
//! ([`crate::aisles`]) send the streams round loops before they meet.
//!
//! Every row beyond the last mile follows a guide path: a greedy row (handed
//! over after a stall; in crowds most rows) ranks its next grid first, and
//! the network's rows see it as their guidance vector's waypoint
//! ([`super::guide_planner`]). In the last mile the field alone decides:
//! guide paths there cost the paper's random:40:0.1 cell (64 AGVs, seeds
//! 1-8) 7% of its makespan, and the shared MovingAI maps gained nearly as
//! much without them (README). An AGV stalled for [`GIVE_UP_STALL`] HR-steps
//! drops its path too. A path is planned when the AGV's goal changes and
//! again when it is found off its path (pushed aside): at most [`PATH_CAP`]
//! grids are kept and count as traffic, and reaching their end plans again.
//!
//! Planned traffic is a forecast; what AGVs actually wait is measured: the
//! step tells the planner each HR-step where every deciding AGV rests,
//! waiting or just stopped, and the planner counts a visit on each grid a
//! path was followed over. Entering a grid then also costs the HR-steps
//! waited there per visit lately (halved every [`HALF_LIFE`] HR-steps).
//! No fixed vertex weight suited both the open floor (it wanted an eighth
//! of an HR-step a path) and random-32-32-20 (a half). Half within 128
//! HR-steps' cost of the start, a quarter beyond, plus the measured delay
//! cut the 1,024-AGV cell's makespan by 2% over seeds 1-8 and
//! room-64-64-8's with 400 AGVs by 10% (README, "Measured delays").
//!
//! A grid's traffic (paths through it, paths leaving it by direction, its
//! aisle convention, its measured delay's cost) is one 14-byte entry of
//! a flat array by grid, and a search state's best cost and parent sit
//! side by side: a neighbour is priced in two reads. The open list is
//! Dial's buckets ([`super::open_list`]), in a binary heap's order. On random:160:0.1
//! with 1,024 AGVs a search expands about 20,000 states (the traffic makes
//! the Manhattan bound loose); these layouts cut an evaluation's CPU time
//! there by about 30% (the planner's share was 74%), the same paths found
//! (README, "Guide-path search").
//! This file is the planner: the paths, their traffic and the search.
//! Following them, in the step or with the planning on a thread of its own,
//! is [`super::guide_planner`]'s.

use super::open_list::OpenList;
use crate::aisles::AisleConventions;
use hr_model::map::{CoarseMap, Dir, GridId};

/// Grids of a guide path kept per AGV.
pub const PATH_CAP: usize = 128;

pub(super) const NONE: u32 = u32::MAX;

/// HR-steps without a new best goal distance after which an AGV stops
/// following guide paths and descends the free-flow field: twice the
/// stall that takes up knots ([`crate::untangle::TRIGGER_STALL`]; at 300
/// the MovingAI maps lost 2% makespan and 1% flowtime, README). A path
/// planned anew after every push can send two AGVs in a door back and
/// forth for good (seen once in 48 MovingAI runs: room-64-64-8, 400 AGVs,
/// for 3,000 HR-steps), while the field and the knot search are complete.
pub const GIVE_UP_STALL: u32 = 2 * crate::untangle::TRIGGER_STALL;

/// Costs of the guide-path search, in eighths of an HR-step (so that a
/// path through a grid can cost a quarter of one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GuidePathConfig {
    /// A grid at cruise speed (2 HR-steps).
    pub grid: u32,
    /// A turn: a stop and a new run start.
    pub turn: u32,
    /// Each other guide path through the grid entered, within `horizon`
    /// of the search's start.
    pub vertex: u32,
    /// The same beyond `horizon`.
    pub vertex_far: u32,
    /// Cost from the start beyond which the traffic planned through a
    /// grid counts `vertex_far`: an AGV gets there after the paths planned
    /// there have moved on.
    pub horizon: u32,
    /// Each other guide path over the same edge the other way.
    pub contraflow: u32,
    /// Each grid of a 1-wide aisle entered against its direction
    /// convention ([`crate::aisles`]).
    pub against_aisle: u32,
    /// A* expansions per HR-step over all rows, when planning runs in the
    /// step.
    pub expansions_per_step: u32,
    /// Where paths are planned.
    pub planning: Planning,
    /// Entries ahead on its guide path where the guidance vector u of a
    /// row the network decides points (0: at its goal, as trained).
    pub waypoint_ahead: u32,
    /// Each HR-step an AGV waited on the grid entered per visit there,
    /// lately (measured: [`GuidePaths::seen`]).
    pub delay: u32,
    /// HR-steps after its last ask when the path of an AGV that has waited
    /// at rest since is planned again (0: never): the traffic it was
    /// planned against has moved on, and the waits measured since price
    /// the jam it is in ([`super::guide_planner`]).
    pub replan_after: u32,
}

/// Where guide paths are planned ([`super::guide_planner`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Planning {
    /// In the step, within `expansions_per_step` (reproducible; the cost
    /// falls on the step: random:160:0.1, 1,024 AGVs, p50 5.8 ms against
    /// 0.8 ms off it).
    InStep,
    /// On a thread of its own, for the real-time loop: the step follows
    /// paths and asks for new ones, which come a step or more later; the
    /// search is not cut short.
    OffStep,
    /// Off the step, the step waiting for the answers to its asks before
    /// it uses them: a planner that keeps up within the step, reproducibly
    /// (evaluations and tests; the search is not cut short).
    #[default]
    OffStepInLockstep,
}

impl Default for GuidePathConfig {
    /// Measured on the shared MovingAI maps (six scenarios, README,
    /// "Congestion-aware guide paths", "Half the vertex flow" and
    /// "Measured delays"): half an HR-step for each other path through a
    /// grid within 128 HR-steps' cost of the start, a quarter beyond, 4
    /// HR-steps for each one the other way, and 4 for each HR-step waited
    /// there per visit lately. At a whole HR-step a path each, paths on
    /// open floor turned to dodge a path or two, and each turn is a stop
    /// (random:160:0.1, 1,024 AGVs, the first paths: 10.9 turns in their
    /// first 77 grids, 9.3 at half, 4.9 without traffic). A quarter
    /// throughout helped that cell and cost random:40:0.1 (64 AGVs, short
    /// paths) 4%; the measured delay puts weight back where paths do wait.
    /// The path of an AGV that waited is planned again 32 HR-steps after
    /// its last ask (16 and 64 gained less; README, "Re-planned guide
    /// paths").
    fn default() -> Self {
        GuidePathConfig {
            grid: 16,
            turn: 40,
            vertex: 4,
            vertex_far: 2,
            horizon: 1024,
            contraflow: 32,
            against_aisle: 128,
            expansions_per_step: 32_768,
            planning: Planning::OffStepInLockstep,
            waypoint_ahead: 2,
            delay: 32,
            replan_after: 32,
        }
    }
}

/// Guide paths of a fleet and the traffic they plan.
pub struct GuidePaths {
    cfg: GuidePathConfig,
    /// `PATH_CAP` entries per AGV.
    paths: Vec<GridId>,
    len: Vec<u16>,
    /// Index of the AGV's last known grid on its path.
    at: Vec<u16>,
    goal: Vec<GridId>,
    /// By grid: what a search reads of a neighbour.
    traffic: Vec<GridTraffic>,
    /// By grid: HR-steps waited on it and visits, lately.
    seen: Vec<Seen>,
    ticks: u32,
    search: Search,
    budget: u32,
    planned: u64,
    deferred: u64,
}

/// The traffic planned through a grid, and its aisle convention.
#[derive(Debug, Clone, Copy, Default)]
struct GridTraffic {
    /// Guide paths through the grid (their parts not yet travelled).
    load: u16,
    /// Guide paths leaving it, by `Dir` code.
    flow: [u16; 4],
    /// Bit d: entering along `Dir` d goes against its aisle convention.
    against: u16,
    /// The measured delay's cost of entering it.
    delay: u16,
}

/// What the step saw of a grid lately: HR-steps AGVs waited on it, and
/// visits (stops and passes along paths).
#[derive(Debug, Clone, Copy, Default)]
struct Seen {
    waits: u16,
    visits: u16,
}

/// HR-steps after which what was seen counts half.
const HALF_LIFE: u32 = 64;

/// The best cost found to a search state, and the state it came from.
#[derive(Debug, Clone, Copy)]
struct Reached {
    g: u32,
    parent: u32,
}

const UNREACHED: Reached = Reached {
    g: NONE,
    parent: NONE,
};

/// A* buffers by state `4 grid + heading`.
struct Search {
    reached: Vec<Reached>,
    touched: Vec<u32>,
    /// By f, larger g first, then the smaller state.
    open: OpenList,
}

impl GuidePaths {
    /// Buffers for `agents` AGVs on `map`.
    pub fn new(map: &CoarseMap, agents: usize, cfg: GuidePathConfig) -> GuidePaths {
        let states = map.len() * 4;
        // A search pushes its 4 start states and at most 4 per expansion,
        // within one HR-step's expansions: neither buffer reallocates. (A
        // budget of `4 * grids`, the planner thread's, lets every search
        // end: no state is expanded twice, the heuristic is consistent.)
        let pushes = (cfg.expansions_per_step as usize + 1) * 4;
        GuidePaths {
            cfg,
            paths: vec![0; agents * PATH_CAP],
            len: vec![0; agents],
            at: vec![0; agents],
            goal: vec![NONE; agents],
            traffic: {
                let aisles = AisleConventions::derive(map);
                (0..map.len() as GridId)
                    .map(|g| GridTraffic {
                        against: Dir::ALL
                            .iter()
                            .filter(|&&d| aisles.against(g, d))
                            .map(|&d| 1 << d.code())
                            .sum(),
                        ..GridTraffic::default()
                    })
                    .collect()
            },
            seen: vec![Seen::default(); map.len()],
            ticks: 0,
            search: Search {
                reached: vec![UNREACHED; states],
                touched: Vec::with_capacity(pushes.min(states)),
                open: OpenList::with_capacity(pushes),
            },
            budget: cfg.expansions_per_step,
            planned: 0,
            deferred: 0,
        }
    }

    /// Paths planned so far, and plans put off for want of this step's
    /// expansions.
    pub fn counts(&self) -> (u64, u64) {
        (self.planned, self.deferred)
    }

    /// Guide paths through `grid` (their parts not yet travelled).
    pub fn load(&self, grid: GridId) -> u16 {
        self.traffic[grid as usize].load
    }

    /// The guide path of `agv` from its last known grid on.
    #[cfg(test)]
    pub(super) fn path(&self, agv: u32) -> impl Iterator<Item = GridId> + '_ {
        let a = agv as usize;
        (self.at[a] as usize..self.len[a] as usize).map(move |k| self.grid(a, k))
    }

    /// An AGV rests on `grid` to decide: it waited there since the last
    /// HR-step (`waited`), or it just stopped (a visit).
    pub(super) fn seen(&mut self, grid: GridId, waited: bool) {
        let g = grid as usize;
        let Some(s) = self.seen.get_mut(g) else {
            return;
        };
        if waited {
            s.waits = s.waits.saturating_add(1);
        } else {
            s.visits = s.visits.saturating_add(1);
        }
        self.reprice(g);
    }

    /// Prices grid `g`'s HR-steps waited per visit into its traffic (a wait
    /// without a visit seen is one visit's: the stop before it has faded).
    fn reprice(&mut self, g: usize) {
        let s = self.seen[g];
        let per_visit = self.cfg.delay * u32::from(s.waits) / u32::from(s.visits.max(1));
        self.traffic[g].delay = per_visit.min(u32::from(u16::MAX)) as u16;
    }

    /// An HR-step ended: what was seen fades.
    pub(super) fn tick(&mut self) {
        self.ticks += 1;
        if !self.ticks.is_multiple_of(HALF_LIFE) || self.cfg.delay == 0 {
            return;
        }
        for g in 0..self.seen.len() {
            let s = &mut self.seen[g];
            if s.waits | s.visits == 0 {
                continue;
            }
            s.waits /= 2;
            s.visits /= 2;
            self.reprice(g);
        }
    }

    /// Starts a new HR-step's expansion budget.
    pub(super) fn new_step(&mut self) {
        self.budget = self.cfg.expansions_per_step;
    }

    /// The kept entries of `a`'s path (A* states `4 grid + heading`), from
    /// its start.
    pub(super) fn entries(&self, a: usize) -> &[u32] {
        &self.paths[a * PATH_CAP..][..self.len[a] as usize]
    }

    /// Forgets the path of `agv` (a new task, or none).
    pub(super) fn reset(&mut self, agv: u32) {
        let a = agv as usize;
        if a < self.len.len() {
            self.release(a, self.len[a] as usize);
            self.goal[a] = NONE;
        }
    }

    /// Grid of path entry `k` of `a` (entries are A* states, `4 grid +
    /// heading`: the heading is the direction of the move into the grid).
    fn grid(&self, a: usize, k: usize) -> GridId {
        self.paths[a * PATH_CAP + k] / 4
    }

    /// Direction of the move from path entry `k` of `a` to entry `k + 1`.
    fn heading(&self, a: usize, k: usize) -> Dir {
        Dir::ALL[(self.paths[a * PATH_CAP + k + 1] % 4) as usize]
    }

    /// Adds (`+1`) or removes (`-1`) the path grids `from..to` of `a` to
    /// or from the traffic.
    fn count(&mut self, a: usize, from: usize, to: usize, add: bool) {
        let len = self.len[a] as usize;
        let bump = |x: &mut u16| {
            *x = if add {
                x.saturating_add(1)
            } else {
                x.saturating_sub(1)
            }
        };
        for k in from..to {
            let v = self.grid(a, k) as usize;
            bump(&mut self.traffic[v].load);
            if k + 1 < len {
                let d = self.heading(a, k).code() as usize;
                bump(&mut self.traffic[v].flow[d]);
            }
        }
    }

    /// `a` has passed the path grids before index `to`: each is a visit,
    /// and leaves the traffic.
    pub(super) fn passed(&mut self, a: usize, to: usize) {
        for k in self.at[a] as usize..to.min(self.len[a] as usize) {
            let g = self.grid(a, k) as usize;
            self.seen[g].visits = self.seen[g].visits.saturating_add(1);
            self.reprice(g);
        }
        self.release(a, to);
    }

    /// Takes the path grids before index `to` of `a` out of the traffic.
    pub(super) fn release(&mut self, a: usize, to: usize) {
        let from = self.at[a] as usize;
        if to > from {
            self.count(a, from, to, false);
        }
        self.at[a] = to as u16; // to <= len <= PATH_CAP
        if to >= self.len[a] as usize {
            self.len[a] = 0;
            self.at[a] = 0;
        }
    }

    /// Plans a path for `a` from `from` to `goal` against the traffic;
    /// false when this step's expansions ran out first.
    pub(super) fn plan(&mut self, map: &CoarseMap, a: usize, from: GridId, goal: GridId) -> bool {
        self.release(a, self.len[a] as usize);
        self.goal[a] = goal;
        let end = self.search(map, from, goal);
        let Some(end) = end else {
            self.deferred += 1;
            return false;
        };
        self.planned += 1;
        // Walk back from the goal; keep the first PATH_CAP grids.
        let mut n = 0;
        let mut s = end;
        while s != NONE {
            n += 1;
            s = self.search.reached[s as usize].parent;
        }
        let keep = n.min(PATH_CAP);
        let base = a * PATH_CAP;
        let mut s = end;
        for k in (0..n).rev() {
            if k < keep {
                self.paths[base + k] = s;
            }
            s = self.search.reached[s as usize].parent;
        }
        self.len[a] = keep as u16;
        self.at[a] = 0;
        self.count(a, 0, keep, true);
        true
    }

    /// A* over (grid, heading); the goal's state, its parents in
    /// `search.reached`.
    fn search(&mut self, map: &CoarseMap, from: GridId, goal: GridId) -> Option<u32> {
        let Search {
            reached,
            touched,
            open,
        } = &mut self.search;
        for &s in touched.iter() {
            reached[s as usize] = UNREACHED;
        }
        touched.clear();
        let cfg = self.cfg;
        let (gr, gc) = map.row_col(goal);
        // Manhattan distance at cruise: consistent, since a move costs at
        // least a grid (the open list relies on it).
        let h = |(r, c): (i32, i32)| cfg.grid * ((r - gr).unsigned_abs() + (c - gc).unsigned_abs());
        let vertex = |g: u32| {
            if g < cfg.horizon {
                cfg.vertex
            } else {
                cfg.vertex_far
            }
        };
        let h_from = h(map.row_col(from));
        open.clear(h_from);
        // At rest on `from` the AGV may set off in any direction.
        for d in 0..4 {
            let s = from * 4 + d;
            reached[s as usize].g = 0;
            touched.push(s);
            open.push(h_from, 0, s);
        }
        while let Some((_, gs, s)) = open.pop() {
            let (v, heading) = (s / 4, s % 4);
            if gs > reached[s as usize].g {
                continue; // a stale entry
            }
            if v == goal {
                return Some(s);
            }
            if self.budget == 0 {
                return None;
            }
            self.budget -= 1;
            let (r, c) = map.row_col(v);
            for d in Dir::ALL {
                let Some(n) = map.free_neighbor(v, d) else {
                    continue;
                };
                let turn = if d as u32 != heading && v != from {
                    cfg.turn
                } else {
                    0
                };
                let at = self.traffic[n as usize];
                let contra = u32::from(at.flow[d.reverse() as usize]);
                let against = u32::from(at.against >> d.code() & 1);
                let cost = cfg.grid
                    + turn
                    + vertex(gs) * u32::from(at.load)
                    + cfg.contraflow * contra
                    + cfg.against_aisle * against
                    + u32::from(at.delay);
                let t = n * 4 + d as u32;
                let ng = gs.saturating_add(cost);
                let best = &mut reached[t as usize];
                if ng < best.g {
                    if best.g == NONE {
                        touched.push(t);
                    }
                    *best = Reached { g: ng, parent: s };
                    let (dr, dc) = d.delta();
                    open.push(ng.saturating_add(h((r + dr, c + dc))), ng, t);
                }
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn free(m: &CoarseMap) -> impl Iterator<Item = GridId> {
        0..m.len() as GridId
    }

    #[test]
    fn a_path_turns_once_on_open_ground_and_leaves_no_traffic_when_reset() {
        let m = CoarseMap::new_free("t", 6, 6).unwrap();
        let mut gp = GuidePaths::new(&m, 1, GuidePathConfig::default());
        assert!(gp.plan(&m, 0, 0, 35));
        let p: Vec<_> = gp.path(0).collect();
        assert_eq!((p.len(), p[0], p[10]), (11, 0, 35), "{p:?}");
        let turns = (1..10)
            .filter(|&k| gp.heading(0, k - 1) != gp.heading(0, k))
            .count();
        assert_eq!(turns, 1, "{p:?}");
        assert!(p.iter().all(|&g| gp.load(g) == 1));
        gp.reset(0);
        assert!(free(&m).all(|g| gp.load(g) == 0));
        assert!(gp.traffic.iter().all(|t| t.flow == [0; 4]));
    }

    #[test]
    fn contraflow_sends_the_second_stream_down_another_row() {
        let m = CoarseMap::new_free("t", 9, 5).unwrap();
        let (l, r) = (2 * 9, 2 * 9 + 8);
        let mut gp = GuidePaths::new(&m, 2, GuidePathConfig::default());
        assert!(gp.plan(&m, 0, l, r) && gp.plan(&m, 1, r, l));
        let (first, second): (Vec<_>, Vec<_>) = (gp.path(0).collect(), gp.path(1).collect());
        assert_eq!(first.len(), 9, "the straight run: {first:?}");
        let shared = second.iter().filter(|g| first.contains(g)).count();
        assert_eq!(shared, 2, "only start and goal: {first:?} {second:?}");
        // Without traffic costs both take the straight run.
        let cfg = GuidePathConfig {
            vertex: 0,
            vertex_far: 0,
            contraflow: 0,
            ..GuidePathConfig::default()
        };
        let mut gp = GuidePaths::new(&m, 2, cfg);
        assert!(gp.plan(&m, 0, l, r) && gp.plan(&m, 1, r, l));
        assert_eq!(gp.path(1).count(), 9);
    }

    /// An AGV stops on `grid` and waits there `steps` HR-steps.
    fn stop_and_wait(gp: &mut GuidePaths, grid: GridId, steps: u32) {
        gp.seen(grid, false);
        for _ in 0..steps {
            gp.seen(grid, true);
        }
    }

    #[test]
    fn a_grid_where_agvs_waited_is_routed_around_until_the_waits_fade() {
        let m = CoarseMap::new_free("t", 9, 5).unwrap();
        let (l, mid, r) = (2 * 9, 2 * 9 + 4, 2 * 9 + 8);
        let mut gp = GuidePaths::new(&m, 1, GuidePathConfig::default());
        assert!(gp.plan(&m, 0, l, r));
        assert!(gp.path(0).any(|g| g == mid), "the straight run");
        // An AGV stopped in the middle and waited 20 HR-steps.
        stop_and_wait(&mut gp, mid, 20);
        assert_eq!(gp.traffic[mid as usize].delay, 32 * 20);
        assert!(gp.plan(&m, 0, l, r));
        assert!(gp.path(0).all(|g| g != mid), "around it");
        // Five half-lives later nothing of the waits is left.
        for _ in 0..5 * HALF_LIFE {
            gp.tick();
        }
        assert_eq!(gp.traffic[mid as usize].delay, 0);
        assert!(gp.plan(&m, 0, l, r));
        assert!(gp.path(0).any(|g| g == mid), "straight again");
    }

    #[test]
    fn a_grid_passed_on_a_path_counts_a_visit_that_dilutes_its_waits() {
        let m = CoarseMap::new_free("t", 9, 5).unwrap();
        let (l, mid, r) = (2 * 9, 2 * 9 + 4, 2 * 9 + 8);
        let mut gp = GuidePaths::new(&m, 1, GuidePathConfig::default());
        assert!(gp.plan(&m, 0, l, r));
        assert_eq!(gp.path(0).nth(4), Some(mid));
        // One AGV stopped there and waited 4 HR-steps; this one passes.
        stop_and_wait(&mut gp, mid, 4);
        gp.passed(0, 5);
        assert_eq!(gp.traffic[mid as usize].delay, 32 * 4 / 2);
        assert_eq!(gp.seen[r as usize].visits, 0, "not passed yet");
        assert_eq!(gp.path(0).next(), Some(2 * 9 + 5));
    }

    #[test]
    fn a_search_past_the_step_budget_is_put_off() {
        let m = CoarseMap::new_free("t", 30, 30).unwrap();
        let cfg = GuidePathConfig {
            expansions_per_step: 10,
            ..GuidePathConfig::default()
        };
        let mut gp = GuidePaths::new(&m, 1, cfg);
        gp.new_step();
        assert!(!gp.plan(&m, 0, 0, 899));
        assert_eq!((gp.path(0).count(), gp.counts()), (0, (0, 1)));
        // A short one still fits a new step.
        gp.new_step();
        assert!(gp.plan(&m, 0, 0, 2));
        assert_eq!((gp.path(0).count(), gp.counts()), (3, (1, 1)));
        // With one expansion per state every search ends.
        let cfg = GuidePathConfig {
            expansions_per_step: 4 * 900,
            ..GuidePathConfig::default()
        };
        let mut gp = GuidePaths::new(&m, 1, cfg);
        gp.new_step();
        assert!(gp.plan(&m, 0, 0, 899));
        assert_eq!(gp.path(0).count(), 59);
    }
}
