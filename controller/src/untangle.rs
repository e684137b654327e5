//! Knots untangled by joint search (not in the paper; PIBT is not complete
//! where AGVs must pass each other through a pocket, Okumura et al., AIJ
//! 2022, and LaCAM's remedy is a search over configurations, Okumura, AAAI
//! 2023). When an AGV at rest has made no progress for [`TRIGGER_STALL`]
//! HR-steps, the grids around it ([`MAX_REGION`] at most; those of AGVs
//! that do not take part, held or faulted, are walls) and the AGVs
//! resting there ([`MAX_AGENTS`] at most; more than [`SMALL_KNOT`] only if
//! all of them off their goals are stalled too, the caller decides) become
//! a small instance. Moving AGVs inside are waited for first (gathering,
//! [`GATHER_TIMEOUT`]). A weighted A* over the joint configurations (cost:
//! moves; estimate: the goal distances of those whose goal is in the
//! region, and how much farther the others are than they started), one AGV
//! moving one grid at a time, looks for moves after which every one of
//! them whose goal lies in the region is on it, the stalled one is nearer
//! and none is farther from its goal than it was (else, when the search
//! space is spent, moves after which the stalled one is nearer and none is
//! farther). The plan is then executed move by move: its AGVs rank first,
//! the one whose turn it is goes to its next grid (one grid, no run) and
//! the others stay, until the plan is done or a move does not happen
//! within [`MOVE_TIMEOUT`] (someone took the grid).
//!
//! Real time: every buffer is sized at start-up; the search runs inside
//! the step at most [`EXPANSIONS_PER_STEP`] configurations at a time,
//! resumable, while the knot's AGVs wait (they were stalled anyway); one
//! knot is handled at a time, and a failed one waits [`COOLDOWN`] HR-steps.
//! Looking for a knot is one O(n) scan per HR-step, the rest is bounded by
//! the constants, so Asy-DVC stays O(n). The plan only orders requests:
//! claims grant every move, so safety does not rest on it.

use hr_model::map::{CoarseMap, Dir, GridId};
use shm_types::NONE_ID;
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// HR-steps without a new best goal distance after which an AGV at rest is
/// taken for part of a knot.
pub const TRIGGER_STALL: u32 = 300;
/// Grids of a knot's region at most. A parked AGV's granted run is a
/// wall of up to 6 grids, and the way round must lie inside: at 64, 4 of
/// 60 runs with a third of the fleet parked after its first grant left an
/// AGV behind one for good, at 128 one did (`agv-sim/tests/parked.rs`);
/// the shared MovingAI maps were unchanged or better (48 runs, makespan
/// geomean 0.994). Local indices are bytes: at most 254.
pub const MAX_REGION: usize = 128;
/// AGVs of a knot taken up whatever the others' progress; a larger one
/// only when every one of it off its goal is stalled too.
pub const SMALL_KNOT: usize = 3;
/// AGVs of a knot at most.
pub const MAX_AGENTS: usize = 6;
/// Configurations the search may visit.
pub const MAX_STATES: usize = 1 << 16;
/// Configurations expanded per HR-step.
pub const EXPANSIONS_PER_STEP: usize = 512;
/// HR-steps a planned move may take before the plan is given up.
pub const MOVE_TIMEOUT: u64 = 60;
/// HR-steps after a failed knot before the next search.
pub const COOLDOWN: u64 = 200;
/// HR-steps a knot may wait for its movers to come to rest.
pub const GATHER_TIMEOUT: u64 = 20;

/// An AGV of the knot as the caller sees it when the search starts.
#[derive(Debug, Clone, Copy)]
pub struct Member {
    /// Fleet index.
    pub agv: u32,
    /// The grid it rests on.
    pub at: GridId,
    /// Its goal ([`NONE_ID`]: none).
    pub goal: GridId,
}

