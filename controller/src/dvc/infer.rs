//! Macro inference (paper, "Macro-RL-Routing Layer" and "Observation
//! Pruning"): the AGVs the scheme picks get their observation (W, u) and
//! action mask (static obstacles only: a grid another AGV rests on may be
//! pushed free) written into one batch, and the policy ranks every action
//! of all of them in one call; coordination then decides
//! ([`super::coordinate`]).
//!
//! The window's AGV channel shows the others that will still be in the
//! way ([`ObsView`]), as the network was trained: among static AGVs. An
//! AGV resting off its goal is coordination's to push aside and one moving
//! away clears its grids, so showing them (as until 2026-12-18) made the
//! network detour around a queue that was about to move: on the shared
//! MovingAI maps (scenarios 1-3) flowtime fell 2-28% in every cell, under
//! Asy and Alt, and lifelong throughput rose up to 16% without them.

use super::scheme::Candidate;
use super::{AgvStatus, Controller, StepStats};
use crate::claims::ClaimTable;
use crate::exclusion::ZoneIndex;
use crate::observe::{self, OBS_LEN, Occupancy};
use crate::policy::{BatchRow, MacroBatch};
use crate::priority::PriorityKey;
use hr_model::map::{CoarseMap, GridId};
use hr_model::velocity_modes::DecisionPoint;
use hr_model::view::AgvView;
use shm_types::NONE_ID;

impl Controller {
    /// Macro inference for the AGVs the scheme's rule picks.
    pub(super) fn infer(&mut self, step: u64, stats: &mut StepStats) {
        self.rows.clear();
        self.row_agent.clear();
        for r in &mut self.row_of {
            *r = NONE_ID;
        }
        let inferred = self.config.scheduler.scheme().inferred;
        let needs_obs = self.policy.needs_observations();
        for i in 0..self.n {
            let Some(v) = self.views[i] else { continue };
            let goal = self.goal[i];
            let candidate = Candidate {
                controlled: self.status[i] == AgvStatus::Active && goal != NONE_ID,
                actionable: self.wants_direction(i),
            };
            if !inferred(candidate) {
                continue;
            }
            let pos = v.current(&self.map);
            let row = self.rows.len();
            // Occupied grids stay candidates: their occupants may be pushed.
            let valid = observe::valid_actions(&self.map, &observe::Empty, pos);
            self.row_of[i] = row as u32;
            let waited = self.waits.waited(i);
            self.rows.push(BatchRow {
                agv: i as u32,
                pos,
                goal,
                dist: self.guidance.near(goal, self.anchors[i], pos),
                waited,
                stall: self.waits.stall(i),
                valid,
            });
            self.aims[row] = goal;
            self.row_agent.push(i as u32);
        }
        let rows = self.rows.len();
        stats.inferences = rows as u32;
        if rows == 0 {
            return;
        }
        let obs_len = if needs_obs { rows * OBS_LEN } else { 0 };
        self.policy
            .plan_ahead(self.parked.routing(), step, &self.rows);
        if needs_obs {
            self.observe_rows(rows);
            self.aim_rows(rows);
        }
        let batch = MacroBatch {
            map: &self.map,
            guidance: &self.guidance,
            rows: &self.rows,
            obs: &self.obs[..obs_len],
            step,
            workers: Some(&self.workers),
        };
        self.policy
            .rank(&batch, &mut self.actions[..rows], &mut self.prefs[..rows]);
        stats.network_rows = self.policy.network_rows();
    }

    /// Observations of the batch's rows, in chunks over the workers (each
    /// row reads only this step's claims and zones).
    fn observe_rows(&mut self, rows: usize) {
        let (map, claims, zones, keys) = (&self.map, &self.claims, &self.zone_index, &self.keys);
        let (status, views, goals) = (&self.status, &self.views, &self.goal);
        let batch = &self.rows[..rows];
        let size = OBS_CHUNK * OBS_LEN;
        self.workers
            .for_chunks(&mut self.obs[..rows * OBS_LEN], size, |lo, out| {
                let first = lo / OBS_LEN;
                for (row, out) in batch[first..].iter().zip(out.chunks_exact_mut(OBS_LEN)) {
                    let view = ObsView {
                        map,
                        claims,
                        zones,
                        status,
                        views,
                        goals,
                        me: row.agv,
                        at: row.pos,
                        key: keys[row.agv as usize],
                    };
                    observe::write_window_and_guidance(map, &view, row.pos, row.goal, out);
                }
            });
    }

