//! Requests and grants (paper, "Micro Velocity-Control Layer" and
//! "Alternating Decision-Velocity Control"): an AGV at a decision point asks
//! for grids ahead (a resting one in the direction coordination chose), the
//! scheme cuts the request by priority, and the hard claim check grants
//! what is left.
//!
//! How far a run goes (the micro layer's distances ahead) follows the
//! route the macro layer follows: where an AGV's guide path goes straight
//! on along its direction, it runs as far as the path does and stops where
//! the path turns ([`crate::policy::Routes::straight_ahead`]), elsewhere as far as
//! the free-flow field keeps falling. Until 2026-12-24 it was always the
//! field: an AGV whose path turned after one grid ran on as long as the
//! field fell (on random:40:0.1, 64 AGVs, seed 2: 7 grids up a column
//! where its path turned right after 1), found itself off its path, got
//! a new one against the traffic back down, and went back grid by grid,
//! stopping on each, since every grid of the way back was farther by the
//! field (63 of its 237 HR-steps). Measured in the README ("Runs along
//! the route").

use super::claim::{Behind, Lanes};
use super::coordinate::coordinated_dir;
use super::{AGV_CHUNK, AgvStatus, Controller, PREFETCH_AHEAD, StepStats};
use crate::dead_ends::DeadEnds;
use crate::guidance::{Anchor, GuidanceFields};
use crate::micro::{self, DistancesAhead};
use crate::pibt::Inheritance;
use crate::policy::Routes;
use crate::untangle::Order;
use hr_model::map::{Dir, GridId};
use hr_model::velocity_modes::{DecisionPoint, ModeChoice};
use hr_model::view::AgvView;
use shm_types::NONE_ID;

/// What an AGV at a decision point asks for this step.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct Request {
    /// From rest: the wanted mode; cruising: `Mvv` (keep going).
    pub want: ModeChoice,
    /// Direction of travel.
    pub dir: Dir,
    /// Wanted grids ahead, nearest first.
    pub grids: heapless::Vec<GridId, 2, u8>,
    /// Of those, how many were granted (a prefix).
    pub granted: u8,
    /// A cruising AGV (decision "keep going or stop"); otherwise a move
    /// from rest that coordination decided, which priority no longer cuts
    /// (only the claims do).
    pub cruising: bool,
}

impl Request {
    pub(super) const NONE: Request = Request {
        want: ModeChoice::Hold,
        dir: Dir::Up,
        grids: heapless::Vec::new(),
        granted: 0,
        cruising: false,
    };
}

/// What the request pass found ahead of one AGV at a decision point:
/// the direction it would go, its claimable grids that way and the goal
/// distances there, with its route's say ([`Looking::ahead_of`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Ahead {
    dir: Dir,
    free: u32,
    dist: DistancesAhead,
}

/// What the look ahead of the request pass reads: shared refs only, so
/// the workers may run it per AGV.
struct Looking<'a> {
    lanes: Lanes<'a>,
    goal: &'a [GridId],
    anchors: &'a [Anchor],
    guidance: &'a GuidanceFields,
    dead_ends: &'a DeadEnds,
    inheritance: &'a Inheritance,
    routes: Option<Routes<'a>>,
}

impl Controller {
    /// Turns coordinated moves (AGVs at rest) and cruise decisions into
    /// requests for grids ahead. The look ahead reads only this step's
    /// claims, coordination and routes, so it runs per AGV over the
    /// workers; the requests are then made in fleet order, as the grants
    /// take them.
    pub(super) fn make_requests(&mut self, stats: &mut StepStats) {
        // Out of `self` while the workers fill it (no allocation: an
        // empty Vec takes its place), so they may read the rest.
        let mut ahead = std::mem::take(&mut self.ahead);
        let looking = Looking {
            lanes: self.lanes(),
            goal: &self.goal,
            anchors: &self.anchors,
            guidance: &self.guidance,
            dead_ends: &self.dead_ends,
            inheritance: &self.inheritance,
            routes: self.policy.routes(),
        };
        self.workers
            .for_chunks(&mut ahead, AGV_CHUNK, |first, chunk| {
                for (j, out) in chunk.iter_mut().enumerate() {
                    looking.prefetch_ahead(first + j + PREFETCH_AHEAD);
                    *out = looking.ahead_of(first + j);
                }
            });
        self.ahead = ahead;
        self.requesters.clear();
        for i in 0..self.n {
            let Some(v) = self.views[i] else { continue };
            if self.status[i] != AgvStatus::Active {
                continue;
            }
            match v.motion.decision_point() {
                DecisionPoint::AtRest => self.request_from_rest(i, &v),
                DecisionPoint::Cruising => self.request_cruise(i, &v),
                DecisionPoint::None => continue,
            }
            stats.decisions += 1;
        }
    }