/// What the controller is told to do with one AGV this step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// Not part of a knot.
    Free,
    /// Part of the knot: stay where it is, ranking first.
    Stay,
    /// Its planned move: go to this grid, ranking first.
    Go(GridId),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Idle,
    /// Waiting for the movers inside the region to come to rest, the AGVs
    /// at rest there staying.
    Gathering {
        seed: u32,
        since: u64,
    },
    Searching,
    Executing {
        k: usize,
        since: u64,
    },
    Cooldown {
        until: u64,
    },
}

/// One configuration visited: the state, its parent, the move into it.
#[derive(Debug, Clone, Copy)]
struct Visit {
    key: u64,
    parent: u32,
    agent: u8,
    to: u8,
    /// Moves from the start.
    moves: u32,
}

/// The knot under search or execution, and every buffer it needs.
pub struct Untangle {
    phase: Phase,
    /// Region grids by local index, and each grid's local index (u8::MAX:
    /// outside).
    region: Vec<GridId>,
    local: Vec<u8>,
    /// Local neighbours of each region grid (u8::MAX: none).
    adj: Vec<[u8; 4]>,
    members: Vec<Member>,
    /// Goal distance of each member at each region grid, row per member,
    /// and the scratch queue that grows them.
    dist: Vec<u32>,
    queue: Vec<u8>,
    /// Whether each fleet AGV is a member.
    is_member: Vec<bool>,
    /// Open-addressed set of visited configurations: indices into
    /// `visits`, [`EMPTY`] where free.
    slots: Vec<u32>,
    visits: Vec<Visit>,
    /// Visits not expanded yet, by moves + 2 x estimate (weighted A*).
    open: BinaryHeap<Reverse<(u32, u32)>>,
    /// Best fallback end found so far (a visit index).
    fallback: u32,
    plan: Vec<(u32, GridId)>,
    /// The stalled AGV of the last knot taken up (the next look for one
    /// starts after it).
    last_seed: u32,
}

const EMPTY: u32 = u32::MAX;

impl Untangle {
    /// Buffers for `map` and a fleet of `agents`.
    pub fn new(map: &CoarseMap, agents: usize) -> Untangle {
        Untangle {
            phase: Phase::Idle,
            region: Vec::with_capacity(MAX_REGION),
            local: vec![u8::MAX; map.len()],
            adj: Vec::with_capacity(MAX_REGION),
            members: Vec::with_capacity(MAX_AGENTS),
            dist: Vec::with_capacity(MAX_AGENTS * MAX_REGION),
            queue: Vec::with_capacity(MAX_REGION),
            is_member: vec![false; agents],
            slots: vec![EMPTY; 2 * MAX_STATES],
            visits: Vec::with_capacity(MAX_STATES),
            open: BinaryHeap::with_capacity(MAX_STATES),
            fallback: EMPTY,
            // A path visits each configuration once at most.
            plan: Vec::with_capacity(MAX_STATES),
            last_seed: u32::MAX,
        }
    }

    /// Where the look for a stalled AGV among `n` starts: after the last
    /// knot's, round robin. A rotation by HR-step let one AGV whose goal
    /// a parked AGV holds (never solvable) be found first at every look,
    /// 300 HR-steps apart, and keep the search from an AGV it could help
    /// (seen on random:30:0.1 with a third of the fleet parked).
    pub fn first_to_look(&self, n: usize) -> usize {
        (self.last_seed.wrapping_add(1) as usize) % n.max(1)
    }

    /// Whether a new knot may be taken up at step `t`.
    pub fn ready(&mut self, t: u64) -> bool {
        if let Phase::Cooldown { until } = self.phase
            && t >= until
        {
            self.phase = Phase::Idle;
        }
        self.phase == Phase::Idle
    }

    /// Whether a knot is being gathered, searched or executed.
    pub fn busy(&self) -> bool {
        !matches!(self.phase, Phase::Idle | Phase::Cooldown { .. })
    }

    /// The stalled AGV of the knot being gathered, if one is.
    pub fn gathering(&self) -> Option<u32> {
        match self.phase {
            Phase::Gathering { seed, .. } => Some(seed),
            _ => None,
        }
    }

