//! Step 2, the exclusive claims ([`crate::claims`]), and where platoon
//! following ([`crate::follow`]) lets a follower share a grid its leader
//! still claims.
//!
//! A grid two AGVs claim is a conflict (both STOP) unless one follows the
//! other through it: both states valid this step, on one lane, the leader
//! ahead and heading along it, and the follower, up to the farthest grid
//! it may still drive to (its stopping span and outstanding grants), a
//! grid behind the leader's slowest motion ([`follow::may_follow`]); or
//! the follower turns in behind the leader, coming at right angles to the
//! leader's way and stopping on the grid ([`follow::may_turn_in_behind`]).
//! The grid then goes to the follower, so that the leader, already past
//! it, is never granted it back. A grant path of the leader's that runs
//! back through the grid (a turn at rest) rules the pair out.
//!
//! A real conflict still claims the rest of each span, and nobody follows
//! into a grid whose owner is in conflict: the other party may be on it.

use super::{AgvStatus, Controller, ControllerConfig, Following, StepStats};
use crate::claims::ClaimTable;
use crate::follow::{self, LanePoint, Staleness};
use crate::grants::GrantLog;
use hr_model::map::{CoarseMap, Dir, GridId};
use hr_model::view::AgvView;
use shm_types::link::driver_of_agv;
use shm_types::{AgvState, NONE_ID};

/// Largest `command_latency_steps` under which AGVs follow. Each grant
/// path a late vehicle leaves unexecuted (it ran an older command the other
/// way) overlaps its leader's claims until it expires: a conflict, and both
/// STOP. Measured at K = 2 (`--late 2 --command-latency 2`, 2026-12-24,
/// conflicts ending as grants expire): warehouse-a:g1, 20,000 HR-steps,
/// `--faults 10%`, tasks 4,597 with following against 4,534 without at 100
/// AGVs, 7,523 against 7,404 at 200 (307 conflicts); random:30:0.1 with
/// every one of 90 AGVs late, seeds 1-3, MS 540 / 567 / 751 against 497 /
/// 604 / 496. Before conflicts let grants expire, K = 2 cost tasks (4,684
/// against 4,748 on g1 with 200 AGVs), and at K = 3 73 of the 90 arrived.
/// It stays at 1: +1-2% with a tenth of the fleet late, +16% mean MS with
/// all of it late.
pub const FOLLOW_MAX_LATENCY: u32 = 1;

impl Controller {
    pub(super) fn claim_all(&mut self, states: &[AgvState], stats: &mut StepStats) {
        self.claims.clear();
        for (i, state) in states.iter().enumerate() {
            // A vehicle whose state turned invalid was told to STOP when it
            // did; it cannot be beyond the stopping span of its last valid
            // state, whatever it reports now (an untrusted position is used
            // only when there never was a valid one).
            let ok = match self.views[i].or(self.last_valid[i]) {
                Some(v) => self.claim_span(i as u32, &v),
                None => self.claims.claim_around(&self.map, i as u32, state),
            };
            if let Err(other) = ok {
                conflict(&mut self.status, i, other, stats);
            }
        }
        // Outstanding grants after every span: a late vehicle may still
        // drive them, so nobody else may be granted them.
        for i in 0..self.n {
            let held = self.lanes().frozen(i);
            let at = self.views[i].or(self.last_valid[i]);
            for g in self.grants.reachable(&self.map, i, held, at) {
                let Err(other) = self.claims.try_claim(g, i as u32) else {
                    continue;
                };
                match self.lanes().follower_sharing(i as u32, other, g) {
                    Some(f) => self.claims.hand_over(g, f),
                    None => conflict(&mut self.status, i, other, stats),
                }
            }
        }
        self.occupancy.prepare(&self.map, &self.claims);
    }

    /// Claims the stopping span of `agv` in state `v`; on a conflict
    /// returns the other owner, having claimed every free grid of the span
    /// all the same.
    fn claim_span(&mut self, agv: u32, v: &AgvView) -> Result<(), u32> {
        let mut result = Ok(());
        for k in 0..=v.span() {
            let Some(g) = v.ahead(&self.map, k) else {
                continue;
            };
            if let Err(other) = self.claims.try_claim(g, agv) {
                match self.lanes().follower_sharing(agv, other, g) {
                    Some(f) => self.claims.hand_over(g, f),
                    None => result = Err(other),
                }
            }
        }
        result
    }

    /// What platoon following reads this step ([`Lanes`]).
    pub(super) fn lanes(&self) -> Lanes<'_> {
        Lanes {
            map: &self.map,
            claims: &self.claims,
            views: &self.views,
            status: &self.status,
            grants: &self.grants,
            reporting: &self.reporting,
            config: &self.config,
            n: self.n,
        }
    }
}