    fn request_from_rest(&mut self, i: usize, v: &AgvView) {
        let Some(Ahead { dir: d, free, dist }) = self.ahead[i] else {
            return;
        };
        // A knot's plan moves one grid at a time: a run past the planned
        // grid left the plan waiting for a move that never came, and the
        // AGV went back and forth between the two (seen beside a parked
        // AGV on random:30:0.1 for 4,000 HR-steps).
        let planned = self.untangle.order(i as u32) != Order::Free;
        let free = if self.config.stop_and_go || planned {
            free.min(1)
        } else {
            free
        };
        let (want, n) = micro::plan_from_rest(free, &dist);
        if n > 0 {
            self.set_request(i, v.rear, d, want, 1, n, false);
        }
    }

    fn request_cruise(&mut self, i: usize, v: &AgvView) {
        let Some(Ahead { free, dist, .. }) = self.ahead[i] else {
            return;
        };
        self.zones[i] = self.zone(v.rear, v.heading);
        // The next grid is already held; keep going needs the one after.
        if free >= 2 && micro::keep_cruising(&dist) {
            self.set_request(i, v.rear, v.heading, ModeChoice::Mvv, 2, 1, true);
        }
    }

    /// Asks for the `n` grids from the `first`-th ahead of `from` along `d`
    /// (fewer at the map's edge, none: no request).
    #[allow(clippy::too_many_arguments)]
    fn set_request(
        &mut self,
        i: usize,
        from: GridId,
        d: Dir,
        want: ModeChoice,
        first: u32,
        n: u32,
        cruising: bool,
    ) {
        let mut r = Request {
            want,
            dir: d,
            cruising,
            ..Request::NONE
        };
        let ahead = (first..first + n).map_while(|k| self.map.grid_ahead(from, d, k));
        r.grids.extend(ahead);
        if r.grids.is_empty() {
            return;
        }
        self.requests[i] = r;
        self.zones[i] = self.zone(from, d);
        self.requesters.push(i as u32);
    }

    /// The hard check: a request keeps only a prefix of grids nobody else
    /// claims; granted grids become claims at once. Cruising AGVs go first
    /// (velocity ranks first in the paper's priority): a move from rest
    /// never makes a moving AGV brake.
    pub(super) fn grant_claims(&mut self, stats: &mut StepStats) {
        for cruising in [true, false] {
            for k in 0..self.requesters.len() {
                let i = self.requesters[k] as usize;
                if self.requests[i].cruising == cruising {
                    self.grant(i, stats);
                }
            }
        }
    }

    fn grant(&mut self, i: usize, stats: &mut StepStats) {
        let r = &self.requests[i];
        let mut granted = 0;
        for &g in &r.grids[..r.granted as usize] {
            let behind = if self.claims.clear_for(g, i as u32) {
                self.claims.claim(g, i as u32);
                None
            } else if let Some(behind) = self.lanes().may_follow_into(i, g, r.dir) {
                self.claims.hand_over(g, i as u32);
                stats.followed += 1;
                Some(behind)
            } else {
                break;
            };
            granted += 1;
            if behind == Some(Behind::Corner) {
                stats.turned_in += 1;
                break; // its grant ends there
            }
        }
        let r = &mut self.requests[i];
        if granted < r.grids.len() as u8 {
            stats.yielded += 1;
        }
        r.granted = granted;
    }
}

