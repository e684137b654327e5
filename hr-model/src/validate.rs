//! Checks an incoming AGV state before the decision core uses it, and decodes
//! it into an [`AgvView`](crate::view::AgvView): where the vehicle is along its heading and how far
//! it needs to stop. A state that fails is reported with the AGV and the field;
//! the core then treats that AGV as a faulted obstacle.

use crate::map::{CoarseMap, Dir, GridId};
use crate::velocity_modes::{GRID_CELLS, Motion, VelocityMode, brake_stop_distance};
use crate::view::AgvView;
use shm_types::{AgvState, HR_RESOLUTION, MAX_VELOCITY};

/// What is wrong with a state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum StateFault {
    /// `agv_id` is not the slot's AGV.
    #[error("agv_id {0} does not belong to this slot")]
    WrongId(u32),
    /// `step` is not the step being decided.
    #[error("step {got} is not the expected step {want}")]
    WrongStep {
        /// In the state.
        got: u64,
        /// Expected.
        want: u64,
    },
    /// Unknown heading code.
    #[error("heading code {0} is not 0..=3")]
    Heading(u8),
    /// Unknown velocity-mode code.
    #[error("velocity_mode code {0} is unknown")]
    Mode(u8),
    /// Phase outside the mode's profile.
    #[error("mode_phase {0} is outside the profile")]
    Phase(u8),
    /// Velocity above the maximum or not what the profile says.
    #[error("velocity {0} is not allowed here")]
    Velocity(u8),
    /// Position off the map or off the heading's lane.
    #[error("position ({x}, {y}) is off the map or off a grid lane")]
    Position {
        /// x cells.
        x: i32,
        /// y cells.
        y: i32,
    },
    /// Position inside a static obstacle.
    #[error("position ({x}, {y}) lies in an obstacle grid")]
    Obstacle {
        /// x cells.
        x: i32,
        /// y cells.
        y: i32,
    },
    /// At rest or at a decision point off a grid center, or a phase that
    /// does not fit the position.
    #[error("mode_phase {phase} does not fit position offset {offset}")]
    Inconsistent {
        /// The phase.
        phase: u8,
        /// Cells past the last center.
        offset: u32,
    },
}

impl StateFault {
    /// Number of fault kinds (see [`StateFault::kind`]).
    pub const KINDS: usize = 9;
    /// Names of the kinds, by [`StateFault::kind`]: the field at fault.
    pub const KIND_NAMES: [&'static str; StateFault::KINDS] = [
        "agv_id",
        "step",
        "heading",
        "velocity_mode",
        "mode_phase",
        "velocity",
        "position",
        "obstacle",
        "phase_offset",
    ];

    /// Dense index of the fault's kind, for counters.
    pub fn kind(&self) -> usize {
        match self {
            StateFault::WrongId(_) => 0,
            StateFault::WrongStep { .. } => 1,
            StateFault::Heading(_) => 2,
            StateFault::Mode(_) => 3,
            StateFault::Phase(_) => 4,
            StateFault::Velocity(_) => 5,
            StateFault::Position { .. } => 6,
            StateFault::Obstacle { .. } => 7,
            StateFault::Inconsistent { .. } => 8,
        }
    }
}

/// A rejected state: which AGV and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("AGV {agv}: {fault}")]
pub struct StateError {
    /// Fleet index of the AGV.
    pub agv: u32,
    /// The fault.
    pub fault: StateFault,
}

/// Validates and decodes the state in slot `agv` for HR-step `step`.
pub fn decode(map: &CoarseMap, s: &AgvState, agv: u32, step: u64) -> Result<AgvView, StateError> {
    decode_fields(map, s, agv, step).map_err(|fault| StateError { agv, fault })
}

