//! The scheduler seam (paper, "Alternating Decision-Velocity Control" and
//! "Asynchronous Decision-Velocity Control"): a decision-velocity control
//! scheme decides two things per HR-step, whom the macro policy is asked
//! (every controlled AGV, or only those where a direction is actionable:
//! observation pruning) and how far each request may go past the zones of
//! higher-priority AGVs (pairwise checks, or the map-oriented grid index).
//!
//! A scheme sees flat per-AGV data, never the controller; see the dvc module
//! doc for how to add one.

use super::requests::Request;
use crate::exclusion::{ExclusionZone, ZoneIndex};
use crate::priority::PriorityKey;

/// One decision-velocity control scheme.
pub(super) struct Scheme {
    /// Name on command lines and in reports.
    pub label: &'static str,
    /// Whether the macro policy is asked for this AGV this step.
    pub inferred: fn(Candidate) -> bool,
    /// Priority resolution: sets each request's `granted` to the prefix of
    /// its grids it may take and returns how many requests were cut short
    /// (the potential collisions). Must not allocate.
    pub resolve: fn(Contest<'_>) -> u32,
}

/// What an inference rule knows of one AGV this step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Candidate {
    /// Under control (valid state, automatic, not held) and given a goal.
    pub controlled: bool,
    /// Controlled, at rest on a grid center short of its goal and not
    /// staying away after stepping aside: a direction is actionable now.
    pub actionable: bool,
}

/// The data priority resolution reads and writes, flat by AGV id.
pub(super) struct Contest<'a> {
    /// Exclusion zone per AGV: moving AGVs and requesters have one.
    pub zones: &'a [ExclusionZone],
    /// Priority key per AGV (larger wins).
    pub keys: &'a [PriorityKey],
    /// AGVs with a request this step.
    pub requesters: &'a [u32],
    /// Request per AGV (empty for the others).
    pub requests: &'a mut [Request],
    /// Grid index holding the zones of every AGV moving at ranking time.
    pub zone_index: &'a mut ZoneIndex,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dvc::Scheduler;
    use hr_model::map::{CoarseMap, Dir, GridId};
    use hr_model::velocity_modes::ModeChoice;

    /// A cruising request (moving AGVs meet by priority).
    fn request(dir: Dir, grids: &[GridId]) -> Request {
        let mut r = Request {
            want: ModeChoice::Mvv,
            dir,
            cruising: true,
            ..Request::NONE
        };
        r.grids.extend(grids.iter().copied());
        r
    }

    /// Runs `s` on requesters `who`; `moving` AGVs' zones are in the index
    /// beforehand, as ranking leaves it. Returns (granted per AGV, cut).
    fn resolve(
        s: Scheduler,
        map: &CoarseMap,
        zones: &[ExclusionZone],
        keys: &[PriorityKey],
        moving: &[usize],
        who: &[u32],
        requests: &mut [Request],
    ) -> (Vec<u8>, u32) {
        let mut zone_index = ZoneIndex::new(map, zones.len());
        for &i in moving {
            zone_index.insert(&zones[i], keys[i], i as u32);
        }
        let cut = (s.scheme().resolve)(Contest {
            zones,
            keys,
            requesters: who,
            requests,
            zone_index: &mut zone_index,
        });
        (requests.iter().map(|r| r.granted).collect(), cut)
    }

    /// A corridor of 8: A cruises on 1 facing right and asks for 2 and 3, B
    /// cruises on 5 facing left and asks for 4 and 3.
    fn head_on(s: Scheduler, key_a: PriorityKey, key_b: PriorityKey) -> (Vec<u8>, u32) {
        let map = CoarseMap::new_free("t", 8, 1).unwrap();
        let zones = [
            ExclusionZone::of(&map, 1, Dir::Right),
            ExclusionZone::of(&map, 5, Dir::Left),
        ];
        let mut requests = [request(Dir::Right, &[2, 3]), request(Dir::Left, &[4, 3])];
        resolve(
            s,
            &map,
            &zones,
            &[key_a, key_b],
            &[0, 1],
            &[0, 1],
            &mut requests,
        )
    }

    #[test]
    fn head_on_the_lower_priority_request_stops_before_the_shared_grid() {
        for s in Scheduler::ALL {
            assert_eq!(head_on(s, 5, 9), (vec![1, 2], 1), "{s}: B goes first");
            assert_eq!(head_on(s, 9, 5), (vec![2, 1], 1), "{s}: A goes first");
        }
    }

    #[test]
    fn requests_without_a_potential_collision_are_granted_whole() {
        let map = CoarseMap::new_free("t", 8, 1).unwrap();
        let zones = [
            ExclusionZone::of(&map, 1, Dir::Right),
            ExclusionZone::of(&map, 6, Dir::Right),
        ];
        for s in Scheduler::ALL {
            let mut requests = [request(Dir::Right, &[2, 3]), request(Dir::Right, &[7])];
            let got = resolve(s, &map, &zones, &[5, 9], &[0, 1], &[0, 1], &mut requests);
            assert_eq!(got, (vec![2, 1], 0), "{s}");
        }
    }

    #[test]
    fn a_higher_zone_cuts_a_cruising_request_but_not_a_move_from_rest() {
        // A on (1, 1) facing right asks for (1, 2) and (1, 3); C, higher and
        // moving down through (0, 3), asks for nothing but its zone covers
        // (1, 3). Cruising, A stops short of it; moving off from rest (a
        // coordinated move), only the claims may stop A.
        let map = CoarseMap::new_free("t", 8, 3).unwrap();
        let g = |r, c| map.id(r, c).unwrap();
        let zones = [
            ExclusionZone::of(&map, g(1, 1), Dir::Right),
            ExclusionZone::of(&map, g(0, 3), Dir::Down),
        ];
        for s in Scheduler::ALL {
            let mut requests = [request(Dir::Right, &[g(1, 2), g(1, 3)]), Request::NONE];
            let got = resolve(s, &map, &zones, &[5, 9], &[0, 1], &[0], &mut requests);
            assert_eq!(got, (vec![1, 0], 1), "{s}: cruising");
            requests[0].cruising = false;
            let got = resolve(s, &map, &zones, &[5, 9], &[1], &[0], &mut requests);
            assert_eq!(got, (vec![2, 0], 0), "{s}: from rest");
        }
    }

    #[test]
    fn alt_asks_every_controlled_agv_asy_only_where_a_turn_is_actionable() {
        let moving = Candidate {
            controlled: true,
            actionable: false,
        };
        let resting = Candidate {
            controlled: true,
            actionable: true,
        };
        let held = Candidate {
            controlled: false,
            actionable: false,
        };
        let ask = |s: Scheduler| [moving, resting, held].map(s.scheme().inferred);
        assert_eq!(ask(Scheduler::Alt), [true, true, false]);
        assert_eq!(ask(Scheduler::Asy), [false, true, false]);
    }
}