/// The step's state that platoon following reads: views, statuses,
/// claims and outstanding grants. Shared refs only, so the request pass
/// may ask it from the workers ([`super::requests`]).
pub(super) struct Lanes<'a> {
    pub(super) map: &'a CoarseMap,
    pub(super) claims: &'a ClaimTable,
    pub(super) views: &'a [Option<AgvView>],
    pub(super) status: &'a [AgvStatus],
    grants: &'a GrantLog,
    reporting: &'a [bool],
    config: &'a ControllerConfig,
    n: usize,
}

impl Lanes<'_> {
    /// Whether AGV `i`'s outstanding grants are frozen (held or invalid at
    /// ingest, [`crate::grants`]): all its paths stay claimed. An AGV told
    /// to STOP for a conflict keeps expiring them: frozen, two resting
    /// AGVs whose old paths share a grid would conflict at every step.
    fn frozen(&self, i: usize) -> bool {
        !self.reporting[i]
    }

    /// Whether platoon following may pair `a` and `b` (never with a
    /// clearance margin, nor with a latency tolerance above
    /// [`FOLLOW_MAX_LATENCY`]).
    fn may_pair(&self, a: u32, b: u32) -> bool {
        let drivers = match self.config.following {
            Following::Off => return false,
            Following::WithinDrivers(d) => d,
        };
        self.config.clearance_grids == 0
            && self.config.command_latency_steps <= FOLLOW_MAX_LATENCY
            && driver_of_agv(self.n, drivers, a) == driver_of_agv(self.n, drivers, b)
    }

    /// The one of `a` and `b` that may share `g` with the other as its
    /// follower, if either may.
    fn follower_sharing(&self, a: u32, b: u32, g: GridId) -> Option<u32> {
        if !self.may_pair(a, b) {
            return None;
        }
        let (va, vb) = (self.views[a as usize]?, self.views[b as usize]?);
        [(a, va, b, vb), (b, vb, a, va)]
            .into_iter()
            .find(|(f, vf, l, vl)| {
                let stale = self.staleness(*f);
                let d = vl.heading;
                let lane = || {
                    let reach = self.reach(*f, vf, d, g);
                    follow::may_follow(self.map, vf, d, reach, vl, stale)
                };
                // At right angles: the way it drives, or from rest to `g`.
                let corner = || {
                    let d = match vf.motion.velocity {
                        0 => self.map.dir_between(vf.rear, g),
                        _ => Some(vf.heading),
                    };
                    d.is_some_and(|d| {
                        self.reach(*f, vf, d, g) == g
                            && follow::may_turn_in_behind(self.map, vf, d, g, vl, stale)
                    })
                };
                self.leads_through(*l, vl, g) && (lane() || corner())
            })
            .map(|(f, ..)| f)
    }

    /// How AGV `i` may be granted `g`, which another AGV claims, along `d`
    /// as that AGV's follower, if it may: the owner moves away, along `d`
    /// with [`follow::may_follow`] holding up to `g`, or at right angles
    /// with [`follow::may_turn_in_behind`] holding for `i` starting from
    /// rest next to `g` and stopping there.
    pub(super) fn may_follow_into(&self, i: usize, g: GridId, d: Dir) -> Option<Behind> {
        let owner = self.claims.owner(g);
        if owner == NONE_ID || owner as usize == i || !self.may_pair(i as u32, owner) {
            return None;
        }
        // A conflict's grid may hide its other party: never followed into.
        if self.status[owner as usize] == AgvStatus::Conflict {
            return None;
        }
        let (vf, vl) = (self.views[i]?, self.views[owner as usize]?);
        if vl.motion.velocity == 0
            || !self.only_along(i, &vf, d)
            || !self.leads_through(owner, &vl, g)
        {
            return None;
        }
        let stale = self.staleness(i as u32);
        let reach = self.reach(i as u32, &vf, d, g);
        if follow::may_follow(self.map, &vf, d, reach, &vl, stale) {
            return Some(Behind::Lane);
        }
        let next_to = vf.motion.velocity == 0 && self.map.grid_ahead(vf.rear, d, 1) == Some(g);
        (next_to && reach == g && follow::may_turn_in_behind(self.map, &vf, d, g, &vl, stale))
            .then_some(Behind::Corner)
    }

    /// How far behind its vehicle the state of `agv` may be: an active
    /// AGV's report is at most `command_latency_steps` old; a held one's
    /// (lost, faulted) may be any age.
    fn staleness(&self, agv: u32) -> Staleness {
        match self.status[agv as usize] {
            AgvStatus::Active => Staleness::AtMost(self.config.command_latency_steps),
            _ => Staleness::Unknown,
        }
    }

    /// Whether every outstanding grant path of follower `i` stands at its
    /// rear or runs from there along `d`: a late vehicle that still has a
    /// command for another way would execute that one and leave the grant
    /// path behind its leader unused but claimed, a conflict with it.
    fn only_along(&self, i: usize, vf: &AgvView, d: Dir) -> bool {
        let held = self.frozen(i);
        self.grants.paths(i, held).all(|p| match p {
            [] => true,
            [a] => *a == vf.rear,
            [a, b, ..] => *a == vf.rear && self.map.grid_ahead(*a, d, 1) == Some(*b),
        })
    }

    /// Whether every outstanding grant path of `leader` through `g` runs
    /// along its heading from `g` or from behind it (none turns back).
    fn leads_through(&self, leader: u32, vl: &AgvView, g: GridId) -> bool {
        let d = vl.heading;
        let at = LanePoint::of(self.map, g, 0, d);
        let held = self.frozen(leader as usize);
        self.grants
            .paths(leader as usize, held)
            .filter(|p| p.contains(&g))
            .all(|p| {
                let start = LanePoint::of(self.map, p[0], 0, d);
                start.lane == at.lane && start.along <= at.along
            })
    }

    /// The farthest grid along `d` on the lane of follower `f` that it may
    /// drive to: `g`, its stopping span, its outstanding grants.
    fn reach(&self, f: u32, vf: &AgvView, d: Dir, g: GridId) -> GridId {
        let map = &self.map;
        let lane = LanePoint::of(map, vf.rear, 0, d).lane;
        let held = self.frozen(f as usize);
        let span = (0..=vf.span()).filter_map(|k| vf.ahead(map, k));
        let mut best = (LanePoint::of(map, g, 0, d).along, g);
        for x in span.chain(self.grants.grids(f as usize, held)) {
            let p = LanePoint::of(map, x, 0, d);
            if p.lane == lane && p.along > best.0 {
                best = (p.along, x);
            }
        }
        best.1
    }
}