    /// Holds the knot around `members[0]` while AGVs moving inside its
    /// region come to rest: `members` (those at rest) stay meanwhile.
    /// False once it has waited [`GATHER_TIMEOUT`] HR-steps.
    pub fn gather(&mut self, members: &[Member], t: u64) -> bool {
        let since = match self.phase {
            Phase::Gathering { since, .. } => since,
            _ => t,
        };
        if t > since + GATHER_TIMEOUT || members.len() > MAX_AGENTS {
            return false;
        }
        self.set_members(members);
        self.phase = Phase::Gathering {
            seed: members[0].agv,
            since,
        };
        true
    }

    fn set_members(&mut self, members: &[Member]) {
        if let Some(seed) = members.first() {
            self.last_seed = seed.agv;
        }
        for m in &self.members {
            self.is_member[m.agv as usize] = false;
        }
        self.members.clear();
        self.members.extend_from_slice(members);
        for m in members {
            self.is_member[m.agv as usize] = true;
        }
    }

    /// The region around `seed` (breadth first over free grids, at most
    /// [`MAX_REGION`]), for the caller to list the AGVs resting in it.
    /// `walled` grids are left out: those of AGVs that do not take part
    /// (held, faulted, a lost driver's), walls to the knot as to its moves.
    pub fn region_around(
        &mut self,
        map: &CoarseMap,
        seed: GridId,
        walled: impl Fn(GridId) -> bool,
    ) -> &[GridId] {
        self.clear_region();
        self.region.push(seed);
        self.local[seed as usize] = 0;
        let mut k = 0;
        while k < self.region.len() && self.region.len() < MAX_REGION {
            let g = self.region[k];
            k += 1;
            for d in Dir::ALL {
                if let Some(u) = map.free_neighbor(g, d)
                    && self.local[u as usize] == u8::MAX
                    && self.region.len() < MAX_REGION
                    && !walled(u)
                {
                    self.local[u as usize] = self.region.len() as u8;
                    self.region.push(u);
                }
            }
        }
        &self.region
    }

    /// Keeps the first `len` grids of the region built last (breadth-first
    /// order, so the nearest), leaving the AGVs beyond outside the knot.
    pub fn truncate_region(&mut self, len: usize) {
        for &g in self.region.get(len..).unwrap_or(&[]) {
            self.local[g as usize] = u8::MAX;
        }
        self.region.truncate(len);
    }

    fn clear_region(&mut self) {
        for &g in &self.region {
            self.local[g as usize] = u8::MAX;
        }
        self.region.clear();
    }

    /// Starts a search over `members` (resting in the region last built;
    /// the first is the stalled one). Goal distances over the region are
    /// grown from each member's own grid, `here(i)` being member `i`'s
    /// there and `step(i, from, d, to)` its distance at a neighbour `to` of
    /// `from`, where it is `d` (O(1) each with a guidance field). False (and
    /// nothing started) when there are too many, too few, or the first has
    /// no goal.
    pub fn start(
        &mut self,
        map: &CoarseMap,
        members: &[Member],
        here: impl Fn(usize) -> u32,
        step: impl Fn(usize, GridId, u32, GridId) -> u32,
    ) -> bool {
        if members.len() > MAX_AGENTS || members.is_empty() {
            return false;
        }
        if members[0].goal == NONE_ID {
            return false;
        }
        if members.iter().any(|m| self.local[m.at as usize] == u8::MAX) {
            return false;
        }
        self.adj.clear();
        for &g in &self.region {
            let mut a = [u8::MAX; 4];
            for (slot, d) in a.iter_mut().zip(Dir::ALL) {
                if let Some(u) = map.free_neighbor(g, d) {
                    *slot = self.local[u as usize];
                }
            }
            self.adj.push(a);
        }
        self.set_members(members);
        self.dist.clear();
        let len = self.region.len();
        for (i, m) in members.iter().enumerate() {
            let row = self.dist.len();
            self.dist.resize(row + len, u32::MAX);
            if m.goal == NONE_ID {
                self.dist[row..].fill(0);
                continue;
            }
            let first = self.local[m.at as usize];
            self.dist[row + first as usize] = here(i);
            self.queue.clear();
            self.queue.push(first);
            let mut k = 0;
            while k < self.queue.len() {
                let l = self.queue[k];
                k += 1;
                let d = self.dist[row + l as usize];
                for to in self.adj[l as usize] {
                    if to != u8::MAX && self.dist[row + to as usize] == u32::MAX {
                        let (a, b) = (self.region[l as usize], self.region[to as usize]);
                        self.dist[row + to as usize] = step(i, a, d, b).min(u32::MAX - 1);
                        self.queue.push(to);
                    }
                }
            }
        }
        self.slots.fill(EMPTY);
        self.visits.clear();
        self.open.clear();
        self.fallback = EMPTY;
        let key = self.key_of(members.iter().map(|m| self.local[m.at as usize]));
        self.insert(key, EMPTY, 0, 0);
        self.phase = Phase::Searching;
        true
    }

