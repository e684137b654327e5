//! Coordination of the AGVs at rest by priority inheritance with
//! backtracking ([`crate::pibt`], Okumura et al., AIJ 2022): after the macro
//! policy ranked the actions of the AGVs it was asked about, every AGV
//! resting on a grid center under control takes part. In descending
//! priority each tries its ranked grids, pushing resting AGVs out of its
//! way; the pushed inherit its turn and move on, or the pusher backtracks.
//!
//! Priority: HR-steps since the AGV got its goal or last stood on it (zero
//! there or without one), PIBT's clock, so that the longest-travelling AGV
//! eventually goes first until it arrives, and one pushed off its goal
//! ranks low and does not fight back; ties by a per-AGV order redrawn
//! every [`TIE_EPOCH_STEPS`]. Above them rank the AGVs whose best move
//! goes with the flow through a 1-wide grid ([`crate::door_flow`]), and
//! above those a knot's plan ([`crate::untangle`]). A pushed AGV ranks its
//! grids by its own goal distance and gets out of its pusher's way
//! ([`Terrain::evasion`]). The paper's key (velocity, obstacle awareness,
//! local flexibility) still orders the moving AGVs among themselves
//! (exclusion zones, [`super::asy`]).
//!
//! Where a moving AGV holds the grid an AGV ranks best, it waits for it
//! a while rather than side-stepping ([`MOVER_PATIENCE`]): on the HR-Map
//! a side-step costs whole stops.
//!
//! An AGV whose goal in a dead end (or at its mouth) lies on the way to
//! another one's deeper goal is deferred ([`crate::dead_ends`]): it ranks
//! as if home, leaves the dead end and may not go deeper towards its goal,
//! nor below it, until the deeper goals are reached. An AGV home rests unless pushed, whatever the policy says
//! (Alt-DVC asks it too).
//!
//! A grid is closed to a resting AGV when an AGV that does not take part
//! (moving, held, faulted) holds it, except the grid a mover is leaving
//! behind it. Exclusion zones do not close grids to coordinated moves:
//! measured on the shared MovingAI maps and the lifelong warehouse, letting
//! zones cut them left rooms gridlocked and lost a quarter of the warehouse
//! throughput, and the claims keep every such move safe regardless. The
//! moves decided here become requests ([`super::requests`]) that the claims
//! check, so a plan can delay an AGV but never make it collide.
//!
//! Cost: O(participants) candidate checks, each O(1) on flat arrays, and
//! a radix sort of the participants by their 64-bit priority (eight passes
//! of 256 buckets): O(n) per HR-step, as the rest of Asy-DVC.

use super::{AGV_CHUNK, AgvStatus, Controller};
use crate::claims::ClaimTable;
use crate::dead_ends::DeadEnds;
use crate::guidance::{Anchor, GuidanceFields};
use crate::pibt::{Access, CANDIDATES, Ground, Inheritance};
use crate::policy::{MacroAction, Preference};
use crate::untangle::{MAX_AGENTS, Member, Order, SMALL_KNOT, TRIGGER_STALL, Untangle};
use crate::waiting::WaitTracker;
use hr_model::map::{CoarseMap, Dir, GridId};
use hr_model::velocity_modes::DecisionPoint;
use hr_model::view::AgvView;
use shm_types::NONE_ID;

/// HR-steps an AGV at rest waits for a moving AGV to clear the grid it
/// ranks best before it takes its next-best one. PIBT takes the next-best
/// grid at once; on the HR-Map that side-step costs a run start now and
/// usually a turn back later (5 HR-steps each: AGVs turn only at rest),
/// while a mover clears its grid within a few HR-steps. Traced on
/// random:160:0.1 with 1,024 AGVs (seed 1): 30 runs per AGV against 7.9 on
/// its fewest-turn shortest path, AGVs leaving a 41-grid straight run for
/// a 4-grid one when an AGV crossed in front. A mover coming head-on
/// through a 1-wide grid is not waited for: it comes to the AGV. Measured
/// (learned policy, Asy-DVC): random:160:0.1 with 1,024 AGVs, seeds 1-3,
/// mean makespan 1,002 -> 860 and flowtime -5%; random:40:0.1 with 64,
/// 214 -> 208; on the shared MovingAI maps (scenarios 1-3) flowtime fell
/// in 7 of 8 cells (3-8%), room-64-64-8 with 100 AGVs rose 5%; lifelong
/// warehouse throughput +4-14%.
pub const MOVER_PATIENCE: u32 = 15;

