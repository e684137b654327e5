//! The learned macro policy with a deadlock fallback: every AGV is routed by
//! the learned policy (paper, "Macro-RL-Routing Layer"), except one that has
//! not got closer to its goal for `after` HR-steps; that one follows the
//! greedy guidance heuristic until its task ends. The learned policy was
//! trained single-agent with static obstacles: it reads an AGV ahead in an
//! aisle as a wall and turns back, so it never learned to break multi-AGV
//! standoffs. Handing back control at the first progress let an AGV gain
//! one grid per stall (measured on the MovingAI warehouse: one AGV shuttled
//! along a 1-wide aisle for 3,500 HR-steps, makespan 4,689 against 1,516
//! with the hand-over kept for the task).
//!
//! An AGV the network sends straight back in a 1-wide grid is handed over
//! at once ([`super::turn_back`]), and so is one it sends into a one-way
//! aisle against its way ([`crate::aisles`]): the network never saw the
//! conventions, the guide paths keep them. On warehouse-10-20-10-2-1 (six
//! MovingAI scenarios, 100 / 200 / 400 AGVs) one AGV the network drove
//! the wrong way along the top aisle was pushed back 30 grids and took
//! the run from 478 to 995 HR-steps; with the hand-over makespan went to
//! 0.81 / 0.99 / 1.01 of before under Asy-DVC and 0.88 / 0.95 / 0.90
//! under Alt-DVC, flowtime to 0.98-0.99 and 0.94-0.98 (README, "One-way
//! aisles for the network"). Maps without such aisles decide as before.
//!
//! Within [`LAST_MILE`] grids of its goal every AGV follows the greedy
//! heuristic: the network sees its goal only as the straight-line
//! direction u, so it circles a goal that lies behind an obstacle (traced
//! on random:40:0.1, seed 1: AGV 27 circled 5 grids from its goal from
//! HR-step 110 until the stall hand-over at 260), while the guidance field
//! knows the way. On the shared MovingAI maps (scenarios 1-3) flowtime fell
//! in 7 of 8 cells under Asy-DVC and 6 of 8 under Alt-DVC (up to 19%), the
//! paper's cell random:40:0.1 with 64 AGVs went from a mean makespan of 260
//! to 214, and lifelong throughput rose 3-4%; room-64-64-8 with 200 AGVs
//! lost 5-10% flowtime.
//!
//! A row the greedy heuristic decides does not run the network (a
//! handed-over AGV's LSTM state is reset with its next task anyway): in
//! crowds that is most rows. On room-64-64-8 with 200 AGVs, before the last
//! mile, 8,559 of 94,620 rows ran it and the step's p50 fell from 271 to
//! 143 us with the same decisions.

use super::turn_back::TurnBacks;
use super::{
    BatchRow, GreedyGuidancePolicy, LearnedPolicy, MacroAction, MacroBatch, MacroPolicy,
    Preference, Routes,
};
use crate::aisles::AisleConventions;
use crate::door_flow::DoorFlow;
use hr_model::map::{CoarseMap, GridId};

/// Learned policy, greedy fallback for stalled AGVs.
pub struct LearnedWithFallback {
    learned: LearnedPolicy,
    greedy: GreedyGuidancePolicy,
    greedy_out: Vec<MacroAction>,
    greedy_prefs: Vec<Preference>,
    /// This step's rows the greedy heuristic decides, and their batch rows.
    greedy_rows: Vec<BatchRow>,
    greedy_src: Vec<u32>,
    learned_prefs: Vec<Preference>,
    after: u32,
    /// Per AGV: handed over to the greedy heuristic for the rest of its task.
    stuck: Vec<bool>,
    turn_backs: TurnBacks,
    /// The map's one-way aisles (none until [`MacroPolicy::prepare`]).
    aisles: Option<AisleConventions>,
    /// Guide-path entries ahead of a network row where its u points (0:
    /// at its goal).
    waypoint_ahead: usize,
}

