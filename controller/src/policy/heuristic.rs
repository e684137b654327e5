//! The heuristic macro policy, a baseline that needs no training: greedy
//! descent of the exact shortest-path distance to the goal among free
//! neighbours, with a wait counter against deadlock. It waits while its best
//! neighbour is held by another AGV; after `patience` HR-steps it detours to
//! the best free neighbour, with a deterministic per-AGV jitter so two AGVs
//! blocking each other do not mirror each other forever. Each AGV follows
//! a congestion-aware guide path ([`super::guide_path`]) where it has one:
//! its next grid ranks first.

use super::BatchRow;
use super::guide_path::GuidePathConfig;
use super::guide_planner::{Guides, Routes};
use super::{MacroAction, MacroBatch, MacroPolicy, Preference};
use hr_model::map::{CoarseMap, Dir, GridId};

/// Greedy descent of the guidance field with patience.
pub struct GreedyGuidancePolicy {
    patience: u32,
    /// Congestion-aware guide paths ([`super::guide_path`]); `None`: the
    /// free-flow field alone.
    traffic: Option<GuidePathConfig>,
    paths: Option<Guides>,
    /// Whether this step's rows were planned ahead already (the
    /// controller calls `plan_ahead` before `rank`; other callers may not).
    planned_ahead: bool,
}

impl Default for GreedyGuidancePolicy {
    fn default() -> Self {
        Self::new()
    }
}

impl GreedyGuidancePolicy {
    /// Default patience: 25 HR-steps, longer than the controller's yielding
    /// (12) plus one Mvx move, so a parked blocker steps aside first.
    pub fn new() -> GreedyGuidancePolicy {
        Self::with_patience(25)
    }
    /// Custom patience.
    pub fn with_patience(patience: u32) -> GreedyGuidancePolicy {
        GreedyGuidancePolicy {
            patience,
            traffic: Some(GuidePathConfig::default()),
            paths: None,
            planned_ahead: false,
        }
    }
    /// Guide paths with these costs, or none (`None`: descend the
    /// free-flow field alone).
    pub fn with_guide_paths(mut self, traffic: Option<GuidePathConfig>) -> GreedyGuidancePolicy {
        self.traffic = traffic;
        self.paths = None;
        self
    }
}

impl GreedyGuidancePolicy {
    /// The grid `ahead` entries on along `row`'s guide path, where the
    /// network's guidance vector points ([`Guides::waypoint`]; call
    /// [`collect`](Self::collect) first to take in the paths found so
    /// far); `None` without guide paths or without a path for it yet.
    pub fn waypoint(&self, row: &BatchRow, ahead: usize) -> Option<GridId> {
        self.paths.as_ref()?.waypoint(row, ahead)
    }

    /// Takes in the paths found so far ([`Guides::collect`]).
    pub fn collect(&mut self) {
        if let Some(paths) = &mut self.paths {
            paths.collect();
        }
    }

    /// Starts HR-step `step` of the guide paths and asks for every row's.
    fn ask_ahead(&mut self, map: &CoarseMap, step: u64, rows: &[BatchRow]) {
        if let Some(paths) = &mut self.paths {
            paths.new_step(step);
            for row in rows {
                paths.ask_ahead(map, row);
            }
        }
    }
}

fn jitter(agv: u32, step: u64, d: Dir) -> u64 {
    // SplitMix64 finaliser: cheap, deterministic, well mixed.
    let mut z = (agv as u64) << 32 ^ (step / 8) << 3 ^ d as u64;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d049bb133111eb);
    (z ^ (z >> 31)) & 3
}

/// Tie-break among equally short moves: first along the axis with the larger
/// remaining displacement. Paths become long straight runs (AGVs turn only at
/// rest, so every turn costs a stop), and AGVs with different goals spread
/// over different rows and columns instead of all taking the first `Dir`.
fn axis_preference(map: &CoarseMap, pos: GridId, goal: GridId) -> impl Fn(Dir) -> u32 {
    let (r, c) = map.row_col(pos);
    let (gr, gc) = map.row_col(goal);
    let (dr, dc) = ((gr - r).unsigned_abs(), (gc - c).unsigned_abs());
    move |d: Dir| {
        let along = if d.delta().0 != 0 { dr } else { dc };
        u32::MAX - along
    }
}

