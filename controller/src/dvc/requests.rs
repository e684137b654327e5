//! Requests and grants (paper, "Micro Velocity-Control Layer" and
//! "Alternating Decision-Velocity Control"): an AGV at a decision point asks
//! for grids ahead, the scheme cuts the request by priority, and the hard
//! claim check grants what is left. Yielding demands (against deadlock,
//! [`crate::deadlock`]) are noted on the way.

use super::{AgvStatus, Controller, StepStats};
use crate::deadlock::{Demand, pick_yield_move};
use crate::micro::{self, DistancesAhead};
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
    /// A cruising AGV (decision "keep going or stop").
    pub cruising: bool,
    /// A parked AGV stepping aside for a blocked one.
    pub yielding: bool,
}

impl Request {
    pub(super) const NONE: Request = Request {
        want: ModeChoice::Hold,
        dir: Dir::Up,
        grids: heapless::Vec::new(),
        granted: 0,
        cruising: false,
        yielding: false,
    };
}

impl Controller {
    /// Turns macro actions (AGVs at rest) and cruise decisions into requests
    /// for grids ahead.
    pub(super) fn make_requests(&mut self, t: u64, stats: &mut StepStats) {
        self.requesters.clear();
        self.note_demands();
        for row in 0..self.rows.len() {
            let i = self.row_agent[row] as usize;
            if self.wants_direction(i, t) {
                self.request_from_rest(i, self.actions[row].dir());
            }
        }
        for i in 0..self.n {
            let Some(v) = self.views[i] else { continue };
            if self.status[i] != AgvStatus::Active {
                continue;
            }
            match v.motion.decision_point() {
                DecisionPoint::Cruising => self.request_cruise(i, &v),
                // Resting AGVs the policy was not asked about (no goal, at the
                // goal) still step aside when they block others for long.
                DecisionPoint::AtRest if self.requests[i].grids.is_empty() => {
                    self.request_yield(i, &v)
                }
                _ => {}
            }
            if v.motion.decision_point() != DecisionPoint::None {
                stats.decisions += 1;
            }
        }
    }

    fn request_from_rest(&mut self, i: usize, dir: Option<Dir>) {
        let Some(v) = self.views[i] else { return };
        let Some(d) = dir else { return };
        let (free, dist) = self.look_ahead(i, v.rear, d);
        let free = if self.config.stop_and_go {
            free.min(1)
        } else {
            free
        };
        let (want, n) = micro::plan_from_rest(free, &dist);
        if n > 0 {
            self.set_request(i, v.rear, d, want, 1, n, false);
        }
    }

    /// A resting AGV that blocks a long-waiting one moves to a free
    /// neighbour; with none free it passes the demand on to the resting AGVs
    /// around it (a push chain, one hop per HR-step).
    fn request_yield(&mut self, i: usize, v: &AgvView) {
        if !self.waits.must_yield(i, self.config.yield_after) {
            return;
        }
        let goal = self.goal[i];
        let mv = pick_yield_move(
            &self.map,
            &self.claims,
            &self.guidance,
            v.rear,
            goal,
            i as u32,
            v.heading,
        );
        if let Some(d) = mv {
            self.set_request(i, v.rear, d, ModeChoice::Mvx, 1, 1, false);
            self.requests[i].yielding = true;
            return;
        }
        let demand = self.waits.demand(i);
        for d in Dir::ALL {
            let Some(n) = self.map.free_neighbor(v.rear, d) else {
                continue;
            };
            let o = self.claims.owner(n);
            if o != NONE_ID && o != demand.from() && self.resting(o) {
                self.waits.add_demand(o as usize, demand);
            }
        }
    }

    fn resting(&self, agv: u32) -> bool {
        self.views
            .get(agv as usize)
            .copied()
            .flatten()
            .is_some_and(|o| o.motion.velocity == 0)
    }

