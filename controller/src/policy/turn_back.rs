//! Turning back in a 1-wide grid hands an AGV over to the greedy heuristic
//! (not in the paper). The network was trained alone among static
//! obstacles and AGVs: an AGV ahead in an aisle reads as a wall, so it
//! turns back, and when the way behind fills too it turns back again,
//! shuttling between two grids (the tight oscillations of its SR1
//! failures, `controller/weights/README.md`). Traced on random-32-32-20
//! with 100 AGVs (Alt-DVC, scenario 3): one AGV went back and forth
//! between two grids on the network's own choices for 146 HR-steps, until
//! the stall hand-over ([`super::fallback::FALLBACK_AFTER`]) gave it the
//! guidance field, which knows the way round.
//!
//! So an AGV that went where the network sent it and is now sent straight
//! back, with no new best goal distance since, from a 1-wide grid (an
//! aisle, a door: [`crate::door_flow::DoorFlow::one_wide`]), is handed
//! over at once for the rest of its task. On open floor a turn back is
//! left to the network: there it is how an AGV leaves a crowded door for
//! another one, and handing those over (any turn back, or after three
//! returns to a grid) cost room-64-64-8 up to 6% flowtime (README,
//! "Coordination in crowds and corridors").
//!
//! One entry per AGV, sized at start-up: O(1) per network row.

use hr_model::map::GridId;

/// The network's last decision for each AGV: the grid it was asked on and
/// the grid it was sent to.
pub struct TurnBacks {
    last: Vec<(GridId, GridId)>,
}

const NONE: GridId = GridId::MAX;

impl TurnBacks {
    /// For `agents` AGVs.
    pub fn new(agents: usize) -> TurnBacks {
        TurnBacks {
            last: vec![(NONE, NONE); agents],
        }
    }

    /// The network sent `agv`, resting on `at`, to `to` (`at` itself to
    /// stay). True when that turns it straight back from where its last
    /// decision sent it, on a `narrow` (1-wide) grid and without a new best
    /// goal distance since (`stall` > 0).
    pub fn turned_back(
        &mut self,
        agv: u32,
        at: GridId,
        to: GridId,
        stall: u32,
        narrow: bool,
    ) -> bool {
        let Some(last) = self.last.get_mut(agv as usize) else {
            return false;
        };
        // Where it was sent, and sent back whence it came (not a stay).
        let back = at == last.1 && to == last.0 && to != at;
        *last = (at, to);
        back && stall > 0 && narrow
    }

    /// Forgets `agv`'s decisions (a new task).
    pub fn reset(&mut self, agv: u32) {
        if let Some(last) = self.last.get_mut(agv as usize) {
            *last = (NONE, NONE);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sent_back_along_an_aisle_without_progress_is_a_turn_back() {
        let mut t = TurnBacks::new(2);
        assert!(!t.turned_back(0, 5, 6, 3, true), "a first decision");
        // Asked again on 5 (it waited): the newest decision counts.
        assert!(!t.turned_back(0, 5, 6, 4, true));
        assert!(t.turned_back(0, 6, 5, 9, true), "went to 6, sent back to 5");
        // The other AGV is its own.
        assert!(!t.turned_back(1, 6, 5, 9, true));
    }

    #[test]
    fn progress_open_floor_pushes_and_new_tasks_are_not_turn_backs() {
        let mut t = TurnBacks::new(1);
        t.turned_back(0, 5, 6, 3, true);
        assert!(!t.turned_back(0, 6, 5, 0, true), "a new best distance");
        t.turned_back(0, 5, 6, 3, true);
        assert!(!t.turned_back(0, 6, 5, 3, false), "open floor");
        // Pushed to 7 instead of going to 6: not where it was sent.
        t.turned_back(0, 5, 6, 3, true);
        assert!(!t.turned_back(0, 7, 5, 3, true));
        // Sent on, not back.
        t.turned_back(0, 5, 6, 3, true);
        assert!(!t.turned_back(0, 6, 7, 3, true));
        // Staying where it was sent is no turn.
        t.turned_back(0, 5, 6, 3, true);
        assert!(!t.turned_back(0, 6, 6, 3, true));
        t.turned_back(0, 5, 6, 3, true);
        t.reset(0);
        assert!(!t.turned_back(0, 6, 5, 3, true), "a new task");
    }
}
