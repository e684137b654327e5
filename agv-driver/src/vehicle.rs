//! Vehicle integrator: one simulated AGV advancing one HR-step on the HR-Map
//! (paper, "High-Resolution Spatiotemporal Modeling": velocity = cells per
//! HR-step, |dv| <= 1; "Micro Velocity-Control Layer": the AGV rests only on
//! grid centers, at most 5 cells per step).
//!
//! The integrator plays the vehicle's own firmware, which trusts nothing:
//! - a missing, stale or foreign command trips the **watchdog**: keep the
//!   heading and brake to the nearest grid center still reachable;
//! - a turn is accepted only at rest on a grid center;
//! - |dv| <= 1 and v <= [`MAX_VELOCITY`] are enforced whatever is commanded;
//! - `advance_limit_node` (the end of the controller's claim) is never passed
//!   if stopping before it is physically possible.
//!
//! The function is pure: faults (halts, delays) are layered on top later.

use hr_model::map::{CoarseMap, Dir, GridId};
use hr_model::velocity_modes::{
    Motion, VelocityMode, brake_stop_distance, brake_velocity, min_stop_distance,
};
use shm_types::{
    AgvCommand, AgvState, HR_RESOLUTION, MAX_VELOCITY, NONE_ID, command_flags, operating_mode,
    state_flags, velocity_mode,
};

/// A vehicle at rest on the center of `grid`, localized and idle.
pub fn rest_state(map: &CoarseMap, agv_id: u32, grid: GridId, heading: u8, step: u64) -> AgvState {
    let (x, y) = map.hr().center_of(grid);
    AgvState {
        step,
        agv_id,
        x_cells: x,
        y_cells: y,
        last_node_id: grid,
        task_id: NONE_ID,
        flags: state_flags::LOCALIZED,
        heading,
        velocity: 0,
        velocity_mode: velocity_mode::IDLE,
        mode_phase: 0,
        operating_mode: operating_mode::AUTOMATIC,
        reserved: [0; 5],
    }
}

/// The state for HR-step `step`, from the state of step `step - 1` and the
/// command for `step` (None when no command arrived).
pub fn integrate(
    map: &CoarseMap,
    state: &AgvState,
    cmd: Option<&AgvCommand>,
    step: u64,
) -> AgvState {
    let plan = match cmd.filter(|c| is_fresh(state, c, step)) {
        Some(c) => plan_commanded(map, state, c),
        None => plan_watchdog(state),
    };
    apply(map, state, plan, step)
}

/// What the vehicle does during one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Plan {
    dir: Option<Dir>,
    velocity: u8,
    mode: u8,
    phase: u8,
    flags: u16,
}

/// Flags the integrator recomputes every step; all others (LOCALIZED,
/// FAULT, E_STOP) pass through, so a fault layer on top keeps ownership.
const STEP_FLAGS: u16 = state_flags::DRIVING | state_flags::WATCHDOG | state_flags::PAUSED;

/// A command is usable only for this step and this vehicle.
fn is_fresh(state: &AgvState, cmd: &AgvCommand, step: u64) -> bool {
    cmd.step == step && cmd.agv_id == state.agv_id
}

/// At rest on a grid center: the only place a turn is possible.
fn at_rest(state: &AgvState) -> bool {
    state.velocity == 0 && state.at_grid_center()
}

/// Brake on the vehicle's own account: no fresh command, or an unusable one.
fn plan_watchdog(state: &AgvState) -> Plan {
    let Some(dir) = Dir::from_code(state.heading) else {
        return fault_hold();
    };
    let v = state.velocity.min(MAX_VELOCITY);
    Plan {
        dir: Some(dir),
        velocity: brake_to_nearest_center(state, dir, v),
        mode: velocity_mode::BRAKE,
        phase: 0,
        flags: state_flags::WATCHDOG,
    }
}

/// A heading the vehicle cannot interpret: it cannot know where it would
/// go, so it stands (garbage in, conspicuous FAULT out; a later turn at rest
/// restores a heading, the FAULT bit is left to the fault layer to clear).
fn fault_hold() -> Plan {
    Plan {
        dir: None,
        velocity: 0,
        mode: velocity_mode::BRAKE,
        phase: 0,
        flags: state_flags::FAULT,
    }
}