/// HR-steps for which the order among AGVs of equal priority stays fixed.
/// Measured on the shared MovingAI maps (-random-1, learned policy): with
/// one order for the whole run 190 of 200 AGVs reach their goals on
/// random-32-32-20 and makespan is 2,918 on the warehouse with 400; with a
/// new order every 500 HR-steps all 200 arrive and it is 2,523; every 100
/// HR-steps costs the warehouse (3,751).
pub const TIE_EPOCH_STEPS: u64 = 500;

impl Controller {
    /// Whether AGV i takes part in this step's coordination: under control
    /// and at rest on a grid center.
    pub(super) fn participates(&self, i: usize) -> bool {
        participant(&self.status, &self.views, i)
    }

    /// Decides the macro move of every participant.
    pub(super) fn coordinate(&mut self, t: u64) {
        self.inheritance.clear();
        self.order.clear();
        // Goals pending in dead ends: O(n), O(depth) per AGV that arrived,
        // left its goal or got a new one.
        for i in 0..self.n {
            let goal = self.goal[i];
            let home = self.views[i].is_some_and(|v| {
                v.rear == goal && v.motion.decision_point() == DecisionPoint::AtRest
            });
            self.dead_ends
                .track(i as u32, if home { NONE_ID } else { goal });
        }
        self.untangle_knots(t);
        for i in 0..self.n {
            if !self.participates(i) {
                continue;
            }
            let Some(v) = self.views[i] else { continue };
            self.inheritance.join(i as u32, v.rear);
            let goal = self.goal[i];
            // Deferred behind a deeper goal in a dead end: ranks as if home.
            if goal == NONE_ID || v.rear == goal || self.dead_ends.deferred(goal) {
                self.goal_since[i] = t;
            }
            let mut elapsed = (t - self.goal_since[i].min(t)).min(u32::MAX as u64 - 1);
            if self.untangle.order(i as u32) != Order::Free {
                elapsed = u32::MAX as u64; // a knot's plan goes first
            } else if self
                .best_dir(i)
                .is_some_and(|d| self.door_flow.with_flow(&self.map, v.rear, d, t))
            {
                // Then the flow through a door, by age among its AGVs.
                elapsed = (elapsed | 1 << 30).min(u32::MAX as u64 - 1);
            }
            // The order among equals (PIBT's random tie-break) is fixed for
            // an epoch: a position-dependent one would let the top AGV change
            // every step, a fixed one makes a standoff among AGVs that never
            // arrive (a pocket behind a corridor) permanent.
            let epoch = (t / TIE_EPOCH_STEPS) as u32;
            let tie =
                ((i as u32) ^ epoch.wrapping_mul(0x85EB_CA6B)).wrapping_mul(0x9E37_79B9) as u64;
            self.order.push((elapsed << 32 | tie, i as u32));
        }
        radix_sort(&mut self.order, &mut self.order_scratch);
        let mut ground = Terrain {
            map: &self.map,
            claims: &self.claims,
            views: &self.views,
            status: &self.status,
            goal: &self.goal,
            anchors: &self.anchors,
            guidance: &self.guidance,
            prefs: &self.prefs,
            row_of: &self.row_of,
            dead_ends: &self.dead_ends,
            untangle: &self.untangle,
            waits: &self.waits,
            step: t,
            first: &[],
        };
        // An AGV's ranking on its own turn reads only what the solve does
        // not change, so with helpers it is made per AGV over the workers
        // beforehand; alone, on demand (one pushed first never needs it).
        if self.workers.helpers() > 0 {
            self.workers
                .for_chunks(&mut self.first_choice, AGV_CHUNK, |lo, chunk| {
                    for (j, out) in chunk.iter_mut().enumerate() {
                        let i = lo + j;
                        *out = match participant(ground.status, ground.views, i) {
                            true => ground.ranked(i as u32, NONE_ID),
                            false => [NONE_ID; CANDIDATES],
                        };
                    }
                });
            ground.first = &self.first_choice;
        }
        // Highest priority first.
        for k in (0..self.order.len()).rev() {
            let agv = self.order[k].1;
            self.inheritance.solve(agv, &mut ground);
        }
        for k in 0..self.order.len() {
            let i = self.order[k].1 as usize;
            if let (Some(v), Some(d)) = (self.views[i], self.coordinated_move(i)) {
                self.door_flow.entered(&self.map, v.rear, d, t);
            }
        }
        // A cornered AGV inherits its pusher's age until it arrives.
        for &(c, p) in self.inheritance.cornered() {
            let older = self.goal_since[p as usize].saturating_sub(1);
            let since = &mut self.goal_since[c as usize];
            *since = (*since).min(older);
        }
    }