impl MacroPolicy for GreedyGuidancePolicy {
    fn name(&self) -> &str {
        "greedy-guidance"
    }
    fn needs_observations(&self) -> bool {
        false
    }
    /// Preference: minus the goal distance the action leads to (staying
    /// keeps today's), ties broken along the longer remaining axis.
    fn rank(&mut self, batch: &MacroBatch<'_>, out: &mut [MacroAction], prefs: &mut [Preference]) {
        self.decide(batch, out);
        for (row, p) in batch.rows.iter().zip(prefs.iter_mut()) {
            let axis = axis_preference(batch.map, row.pos, row.goal);
            let here = row.dist;
            for a in MacroAction::ALL {
                let d = match a.dir() {
                    Some(d) => batch.map.free_neighbor(row.pos, d).map_or(u32::MAX, |n| {
                        batch.guidance.step(row.goal, row.pos, here, n)
                    }),
                    None => here,
                };
                p[a as usize] = if !row.valid[a as usize] || d == u32::MAX {
                    f32::NEG_INFINITY
                } else {
                    // Below 0.5: it only breaks ties, towards the longer axis.
                    let tie = a.dir().map_or(0.0, |d| {
                        let along = (u32::MAX - axis(d)) as f32;
                        0.5 * along / (along + 1.0)
                    });
                    -(d as f32) - 0.25 + tie
                };
            }
        }
        if !std::mem::take(&mut self.planned_ahead) {
            self.ask_ahead(batch.map, batch.step, batch.rows);
        }
        if let Some(paths) = &mut self.paths {
            paths.collect();
            for ((row, p), o) in batch.rows.iter().zip(prefs.iter_mut()).zip(out.iter_mut()) {
                paths.steer(row, o, p);
            }
        }
    }
    fn prepare(&mut self, map: &CoarseMap, max_agents: usize) {
        if let Some(cfg) = self.traffic
            && !self.paths.as_ref().is_some_and(|p| p.fits(map, max_agents))
        {
            self.paths = Some(Guides::new(map, max_agents, cfg));
        }
    }
    fn reset_agent(&mut self, agv: u32) {
        if let Some(paths) = &mut self.paths {
            paths.reset(agv);
        }
    }
    fn map_changed(&mut self, grid: GridId, blocked: bool) {
        if let Some(paths) = &mut self.paths {
            paths.map_changed(grid, blocked);
        }
    }
    /// The guide paths ([`Guides::routes`]).
    fn routes(&self) -> Option<Routes<'_>> {
        self.paths.as_ref().map(Guides::routes)
    }
    /// Keeps every row's guide path up to date ([`Guides::ask_ahead`]).
    fn plan_ahead(&mut self, map: &CoarseMap, step: u64, rows: &[BatchRow]) {
        self.planned_ahead = true;
        self.ask_ahead(map, step, rows);
    }
    fn decide(&mut self, batch: &MacroBatch<'_>, out: &mut [MacroAction]) {
        for (row, a) in batch.rows.iter().zip(out.iter_mut()) {
            let dist = |d: Dir| {
                batch.map.free_neighbor(row.pos, d).map_or(u32::MAX, |n| {
                    batch.guidance.step(row.goal, row.pos, row.dist, n)
                })
            };
            let here = row.dist;
            let axis = axis_preference(batch.map, row.pos, row.goal);
            let best = Dir::ALL
                .into_iter()
                .filter(|&d| dist(d) < here)
                .min_by_key(|&d| (dist(d), axis(d)));
            *a = match best {
                Some(d) if row.valid[d as usize] => MacroAction::from_dir(d),
                _ if row.waited < self.patience => MacroAction::Stay,
                _ => Dir::ALL
                    .into_iter()
                    .filter(|&d| row.valid[d as usize] && dist(d) != u32::MAX)
                    .min_by_key(|&d| dist(d) as u64 * 4 + jitter(row.agv, batch.step, d))
                    .map_or(MacroAction::Stay, MacroAction::from_dir),
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::guidance::GuidanceFields;
    use crate::policy::BatchRow;
    use hr_model::map::CoarseMap;

    fn decide_one(valid: [bool; 5], waited: u32) -> MacroAction {
        let m = CoarseMap::new_free("t", 5, 5).unwrap();
        let mut f = GuidanceFields::new(&m, 1);
        f.acquire(4); // goal (0,4)
        let rows = [BatchRow {
            agv: 0,
            pos: 2,
            goal: 4,
            dist: 2,
            waited,
            stall: 0,
            valid,
        }];
        let batch = MacroBatch {
            map: &m,
            guidance: &f,
            rows: &rows,
            obs: &[],
            step: 0,
            workers: None,
        };
        let mut out = [MacroAction::Stay];
        GreedyGuidancePolicy::new().decide(&batch, &mut out);
        out[0]
    }

    #[test]
    fn descends_the_field_waits_then_detours() {
        assert_eq!(decide_one([true; 5], 0), MacroAction::Right);
        let right_taken = [true, false, true, true, true];
        assert_eq!(decide_one(right_taken, 0), MacroAction::Stay);
        let detour = decide_one(right_taken, 100);
        assert!(
            matches!(detour, MacroAction::Down | MacroAction::Left),
            "{detour:?}"
        );
        assert_eq!(
            decide_one([false, false, false, false, true], 100),
            MacroAction::Stay
        );
    }
}