    fn key_of(&self, locals: impl Iterator<Item = u8>) -> u64 {
        locals
            .enumerate()
            .fold(0u64, |k, (i, l)| k | (u64::from(l) << (8 * i)))
    }

    fn at(key: u64, i: usize) -> u8 {
        (key >> (8 * i)) as u8
    }

    /// Inserts `key` if new; false if seen or the table is full.
    fn insert(&mut self, key: u64, parent: u32, agent: u8, to: u8) -> bool {
        if self.visits.len() >= MAX_STATES {
            return false;
        }
        let mask = self.slots.len() - 1;
        let mut h = (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 20) as usize & mask;
        loop {
            match self.slots[h] {
                EMPTY => break,
                v if self.visits[v as usize].key == key => return false,
                _ => h = (h + 1) & mask,
            }
        }
        let moves = match parent {
            EMPTY => 0,
            p => self.visits[p as usize].moves + 1,
        };
        let index = self.visits.len() as u32;
        self.slots[h] = index;
        self.visits.push(Visit {
            key,
            parent,
            agent,
            to,
            moves,
        });
        let f = moves.saturating_add(self.estimate(key).saturating_mul(2));
        self.open.push(Reverse((f, index)));
        true
    }

    /// Moves still needed at least, roughly: goal distances of the members
    /// whose goal is in the region, and how much farther the others are
    /// than they started.
    fn estimate(&self, key: u64) -> u32 {
        let start = self.visits.first().map_or(key, |v| v.key);
        let mut h = 0u32;
        for (i, m) in self.members.iter().enumerate() {
            let now = self.d(i, Self::at(key, i));
            h = h.saturating_add(match self.goal_here(m) {
                true => now,
                false => now.saturating_sub(self.d(i, Self::at(start, i))),
            });
        }
        h
    }

    /// Whether `m`'s goal lies in the region.
    fn goal_here(&self, m: &Member) -> bool {
        m.goal != NONE_ID && self.local[m.goal as usize] != u8::MAX
    }

    /// Goal distance of member `i` at local grid `l`.
    fn d(&self, i: usize, l: u8) -> u32 {
        self.dist[i * self.region.len() + l as usize]
    }

    /// (every goal in the region reached, the stalled one nearer and
    /// nobody farther: the plan's aim; the stalled one nearer and nobody
    /// farther: a fallback). Nearer is part of the aim: with the stalled
    /// one's goal outside the region, a member without a goal stepping
    /// aside met the rest of it, and knots of one stalled AGV and an idle
    /// one made one-move plans for the idle one, knot after knot (seen
    /// beside a parked AGV on random:30:0.1: 8,000 HR-steps).
    fn judge(&self, key: u64) -> (bool, bool) {
        let start = self.visits[0].key;
        let (mut full, mut none_worse) = (true, true);
        for (i, m) in self.members.iter().enumerate() {
            let (now, was) = (self.d(i, Self::at(key, i)), self.d(i, Self::at(start, i)));
            none_worse &= now <= was;
            full &= !self.goal_here(m) || now == 0;
        }
        let nearer = self.d(0, Self::at(key, 0)) < self.d(0, Self::at(start, 0));
        (full && nearer && none_worse, nearer && none_worse)
    }