/// Grids to the goal within which the greedy heuristic decides.
pub const LAST_MILE: u32 = 8;

/// Default stall (HR-steps without a new best distance) before falling back.
pub const FALLBACK_AFTER: u32 = 150;

impl LearnedWithFallback {
    /// Wraps `learned`; buffers sized for its fleet.
    pub fn new(learned: LearnedPolicy, after: u32) -> LearnedWithFallback {
        let n = learned.max_agents();
        LearnedWithFallback {
            learned,
            greedy: GreedyGuidancePolicy::new(),
            greedy_out: vec![MacroAction::Stay; n],
            greedy_prefs: vec![[0.0; super::ACTIONS]; n],
            greedy_rows: Vec::with_capacity(n),
            greedy_src: Vec::with_capacity(n),
            learned_prefs: vec![[0.0; super::ACTIONS]; n],
            after,
            stuck: vec![false; n],
            turn_backs: TurnBacks::new(n),
            aisles: None,
            waypoint_ahead: 0,
        }
    }

    /// The greedy heuristic's guide paths set ([`super::guide_path`];
    /// `None`: the free-flow field alone).
    /// The network's rows aim `traffic.waypoint_ahead` entries along them.
    pub fn with_guide_paths(mut self, traffic: Option<super::guide_path::GuidePathConfig>) -> Self {
        self.greedy = GreedyGuidancePolicy::new().with_guide_paths(traffic);
        self.waypoint_ahead = traffic.map_or(0, |t| t.waypoint_ahead as usize);
        self
    }

    /// Hands the stalled AGVs among `rows` over to the greedy heuristic.
    fn mark_stalled(&mut self, rows: &[BatchRow]) {
        for r in rows {
            if let Some(s) = self.stuck.get_mut(r.agv as usize) {
                *s |= r.stall >= self.after;
            }
        }
    }

    /// Hands over the network rows among `rows` whose decision in `out`
    /// turns them straight back in a 1-wide grid, or enters a one-way
    /// aisle against its way.
    fn mark_turned_back(&mut self, map: &CoarseMap, rows: &[BatchRow], out: &[MacroAction]) {
        for (r, a) in rows.iter().zip(out) {
            if greedy_row(&self.stuck, r) {
                continue;
            }
            let to = a
                .dir()
                .and_then(|d| map.free_neighbor(r.pos, d))
                .unwrap_or(r.pos);
            let narrow = DoorFlow::one_wide(map, r.pos);
            let against = a.dir().is_some_and(|d| {
                to != r.pos && self.aisles.as_ref().is_some_and(|w| w.against(to, d))
            });
            if (self
                .turn_backs
                .turned_back(r.agv, r.pos, to, r.stall, narrow)
                || against)
                && let Some(s) = self.stuck.get_mut(r.agv as usize)
            {
                *s = true;
            }
        }
    }
}

/// Whether the greedy heuristic decides row `r`: handed over, or in the
/// last mile.
fn greedy_row(stuck: &[bool], r: &BatchRow) -> bool {
    stuck.get(r.agv as usize) == Some(&true) || r.dist <= LAST_MILE
}