/// How a follower enters a grid its leader still claims.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Behind {
    /// Along the leader's lane: it may go on past the grid.
    Lane,
    /// At right angles to it: its grant ends on the grid.
    Corner,
}

/// AGVs `i` and `other` claim one grid and may not share it: both STOP.
fn conflict(status: &mut [AgvStatus], i: usize, other: u32, stats: &mut StepStats) {
    stats.claim_conflicts += 1;
    status[i] = AgvStatus::Conflict;
    status[other as usize] = AgvStatus::Conflict;
}

#[cfg(test)]
mod tests {
    use crate::dvc::{Controller, ControllerConfig};
    use hr_model::map::CoarseMap;
    use shm_types::{AgvCommand, AgvState, state_flags};

    /// AGV `id` at rest on grid `g` of a 1-high map, reported for step `t`.
    fn at_rest(id: u32, g: u32, t: u64) -> AgvState {
        AgvState {
            step: t,
            agv_id: id,
            x_cells: g as i32 * 10 + 5,
            y_cells: 5,
            last_node_id: g,
            flags: state_flags::LOCALIZED,
            ..Default::default()
        }
    }

    #[test]
    fn a_conflict_between_agvs_at_rest_ends_when_the_old_grant_expires() {
        let map = CoarseMap::new_free("t", 8, 1).unwrap();
        let config = ControllerConfig {
            command_latency_steps: 2,
            ..ControllerConfig::default()
        };
        let mut ctl = Controller::builder(map, 2).config(config).build().unwrap();
        ctl.set_goal(0, 7).unwrap();
        let mut cmds = [AgvCommand::default(); 2];
        ctl.step(0, &[at_rest(0, 0, 0), at_rest(1, 6, 0)], &mut cmds)
            .unwrap();
        assert!(cmds[0].target_velocity > 0 && cmds[0].advance_limit_node >= 2);
        // AGV 1 turns up on grid 2 of AGV 0's grant (it disobeyed), and
        // AGV 0 has not started yet (a late vehicle): both must STOP.
        let states = |t| [at_rest(0, 0, t), at_rest(1, 2, t)];
        let s = ctl.step(1, &states(1), &mut cmds).unwrap();
        assert!(s.claim_conflicts > 0);
        assert_eq!(cmds[0].target_velocity, 0);
        // Both stand and report: after 2 STOPs the grant has expired, and
        // AGV 0 drives again, up to AGV 1.
        let mut t = 2;
        while ctl.step(t, &states(t), &mut cmds).unwrap().claim_conflicts > 0 {
            assert!(t < 4, "still in conflict at HR-step {t}");
            t += 1;
        }
        assert_eq!(t, 3, "the grant of step 0 is outstanding up to step 2");
        assert!(cmds[0].target_velocity > 0 && cmds[0].advance_limit_node == 1);
    }
}