    /// Runs at most [`EXPANSIONS_PER_STEP`] expansions of the search; when
    /// it ends, the plan (if any) starts executing at step `t`.
    pub fn search(&mut self, t: u64) {
        if self.phase != Phase::Searching {
            return;
        }
        let n = self.members.len();
        for _ in 0..EXPANSIONS_PER_STEP {
            let Some(Reverse((_, v))) = self.open.pop() else {
                return self.finish(self.fallback, t);
            };
            let key = self.visits[v as usize].key;
            let (full, nearer) = self.judge(key);
            if full && v != 0 {
                return self.finish(v, t);
            }
            if nearer && self.fallback == EMPTY {
                self.fallback = v;
            }
            for i in 0..n {
                let here = Self::at(key, i);
                for to in self.adj[here as usize] {
                    if to == u8::MAX || (0..n).any(|j| Self::at(key, j) == to) {
                        continue;
                    }
                    let next = key & !(0xffu64 << (8 * i)) | (u64::from(to) << (8 * i));
                    if !self.insert(next, v, i as u8, to) && self.visits.len() >= MAX_STATES {
                        return self.finish(self.fallback, t);
                    }
                }
            }
        }
    }

    /// Turns the path to visit `end` into the plan, or gives up.
    fn finish(&mut self, end: u32, t: u64) {
        self.plan.clear();
        let mut v = end;
        while v != EMPTY && v != 0 {
            let x = self.visits[v as usize];
            let m = self.members[x.agent as usize];
            self.plan.push((m.agv, self.region[x.to as usize]));
            v = x.parent;
        }
        self.plan.reverse();
        if self.plan.is_empty() {
            self.give_up(t);
        } else {
            self.phase = Phase::Executing { k: 0, since: t };
        }
    }

    /// Ends the knot; the next search waits [`COOLDOWN`] HR-steps.
    pub fn give_up(&mut self, t: u64) {
        self.end();
        self.phase = Phase::Cooldown {
            until: t + COOLDOWN,
        };
    }

    fn end(&mut self) {
        for m in &self.members {
            self.is_member[m.agv as usize] = false;
        }
        self.members.clear();
        self.plan.clear();
        self.clear_region();
        self.phase = Phase::Idle;
    }

    /// Advances the plan at step `t`: `rests(agv)` is the grid an AGV
    /// rests on (None while it moves).
    pub fn advance(&mut self, t: u64, rests: impl Fn(u32) -> Option<GridId>) {
        let Phase::Executing { mut k, mut since } = self.phase else {
            return;
        };
        while k < self.plan.len() && rests(self.plan[k].0) == Some(self.plan[k].1) {
            k += 1;
            since = t;
        }
        if k >= self.plan.len() {
            return self.end();
        }
        if t > since + MOVE_TIMEOUT {
            return self.give_up(t);
        }
        self.phase = Phase::Executing { k, since };
    }

