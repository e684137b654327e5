//! Micro Velocity-Control Layer decisions (paper, "Micro Velocity-Control
//! Layer" and "Alternating Decision-Velocity Control", Case 2 "Active
//! Deceleration"): which velocity mode to run given the free grids ahead and
//! the goal distances d_x (next grid) and d_xx (second grid).
//!
//! Active deceleration: when d_xx > d_x the AGV would move away from its goal
//! past the next grid, so it plans to stop there and let the macro layer turn
//! it. With exact (BFS) distances on a 4-connected grid adjacent grids differ
//! by exactly one, so "not closer" and the paper's "d_xx > d_x" coincide.

use hr_model::velocity_modes::ModeChoice;

/// Goal distances along the AGV's heading: `d[0]` its grid, `d[k]` the k-th
/// grid ahead (`u32::MAX` off the map, blocked or unreachable).
pub type DistancesAhead = [u32; 4];

/// How many grids ahead a resting AGV wants (0, 1 or 2) and the mode that
/// realises it, given `free` consecutive claimable grids ahead.
pub fn plan_from_rest(free: u32, d: &DistancesAhead) -> (ModeChoice, u32) {
    if free == 0 || d[1] == u32::MAX {
        return (ModeChoice::Hold, 0);
    }
    let goal_next = d[1] == 0;
    if free == 1 || goal_next || !closer(d[2], d[1]) {
        return (ModeChoice::Mvx, 1);
    }
    // Two grids: stop at the second (Mxx) unless a third still brings it closer.
    if d[2] == 0 || free == 2 || !closer(d[3], d[2]) {
        (ModeChoice::Mxx, 2)
    } else {
        (ModeChoice::Mvv, 2)
    }
}

/// Whether a cruising AGV on a center (holding its grid and the next) wants to
/// keep going, i.e. claim the second grid ahead: only if the next grid is not
/// its goal and the second one is closer (active deceleration otherwise).
pub fn keep_cruising(d: &DistancesAhead) -> bool {
    d[1] != 0 && closer(d[2], d[1])
}

/// The mode realised when `granted` of the wanted grids were granted.
pub fn realised(wanted: ModeChoice, granted: u32) -> ModeChoice {
    match (wanted, granted) {
        (ModeChoice::Mvv | ModeChoice::Mxx, 2) => wanted,
        (ModeChoice::Mvv | ModeChoice::Mxx | ModeChoice::Mvx, 1) => ModeChoice::Mvx,
        _ => ModeChoice::Hold,
    }
}

fn closer(a: u32, b: u32) -> bool {
    a != u32::MAX && a < b
}

#[cfg(test)]
mod tests {
    use super::*;
    const X: u32 = u32::MAX;

    #[test]
    fn rest_planning_follows_free_run_and_goal() {
        assert_eq!(plan_from_rest(0, &[5, 4, 3, 2]), (ModeChoice::Hold, 0));
        assert_eq!(plan_from_rest(1, &[5, 4, 3, 2]), (ModeChoice::Mvx, 1));
        assert_eq!(
            plan_from_rest(3, &[1, 0, 1, 2]),
            (ModeChoice::Mvx, 1),
            "goal next"
        );
        assert_eq!(
            plan_from_rest(3, &[2, 1, 0, 1]),
            (ModeChoice::Mxx, 2),
            "goal second"
        );
        assert_eq!(plan_from_rest(3, &[5, 4, 3, 2]), (ModeChoice::Mvv, 2));
        assert_eq!(plan_from_rest(2, &[5, 4, 3, 2]), (ModeChoice::Mxx, 2));
        assert_eq!(
            plan_from_rest(3, &[5, 4, 5, 6]),
            (ModeChoice::Mvx, 1),
            "turn after next"
        );
        assert_eq!(
            plan_from_rest(3, &[5, 4, 3, X]),
            (ModeChoice::Mxx, 2),
            "wall after second"
        );
    }

    #[test]
    fn cruising_stops_for_goal_and_active_deceleration() {
        assert!(keep_cruising(&[6, 5, 4, 3]));
        assert!(!keep_cruising(&[1, 0, 1, 2]));
        assert!(!keep_cruising(&[6, 5, 6, 7]), "d_xx > d_x");
        assert!(!keep_cruising(&[6, 5, X, X]));
    }

    #[test]
    fn partial_grants_degrade_to_shorter_modes() {
        assert_eq!(realised(ModeChoice::Mvv, 2), ModeChoice::Mvv);
        assert_eq!(realised(ModeChoice::Mvv, 1), ModeChoice::Mvx);
        assert_eq!(realised(ModeChoice::Mxx, 0), ModeChoice::Hold);
    }
}
