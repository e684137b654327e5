//! Alt-DVC priority scheduling (paper, "Alternating Decision-Velocity
//! Control", "AGV Scheduling Priority" and Case 1 "Passive Deceleration"):
//! the macro policy is asked for every controlled AGV at every HR-step, and
//! every AGV with a zone is checked against every higher-priority AGV for a
//! potential collision, 1 + 2 + ... + n = O(n^2) checks per HR-step. A
//! request stops before the first grid lying in a higher-priority zone.

use super::scheme::{Candidate, Contest, Scheme};

pub(super) const SCHEME: Scheme = Scheme {
    label: "alt",
    inferred,
    resolve,
};

/// Synchronous: every controlled AGV, moving or not.
fn inferred(agv: Candidate) -> bool {
    agv.controlled
}

/// Grants each cruising request the prefix of grids outside every
/// higher-priority zone, and each coordinated move from rest all of its
/// grids (the claims still check them). Returns the number of requests cut
/// short (as Asy-DVC counts them).
fn resolve(c: Contest<'_>) -> u32 {
    let Contest {
        zones,
        keys,
        requests,
        ..
    } = c;
    let n = zones.len();
    let mut cut = 0;
    for i in 0..n {
        let wanted = &requests[i].grids;
        if wanted.is_empty() {
            continue;
        }
        if !requests[i].cruising {
            requests[i].granted = wanted.len() as u8;
            continue;
        }
        let zi = zones[i];
        let mut limit = wanted.len();
        for j in 0..n {
            if j == i || keys[j] <= keys[i] || !zi.potential_collision(&zones[j]) {
                continue;
            }
            // Passive deceleration: stop before the conflicting grid.
            if let Some(p) = wanted[..limit].iter().position(|&g| zones[j].contains(g)) {
                limit = p;
            }
        }
        cut += (limit < wanted.len()) as u32;
        requests[i].granted = limit as u8;
    }
    cut
}
