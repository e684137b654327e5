//! Asy-DVC (paper, "Inference Efficiency Optimization", "Observation
//! Pruning" and "Map-Oriented Priority"): the macro policy is asked only
//! where a direction is actionable (at rest on a grid center), and every
//! exclusion zone goes into a grid-indexed structure keeping the
//! top-priority AGV per grid ([`ZoneIndex`]); a request is granted up to its
//! first grid whose top entry is another AGV. O(n) per HR-step instead of
//! Alt-DVC's O(n^2) pairwise checks, same outcome.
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
        zones,
        keys,
        requesters,
        requests,
        zone_index,
    } = c;
    // Zones of moving AGVs went in while ranking; add resting requesters'.
    for &i in requesters {
        let i = i as usize;
        if !requests[i].cruising {
            zone_index.insert(&zones[i], keys[i], i as u32);
        }
    }
    let mut cut = 0;
    for &i in requesters {
        let r = &mut requests[i as usize];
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