impl Looking<'_> {
    /// Where AGV `i` would go from its decision point, and what it finds
    /// there; `None` when it decides nothing this step. Where it follows
    /// a route (its guide path) along the direction, it runs as far as
    /// the route goes straight on and stops where it turns, whatever the
    /// free-flow field says.
    fn ahead_of(&self, i: usize) -> Option<Ahead> {
        let v = self.lanes.views[i]?;
        if self.lanes.status[i] != AgvStatus::Active {
            return None;
        }
        let dir = self.dir_of(i, &v)?;
        let (free, dist) = self.look_ahead(i, v.rear, dir);
        let run = self
            .routes
            .and_then(|r| r.straight_ahead(i as u32, v.rear, dir));
        let dist = run.map_or(dist, |run| along_route(&dist, run));
        Some(Ahead { dir, free, dist })
    }

    /// Where AGV `i` in view `v` goes from its decision point: the way
    /// coordination gave it at rest, its heading cruising.
    fn dir_of(&self, i: usize, v: &AgvView) -> Option<Dir> {
        match v.motion.decision_point() {
            DecisionPoint::AtRest => coordinated_dir(self.lanes.map, self.inheritance, i, v),
            DecisionPoint::Cruising => Some(v.heading),
            DecisionPoint::None => None,
        }
    }

    /// Prefetches the field words [`look_ahead`](Self::look_ahead) will
    /// read for AGV `i` (the grids ahead where it goes; its own grid's
    /// word was read when its progress was tracked).
    fn prefetch_ahead(&self, i: usize) {
        let (Some(Some(v)), Some(&goal)) = (self.lanes.views.get(i), self.goal.get(i)) else {
            return;
        };
        if goal == NONE_ID {
            return;
        }
        if let Some(d) = self.dir_of(i, v) {
            for k in 1..=3 {
                if let Some(g) = self.lanes.map.grid_ahead(v.rear, d, k) {
                    self.guidance.prefetch(goal, g);
                }
            }
        }
    }

    /// Claimable grids ahead of `from` along `d` (up to 3; the AGV's own
    /// claims count as free) and goal distances of the grids there.
    fn look_ahead(&self, i: usize, from: GridId, d: Dir) -> (u32, DistancesAhead) {
        let map = self.lanes.map;
        let claims = self.lanes.claims;
        let goal = self.goal[i];
        // Without a goal every open grid is as good (and finite: a pushed
        // AGV without a task must still be able to step aside).
        // Each grid's distance steps from the one before (O(1) each).
        let mut anchor = self.anchors[i];
        let mut dist_of = |g: GridId| {
            if goal == NONE_ID {
                return 1;
            }
            let d = self.guidance.near(goal, anchor, g);
            anchor = Anchor {
                grid: g,
                dist: d,
                ..anchor
            };
            d
        };
        let mut dist = [u32::MAX; 4];
        dist[0] = dist_of(from);
        let mut free = 0;
        let mut open = true;
        let mut prev = from;
        for k in 1..=3u32 {
            let Some(g) = map.grid_ahead(from, d, k) else {
                break;
            };
            if map.is_blocked(g) {
                break;
            }
            // A deferred AGV goes no deeper into its dead end, on a run
            // either (coordination closes only the run's first grid).
            open &= !self.dead_ends.bars(goal, prev, g);
            prev = g;
            dist[k as usize] = dist_of(g);
            // Beyond the first grid, one another resting AGV was given is
            // not ours either.
            let clear = claims.clear_for(g, i as u32);
            let behind = match clear {
                true => None,
                false => self.lanes.may_follow_into(i, g, d),
            };
            // Turned in behind a leader, a move stops on the leader's grid:
            // taken only where it could not go on past it now anyway (a
            // stop there and a new start cost more than waiting for the
            // run: measured, README).
            let corner = behind == Some(Behind::Corner);
            let past_open = || {
                map.grid_ahead(from, d, k + 1)
                    .is_some_and(|n| !map.is_blocked(n) && claims.clear_for(n, i as u32))
            };
            open &= (clear || behind == Some(Behind::Lane) || (corner && !past_open()))
                && self
                    .inheritance
                    .reserved_by(g)
                    .is_none_or(|o| o as usize == i);
            if open {
                free = k;
            }
            open &= !corner;
        }
        (free, dist)
    }
}

