//! Door flow: crossings of 1-wide grids batched by direction (not in the
//! paper). A door, an aisle or a gap between obstacles lets one AGV
//! through at a time, and two crowds meeting there from both sides are
//! PIBT's worst case on the HR-Map: the one inside cannot leave while the
//! one on the far mouth waits to come in, and every push that clears the
//! mouth is a chain of stops. So the direction the last AGV decided to
//! enter a 1-wide grid is kept for [`FLOW_MEMORY`] HR-steps, and an AGV at
//! rest whose best move enters that grid, or leaves it, the same way ranks
//! first in coordination ([`crate::dvc`]): the flow goes on while anyone
//! wants it, for [`MAX_GREEN`] HR-steps at most, then turns.
//!
//! Traced on room-64-64-8 with 200 AGVs (MovingAI scenario 1): one door
//! was crossed 78 times and held for 1,777 of 2,453 HR-steps, 23 HR-steps
//! a crossing, the direction turning every few crossings. Measured in the
//! README ("Coordination in crowds and corridors").
//!
//! Cost: one O(1) test per participant (its best move, four neighbour
//! reads) and one write per decided move into a 1-wide grid, on a flat
//! array by grid id sized at start-up: O(n) per HR-step.

use hr_model::map::{CoarseMap, Dir, GridId};

/// HR-steps a 1-wide grid keeps the direction of its last entry. Measured
/// on the shared MovingAI maps (six scenarios, Asy-DVC, geometric mean of
/// makespan ratios against none): 20 HR-steps 0.947, 60 0.887, 120 0.885,
/// 300 0.867, for ever 0.873.
pub const FLOW_MEMORY: u32 = 300;

/// HR-steps a flow keeps its direction at most (its AGVs rank first no
/// longer): an endless stream one way (lifelong tasks) must not starve the
/// other. Measured as [`FLOW_MEMORY`]: 300 HR-steps 0.906, 1,000 0.870,
/// no limit 0.867.
pub const MAX_GREEN: u32 = 1_000;

/// HR-steps are kept modulo this (29 bits); ages up to it are exact.
const STEP_MOD: u32 = 1 << 29;

/// The direction of the last entry into each 1-wide grid, and when.
pub struct DoorFlow {
    /// Per grid: `(step mod 2^29) << 3 | (direction code + 1)`; 0: never.
    last: Vec<u32>,
    /// Per grid: the step (mod 2^29) its flow took its direction.
    since: Vec<u32>,
}

impl DoorFlow {
    /// For a map of `grids` grids.
    pub fn new(grids: usize) -> DoorFlow {
        DoorFlow {
            last: vec![0; grids],
            since: vec![0; grids],
        }
    }

    /// Whether `g` is 1-wide: free along one axis, blocked across it.
    pub fn one_wide(map: &CoarseMap, g: GridId) -> bool {
        let free = |d: Dir| map.free_neighbor(g, d).is_some();
        let (up, down, left, right) = (
            free(Dir::Up),
            free(Dir::Down),
            free(Dir::Left),
            free(Dir::Right),
        );
        !map.is_blocked(g) && ((up && down && !left && !right) || (left && right && !up && !down))
    }

    /// An AGV decided at HR-step `t` to move from `from` along `d`: kept
    /// if the grid it enters is 1-wide.
    pub fn entered(&mut self, map: &CoarseMap, from: GridId, d: Dir, t: u64) {
        if let Some(g) = map.free_neighbor(from, d)
            && DoorFlow::one_wide(map, g)
        {
            let step = (t % u64::from(STEP_MOD)) as u32;
            let code = u32::from(d.code()) + 1;
            let last = self.last[g as usize];
            if last & 7 != code || age(step, last >> 3) > FLOW_MEMORY {
                self.since[g as usize] = step;
            }
            self.last[g as usize] = step << 3 | code;
        }
    }

    /// Whether a move from `from` along `d` at HR-step `t` goes with the
    /// flow: it enters a 1-wide grid (or, from one, goes on) the way that
    /// grid was last entered, within [`FLOW_MEMORY`] HR-steps.
    pub fn with_flow(&self, map: &CoarseMap, from: GridId, d: Dir, t: u64) -> bool {
        let door = match map.free_neighbor(from, d) {
            Some(g) if DoorFlow::one_wide(map, g) => g,
            Some(_) if DoorFlow::one_wide(map, from) => from,
            _ => return false,
        };
        let last = self.last[door as usize];
        let step = (t % u64::from(STEP_MOD)) as u32;
        last & 7 == u32::from(d.code()) + 1
            && age(step, last >> 3) <= FLOW_MEMORY
            && age(step, self.since[door as usize]) <= MAX_GREEN
    }
}