fn decode_fields(
    map: &CoarseMap,
    s: &AgvState,
    agv: u32,
    step: u64,
) -> Result<AgvView, StateFault> {
    if s.agv_id != agv {
        return Err(StateFault::WrongId(s.agv_id));
    }
    if s.step != step {
        return Err(StateFault::WrongStep {
            got: s.step,
            want: step,
        });
    }
    let heading = Dir::from_code(s.heading).ok_or(StateFault::Heading(s.heading))?;
    let mut motion = decode_motion(s)?;
    let (rear, offset) = locate(map, s, heading)?;
    let mut stop_distance = match motion.mode {
        VelocityMode::Brake | VelocityMode::Idle => brake_stop_distance(motion.velocity, offset),
        _ => motion.stop_distance(),
    };
    if (offset + stop_distance).is_multiple_of(GRID_CELLS) {
        let span = (offset + stop_distance) / GRID_CELLS;
        if (1..=span).any(|k| {
            map.grid_ahead(rear, heading, k)
                .is_none_or(|g| map.is_blocked(g))
        }) {
            // A profile whose end lies in an obstacle was planned on stale
            // or late information (the phase a late vehicle reports belongs
            // to an older plan): the vehicle must brake now.
            motion.mode = VelocityMode::Brake;
            motion.phase = 0;
            stop_distance = brake_stop_distance(motion.velocity, offset);
        }
    }
    let inconsistent = StateFault::Inconsistent {
        phase: s.mode_phase,
        offset,
    };
    if (offset + stop_distance) % GRID_CELLS != 0 || (motion.velocity == 0 && offset != 0) {
        return Err(inconsistent);
    }
    let view = AgvView {
        rear,
        heading,
        offset,
        motion,
        stop_distance,
    };
    if motion.decision_point() != crate::velocity_modes::DecisionPoint::None && offset != 0 {
        return Err(inconsistent);
    }
    Ok(view)
}

fn decode_motion(s: &AgvState) -> Result<Motion, StateFault> {
    let mode = VelocityMode::from_code(s.velocity_mode).ok_or(StateFault::Mode(s.velocity_mode))?;
    if s.velocity > MAX_VELOCITY {
        return Err(StateFault::Velocity(s.velocity));
    }
    let profile = mode.profile();
    match mode {
        VelocityMode::Idle if s.velocity != 0 => return Err(StateFault::Velocity(s.velocity)),
        VelocityMode::Idle | VelocityMode::Brake => {}
        _ if s.mode_phase as usize >= profile.len() => return Err(StateFault::Phase(s.mode_phase)),
        _ if profile[s.mode_phase as usize] != s.velocity => {
            return Err(StateFault::Velocity(s.velocity));
        }
        _ => {}
    }
    Ok(Motion {
        mode,
        phase: s.mode_phase,
        velocity: s.velocity,
    })
}

/// The grid behind (or under) a body heading `heading` at HR-cell
/// `(x, y)`, and the cells past its center; None when the cross coordinate
/// is not on a lane through grid centers, or off the map.
pub fn lane_position(map: &CoarseMap, x: i32, y: i32, heading: Dir) -> Option<(GridId, u32)> {
    // In i64: a garbled position near the i32 limits must be refused, not
    // overflow.
    let (xl, yl, res) = (i64::from(x), i64::from(y), i64::from(HR_RESOLUTION));
    let half = res / 2;
    let (along, cross) = match heading {
        Dir::Left | Dir::Right => (xl - half, yl - half),
        Dir::Up | Dir::Down => (yl - half, xl - half),
    };
    if cross.rem_euclid(res) != 0 {
        return None;
    }
    let cross_idx = cross.div_euclid(res);
    let forward = matches!(heading, Dir::Right | Dir::Down);
    let rear_idx = if forward {
        along.div_euclid(res)
    } else {
        -((-along).div_euclid(res))
    };
    // Below one grid, so it fits.
    let offset = (along - rear_idx * res).unsigned_abs() as u32;
    let (row, col) = match heading {
        Dir::Left | Dir::Right => (cross_idx, rear_idx),
        Dir::Up | Dir::Down => (rear_idx, cross_idx),
    };
    let rear = map.id(i32::try_from(row).ok()?, i32::try_from(col).ok()?)?;
    Some((rear, offset))
}

