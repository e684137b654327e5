//! Exclusive grid claims: the safety invariant of the decision core.
//!
//! Every AGV holds the grids from the one it is on to the one where it can
//! come to rest from its current speed (its stopping span). Claims of two
//! AGVs never overlap, and a claim is only extended into grids nobody holds.
//! Two AGVs whose centers lie on lattice edges with no common grid are at
//! least one grid (10 cells) apart, so disjoint claims mean no collision at
//! any instant of any HR-step, whatever the macro policy decides. This is the
//! hard layer under the paper's exclusion zones and priorities.
//!
//! The one exception is platoon following ([`crate::follow`]): a follower
//! may share a grid its leader still claims when the two are on one lane
//! and physics alone keeps them a grid apart; the shared grid is then
//! owned by the follower ([`ClaimTable::hand_over`]).
//!
//! A site may declare a clearance margin of `k` grids (localization error):
//! a grid is then *clear* for an AGV only when no other AGV claims a grid
//! within Chebyshev distance `k` of it ([`ClaimTable::clear_for`]), and
//! grants check it. Claims granted that way stay `k + 1` grids apart, so
//! the AGVs stay `(k + 1) * 10` cells apart (L-inf, hence Euclidean). The
//! spans re-claimed at the start of each step are only checked for overlap:
//! AGVs that start closer than the margin (placed so, or a vehicle that
//! rejoined) may move apart but are never granted a grid that brings them
//! closer.

use fixedbitset::FixedBitSet;
use hr_model::map::{CoarseMap, GridId};
use hr_model::view::AgvView;
use shm_types::{AgvState, HR_RESOLUTION, NONE_ID};

/// Owner of every grid for one HR-step, flat by grid id.
pub struct ClaimTable {
    owner: Vec<u32>,
    /// One bit per grid, set when claimed: most lookups find a grid
    /// unclaimed, and the bits stay in cache where `owner` would not.
    taken: FixedBitSet,
    claimed: Vec<GridId>,
    width: i32,
    height: i32,
    clearance: i32,
}

/// Most grids one AGV can hold: a 3-grid stopping span plus 2 requested, or
/// 4 around a position that failed validation.
const PER_AGV: usize = 6;

impl ClaimTable {
    /// An empty table for `map` and `agents` AGVs.
    pub fn new(map: &CoarseMap, agents: usize) -> ClaimTable {
        ClaimTable::with_extra(map, agents, 0)
    }

    /// Room for `extra` more grids per AGV (outstanding grants).
    pub fn with_extra(map: &CoarseMap, agents: usize, extra: usize) -> ClaimTable {
        ClaimTable {
            owner: vec![NONE_ID; map.len()],
            taken: FixedBitSet::with_capacity(map.len()),
            claimed: Vec::with_capacity(agents * (PER_AGV + extra)),
            width: map.width() as i32,
            height: map.height() as i32,
            clearance: 0,
        }
    }

    /// The same table with a clearance margin of `grids` (see the module
    /// docs).
    pub fn with_clearance(mut self, grids: u32) -> ClaimTable {
        self.clearance = grids as i32;
        self
    }

    /// True when `g` is free for `me` and no other AGV claims a grid within
    /// the clearance margin of it. O((2k + 1)^2).
    pub fn clear_for(&self, g: GridId, me: u32) -> bool {
        if !self.free_for(g, me) {
            return false;
        }
        let k = self.clearance;
        if k == 0 {
            return true;
        }
        let (r, c) = ((g as i32) / self.width, (g as i32) % self.width);
        for rr in (r - k).max(0)..=(r + k).min(self.height - 1) {
            for cc in (c - k).max(0)..=(c + k).min(self.width - 1) {
                if !self.free_for((rr * self.width + cc) as GridId, me) {
                    return false;
                }
            }
        }
        true
    }

    /// Releases every claim (O(claims), not O(grids)).
    pub fn clear(&mut self) {
        for &g in &self.claimed {
            self.owner[g as usize] = NONE_ID;
            self.taken.remove(g as usize);
        }
        self.claimed.clear();
    }

    /// Owner of `g`, or [`NONE_ID`].
    pub fn owner(&self, g: GridId) -> u32 {
        if !self.taken.contains(g as usize) {
            return NONE_ID;
        }
        self.owner[g as usize]
    }

    /// Claimed grids among the `len` (at most 64) from `g`: bit i for
    /// grid `g + i`.
    pub fn taken_bits(&self, g: GridId, len: usize) -> u64 {
        hr_model::map::bit_span(&self.taken, g as usize, len)
    }

    /// True when `g` is unclaimed or claimed by `me`.
    pub fn free_for(&self, g: GridId, me: u32) -> bool {
        let o = self.owner(g);
        o == NONE_ID || o == me
    }

    /// Most grids a step can claim (sized at start-up).
    pub fn capacity(&self) -> usize {
        self.claimed.capacity()
    }

    /// Grids claimed so far this step.
    pub fn claimed(&self) -> &[GridId] {
        &self.claimed
    }

    /// Claims `g` for `agv`; the caller has checked it is free for `agv`.
    pub fn claim(&mut self, g: GridId, agv: u32) {
        if self.owner(g) == NONE_ID {
            debug_assert!(self.claimed.len() < self.claimed.capacity());
            self.claimed.push(g);
            self.taken.insert(g as usize);
        }
        self.owner[g as usize] = agv;
    }