    /// The knot being untangled ([`crate::untangle`]): its plan advanced or
    /// its search continued, or a new knot around an AGV stalled at rest.
    fn untangle_knots(&mut self, t: u64) {
        let (status, views) = (&self.status, &self.views);
        self.untangle.advance(t, |a| {
            let i = a as usize;
            participant(status, views, i)
                .then(|| views[i].map(|v| v.rear))
                .flatten()
        });
        self.untangle.search(t);
        let seed = match self.untangle.gathering() {
            Some(s) if self.participates(s as usize) => s as usize,
            Some(_) => return self.untangle.give_up(t),
            None if !self.untangle.ready(t) || self.n == 0 => return,
            None => {
                // One look per step, round robin: O(n).
                let first = self.untangle.first_to_look(self.n);
                let found = (0..self.n).map(|k| (first + k) % self.n).find(|&i| {
                    self.participates(i)
                        && self.goal[i] != NONE_ID
                        && self.waits.stall(i) >= TRIGGER_STALL
                        && self.views[i].is_some_and(|v| v.rear != self.goal[i])
                });
                match found {
                    Some(i) => i,
                    None => return,
                }
            }
        };
        let at = self.views[seed].map_or(NONE_ID, |v| v.rear);
        // AGVs that do not take part (held, faulted, lost) are walls: a
        // knot around one parked for good would otherwise never be taken
        // up, and an AGV beside it whose best grid it holds waits forever.
        let (claims, status) = (&self.claims, &self.status);
        let walled = |g: GridId| {
            let o = claims.owner(g);
            o != NONE_ID && o as usize != seed && status[o as usize] != AgvStatus::Active
        };
        let region = self.untangle.region_around(&self.map, at, walled);
        self.knot.clear();
        self.knot.push(Member {
            agv: seed as u32,
            at,
            goal: self.goal[seed],
        });
        let (mut fits, mut moving, mut cut) = (true, false, None);
        for (k, &g) in region.iter().enumerate() {
            let o = self.claims.owner(g);
            if o == NONE_ID || o as usize == seed {
                continue;
            }
            let o = o as usize;
            let controlled = self.status[o] == AgvStatus::Active;
            let resting = participant(&self.status, &self.views, o)
                && self.views[o].is_some_and(|v| v.rear == g);
            if controlled && !resting {
                moving = true; // gather: wait for it to come to rest
                continue;
            }
            // Only its rest grid gets here (its other claims read as moving).
            if !resting {
                fits = false; // a held AGV inside
                break;
            }
            if self.knot.len() == MAX_AGENTS {
                // Too many: the region ends before the farthest (breadth
                // first), who stay outside as obstacles.
                cut = Some(k);
                break;
            }
            self.knot.push(Member {
                agv: o as u32,
                at: g,
                goal: self.goal[o],
            });
        }
        if let Some(k) = cut {
            self.untangle.truncate_region(k);
        }
        // More than a few AGVs are a knot only if every one of them off its
        // goal is stalled too; else it is a queue that still flows
        // (measured on the MovingAI warehouse with 400: searching queues
        // cost 8% of makespan). One that has stood on its goal and been
        // pushed off does not flow: it shuttles at the knot's edge (seen
        // on random-32-32-20, an AGV whose goal was a pocket's mouth kept
        // a knot of 7 unsearched for 1,200 HR-steps).
        let flowing = |m: &Member| {
            let i = m.agv as usize;
            m.goal != m.at && self.waits.stall(i) < TRIGGER_STALL / 2 && !self.waits.arrived(i)
        };
        if self.knot.len() > SMALL_KNOT && self.knot.iter().any(flowing) {
            fits = false;
        }
        let (guidance, knot, anchors) = (&self.guidance, &self.knot, &self.anchors);
        let here = |k: usize| {
            let m = knot[k];
            guidance.near(m.goal, anchors[m.agv as usize], m.at)
        };
        let step = |k: usize, from, d, to| guidance.step(knot[k].goal, from, d, to);
        let started = fits
            && match moving {
                true => self.untangle.gather(knot, t),
                false => self.untangle.start(&self.map, knot, here, step),
            };
        if !started {
            self.untangle.give_up(t);
        }
    }