/// Rear grid and offset along `heading`; the cross coordinate must sit on
/// the lane through grid centers, and the body's grids must be free.
fn locate(map: &CoarseMap, s: &AgvState, heading: Dir) -> Result<(GridId, u32), StateFault> {
    let (x, y) = (s.x_cells, s.y_cells);
    let pos_err = StateFault::Position { x, y };
    let (rear, offset) = lane_position(map, x, y, heading).ok_or(pos_err)?;
    let body = [
        Some(rear),
        (offset > 0)
            .then(|| map.grid_ahead(rear, heading, 1))
            .flatten(),
    ];
    if offset > 0 && body[1].is_none() {
        return Err(pos_err);
    }
    if body.iter().flatten().any(|&g| map.is_blocked(g)) {
        return Err(StateFault::Obstacle { x, y });
    }
    Ok((rear, offset))
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::velocity_mode as vm;

    fn map() -> CoarseMap {
        let mut m = CoarseMap::new_free("t", 5, 5).unwrap();
        m.set_blocked(m.id(2, 2).unwrap(), true);
        m
    }

    fn state(x: i32, y: i32, heading: u8, v: u8, mode: u8, phase: u8) -> AgvState {
        AgvState {
            agv_id: 3,
            step: 7,
            x_cells: x,
            y_cells: y,
            heading,
            velocity: v,
            velocity_mode: mode,
            mode_phase: phase,
            ..Default::default()
        }
    }

    #[test]
    fn rest_and_moving_states_decode() {
        let m = map();
        let v = decode(&m, &state(15, 5, 1, 0, vm::IDLE, 0), 3, 7).unwrap();
        assert_eq!((v.rear, v.offset, v.span()), (1, 0, 0));
        // Mvx phase 2 heading left from grid (0,3): 3 cells past its center.
        let v = decode(&m, &state(32, 5, 3, 2, vm::MVX, 2), 3, 7).unwrap();
        assert_eq!((v.rear, v.offset, v.span()), (3, 3, 1));
        assert_eq!(v.ahead(&m, 1), Some(2));
        // Mvv phase 2 heading down: needs two grids ahead to stop.
        let v = decode(&m, &state(5, 8, 2, 2, vm::MVV, 2), 3, 7).unwrap();
        assert_eq!(v.span(), 2);
    }

    /// Garbled positions at the i32 limits are refused, never overflow.
    #[test]
    fn positions_at_the_integer_limits_are_refused() {
        let m = map();
        for x in [i32::MAX, i32::MIN, i32::MAX - 4, i32::MIN + 5] {
            for y in [5, i32::MAX, i32::MIN] {
                for heading in 0..4 {
                    for (v, mode, phase) in [(0, vm::IDLE, 0), (2, vm::MVX, 2)] {
                        let e = decode(&m, &state(x, y, heading, v, mode, phase), 3, 7);
                        assert_eq!(
                            e.unwrap_err().fault,
                            StateFault::Position { x, y },
                            "x {x} y {y} heading {heading}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn each_bad_field_is_named() {
        let m = map();
        let err = |s: AgvState| decode(&m, &s, 3, 7).unwrap_err().fault;
        let good = state(15, 5, 1, 0, vm::IDLE, 0);
        assert_eq!(err(AgvState { agv_id: 4, ..good }), StateFault::WrongId(4));
        assert!(matches!(
            err(AgvState { step: 6, ..good }),
            StateFault::WrongStep { .. }
        ));
        assert_eq!(err(AgvState { heading: 9, ..good }), StateFault::Heading(9));
        assert_eq!(
            err(AgvState {
                velocity_mode: 77,
                ..good
            }),
            StateFault::Mode(77)
        );
        assert_eq!(
            err(AgvState {
                velocity: 9,
                ..good
            }),
            StateFault::Velocity(9)
        );
        assert!(matches!(
            err(AgvState {
                x_cells: -5,
                ..good
            }),
            StateFault::Position { .. }
        ));
        assert!(matches!(
            err(AgvState { y_cells: 7, ..good }),
            StateFault::Position { .. }
        ));
        assert!(matches!(
            err(state(25, 25, 0, 0, vm::IDLE, 0)),
            StateFault::Obstacle { .. }
        ));
        // Mvx phase 2 has velocity 2, not 1.
        assert_eq!(err(state(16, 5, 1, 1, vm::MVX, 2)), StateFault::Velocity(1));
        // Stopped off center.
        assert!(matches!(
            err(state(17, 5, 1, 0, vm::BRAKE, 0)),
            StateFault::Inconsistent { .. }
        ));
        // Mvx phase 2 must be 3 cells past a center, not 4.
        assert!(matches!(
            err(state(19, 5, 1, 2, vm::MVX, 2)),
            StateFault::Inconsistent { .. }
        ));
        let e = decode(&m, &AgvState { heading: 9, ..good }, 3, 7).unwrap_err();
        assert_eq!(e.to_string(), "AGV 3: heading code 9 is not 0..=3");
    }
}
