//! Asy-DVC map-oriented priority (paper, "Inference Efficiency Optimization",
//! "Map-Oriented Priority"): every exclusion zone is inserted into a
//! grid-indexed structure keeping the top-priority AGV per grid; a request
//! is granted up to its first grid whose top entry is another AGV. O(n) per
//! HR-step instead of Alt-DVC's O(n^2) pairwise checks, same outcome.

use super::Controller;
use crate::exclusion::ExclusionZone;
use crate::priority::PriorityKey;
use hr_model::map::{CoarseMap, GridId};
use shm_types::NONE_ID;

/// Top-priority zone holder per grid.
pub struct ZoneIndex {
    top: Vec<(PriorityKey, u32)>,
    touched: Vec<GridId>,
}

impl ZoneIndex {
    /// Sized for `map` and `agents` zones of at most five grids.
    pub fn new(map: &CoarseMap, agents: usize) -> ZoneIndex {
        ZoneIndex {
            top: vec![(0, NONE_ID); map.len()],
            touched: Vec::with_capacity(agents * 5),
        }
    }
    /// Empties the index in O(touched grids).
    pub fn clear(&mut self) {
        for &g in &self.touched {
            self.top[g as usize] = (0, NONE_ID);
        }
        self.touched.clear();
    }
    /// Inserts `owner`'s zone with priority `key`.
    pub fn insert(&mut self, zone: &ExclusionZone, key: PriorityKey, owner: u32) {
        for g in zone.grids() {
            let slot = &mut self.top[g as usize];
            if slot.1 == NONE_ID {
                debug_assert!(self.touched.len() < self.touched.capacity());
                self.touched.push(g);
                *slot = (key, owner);
            } else if key > slot.0 {
                *slot = (key, owner);
            }
        }
    }
    /// Top (key, owner) at `g`, if any zone covers it.
    pub fn top(&self, g: GridId) -> Option<(PriorityKey, u32)> {
        let t = self.top[g as usize];
        (t.1 != NONE_ID).then_some(t)
    }
}

/// Grants each request its prefix of grids where it is the local top.
/// Returns the number of requests cut short by a higher-priority zone.
pub(super) fn resolve(ctl: &mut Controller) -> u32 {
    // Zones of moving AGVs went in while ranking; add resting requesters'.
    for &i in &ctl.requesters {
        let i = i as usize;
        if !ctl.requests[i].cruising {
            ctl.zone_top.insert(&ctl.zones[i], ctl.keys[i], i as u32);
        }
    }
    let mut cut = 0;
    for &i in &ctl.requesters {
        let r = &mut ctl.requests[i as usize];
        let granted = r.grids[..r.len as usize]
            .iter()
            .take_while(|&&g| ctl.zone_top.top(g).is_some_and(|(_, o)| o == i))
            .count();
        if granted < r.len as usize {
            cut += 1;
        }
        r.granted = granted as u8;
    }
    cut
}