    /// The move participant `i`'s policy ranks best, if it was asked and
    /// that is a move.
    fn best_dir(&self, i: usize) -> Option<Dir> {
        let (row, goal) = (self.row_of[i], self.goal[i]);
        let home = self.views[i].is_some_and(|v| v.rear == goal);
        if row == NONE_ID || goal == NONE_ID || home || self.dead_ends.deferred(goal) {
            return None;
        }
        let p = &self.prefs[row as usize];
        let best = (0..p.len()).max_by(|&a, &b| p[a].total_cmp(&p[b]))?;
        MacroAction::from_index(best).dir()
    }

    /// The direction coordination chose for participant `i`, if it moves.
    pub(super) fn coordinated_move(&self, i: usize) -> Option<Dir> {
        coordinated_dir(&self.map, &self.inheritance, i, &self.views[i]?)
    }
}

/// The direction `inheritance` chose for AGV `i` resting in view `v`, if
/// it moves (also read by the request pass on the workers).
pub(super) fn coordinated_dir(
    map: &CoarseMap,
    inheritance: &Inheritance,
    i: usize,
    v: &AgvView,
) -> Option<Dir> {
    map.dir_between(v.rear, inheritance.next(i as u32)?)
}

/// Sorts `v` by key, ascending, in O(len): least significant byte first,
/// with `tmp` (capacity at least `v.len()`) as scratch; allocates nothing.
fn radix_sort(v: &mut Vec<(u64, u32)>, tmp: &mut Vec<(u64, u32)>) {
    tmp.clear();
    tmp.resize(v.len(), (0, 0));
    for shift in (0..64).step_by(8) {
        let digit = |k: u64| ((k >> shift) & 0xff) as usize;
        let mut start = [0usize; 257];
        for &(k, _) in v.iter() {
            start[digit(k) + 1] += 1;
        }
        if start.contains(&v.len()) {
            continue; // every key has the same digit here
        }
        for b in 0..256 {
            start[b + 1] += start[b];
        }
        for &e in v.iter() {
            let b = digit(e.0);
            tmp[start[b]] = e;
            start[b] += 1;
        }
        std::mem::swap(v, tmp);
    }
}

fn participant(status: &[AgvStatus], views: &[Option<AgvView>], i: usize) -> bool {
    status[i] == AgvStatus::Active
        && views[i].is_some_and(|v| v.motion.decision_point() == DecisionPoint::AtRest)
}

/// [`Ground`] over the controller's claims, guidance and rankings, borrowed
/// for one step.
struct Terrain<'a> {
    map: &'a CoarseMap,
    claims: &'a ClaimTable,
    views: &'a [Option<AgvView>],
    status: &'a [AgvStatus],
    goal: &'a [GridId],
    anchors: &'a [Anchor],
    guidance: &'a GuidanceFields,
    prefs: &'a [Preference],
    row_of: &'a [u32],
    dead_ends: &'a DeadEnds,
    untangle: &'a Untangle,
    waits: &'a WaitTracker,
    step: u64,
    /// Per AGV: [`Terrain::ranked`] unpushed, made before the solve.
    first: &'a [[GridId; CANDIDATES]],
}