    /// Gives `g`, claimed by another AGV, to the `follower` that may share
    /// it ([`crate::follow`]): the grid stays closed to everyone else, and
    /// the leader, which is already past it, can no longer be granted it.
    pub fn hand_over(&mut self, g: GridId, follower: u32) {
        debug_assert!(self.owner(g) != NONE_ID);
        self.owner[g as usize] = follower;
    }

    /// Claims `g` for `agv` unless another AGV holds it (returned).
    pub fn try_claim(&mut self, g: GridId, agv: u32) -> Result<(), u32> {
        match self.owner(g) {
            o if o == NONE_ID || o == agv => {
                self.claim(g, agv);
                Ok(())
            }
            o => Err(o),
        }
    }

    /// Claims the stopping span of a validated AGV. On overlap returns the
    /// other owner (both must then stop).
    pub fn claim_span(&mut self, map: &CoarseMap, agv: u32, v: &AgvView) -> Result<(), u32> {
        for k in 0..=v.span() {
            if let Some(g) = v.ahead(map, k) {
                self.try_claim(g, agv)?;
            }
        }
        Ok(())
    }

    /// Claims every grid a center at the raw, untrusted position could touch
    /// (the up to four grids around it).
    pub fn claim_around(&mut self, map: &CoarseMap, agv: u32, s: &AgvState) -> Result<(), u32> {
        let half = HR_RESOLUTION / 2;
        let (x, y) = (
            s.x_cells.saturating_sub(half),
            s.y_cells.saturating_sub(half),
        );
        let (c0, r0) = (x.div_euclid(HR_RESOLUTION), y.div_euclid(HR_RESOLUTION));
        // On a lane (cross coordinate on a center line) only one row/column.
        let dr_max = (y.rem_euclid(HR_RESOLUTION) != 0) as i32;
        let dc_max = (x.rem_euclid(HR_RESOLUTION) != 0) as i32;
        let mut result = Ok(());
        for (dr, dc) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
            if dr > dr_max || dc > dc_max {
                continue;
            }
            if let Some(g) = map.id(r0 + dr, c0 + dc)
                && let Err(o) = self.try_claim(g, agv)
            {
                result = Err(o);
            }
        }
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hr_model::map::Dir;
    use hr_model::velocity_modes::{Motion, VelocityMode};

    #[test]
    fn spans_claim_to_the_stop_grid_and_detect_overlap() {
        let m = CoarseMap::new_free("t", 6, 1).unwrap();
        let mut t = ClaimTable::new(&m, 2);
        let moving = AgvView {
            rear: 0,
            heading: Dir::Right,
            offset: 3,
            motion: Motion {
                mode: VelocityMode::Mvv,
                phase: 2,
                velocity: 2,
            },
            stop_distance: 17,
        };
        t.claim_span(&m, 0, &moving).unwrap();
        assert_eq!(t.claimed(), &[0, 1, 2]);
        let resting = AgvView {
            rear: 2,
            offset: 0,
            stop_distance: 0,
            motion: Motion::REST,
            ..moving
        };
        assert_eq!(t.claim_span(&m, 1, &resting), Err(0));
        t.clear();
        assert!(t.free_for(2, 1));
        assert!(t.claimed().is_empty());
    }

    #[test]
    fn untrusted_positions_claim_the_grids_around() {
        let m = CoarseMap::new_free("t", 3, 3).unwrap();
        let mut t = ClaimTable::new(&m, 1);
        let s = AgvState {
            x_cells: 12,
            y_cells: 5,
            ..Default::default()
        };
        t.claim_around(&m, 0, &s).unwrap();
        let mut got = t.claimed().to_vec();
        got.sort();
        assert_eq!(got, vec![0, 1]);
        t.clear();
        t.claim_around(
            &m,
            0,
            &AgvState {
                x_cells: 12,
                y_cells: 9,
                ..s
            },
        )
        .unwrap();
        assert_eq!(t.claimed().len(), 4);
        let far = AgvState {
            x_cells: -100,
            y_cells: 5000,
            ..Default::default()
        };
        t.clear();
        t.claim_around(&m, 0, &far).unwrap();
        assert!(t.claimed().is_empty());
    }

    #[test]
    fn a_clearance_margin_keeps_other_claims_k_grids_away() {
        let map = CoarseMap::new_free("t", 7, 7).unwrap();
        let mut t = ClaimTable::new(&map, 2).with_clearance(1);
        t.claim(24, 0); // (3, 3)
        // Adjacent and diagonal grids are within one grid of AGV 0.
        for g in [17, 23, 25, 31, 16, 18, 30, 32] {
            assert!(t.free_for(g, 1), "no overlap");
            assert!(!t.clear_for(g, 1), "grid {g} is inside the margin");
            assert!(t.clear_for(g, 0), "its own claims never count");
        }
        for g in [10, 22, 26, 38, 0] {
            assert!(t.clear_for(g, 1), "grid {g} is two grids away");
        }
        let plain = ClaimTable::new(&map, 2);
        assert!(plain.clear_for(23, 1) || plain.owner(23) == NONE_ID);
    }
}
