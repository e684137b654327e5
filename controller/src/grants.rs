//! Outstanding grants: tolerance of command latency on top of the claims.
//!
//! The paper's loop assumes a vehicle executes the command of HR-step t+1
//! during t+1. Real links are late: a command may be executed k HR-steps
//! after it was meant for, a state report may be stale or lost, a driver
//! may die after its last report. A vehicle never passes the
//! `advance_limit_node` of the command it executes (its firmware), so it is
//! safe exactly when the path of every command it may still execute stays
//! claimed for it. This log keeps, per AGV, the paths of its last
//! `depth + 1` commands, and [`crate::claims::ClaimTable`] holds them as
//! claims beside the stopping span:
//! - an **active** AGV, reporting a state at most `j` HR-steps old and
//!   executing commands at most `k` late (`j + k <= depth`), may still
//!   execute the commands sent in the last `j + k` steps: the newest
//!   `depth` paths are claimed;
//! - a **held** AGV (fault, lost driver, invalid state: no fresh report
//!   since step r) may still execute every command sent from `r - k` to
//!   `r`, which is `k + 1` commands: all `depth + 1` paths are claimed, and
//!   the log is frozen (nothing is recorded, so nothing expires) until it
//!   reports again as an active vehicle. With `depth = 0` this still keeps
//!   the last command of a vehicle whose driver died;
//! - an AGV the controller stops for a claim conflict still reports and
//!   executes within those bounds: it counts as active, and its STOP
//!   commands are recorded, so its old paths expire and a conflict between
//!   two AGVs at rest ends with them.
//!
//! Of each path, only the grids ahead of the vehicle's last known rear
//! are claimed ([`GrantLog::reachable`]): it only goes forward along a
//! path, so a grid it has passed is free for others at once.
//!
//! `depth = ControllerConfig::command_latency_steps`.

use hr_model::map::{CoarseMap, Dir, GridId};
use hr_model::view::AgvView;

/// Most grids on one command's path: a stopping span of up to 3 grids
/// beyond the current one plus the 2 requested.
pub const MAX_PATH: usize = 6;

/// The grids of one command's path, from the AGV's grid to its limit.
type Path = heapless::Vec<GridId, MAX_PATH, u8>;

/// The paths of each AGV's last `depth + 1` commands, flat by AGV.
pub struct GrantLog {
    /// Ring slots per AGV: `depth + 1`.
    slots: usize,
    paths: Vec<Path>,
    /// Next ring slot per AGV.
    next: Vec<u8>,
}

impl GrantLog {
    /// A log for `agents` AGVs and a tolerance of `depth` HR-steps.
    pub fn new(agents: usize, depth: u32) -> GrantLog {
        let slots = depth.min(u8::MAX as u32 - 1) as usize + 1;
        GrantLog {
            slots,
            paths: vec![Path::new(); agents * slots],
            next: vec![0; agents],
        }
    }

    /// Grids per AGV the log can hold (for sizing claim buffers).
    pub fn grids_per_agv(&self) -> usize {
        self.slots * MAX_PATH
    }

    /// Records the path of the command just sent to AGV `agv` in state `v`:
    /// the grids from `v.rear` along `heading` up to `limit`. A limit not
    /// on that line (a brake at rest) records the current grid only.
    pub fn record(
        &mut self,
        map: &CoarseMap,
        agv: usize,
        v: &AgvView,
        heading: Dir,
        limit: GridId,
    ) {
        let mut p = Path::new();
        for k in 0..MAX_PATH as u32 {
            let Some(g) = map.grid_ahead(v.rear, heading, k) else {
                break;
            };
            let _ = p.push(g); // at most MAX_PATH pushes: never full
            if g == limit {
                break;
            }
        }
        if p.last() != Some(&limit) {
            p.truncate(1); // not on the line: the vehicle may only stand
        }
        let slot = self.next[agv] as usize;
        self.paths[agv * self.slots + slot] = p;
        self.next[agv] = ((slot + 1) % self.slots) as u8;
    }