impl Terrain<'_> {
    /// Deterministic jitter that breaks ties between equal candidates
    /// differently every HR-step (PIBT's random tie-break).
    fn jitter(&self, agv: u32, g: GridId) -> u64 {
        let mut z = (agv as u64) << 32 ^ (g as u64) ^ self.step.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// `agv`'s goal distance at `g`, a grid near it (0 without a goal).
    fn goal_distance(&self, agv: u32, g: GridId) -> u32 {
        match self.goal[agv as usize] {
            NONE_ID => 0,
            goal => self.guidance.near(goal, self.anchors[agv as usize], g),
        }
    }

    /// Waits for a mover ([`MOVER_PATIENCE`]): when the best grid of `agv`
    /// (ranked in `scored`, best first) is held by a moving AGV that does
    /// not take part and is not leaving it, staying moves up to second
    /// place, before the next-best grid. Not for a mover coming head-on
    /// through a 1-wide grid.
    fn wait_for_mover(
        &self,
        agv: u32,
        here: GridId,
        scored: &mut [(f64, u64, GridId); CANDIDATES],
    ) {
        let best = scored[0].2;
        if best == here
            || best == NONE_ID
            || self.waits.waited(agv as usize) >= MOVER_PATIENCE
            || self.access(agv, best) != Access::Closed
        {
            return;
        }
        let Some(want) = self.map.dir_between(here, best) else {
            return;
        };
        // A 1-wide grid (a door, an aisle): a mover coming head-on through
        // it comes to this AGV instead of passing; stepping aside lets it out.
        let narrow = [want.left(), want.right()]
            .into_iter()
            .all(|side| self.map.free_neighbor(best, side).is_none());
        let owner = self.claims.owner(best);
        let passing = owner != NONE_ID
            && self.views[owner as usize]
                .is_some_and(|v| v.motion.velocity > 0 && !(narrow && v.heading == want.reverse()));
        if passing && let Some(k) = scored.iter().position(|s| s.2 == here) {
            scored[1..=k].rotate_right(1);
        }
    }

    /// Score of grid `g` for AGV `agv` pushed by `pusher`: its own goal
    /// distance first (PIBT's rule), then among equals the grid farthest
    /// from the pusher's goal, then one off the pusher's line, then a free
    /// one. The policy's ranking is for moving on its own; pushed along the
    /// pusher's way, an AGV is pushed again next step and a whole corridor
    /// follows it (measured on the MovingAI warehouse: AGVs herded 70 grids
    /// away from their goals), or it backs into the pocket the pusher wants,
    /// while a step off the pusher's way lets it pass.
    fn evasion(&self, agv: u32, pusher: u32, g: GridId) -> f64 {
        let own = self.goal_distance(agv, g);
        let theirs = self.goal_distance(pusher, g).min(1 << 16);
        let free = self.claims.owner(g) == NONE_ID;
        let inline = self.views[pusher as usize].is_some_and(|p| {
            let ((rp, cp), (r, c)) = (self.map.row_col(p.rear), self.map.row_col(g));
            rp == r || cp == c
        });
        -(f64::from(own) * f64::from(1 << 20))
            + f64::from(theirs) * 4.0
            + f64::from(u8::from(!inline)) * 2.0
            + f64::from(u8::from(free))
    }

    /// The policy's ranking for AGVs it was asked about; the others (no
    /// goal, at it) rest unless pushed, then go by their goal distance.
    /// Reads nothing the solve changes.
    fn ranked(&self, agv: u32, pusher: u32) -> [GridId; CANDIDATES] {
        let i = agv as usize;
        let mut out = [NONE_ID; CANDIDATES];
        let Some(v) = self.views[i] else { return out };
        let here = v.rear;
        match self.untangle.order(agv) {
            Order::Free => {}
            Order::Stay => {
                out[0] = here;
                return out;
            }
            Order::Go(g) => {
                (out[0], out[1]) = (g, here);
                return out;
            }
        }
        // (score, jitter, grid), larger first.
        let mut scored = [(f64::NEG_INFINITY, 0u64, NONE_ID); CANDIDATES];
        // An AGV home rests unless pushed, whatever the policy (Alt-DVC
        // asks it too) says of its goal grid.
        let row = match self.goal[i] == here {
            true => NONE_ID,
            false => self.row_of[i],
        };
        let deferred = self.dead_ends.deferred(self.goal[i]);
        if pusher == NONE_ID && row == NONE_ID && !deferred {
            // Resting on its own turn: its grid ranks first and is open
            // to it then (an occupied grid is reserved only by pushing its
            // AGV, which decides it before its turn), so the rest would
            // never be tried.
            out[0] = here;
            return out;
        }
        let outward = self.dead_ends.outward(here).unwrap_or(NONE_ID);
        for a in MacroAction::ALL {
            let g = match a.dir() {
                Some(d) => match self.map.free_neighbor(here, d) {
                    Some(n) => n,
                    None => continue,
                },
                None => here,
            };
            let score = match (row, a) {
                _ if pusher != NONE_ID => self.evasion(agv, pusher, g),
                // Deferred: out of the dead end, then wait.
                _ if deferred && g == outward => f64::INFINITY,
                (_, MacroAction::Stay) if deferred => f64::MAX,
                _ if deferred => -f64::from(self.goal_distance(agv, g)),
                (NONE_ID, MacroAction::Stay) => f64::INFINITY,
                (NONE_ID, _) => -f64::from(self.goal_distance(agv, g)),
                (row, a) => f64::from(self.prefs[row as usize][a as usize]),
            };
            if score > f64::NEG_INFINITY {
                scored[a as usize] = (score, self.jitter(agv, g), g);
            }
        }
        scored.sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then(b.1.cmp(&a.1)));
        if pusher == NONE_ID && row != NONE_ID && !deferred {
            self.wait_for_mover(agv, here, &mut scored);
        }
        for (o, s) in out.iter_mut().zip(scored) {
            *o = s.2;
        }
        out
    }
}