    fn request_cruise(&mut self, i: usize, v: &AgvView) {
        let (free, dist) = self.look_ahead(i, v.rear, v.heading);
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

    /// Claimable grids ahead of `from` along `d` (up to 3; the AGV's own
    /// claims count as free) and goal distances of the grids there.
    fn look_ahead(&self, i: usize, from: GridId, d: Dir) -> (u32, DistancesAhead) {
        let goal = self.goal[i];
        let dist_of = |g: GridId| {
            if goal == NONE_ID {
                u32::MAX
            } else {
                self.guidance.distance(goal, g)
            }
        };
        let mut dist = [u32::MAX; 4];
        dist[0] = dist_of(from);
        let mut free = 0;
        let mut open = true;
        for k in 1..=3u32 {
            let Some(g) = self.map.grid_ahead(from, d, k) else {
                break;
            };
            if self.map.is_blocked(g) {
                break;
            }
            dist[k as usize] = dist_of(g);
            open &= self.claims.free_for(g, i as u32);
            if open {
                free = k;
            }
        }
        (free, dist)
    }

    /// The hard check: a request keeps only a prefix of grids nobody else
    /// claims; granted grids become claims at once.
    pub(super) fn grant_claims(&mut self, t: u64, stats: &mut StepStats) {
        for k in 0..self.requesters.len() {
            let i = self.requesters[k] as usize;
            let r = &self.requests[i];
            let mut granted = 0;
            for &g in &r.grids[..r.granted as usize] {
                if !self.claims.free_for(g, i as u32) {
                    // Priority resolution already separated requesters.
                    debug_assert!(false, "grid {g} granted twice");
                    break;
                }
                self.claims.claim(g, i as u32);
                granted += 1;
            }
            let r = &mut self.requests[i];
            r.granted = granted;
            if r.yielding && granted > 0 {
                // Long enough for the blocked AGV to pass before it returns.
                self.away_until[i] = t + 3 * self.config.yield_after as u64;
            }
            if let Some(&blocked) = r.grids.get(granted as usize) {
                stats.yielded += 1;
                self.note_blocker(i, blocked);
            }
        }
    }

    /// Policy-independent yielding signal: an AGV waiting at rest whose
    /// shortest-path next grid is held by a resting AGV puts demand on it.
    fn note_demands(&mut self) {
        for i in 0..self.n {
            let waited = self.waits.waited(i);
            let goal = self.goal[i];
            if waited == 0 || goal == NONE_ID || !self.at_rest(i) {
                continue;
            }
            let Some(v) = self.views[i] else { continue };
            let here = self.guidance.distance(goal, v.rear);
            let best = Dir::ALL
                .into_iter()
                .filter_map(|d| self.map.free_neighbor(v.rear, d))
                .map(|n| (self.guidance.distance(goal, n), n))
                .filter(|&(d, _)| d < here)
                .min();
            if let Some((_, n)) = best {
                let owner = self.claims.owner(n);
                if owner != NONE_ID && owner as usize != i && self.resting(owner) {
                    self.waits
                        .add_demand(owner as usize, Demand::new(self.waits.stall(i), i as u32));
                }
            }
        }
    }

    /// Remembers who blocked a resting requester, for yielding.
    fn note_blocker(&mut self, i: usize, g: GridId) {
        if self.requests[i].cruising {
            return;
        }
        let owner = self.claims.owner(g);
        if owner != NONE_ID && owner as usize != i && self.resting(owner) {
            let d = Demand::new(self.waits.stall(i), i as u32);
            self.waits.add_demand(owner as usize, d);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dvc::Controller;
    use hr_model::map::CoarseMap;
    use hr_model::velocity_modes::Motion;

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
    fn granting_claims_the_prefix_and_puts_demand_on_a_resting_blocker() {
        // 0 rests on 0 and wants 1 and 2, priority left it 1; 1 rests on 2;
        // 2 steps aside from 7 to 6.
        let mut ctl = corridor(8, 3);
        ctl.views[1] = Some(AgvView {
            rear: 2,
            heading: Dir::Left,
            offset: 0,
            motion: Motion::REST,
            stop_distance: 0,
        });
        ctl.claims.claim(2, 1);
        ctl.set_request(0, 0, Dir::Right, ModeChoice::Mxx, 1, 2, false);
        ctl.requests[0].granted = 1;
        ctl.set_request(2, 7, Dir::Left, ModeChoice::Mvx, 1, 1, false);
        ctl.requests[2].granted = 1;
        ctl.requests[2].yielding = true;
        let mut stats = StepStats::default();
        ctl.grant_claims(10, &mut stats);
        let owners = [1, 2, 6].map(|g| ctl.claims.owner(g));
        assert_eq!(owners, [0, 1, 2]);
        assert_eq!(ctl.requests.iter().map(|r| r.granted).sum::<u8>(), 2);
        assert_eq!(stats.yielded, 1, "only 0 was cut short");
        let away = 10 + 3 * ctl.config.yield_after as u64;
        assert_eq!(ctl.away_until, [0, 0, away], "the yielder stays away");
        ctl.waits.end_step();
        assert_eq!(ctl.demand(1), Demand::new(0, 0), "0 waits on 1");
        assert_eq!(ctl.demand(0), Demand::default());
    }
}