/// Goal distances as a route sees them: falling over the `run` grids it
/// goes straight on, rising after them (it turns there); the goal stays 0
/// and a blocked grid `u32::MAX`.
fn along_route(d: &DistancesAhead, run: u32) -> DistancesAhead {
    let base = d[0].max(d.len() as u32);
    std::array::from_fn(|k| {
        let k = k as u32;
        match d[k as usize] {
            u32::MAX => u32::MAX,
            0 => 0,
            _ if k <= run => base - k,
            _ => base - run + (k - run),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dvc::Controller;
    use hr_model::map::CoarseMap;

    #[test]
    fn a_route_runs_as_far_as_it_goes_straight_on() {
        const X: u32 = u32::MAX;
        // Against the field (distances rising), two grids straight on:
        // a run of two, then a stop (the route turns there).
        let d = along_route(&[10, 11, 12, 13], 2);
        assert_eq!(micro::plan_from_rest(3, &d), (ModeChoice::Mxx, 2));
        // Cruising, the second grid is still on the route: claimed.
        assert!(micro::keep_cruising(&d));
        // Along the field past the route's turn: one grid, then the turn,
        // and a cruising AGV stops at the next grid.
        let d = along_route(&[10, 9, 8, 7], 1);
        assert_eq!(micro::plan_from_rest(3, &d), (ModeChoice::Mvx, 1));
        assert!(!micro::keep_cruising(&d));
        // The goal and walls stay what they are.
        assert_eq!(along_route(&[2, 1, 0, X], 2), [4, 3, 0, X]);
    }

    fn corridor(len: u32, agents: usize) -> Controller {
        let map = CoarseMap::new_free("t", len, 1).unwrap();
        Controller::builder(map, agents).build().unwrap()
    }

    #[test]
    fn a_request_stops_at_the_map_edge() {
        let mut ctl = corridor(6, 2);
        ctl.set_request(0, 4, Dir::Right, ModeChoice::Mxx, 1, 2, false);
        assert_eq!(ctl.requests[0].grids, [5]);
        ctl.set_request(1, 5, Dir::Right, ModeChoice::Mvx, 1, 1, false);
        assert!(
            ctl.requests[1].grids.is_empty(),
            "nothing ahead: no request"
        );
        assert_eq!(ctl.requesters, [0]);
        assert!(ctl.zones[0].contains(5) && !ctl.zones[1].contains(4));
    }

    #[test]
    fn granting_claims_a_free_prefix_and_cruisers_go_first() {
        // 0 rests on 0 and wants 1 and 2 (priority left it both); 1 rests
        // on 2. 2 cruises from 7 and keeps going into 5; 3 rests on 4 and
        // was told to move into 5 as well.
        let mut ctl = corridor(8, 4);
        ctl.claims.claim(2, 1);
        ctl.set_request(0, 0, Dir::Right, ModeChoice::Mxx, 1, 2, false);
        ctl.requests[0].granted = 2;
        ctl.set_request(3, 4, Dir::Right, ModeChoice::Mvx, 1, 1, false);
        ctl.requests[3].granted = 1;
        ctl.set_request(2, 7, Dir::Left, ModeChoice::Mvv, 2, 1, true);
        ctl.requests[2].granted = 1;
        let mut stats = StepStats::default();
        ctl.grant_claims(&mut stats);
        let owners = [1, 2, 5].map(|g| ctl.claims.owner(g));
        assert_eq!(owners, [0, 1, 2], "the cruiser got 5 first");
        assert_eq!(
            ctl.requests.iter().map(|r| r.granted).collect::<Vec<_>>(),
            [1, 0, 1, 0]
        );
        assert_eq!(stats.yielded, 2, "0 and 3 were cut short");
    }
}