    /// Every grid still granted to `agv`, possibly repeated: the newest
    /// `depth` paths, or all `depth + 1` while it is `held`.
    pub fn grids(&self, agv: usize, held: bool) -> impl Iterator<Item = GridId> + '_ {
        self.paths(agv, held).flat_map(|p| p.iter().copied())
    }

    /// The grids of [`GrantLog::grids`] the vehicle may still reach, `v`
    /// being a state it has reached: on a path it drives along, through
    /// its rear and heading the path's way, the grids behind the rear are
    /// left out. A vehicle executing a command only goes forward along its
    /// path, and going back takes another command, whose own path is kept.
    /// Kept, the grid an AGV has just left stayed closed for one more
    /// HR-step, long enough for a push along a 1-wide aisle to fall
    /// apart: the pushed AGV at the front goes home before the one behind
    /// it may follow.
    pub fn reachable<'a>(
        &'a self,
        map: &'a CoarseMap,
        agv: usize,
        held: bool,
        v: Option<AgvView>,
    ) -> impl Iterator<Item = GridId> + 'a {
        self.paths(agv, held).flat_map(move |p| {
            let passed = v.and_then(|v| {
                let j = p.iter().position(|&g| g == v.rear)?;
                (j > 0 && map.dir_between(p[0], p[1]) == Some(v.heading)).then_some(j)
            });
            p[passed.unwrap_or(0)..].iter().copied()
        })
    }

    /// The paths behind [`GrantLog::grids`], each from the grid the AGV was
    /// on when the command was sent to the command's limit.
    pub fn paths(&self, agv: usize, held: bool) -> impl Iterator<Item = &[GridId]> + '_ {
        let n = self.slots;
        let oldest = self.next[agv] as usize;
        self.paths[agv * n..agv * n + n]
            .iter()
            .enumerate()
            .filter(move |&(k, _)| held || k != oldest)
            .map(|(_, p)| p.as_slice())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hr_model::velocity_modes::Motion;

    fn at(rear: GridId) -> AgvView {
        AgvView {
            rear,
            heading: Dir::Right,
            offset: 0,
            motion: Motion::REST,
            stop_distance: 0,
        }
    }

    #[test]
    fn keeps_the_last_depth_paths_then_forgets() {
        let m = CoarseMap::new_free("t", 8, 1).unwrap();
        let mut log = GrantLog::new(1, 2);
        log.record(&m, 0, &at(0), Dir::Right, 2);
        let mut g: Vec<_> = log.grids(0, false).collect();
        assert_eq!(g, vec![0, 1, 2]);
        log.record(&m, 0, &at(1), Dir::Right, 1);
        g = log.grids(0, false).collect();
        g.sort();
        g.dedup();
        assert_eq!(g, vec![0, 1, 2], "both commands may still execute");
        log.record(&m, 0, &at(1), Dir::Right, 1);
        g = log.grids(0, false).collect();
        g.dedup();
        assert_eq!(g, vec![1], "the oldest path expired for an active AGV");
        g = log.grids(0, true).collect();
        g.sort();
        g.dedup();
        assert_eq!(g, vec![0, 1, 2], "a held AGV keeps one more");
    }

    #[test]
    fn grids_behind_a_vehicle_on_its_path_are_not_reachable() {
        let m = CoarseMap::new_free("t", 8, 2).unwrap();
        let mut log = GrantLog::new(1, 2);
        log.record(&m, 0, &at(1), Dir::Right, 4);
        let reach = |log: &GrantLog, v| log.reachable(&m, 0, false, Some(v)).collect::<Vec<_>>();
        let moved = |rear, heading| AgvView {
            heading,
            ..at(rear)
        };
        assert_eq!(reach(&log, at(1)), vec![1, 2, 3, 4], "not left yet");
        assert_eq!(reach(&log, at(3)), vec![3, 4], "passed 1 and 2");
        assert_eq!(reach(&log, moved(3, Dir::Left)), vec![1, 2, 3, 4], "turned");
        assert_eq!(reach(&log, at(8 + 3)), vec![1, 2, 3, 4], "off the path");
        assert_eq!(log.reachable(&m, 0, false, None).count(), 4, "no state");
        // A second path the other way keeps what it covers.
        log.record(&m, 0, &at(3), Dir::Left, 1);
        let mut g = reach(&log, at(3));
        g.sort();
        assert_eq!(g, vec![1, 2, 3, 3, 4]);
    }

    #[test]
    fn a_limit_off_the_line_keeps_only_the_current_grid() {
        let m = CoarseMap::new_free("t", 8, 8).unwrap();
        let mut log = GrantLog::new(1, 1);
        log.record(&m, 0, &at(0), Dir::Right, 8 * 3);
        assert_eq!(log.grids(0, false).collect::<Vec<_>>(), vec![0]);
    }

    #[test]
    fn depth_zero_keeps_only_the_last_command_of_a_held_agv() {
        let m = CoarseMap::new_free("t", 4, 1).unwrap();
        let mut log = GrantLog::new(3, 0);
        log.record(&m, 2, &at(0), Dir::Right, 3);
        assert_eq!(log.grids(2, false).count(), 0);
        assert_eq!(log.grids(2, true).collect::<Vec<_>>(), vec![0, 1, 2, 3]);
        assert_eq!(log.grids_per_agv(), MAX_PATH);
    }
}