/// Next velocity of the latest-possible brake to the first grid center
/// that velocity `v` can still stop at. A vehicle at rest stays at rest,
/// even off a center: braking never starts a motion.
fn brake_to_nearest_center(state: &AgvState, dir: Dir, v: u8) -> u8 {
    if v == 0 {
        return 0;
    }
    let d = brake_stop_distance(v, offset_past_center(state, dir));
    brake_velocity(v, d).unwrap_or_else(|| v.saturating_sub(1))
}

/// Follows a fresh command as far as physics and the claim allow.
fn plan_commanded(map: &CoarseMap, state: &AgvState, cmd: &AgvCommand) -> Plan {
    let Some(dir) = commanded_dir(state, cmd) else {
        return plan_watchdog(state);
    };
    let limit = limit_distance(map, state, dir, cmd.advance_limit_node);
    if limit == Limit::Invalid {
        return plan_watchdog(state);
    }
    let v0 = state.velocity.min(MAX_VELOCITY);
    let stop = cmd.has_flag(command_flags::STOP) || cmd.has_flag(command_flags::PAUSE);
    let wanted = if stop {
        brake_to_nearest_center(state, dir, v0)
    } else {
        reachable(v0, cmd.target_velocity)
    };
    let mut velocity = cap_by_limit(v0, wanted, limit);
    if velocity == 0 && v0 > 0 && offset_past_center(state, dir) != 0 {
        // A command that would leave it standing between two centers (an
        // old or inconsistent one): crawl on to the nearest center, which
        // lies inside the stopping span the controller claims for it.
        velocity = brake_to_nearest_center(state, dir, v0);
    }
    let obeyed = !stop
        && velocity == cmd.target_velocity
        && fits_profile(state, dir, velocity, cmd.velocity_mode, cmd.mode_phase);
    let paused = cmd.has_flag(command_flags::PAUSE);
    let (mode, phase) = if obeyed {
        (cmd.velocity_mode, cmd.mode_phase)
    } else {
        (own_mode(state, velocity), 0)
    };
    Plan {
        dir: Some(dir),
        velocity,
        mode,
        phase,
        flags: if paused { state_flags::PAUSED } else { 0 },
    }
}

/// True when, after moving `velocity` cells, the vehicle is where the
/// commanded profile phase says it is (its remainder ends on a center). A
/// late vehicle executing an old plan from a different place would
/// otherwise report a phase that contradicts its position; it then reports
/// its own braking instead.
fn fits_profile(state: &AgvState, dir: Dir, velocity: u8, mode: u8, phase: u8) -> bool {
    let Some(mode) = VelocityMode::from_code(mode) else {
        return false;
    };
    let offset = offset_past_center(state, dir) + velocity as u32;
    match mode {
        VelocityMode::Idle | VelocityMode::Brake => true,
        _ => {
            let m = Motion {
                mode,
                phase,
                velocity,
            };
            (offset + m.stop_distance()).is_multiple_of(HR_RESOLUTION as u32)
        }
    }
}

/// Mode reported when the vehicle overrides its command: idle when it ends
/// up resting on a center, otherwise braking on its own plan.
fn own_mode(state: &AgvState, velocity: u8) -> u8 {
    if velocity == 0 && state.at_grid_center() {
        velocity_mode::IDLE
    } else {
        velocity_mode::BRAKE
    }
}

/// The heading to drive, or None when the command asks for something the
/// vehicle refuses (unknown code, or a turn while not at rest).
fn commanded_dir(state: &AgvState, cmd: &AgvCommand) -> Option<Dir> {
    let dir = Dir::from_code(cmd.heading)?;
    (cmd.heading == state.heading || at_rest(state)).then_some(dir)
}

/// The velocity closest to `target` within one step of acceleration.
fn reachable(v0: u8, target: u8) -> u8 {
    let lo = v0.saturating_sub(1);
    let hi = v0.saturating_add(1).min(MAX_VELOCITY);
    target.clamp(lo, hi)
}

/// Where the claim ends, seen from the vehicle along its heading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Limit {
    /// The limit center lies this many cells ahead (0 = here).
    Ahead(u32),
    /// The vehicle is already past the limit center on the same line.
    Behind,
    /// Not a grid on this vehicle's line of travel: an unusable command.
    Invalid,
}

/// Locates the limit center relative to the vehicle on its line of travel.
fn limit_distance(map: &CoarseMap, state: &AgvState, dir: Dir, node: GridId) -> Limit {
    if node as usize >= map.len() {
        return Limit::Invalid;
    }
    let (lx, ly) = map.hr().center_of(node);
    let on_line = match dir {
        Dir::Left | Dir::Right => ly == state.y_cells,
        Dir::Up | Dir::Down => lx == state.x_cells,
    };
    if !on_line {
        return Limit::Invalid;
    }
    let ahead = progress(lx, ly, dir) as i64 - progress(state.x_cells, state.y_cells, dir) as i64;
    u32::try_from(ahead).map_or(Limit::Behind, Limit::Ahead)
}