    /// What `agv` is to do this step.
    pub fn order(&self, agv: u32) -> Order {
        if !self.is_member.get(agv as usize).is_some_and(|&m| m) {
            return Order::Free;
        }
        match self.phase {
            Phase::Executing { k, .. } if self.plan[k].0 == agv => Order::Go(self.plan[k].1),
            _ => Order::Stay,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Corridor 4-5-6-7 with a pocket 1 above grid 5.
    fn corridor_with_pocket() -> CoarseMap {
        let mut map = CoarseMap::new_free("t", 4, 2).unwrap();
        for g in [0, 2, 3] {
            map.set_blocked(g, true);
        }
        map
    }

    /// AGV 0 on 5 heading for 7, AGV 1 on 6 heading for 4.
    fn facing() -> [Member; 2] {
        let m = |agv, at, goal| Member { agv, at, goal };
        [m(0, 5, 7), m(1, 6, 4)]
    }

    /// Runs a search to its end on `map` and returns the plan.
    fn plan(map: &CoarseMap, members: &[Member]) -> Vec<(u32, GridId)> {
        let mut dist = vec![0u16; map.len()];
        let mut q = vec![0; map.len()];
        let fields: Vec<Vec<u16>> = (0..map.len() as GridId)
            .map(|g| {
                map.bfs_distances(g, &mut dist, &mut q);
                dist.clone()
            })
            .collect();
        let mut u = Untangle::new(map, 8);
        u.region_around(map, members[0].at, |_| false);
        let d = |i: usize, g: GridId| u32::from(fields[members[i].goal as usize][g as usize]);
        assert!(u.start(
            map,
            members,
            |i| d(i, members[i].at),
            |i, _, _, to| d(i, to)
        ));
        for t in 0..1000 {
            u.search(t);
            if !matches!(u.phase, Phase::Searching) {
                break;
            }
        }
        u.plan.clone()
    }

    #[test]
    fn two_agvs_facing_in_a_corridor_pass_through_the_pocket() {
        let map = corridor_with_pocket();
        let members = facing();
        let p = plan(&map, &members);
        // Replay it: one grid at a time, never onto another AGV.
        let mut pos = [5, 6];
        for &(a, to) in &p {
            let from = pos[a as usize];
            assert!(
                Dir::ALL
                    .into_iter()
                    .any(|d| map.free_neighbor(from, d) == Some(to))
            );
            assert!(!pos.contains(&to), "onto another AGV");
            pos[a as usize] = to;
        }
        assert_eq!(pos, [7, 4], "both home after {p:?}");
    }

    #[test]
    fn no_plan_when_the_stalled_agv_cannot_get_nearer() {
        // Row 1 is a corridor 6..=11, grids 4 and 5 above its right end.
        // AGV 0 on 9 heads for 6, a parked AGV holds 8 (walled), AGV 1
        // rests on 10 without a goal: nothing brings AGV 0 nearer, and a
        // step aside by AGV 1 alone is no plan.
        let mut map = CoarseMap::new_free("t", 6, 2).unwrap();
        for g in 0..4 {
            map.set_blocked(g, true);
        }
        let members = [
            Member {
                agv: 0,
                at: 9,
                goal: 6,
            },
            Member {
                agv: 1,
                at: 10,
                goal: NONE_ID,
            },
        ];
        let mut u = Untangle::new(&map, 2);
        let region = u.region_around(&map, 9, |g| g == 8).to_vec();
        assert!(!region.contains(&8) && !region.contains(&6), "{region:?}");
        let manhattan = |g: GridId| {
            let (a, b) = (map.row_col(6), map.row_col(g));
            a.0.abs_diff(b.0) + a.1.abs_diff(b.1)
        };
        assert!(u.start(
            &map,
            &members,
            |_| manhattan(9),
            |_, _, _, to| manhattan(to)
        ));
        for t in 0..100 {
            u.search(t);
        }
        assert!(u.plan.is_empty(), "{:?}", u.plan);
        assert!(!u.busy(), "given up");
    }

    #[test]
    fn orders_follow_the_plan_and_it_ends() {
        let map = corridor_with_pocket();
        let members = facing();
        let mut u = Untangle::new(&map, 2);
        u.region_around(&map, 5, |_| false);
        let manhattan = |i: usize, g: GridId| {
            let (a, b) = (map.row_col(members[i].goal), map.row_col(g));
            a.0.abs_diff(b.0) + a.1.abs_diff(b.1)
        };
        u.start(
            &map,
            &members,
            |i| manhattan(i, members[i].at),
            |i, _, _, to| manhattan(i, to),
        );
        while u.phase == Phase::Searching {
            u.search(0);
        }
        assert!(matches!(u.phase, Phase::Executing { .. }));
        let p = u.plan.clone();
        let mut pos = [5u32, 6];
        for (t, &(a, to)) in p.iter().enumerate() {
            assert_eq!(u.order(a), Order::Go(to));
            assert_eq!(u.order(1 - a), Order::Stay);
            pos[a as usize] = to;
            u.advance(t as u64, |x| Some(pos[x as usize]));
        }
        assert!(!u.busy(), "done");
        assert_eq!(u.order(0), Order::Free);
        assert_eq!(pos, [7, 4]);
    }
}