impl MacroPolicy for LearnedWithFallback {
    fn name(&self) -> &str {
        "learned+fallback"
    }
    fn needs_observations(&self) -> bool {
        true
    }
    fn decide(&mut self, batch: &MacroBatch<'_>, out: &mut [MacroAction]) {
        let n = batch.rows.len().min(self.greedy_out.len()).min(out.len());
        let mut prefs = std::mem::take(&mut self.learned_prefs);
        self.rank(batch, &mut out[..n], &mut prefs[..n]);
        self.learned_prefs = prefs;
    }
    /// The network runs only for the rows the greedy heuristic does not
    /// decide, and the heuristic only for those it does (it ranks each row
    /// on its own); a row the network turns back is then the heuristic's.
    fn rank(&mut self, batch: &MacroBatch<'_>, out: &mut [MacroAction], prefs: &mut [Preference]) {
        let n = batch.rows.len().min(self.greedy_out.len());
        self.mark_stalled(&batch.rows[..n]);
        self.learned
            .rank_except(batch, out, prefs, &|r: &BatchRow| {
                greedy_row(&self.stuck, r)
            });
        self.mark_turned_back(batch.map, &batch.rows[..n], &out[..n]);
        let greedy = |r: &BatchRow| greedy_row(&self.stuck, r);
        self.greedy_rows.clear();
        self.greedy_src.clear();
        for (i, row) in batch.rows[..n].iter().enumerate() {
            if greedy(row) {
                self.greedy_rows.push(*row);
                self.greedy_src.push(i as u32);
            }
        }
        let m = self.greedy_rows.len();
        if m == 0 {
            return;
        }
        let theirs = MacroBatch {
            rows: &self.greedy_rows,
            obs: &[],
            ..*batch
        };
        self.greedy.rank(
            &theirs,
            &mut self.greedy_out[..m],
            &mut self.greedy_prefs[..m],
        );
        for (j, &i) in self.greedy_src.iter().enumerate() {
            out[i as usize] = self.greedy_out[j];
            prefs[i as usize] = self.greedy_prefs[j];
        }
    }
    fn network_rows(&self) -> u32 {
        self.learned.network_rows()
    }
    fn prepare(&mut self, map: &CoarseMap, max_agents: usize) {
        self.greedy.prepare(map, max_agents);
        self.aisles = Some(AisleConventions::derive(map));
    }
    fn plan_ahead(&mut self, map: &CoarseMap, step: u64, rows: &[BatchRow]) {
        self.greedy.plan_ahead(map, step, rows);
    }
    /// The network's rows aim `waypoint_ahead` entries along their guide
    /// paths (at the goal until a path is there).
    fn aim(&mut self, rows: &[BatchRow], aims: &mut [GridId]) {
        self.mark_stalled(rows);
        if self.waypoint_ahead == 0 {
            return;
        }
        self.greedy.collect();
        for (r, aim) in rows.iter().zip(aims.iter_mut()) {
            if greedy_row(&self.stuck, r) {
                continue;
            }
            if let Some(w) = self.greedy.waypoint(r, self.waypoint_ahead) {
                *aim = w;
            }
        }
    }
    fn map_changed(&mut self, grid: GridId, blocked: bool) {
        self.greedy.map_changed(grid, blocked);
    }
    fn routes(&self) -> Option<Routes<'_>> {
        self.greedy.routes()
    }
    fn reset_agent(&mut self, agv: u32) {
        self.learned.reset_agent(agv);
        self.greedy.reset_agent(agv);
        if let Some(s) = self.stuck.get_mut(agv as usize) {
            *s = false;
        }
        self.turn_backs.reset(agv);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::guidance::GuidanceFields;
    use crate::observe::{Empty, OBS_LEN, write_observation};
    use crate::policy::ACTIONS;
    use hr_model::map::{CoarseMap, GridId};

    /// AGV 0 is `LAST_MILE` grids from its goal, AGV 1 one grid farther
    /// (a 20-wide corridor, goals at the right end).
    #[test]
    fn the_last_mile_is_greedy_and_runs_no_network() {
        let map = CoarseMap::new_free("corridor", 20, 1).unwrap();
        let goal: GridId = 19;
        let mut fields = GuidanceFields::new(&map, 1);
        fields.acquire(goal);
        let starts = [goal - LAST_MILE, goal - LAST_MILE - 1];
        let mut obs = vec![0.0; 2 * OBS_LEN];
        let rows: Vec<BatchRow> = starts
            .iter()
            .zip(obs.chunks_exact_mut(OBS_LEN))
            .enumerate()
            .map(|(agv, (&pos, o))| BatchRow {
                agv: agv as u32,
                pos,
                goal,
                dist: goal - pos,
                waited: 0,
                stall: 0,
                valid: write_observation(&map, &Empty, pos, goal, o),
            })
            .collect();
        let batch = MacroBatch {
            map: &map,
            guidance: &fields,
            rows: &rows,
            obs: &obs,
            step: 0,
            workers: None,
        };
        let mut p = LearnedWithFallback::new(LearnedPolicy::load_default(2).unwrap(), 150);
        let (mut out, mut prefs) = ([MacroAction::Stay; 2], [[0.0; ACTIONS]; 2]);
        p.rank(&batch, &mut out, &mut prefs);
        assert_eq!(p.network_rows(), 1, "only the AGV beyond the last mile");
        let mut greedy = GreedyGuidancePolicy::new();
        let (mut g_out, mut g_prefs) = ([MacroAction::Stay; 2], [[0.0; ACTIONS]; 2]);
        greedy.rank(&batch, &mut g_out, &mut g_prefs);
        assert_eq!((out[0], prefs[0]), (g_out[0], g_prefs[0]));
        assert_eq!(out[0], MacroAction::Right);
        assert_ne!(prefs[1], g_prefs[1], "the network ranks AGV 1");
    }

    /// A network row sent into a one-way aisle against its way is the
    /// greedy heuristic's from then on; one sent with the way stays the
    /// network's.
    #[test]
    fn a_row_sent_against_a_one_way_aisle_is_handed_over() {
        // Row 1 is a 1-wide aisle of 7 grids: one way, to the right.
        let mut map = CoarseMap::new_free("aisle", 9, 3).unwrap();
        for c in 1..8 {
            map.set_blocked(c, true);
            map.set_blocked(18 + c, true);
        }
        let mut p = LearnedWithFallback::new(LearnedPolicy::load_default(2).unwrap(), 150);
        p.prepare(&map, 2);
        let rows = [0, 1].map(|agv| BatchRow {
            agv,
            pos: 9 + 4,
            goal: 9 + 8 * agv,
            dist: 99,
            waited: 0,
            stall: 0,
            valid: [true; ACTIONS],
        });
        p.mark_turned_back(&map, &rows, &[MacroAction::Left, MacroAction::Right]);
        assert_eq!(p.stuck, [true, false]);
        // Without conventions (a map not prepared) nothing is handed over.
        let mut p = LearnedWithFallback::new(LearnedPolicy::load_default(2).unwrap(), 150);
        p.mark_turned_back(&map, &rows, &[MacroAction::Left, MacroAction::Right]);
        assert_eq!(p.stuck, [false, false]);
    }

    /// A network row's u points two entries along its guide path; a row in
    /// its last mile keeps its goal.
    #[test]
    fn the_network_rows_aim_along_their_guide_paths() {
        let map = CoarseMap::new_free("corridor", 20, 1).unwrap();
        let goal: GridId = 19;
        let rows = [0, goal - LAST_MILE].map(|pos| BatchRow {
            agv: pos.min(1),
            pos,
            goal,
            dist: goal - pos,
            waited: 0,
            stall: 0,
            valid: [true; ACTIONS],
        });
        let aims_with = |waypoint_ahead: u32| {
            let traffic = crate::policy::guide_path::GuidePathConfig {
                waypoint_ahead,
                ..Default::default()
            };
            let mut p = LearnedWithFallback::new(LearnedPolicy::load_default(2).unwrap(), 150)
                .with_guide_paths(Some(traffic));
            p.prepare(&map, 2);
            p.plan_ahead(&map, 0, &rows);
            let mut aims = [goal; 2];
            p.aim(&rows, &mut aims);
            aims
        };
        assert_eq!(aims_with(2), [2, goal]);
        // Waypoints off: both aim at the goal.
        let aims = aims_with(0);
        assert_eq!(aims, [goal; 2]);
    }
}