/// HR-steps from `then` to `now`, both modulo 2^29.
fn age(now: u32, then: u32) -> u32 {
    now.wrapping_sub(then) % STEP_MOD
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 5 x 5 map, row 2 a wall with a door at (2, 2).
    fn wall_with_door() -> CoarseMap {
        let blocked = (0..25).map(|g| g / 5 == 2 && g % 5 != 2).collect();
        CoarseMap::from_blocked("door", 5, 5, blocked).unwrap()
    }

    #[test]
    fn a_door_is_one_wide_and_open_floor_is_not() {
        let map = wall_with_door();
        let door = map.id(2, 2).unwrap();
        assert!(DoorFlow::one_wide(&map, door));
        assert!(!DoorFlow::one_wide(&map, map.id(1, 2).unwrap()));
        assert!(!DoorFlow::one_wide(&map, map.id(2, 1).unwrap()), "a wall");
        // A dead end's last grid is open on one side only: not a passage.
        let end = CoarseMap::from_blocked("end", 3, 1, vec![false, false, true]).unwrap();
        assert!(!DoorFlow::one_wide(&end, 1));
        let line = CoarseMap::new_free("line", 3, 1).unwrap();
        assert!(DoorFlow::one_wide(&line, 1));
    }

    #[test]
    fn the_flow_is_the_last_entry_for_a_while_either_side_of_the_door() {
        let map = wall_with_door();
        let (above, door, below) = (
            map.id(1, 2).unwrap(),
            map.id(2, 2).unwrap(),
            map.id(3, 2).unwrap(),
        );
        let mut flow = DoorFlow::new(map.len());
        assert!(!flow.with_flow(&map, above, Dir::Down, 0), "never entered");
        flow.entered(&map, above, Dir::Down, 10);
        assert!(flow.with_flow(&map, above, Dir::Down, 11), "into the door");
        assert!(flow.with_flow(&map, door, Dir::Down, 11), "on out of it");
        assert!(!flow.with_flow(&map, below, Dir::Up, 11), "against it");
        assert!(!flow.with_flow(&map, door, Dir::Up, 11), "back against it");
        assert!(flow.with_flow(&map, above, Dir::Down, 10 + u64::from(FLOW_MEMORY)));
        assert!(!flow.with_flow(&map, above, Dir::Down, 11 + u64::from(FLOW_MEMORY)));
        // The other way once: the flow turns.
        flow.entered(&map, below, Dir::Up, 20);
        assert!(flow.with_flow(&map, below, Dir::Up, 21));
        assert!(!flow.with_flow(&map, above, Dir::Down, 21));
        // Entries of open floor are not kept.
        flow.entered(&map, map.id(0, 0).unwrap(), Dir::Right, 30);
        assert!(!flow.with_flow(&map, map.id(0, 0).unwrap(), Dir::Right, 31));
        // A flow ranks first for MAX_GREEN HR-steps at most, however
        // often it is entered; then the other way may take over.
        let mut stream = DoorFlow::new(map.len());
        for t in (100..100 + u64::from(MAX_GREEN)).step_by(50) {
            stream.entered(&map, above, Dir::Down, t);
            assert!(stream.with_flow(&map, above, Dir::Down, t + 1));
        }
        let end = 100 + u64::from(MAX_GREEN);
        stream.entered(&map, above, Dir::Down, end + 10);
        assert!(!stream.with_flow(&map, above, Dir::Down, end + 11));
        stream.entered(&map, below, Dir::Up, end + 20);
        assert!(stream.with_flow(&map, below, Dir::Up, end + 21), "turned");
        // Steps past the 29-bit wrap keep their ages.
        let late = u64::from(STEP_MOD) * 3 - 5;
        flow.entered(&map, above, Dir::Down, late);
        assert!(flow.with_flow(&map, above, Dir::Down, late + 100));
        assert!(!flow.with_flow(&map, above, Dir::Down, late + 400));
    }
}