/// Lowers `wanted` so that the vehicle can still stop at or before the
/// limit; if that is already impossible, brakes as hard as allowed.
fn cap_by_limit(v0: u8, wanted: u8, limit: Limit) -> u8 {
    let hardest = v0.saturating_sub(1);
    let Limit::Ahead(d) = limit else {
        return hardest;
    };
    let fits = |v: u8| v as u32 <= d && d - v as u32 >= min_stop_distance(v);
    if fits(wanted) {
        wanted
    } else {
        brake_velocity(v0, d)
            .filter(|&v| fits(v))
            .unwrap_or(hardest)
    }
}

/// Coordinate along `dir`: grows by one for every cell moved along it.
fn progress(x: i32, y: i32, dir: Dir) -> i32 {
    match dir {
        Dir::Right => x,
        Dir::Left => x.saturating_neg(),
        Dir::Down => y,
        Dir::Up => y.saturating_neg(),
    }
}

/// Cells travelled along `dir` since the last grid center (0..c).
fn offset_past_center(state: &AgvState, dir: Dir) -> u32 {
    let p = progress(state.x_cells, state.y_cells, dir);
    (p as i64 - (HR_RESOLUTION / 2) as i64).rem_euclid(HR_RESOLUTION as i64) as u32
}

/// Executes a plan: moves, and writes the state the vehicle reports.
fn apply(map: &CoarseMap, state: &AgvState, plan: Plan, step: u64) -> AgvState {
    let mut next = *state;
    if let Some(dir) = plan.dir {
        let (dr, dc) = dir.delta();
        let v = plan.velocity as i32;
        next.x_cells = state.x_cells.saturating_add(dc * v);
        next.y_cells = state.y_cells.saturating_add(dr * v);
        next.heading = dir.code();
    }
    next.step = step;
    next.velocity = plan.velocity;
    next.velocity_mode = plan.mode;
    next.mode_phase = plan.phase;
    next.flags = (state.flags & !STEP_FLAGS) | plan.flags;
    if plan.velocity > 0 {
        next.flags |= state_flags::DRIVING;
    }
    if let Some(g) = map.hr().grid_at_center(next.x_cells, next.y_cells) {
        next.last_node_id = g;
    }
    next
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state_at(x: i32, y: i32, heading: u8, v: u8) -> AgvState {
        AgvState {
            x_cells: x,
            y_cells: y,
            heading,
            velocity: v,
            ..AgvState::default()
        }
    }

    #[test]
    fn offset_counts_cells_past_the_last_center() {
        let right = state_at(17, 5, 1, 2);
        assert_eq!(offset_past_center(&right, Dir::Right), 2);
        let left = state_at(13, 5, 3, 2);
        assert_eq!(offset_past_center(&left, Dir::Left), 2);
        let up = state_at(5, 25, 0, 0);
        assert_eq!(offset_past_center(&up, Dir::Up), 0);
        let down = state_at(5, 4, 2, 1);
        assert_eq!(offset_past_center(&down, Dir::Down), 9);
    }

    #[test]
    fn limit_is_located_on_the_line_of_travel() {
        let map = CoarseMap::new_free("t", 5, 5).unwrap();
        let s = state_at(17, 5, 1, 2);
        assert_eq!(limit_distance(&map, &s, Dir::Right, 3), Limit::Ahead(18));
        assert_eq!(limit_distance(&map, &s, Dir::Right, 1), Limit::Behind);
        assert_eq!(limit_distance(&map, &s, Dir::Right, 6), Limit::Invalid);
        assert_eq!(
            limit_distance(&map, &s, Dir::Right, NONE_ID),
            Limit::Invalid
        );
    }

    #[test]
    fn cap_keeps_a_stop_possible() {
        assert_eq!(cap_by_limit(5, 5, Limit::Ahead(10)), 4);
        assert_eq!(cap_by_limit(2, 2, Limit::Ahead(100)), 2);
        assert_eq!(cap_by_limit(0, 1, Limit::Ahead(0)), 0);
        assert_eq!(cap_by_limit(5, 5, Limit::Ahead(3)), 4, "hardest brake");
        assert_eq!(cap_by_limit(3, 4, Limit::Behind), 2);
    }
}
