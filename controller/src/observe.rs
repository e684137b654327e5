//! Macro observations z = (W, u) (paper, "Macro-RL-Routing Layer"): a local
//! window W of b x b grids around the AGV and the guidance vector u towards
//! its goal, plus the invalid-action mask used by masking (IAM).
//!
//! We use b = 11 (the paper's 10, made odd so the AGV sits in the middle).
//! Channels of W, each 1.0 or 0.0:
//! 0. static obstacle, or outside the map;
//! 1. another AGV (a grid another AGV holds);
//! 2. the exclusion zone of a higher-priority AGV (grids it may enter next).
//!
//! u = (dx / d, dy / d, min(d, 128) / 128) with dx = goal column - column,
//! dy = goal row - row and d their Euclidean length (u = 0 at the goal).

use hr_model::map::{CoarseMap, Dir, GridId};

// The policy's output, re-exported where it always lived: the action mask
// is indexed by it.
use crate::policy::action::{ACTIONS, MacroAction};

/// Window side b.
pub const WINDOW: usize = 11;
/// Channels of W.
pub const CHANNELS: usize = 3;
/// Floats of W.
pub const WINDOW_LEN: usize = CHANNELS * WINDOW * WINDOW;
/// Floats of u.
pub const GUIDANCE_LEN: usize = 3;
/// Floats of one observation: W (channel-major) followed by u.
pub const OBS_LEN: usize = WINDOW_LEN + GUIDANCE_LEN;
/// Distance at which the third guidance component saturates.
pub const GUIDANCE_RANGE: f32 = 128.0;

/// What the observation builder needs to know about dynamic obstacles.
pub trait Occupancy {
    /// Grid held by another AGV than the observer.
    fn other_agv(&self, g: GridId) -> bool;
    /// Grid inside the exclusion zone of an AGV with higher priority.
    fn higher_priority_zone(&self, g: GridId) -> bool;
}

/// No other AGVs: the single-agent training world.
pub struct Empty;

impl Occupancy for Empty {
    fn other_agv(&self, _: GridId) -> bool {
        false
    }
    fn higher_priority_zone(&self, _: GridId) -> bool {
        false
    }
}

/// Writes the observation of an AGV at `pos` heading for `goal` into `out`
/// (length [`OBS_LEN`]) and returns the valid-action mask (stay always valid;
/// a move is valid into an on-map, obstacle-free grid no other AGV holds).
pub fn write_observation(
    map: &CoarseMap,
    occ: &impl Occupancy,
    pos: GridId,
    goal: GridId,
    out: &mut [f32],
) -> [bool; ACTIONS] {
    debug_assert_eq!(out.len(), OBS_LEN);
    let (r0, c0) = map.row_col(pos);
    let half = (WINDOW / 2) as i32;
    let plane = WINDOW * WINDOW;
    for wy in 0..WINDOW {
        for wx in 0..WINDOW {
            let i = wy * WINDOW + wx;
            let (r, c) = (r0 + wy as i32 - half, c0 + wx as i32 - half);
            let (obst, agv, zone) = match map.id(r, c) {
                None => (1.0, 0.0, 0.0),
                Some(g) if map.is_blocked(g) => (1.0, 0.0, 0.0),
                Some(g) if g == pos => (0.0, 0.0, 0.0),
                Some(g) => (
                    0.0,
                    occ.other_agv(g) as u8 as f32,
                    occ.higher_priority_zone(g) as u8 as f32,
                ),
            };
            out[i] = obst;
            out[plane + i] = agv;
            out[2 * plane + i] = zone;
        }
    }
    let g = guidance(map, pos, goal);
    out[WINDOW_LEN..].copy_from_slice(&g);
    valid_actions(map, occ, pos)
}

/// The guidance vector u from `pos` to `goal`.
pub fn guidance(map: &CoarseMap, pos: GridId, goal: GridId) -> [f32; GUIDANCE_LEN] {
    let (r0, c0) = map.row_col(pos);
    let (rg, cg) = map.row_col(goal);
    let (dx, dy) = ((cg - c0) as f32, (rg - r0) as f32);
    let d = (dx * dx + dy * dy).sqrt();
    if d == 0.0 {
        [0.0; 3]
    } else {
        [dx / d, dy / d, d.min(GUIDANCE_RANGE) / GUIDANCE_RANGE]
    }
}

/// Invalid-action mask for an AGV at `pos`.
pub fn valid_actions(map: &CoarseMap, occ: &impl Occupancy, pos: GridId) -> [bool; ACTIONS] {
    let mut valid = [false; ACTIONS];
    for d in Dir::ALL {
        valid[d as usize] = map.free_neighbor(pos, d).is_some_and(|n| !occ.other_agv(n));
    }
    valid[MacroAction::Stay as usize] = true;
    valid
}

#[cfg(test)]
mod tests {
    use super::*;

    struct One(GridId);
    impl Occupancy for One {
        fn other_agv(&self, g: GridId) -> bool {
            g == self.0
        }
        fn higher_priority_zone(&self, _: GridId) -> bool {
            false
        }
    }

    #[test]
    fn window_marks_edges_obstacles_and_agvs() {
        let mut m = CoarseMap::new_free("t", 5, 5).unwrap();
        m.set_blocked(m.id(0, 1).unwrap(), true);
        let mut obs = vec![0.0; OBS_LEN];
        let pos = m.id(0, 0).unwrap();
        let valid = write_observation(
            &m,
            &One(m.id(1, 0).unwrap()),
            pos,
            m.id(4, 4).unwrap(),
            &mut obs,
        );
        let h = WINDOW / 2;
        // Above the AGV is off the map.
        assert_eq!(obs[(h - 1) * WINDOW + h], 1.0);
        // Right is an obstacle, below is an AGV.
        assert_eq!(obs[h * WINDOW + h + 1], 1.0);
        assert_eq!(obs[WINDOW * WINDOW + (h + 1) * WINDOW + h], 1.0);
        assert_eq!(valid, [false, false, false, false, true]);
        let u = &obs[WINDOW_LEN..];
        assert!((u[0] - u[1]).abs() < 1e-6 && u[0] > 0.0);
    }

    #[test]
    fn guidance_is_zero_at_goal() {
        let m = CoarseMap::new_free("t", 3, 3).unwrap();
        assert_eq!(guidance(&m, 4, 4), [0.0; 3]);
        let g = guidance(&m, 0, 2);
        assert_eq!(g[0], 1.0);
        assert_eq!(g[1], 0.0);
    }
}
