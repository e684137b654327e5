//! Alt-DVC priority scheduling (paper, "Alternating Decision-Velocity
//! Control", "AGV Scheduling Priority" and Case 1 "Passive Deceleration"):
//! every AGV with a zone is checked against every higher-priority AGV for a
//! potential collision, 1 + 2 + ... + n = O(n^2) checks per HR-step. A
//! request stops before the first grid lying in a higher-priority zone.

use super::Controller;

/// Grants each request the prefix of grids outside every higher-priority
/// zone. Returns the number of requests cut short (as Asy-DVC counts them).
pub(super) fn resolve(ctl: &mut Controller) -> u32 {
    let n = ctl.zones.len();
    let mut cut = 0;
    for i in 0..n {
        let zi = ctl.zones[i];
        if zi.grids().next().is_none() {
            continue;
        }
        let r = ctl.requests[i];
        let mut limit = r.len as usize;
        for j in 0..n {
            if j == i || ctl.keys[j] <= ctl.keys[i] || !zi.potential_collision(&ctl.zones[j]) {
                continue;
            }
            // Passive deceleration: stop before the conflicting grid.
            if let Some(p) = r.grids[..limit]
                .iter()
                .position(|&g| ctl.zones[j].contains(g))
            {
                limit = p;
            }
        }
        if r.len > 0 {
            cut += (limit < r.len as usize) as u32;
            ctl.requests[i].granted = limit as u8;
        }
    }
    cut
}
