//! Whether a small instance is solvable at all: a breadth-first search over
//! the fleet's joint configurations, one AGV moving one grid at a time.
//! A step of a fleet that never swaps two AGVs nor rotates a cycle of them
//! (the HR model: nobody enters a grid before it is empty) moves chains of
//! AGVs, and moving one AGV at a time, each chain front first, replays it;
//! so this decides exactly what such a fleet can reach. The search is
//! exponential in the fleet: it is for test instances of a few AGVs, and
//! gives up past a budget of configurations.

use crate::map::{CoarseMap, Dir, GridId};
use std::collections::{HashSet, VecDeque};

/// Whether the AGVs on `starts` can all reach `goals` (same order), or
/// `None` when more than `budget` configurations would have to be seen.
pub fn solvable(
    map: &CoarseMap,
    starts: &[GridId],
    goals: &[GridId],
    budget: usize,
) -> Option<bool> {
    assert_eq!(starts.len(), goals.len(), "one goal per start");
    let mut seen: HashSet<Vec<GridId>> = HashSet::new();
    let mut queue = VecDeque::new();
    seen.insert(starts.to_vec());
    queue.push_back(starts.to_vec());
    while let Some(at) = queue.pop_front() {
        if at == goals {
            return Some(true);
        }
        for i in 0..at.len() {
            for d in Dir::ALL {
                let Some(n) = map.free_neighbor(at[i], d) else {
                    continue;
                };
                if at.contains(&n) {
                    continue;
                }
                let mut next = at.clone();
                next[i] = n;
                if seen.contains(&next) {
                    continue;
                }
                if seen.len() >= budget {
                    return None;
                }
                seen.insert(next.clone());
                queue.push_back(next);
            }
        }
    }
    Some(false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_agvs_pass_through_a_pocket_but_not_in_a_bare_corridor() {
        let bare = CoarseMap::new_free("t", 4, 1).unwrap();
        assert_eq!(solvable(&bare, &[0, 3], &[3, 0], 1_000), Some(false));
        let mut pocket = CoarseMap::new_free("t", 4, 2).unwrap();
        for g in [0, 2, 3] {
            pocket.set_blocked(g, true);
        }
        assert_eq!(solvable(&pocket, &[4, 7], &[7, 4], 1_000), Some(true));
        assert_eq!(solvable(&pocket, &[4, 7], &[7, 4], 3), None);
    }

    #[test]
    fn a_pocket_next_to_the_dead_end_cannot_pass_two_agvs_behind_it() {
        // Corridor 5..=9, pocket above 6: AGVs on 5 and 6 must both pass
        // the one coming from 9; one pocket takes one at a time, and the
        // other has no room behind it.
        let mut map = CoarseMap::new_free("t", 5, 2).unwrap();
        for g in [0, 2, 3, 4] {
            map.set_blocked(g, true);
        }
        assert_eq!(solvable(&map, &[5, 6, 9], &[9, 8, 5], 100_000), Some(false));
        // With the pocket one grid further on, there is.
        map.set_blocked(1, true);
        map.set_blocked(2, false);
        assert_eq!(solvable(&map, &[5, 6, 9], &[9, 8, 5], 100_000), Some(true));
    }
}