    /// Points the guidance vector u of each row at the grid the policy
    /// aims it at (its goal unless the policy names a waypoint).
    fn aim_rows(&mut self, rows: usize) {
        self.policy.aim(&self.rows, &mut self.aims[..rows]);
        for (i, (row, &aim)) in self.rows.iter().zip(&self.aims[..rows]).enumerate() {
            if aim != row.goal {
                let u = observe::guidance(&self.map, row.pos, aim);
                self.obs[i * OBS_LEN + observe::WINDOW_LEN..][..u.len()].copy_from_slice(&u);
            }
        }
    }
}

/// Observations written per chunk of [`Controller::observe_rows`].
const OBS_CHUNK: usize = 32;

/// What an observing AGV sees of the others.
struct ObsView<'a> {
    map: &'a CoarseMap,
    claims: &'a ClaimTable,
    zones: &'a ZoneIndex,
    status: &'a [AgvStatus],
    views: &'a [Option<AgvView>],
    goals: &'a [GridId],
    me: u32,
    /// The observer's grid.
    at: GridId,
    key: PriorityKey,
}

impl Occupancy for ObsView<'_> {
    /// A grid claimed by another AGV that will still be in the way: one not
    /// under control (held, invalid), one resting on its goal, or one
    /// moving towards the observer (it comes down the aisle).
    fn other_agv(&self, g: GridId) -> bool {
        let o = self.claims.owner(g);
        if o == NONE_ID || o == self.me {
            return false;
        }
        let o = o as usize;
        let Some(v) = self.views[o].filter(|_| self.status[o] == AgvStatus::Active) else {
            return true;
        };
        if v.motion.decision_point() == DecisionPoint::AtRest {
            return v.rear == self.goals[o];
        }
        let ((r, c), (ro, co)) = (self.map.row_col(self.at), self.map.row_col(v.rear));
        let (dr, dc) = v.heading.delta();
        (r - ro) * dr + (c - co) * dc > 0
    }
    fn higher_priority_zone(&self, g: GridId) -> bool {
        self.zones
            .top(g)
            .is_some_and(|(k, owner)| owner != self.me && k > self.key)
    }
    fn maybe_other_agv(&self, g: GridId, len: usize) -> u64 {
        self.claims.taken_bits(g, len)
    }
    fn maybe_higher_priority_zone(&self, g: GridId, len: usize) -> u64 {
        self.zones.covered_bits(g, len)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hr_model::map::Dir;
    use hr_model::velocity_modes::{Motion, VelocityMode};

    fn view(rear: GridId, heading: Dir, motion: Motion) -> Option<AgvView> {
        Some(AgvView {
            rear,
            heading,
            offset: 0,
            motion,
            stop_distance: motion.stop_distance(),
        })
    }

    /// A 7-grid corridor, the observer (AGV 0) in the middle on grid 3.
    #[test]
    fn the_window_shows_the_agvs_that_stay_in_the_way() {
        let map = CoarseMap::new_free("corridor", 7, 1).unwrap();
        let moving = Motion {
            mode: VelocityMode::Mvx,
            phase: 1,
            velocity: 2,
        };
        let rest = Motion::REST;
        // 1 rests home on 1, 2 rests short of its goal on 5, 3 moves on 0
        // towards the observer, 4 moves on 4 away from it, 5 is held on 2.
        let views = [
            view(3, Dir::Right, rest),
            view(1, Dir::Right, rest),
            view(5, Dir::Right, rest),
            view(0, Dir::Right, moving),
            view(4, Dir::Right, moving),
            view(2, Dir::Left, rest),
        ];
        let goals = [6, 1, 6, 6, 6, 0];
        let mut status = [AgvStatus::Active; 6];
        status[5] = AgvStatus::Held;
        let mut claims = ClaimTable::new(&map, 6);
        for (agv, v) in views.iter().enumerate() {
            claims.claim(v.unwrap().rear, agv as u32);
        }
        let zones = ZoneIndex::new(&map, 6);
        let obs = ObsView {
            map: &map,
            claims: &claims,
            zones: &zones,
            status: &status,
            views: &views,
            goals: &goals,
            me: 0,
            at: 3,
            key: 0,
        };
        let shown: Vec<bool> = (0..7).map(|g| obs.other_agv(g)).collect();
        assert_eq!(
            shown,
            [true, true, true, false, false, false, false],
            "coming (0), home (1), held (2) shown; itself (3), going (4), resting short of its goal (5), free (6) not"
        );
    }
}
