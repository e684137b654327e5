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

use hr_model::map::{CoarseMap, Dir, GridId, low_bits};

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
    /// Which of the `len` (at most 64) grids from `g`, all on one map row,
    /// may answer [`other_agv`](Self::other_agv) true (bit i for `g + i`):
    /// a superset, so the window asks only those. All of them by default.
    fn maybe_other_agv(&self, _g: GridId, len: usize) -> u64 {
        low_bits(len)
    }
    /// The same for [`higher_priority_zone`](Self::higher_priority_zone).
    fn maybe_higher_priority_zone(&self, _g: GridId, len: usize) -> u64 {
        low_bits(len)
    }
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
    fn maybe_other_agv(&self, _: GridId, _: usize) -> u64 {
        0
    }
    fn maybe_higher_priority_zone(&self, _: GridId, _: usize) -> u64 {
        0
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
    write_window_and_guidance(map, occ, pos, goal, out);
    valid_actions(map, occ, pos)
}

/// The observation alone, for callers with their own mask (the controller
/// masks static obstacles only: an AGV in the way may be pushed).
///
/// W is built a window row at a time from bit spans: the static obstacles
/// of the row's on-map grids in one read, and only the grids the
/// occupancy's prefilters name (in the controller: claimed, or in some
/// zone) asked one by one. Same floats as grid by grid, half the time.
pub fn write_window_and_guidance(
    map: &CoarseMap,
    occ: &impl Occupancy,
    pos: GridId,
    goal: GridId,
    out: &mut [f32],
) {
    debug_assert_eq!(out.len(), OBS_LEN);
    let (r0, c0) = map.row_col(pos);
    let half = (WINDOW / 2) as i32;
    let plane = WINDOW * WINDOW;
    let all = low_bits(WINDOW);
    let (width, height) = (map.width() as i32, map.height() as i32);
    // Window columns x_lo..x_hi are on the map (the AGV's own, half, is).
    let x_lo = (half - c0).max(0);
    let x_hi = (width - c0 + half).min(WINDOW as i32);
    let len = (x_hi - x_lo) as usize;
    let on_map = low_bits(len) << x_lo;
    for wy in 0..WINDOW {
        let r = r0 + wy as i32 - half;
        // Bit x stands for window column x.
        let (mut obstacle, mut agv, mut zone) = (all, 0u64, 0u64);
        if (0..height).contains(&r) {
            let g0 = (r * width + c0 - half + x_lo) as GridId;
            obstacle = (all & !on_map) | (map.blocked_bits(g0, len) << x_lo);
            let mut open = all & !obstacle;
            if r == r0 {
                open &= !(1 << half);
            }
            let grid = |x: u32| g0 + x - x_lo as u32;
            agv = keep(occ.maybe_other_agv(g0, len) << x_lo & open, |x| {
                occ.other_agv(grid(x))
            });
            zone = keep(
                occ.maybe_higher_priority_zone(g0, len) << x_lo & open,
                |x| occ.higher_priority_zone(grid(x)),
            );
        }
        for (channel, bits) in [obstacle, agv, zone].into_iter().enumerate() {
            let row = &mut out[channel * plane + wy * WINDOW..][..WINDOW];
            for (x, o) in row.iter_mut().enumerate() {
                *o = (bits >> x & 1) as f32;
            }
        }
    }
    let g = guidance(map, pos, goal);
    out[WINDOW_LEN..].copy_from_slice(&g);
}

/// The bits of `bits` whose index `test` accepts.
fn keep(mut bits: u64, test: impl Fn(u32) -> bool) -> u64 {
    let mut kept = 0;
    while bits != 0 {
        let x = bits.trailing_zeros();
        if test(x) {
            kept |= 1 << x;
        }
        bits &= bits - 1;
    }
    kept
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
    use rand::{Rng, SeedableRng};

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

    /// Random AGVs and zones, with prefilters that name every true grid
    /// and some false ones.
    struct Scattered {
        agv: Vec<bool>,
        zone: Vec<bool>,
        maybe_agv: Vec<bool>,
        maybe_zone: Vec<bool>,
    }
    impl Occupancy for Scattered {
        fn other_agv(&self, g: GridId) -> bool {
            self.agv[g as usize]
        }
        fn higher_priority_zone(&self, g: GridId) -> bool {
            self.zone[g as usize]
        }
        fn maybe_other_agv(&self, g: GridId, len: usize) -> u64 {
            bits(&self.maybe_agv, g, len)
        }
        fn maybe_higher_priority_zone(&self, g: GridId, len: usize) -> u64 {
            bits(&self.maybe_zone, g, len)
        }
    }
    fn bits(v: &[bool], g: GridId, len: usize) -> u64 {
        (0..len).fold(0, |m, i| m | (v[g as usize + i] as u64) << i)
    }

    /// W by its definition, one grid at a time.
    fn window_by_grid(map: &CoarseMap, occ: &impl Occupancy, pos: GridId) -> Vec<f32> {
        let (r0, c0) = map.row_col(pos);
        let half = (WINDOW / 2) as i32;
        let plane = WINDOW * WINDOW;
        let mut w = vec![0.0; WINDOW_LEN];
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
                (w[i], w[plane + i], w[2 * plane + i]) = (obst, agv, zone);
            }
        }
        w
    }

    #[test]
    fn the_window_read_by_rows_of_bits_is_the_window_by_grids() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for (width, height) in [(1, 1), (3, 5), (11, 11), (12, 9), (40, 17), (70, 3)] {
            let mut map = CoarseMap::new_free("t", width, height).unwrap();
            for g in 0..map.len() as GridId {
                map.set_blocked(g, rng.random_bool(0.2));
            }
            let n = map.len();
            let agv: Vec<bool> = (0..n).map(|_| rng.random_bool(0.3)).collect();
            let zone: Vec<bool> = (0..n).map(|_| rng.random_bool(0.3)).collect();
            let occ = Scattered {
                maybe_agv: agv.iter().map(|&a| a || rng.random_bool(0.2)).collect(),
                maybe_zone: zone.iter().map(|&z| z || rng.random_bool(0.2)).collect(),
                agv,
                zone,
            };
            let mut obs = vec![0.0; OBS_LEN];
            for pos in 0..n as GridId {
                let goal = rng.random_range(0..n as GridId);
                write_observation(&map, &occ, pos, goal, &mut obs);
                assert_eq!(
                    obs[..WINDOW_LEN],
                    window_by_grid(&map, &occ, pos),
                    "{width} x {height}, at {pos}"
                );
                assert_eq!(obs[WINDOW_LEN..], guidance(&map, pos, goal));
            }
        }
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
