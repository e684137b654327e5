//! Asy-DVC (paper, "Inference Efficiency Optimization", "Observation
//! Pruning" and "Map-Oriented Priority"): the macro policy is asked only
//! where a direction is actionable (at rest on a grid center), and every
//! moving AGV's exclusion zone goes into a grid-indexed structure keeping
//! the top-priority AGV per grid ([`ZoneIndex`]); a cruising request is
//! granted up to its first grid whose top entry is another AGV. O(n) per
//! HR-step instead of Alt-DVC's O(n^2) pairwise checks, same outcome.
//!
//! Why the whole step stays O(n): the batch holds only the AGVs at rest
//! (each row a fixed-cost forward pass); coordination of the resting AGVs
//! ([`super::coordinate`]) radix-sorts them by priority in eight linear
//! passes and then tries at most five grids per AGV, each push or
//! backtrack an O(1) look-up in arrays indexed by grid or AGV id, every
//! AGV decided once (a cornered one retried by at most its four
//! neighbours); each request checks at most three grids of the claim table
//! and of the zone index. Nothing scans another AGV's state.
//!
//! [`ZoneIndex`]: crate::exclusion::ZoneIndex

use super::scheme::{Candidate, Contest, Scheme};

pub(super) const SCHEME: Scheme = Scheme {
    label: "asy",
    inferred,
    resolve,
};

/// Observation pruning: a moving AGV cannot turn, so it is not asked.
fn inferred(agv: Candidate) -> bool {
    agv.actionable
}

/// Grants each request its prefix of grids where it is the local top.
/// Returns the number of requests cut short by a higher-priority zone.
fn resolve(c: Contest<'_>) -> u32 {
    let Contest {
        requesters,
        requests,
        zone_index,
        ..
    } = c;
    // Moves from rest were coordinated among the resting AGVs, and only
    // the claims stop them; a cruising AGV's request stops at the first grid
    // a higher-priority moving AGV's zone covers (zones of moving AGVs went
    // into the index while ranking).
    let mut cut = 0;
    for &i in requesters {
        let r = &mut requests[i as usize];
        if !r.cruising {
            r.granted = r.grids.len() as u8;
            continue;
        }
        let granted = r
            .grids
            .iter()
            .take_while(|&&g| zone_index.top(g).is_some_and(|(_, o)| o == i))
            .count();
        if granted < r.grids.len() {
            cut += 1;
        }
        r.granted = granted as u8;
    }
    cut
}