impl Ground for Terrain<'_> {
    fn candidates(&mut self, agv: u32, pusher: u32) -> [GridId; CANDIDATES] {
        match self.first.get(agv as usize) {
            Some(&ranked) if pusher == NONE_ID => ranked,
            _ => self.ranked(agv, pusher),
        }
    }

    fn access(&self, agv: u32, g: GridId) -> Access {
        if self.map.is_blocked(g) {
            return Access::Closed;
        }
        let goal = self.goal[agv as usize];
        if let Some(v) = self.views[agv as usize]
            && self.dead_ends.bars(goal, v.rear, g)
        {
            return Access::Closed;
        }
        let owner = self.claims.owner(g);
        if owner == NONE_ID || owner == agv || participant(self.status, self.views, owner as usize)
        {
            return Access::Open;
        }
        // A mover's rear grid is free once it reaches its next center.
        match self.views[owner as usize] {
            Some(o) if o.motion.velocity > 0 && o.rear == g && o.span() > 0 => Access::Leaving,
            _ => Access::Closed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hr_model::velocity_modes::{Motion, VelocityMode};
    use rand::{Rng, SeedableRng};

    /// What [`Terrain`] borrows, owned by a test: two AGVs under control
    /// on `map`, each claiming its stopping span, with a field to its goal;
    /// the policy asked about neither until a test says so.
    struct Site {
        map: CoarseMap,
        claims: ClaimTable,
        views: [Option<AgvView>; 2],
        status: [AgvStatus; 2],
        goal: [GridId; 2],
        anchors: [Anchor; 2],
        guidance: GuidanceFields,
        prefs: Vec<Preference>,
        row_of: [u32; 2],
        dead_ends: DeadEnds,
        untangle: Untangle,
        waits: WaitTracker,
    }

    impl Site {
        fn new(map: CoarseMap, views: [AgvView; 2], goal: [GridId; 2]) -> Site {
            let mut claims = ClaimTable::new(&map, 2);
            let mut guidance = GuidanceFields::new(&map, 2);
            let mut anchors = [Anchor::NONE; 2];
            for (i, v) in views.iter().enumerate() {
                claims.claim_span(&map, i as u32, v).unwrap();
                guidance.acquire(goal[i]);
                anchors[i] = guidance.locate(goal[i], v.rear, Anchor::NONE);
            }
            Site {
                claims,
                views: views.map(Some),
                status: [AgvStatus::Active; 2],
                goal,
                anchors,
                guidance,
                prefs: Vec::new(),
                row_of: [NONE_ID; 2],
                dead_ends: DeadEnds::new(&map, 2),
                untangle: Untangle::new(&map, 2),
                waits: WaitTracker::new(2),
                map,
            }
        }

        fn ground(&self) -> Terrain<'_> {
            Terrain {
                map: &self.map,
                claims: &self.claims,
                views: &self.views,
                status: &self.status,
                goal: &self.goal,
                anchors: &self.anchors,
                guidance: &self.guidance,
                prefs: &self.prefs,
                row_of: &self.row_of,
                dead_ends: &self.dead_ends,
                untangle: &self.untangle,
                waits: &self.waits,
                step: 0,
                first: &[],
            }
        }
    }

    fn view(rear: GridId, heading: Dir, motion: Motion) -> AgvView {
        AgvView {
            rear,
            heading,
            offset: 0,
            motion,
            stop_distance: motion.stop_distance(),
        }
    }

    /// AGV 0 rests on (2, 2) of a 5 x 5 map (`wall`: row 1 blocked but for
    /// the door (1, 2)), its goal at (0, 4), and ranks Up first, then
    /// Right. AGV 1 moves with its rear on `rear`, heading `heading`, and
    /// its front on (1, 2), the grid above AGV 0. Returns AGV 0's first
    /// three candidates after it waited `waited` HR-steps.
    fn ranked(wall: bool, rear: (i32, i32), heading: Dir, waited: u32) -> [GridId; 3] {
        let mut map = CoarseMap::new_free("open", 5, 5).unwrap();
        if wall {
            for c in [0, 1, 3, 4] {
                map.set_blocked(5 + c, true);
            }
        }
        let id = |r, c| map.id(r, c).unwrap();
        let cruise = Motion {
            mode: VelocityMode::Mvv,
            phase: 1,
            velocity: 5,
        };
        let views = [
            view(id(2, 2), Dir::Up, Motion::REST),
            view(id(rear.0, rear.1), heading, cruise),
        ];
        assert!(views[1].span() > 0, "the mover holds two grids");
        let goal = [id(0, 4), id(4, 2)];
        let above = id(1, 2);
        let mut site = Site::new(map, views, goal);
        assert_eq!(site.claims.owner(above), 1);
        site.prefs.push([2.0, 1.0, -3.0, -3.0, -5.0]);
        site.row_of[0] = 0;
        for _ in 0..waited {
            site.waits.record(0, false, false);
        }
        let mut ground = site.ground();
        assert_eq!(ground.access(0, above), Access::Closed);
        let c = ground.candidates(0, NONE_ID);
        [c[0], c[1], c[2]]
    }

    #[test]
    fn an_agv_home_ranks_only_its_grid_on_its_turn_and_steps_aside_when_pushed() {
        let map = CoarseMap::new_free("open", 3, 3).unwrap();
        let views = [4, 3].map(|rear| view(rear, Dir::Up, Motion::REST));
        // AGV 0 is home; AGV 1 wants its grid's far side.
        let site = Site::new(map, views, [4, 5]);
        let ground = site.ground();
        assert_eq!(
            ground.ranked(0, NONE_ID),
            [4, NONE_ID, NONE_ID, NONE_ID, NONE_ID]
        );
        let pushed = ground.ranked(0, 1);
        assert_eq!(pushed[0], 4, "nearest its goal: its own grid");
        let mut rest = pushed[1..].to_vec();
        rest.sort_unstable();
        assert_eq!(rest, [1, 3, 5, 7], "then every neighbour");
    }

    /// Up (1, 2), here (2, 2), Right (2, 3) on the 5 x 5 map.
    const UP: GridId = 7;
    const HERE: GridId = 12;
    const RIGHT: GridId = 13;

    #[test]
    fn an_agv_waits_for_a_mover_in_its_way_then_side_steps() {
        // AGV 1 crosses along row 1, rightwards.
        for waited in 0..MOVER_PATIENCE {
            assert_eq!(ranked(false, (1, 1), Dir::Right, waited), [UP, HERE, RIGHT]);
        }
        let spent = ranked(false, (1, 1), Dir::Right, MOVER_PATIENCE);
        assert_eq!(spent[..2], [UP, RIGHT], "patience spent");
    }

    #[test]
    fn an_agv_steps_aside_for_a_mover_coming_head_on_through_a_door() {
        // AGV 1 comes down through the door (1, 2) towards AGV 0.
        assert_eq!(ranked(true, (0, 2), Dir::Down, 0)[..2], [UP, RIGHT]);
        // Head-on in the open it is waited for.
        assert_eq!(ranked(false, (0, 2), Dir::Down, 0), [UP, HERE, RIGHT]);
    }

    #[test]
    fn radix_sort_orders_like_a_comparison_sort() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for len in [0usize, 1, 2, 17, 500] {
            let mut v: Vec<(u64, u32)> = (0..len)
                .map(|i| (rng.random::<u64>() >> rng.random_range(0..64), i as u32))
                .collect();
            v.push((7, 9_999)); // repeated keys keep some order
            v.push((7, 9_998));
            let mut want = v.clone();
            want.sort_by_key(|e| e.0);
            let mut tmp = Vec::with_capacity(v.len());
            radix_sort(&mut v, &mut tmp);
            let keys = |x: &[(u64, u32)]| x.iter().map(|e| e.0).collect::<Vec<_>>();
            assert_eq!(keys(&v), keys(&want));
        }
    }
}
