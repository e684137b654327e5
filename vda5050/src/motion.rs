//! HR motion on VDA 5050 orders (paper, "Micro Velocity-Control Layer").
//!
//! A VDA 5050 vehicle drives its own speed profile along the released base
//! and never past its last node. The adapter makes that profile the HR
//! model's: it releases the base exactly up to the grid where the
//! commanded velocity mode comes to rest if every later decision is
//! "stop" ([`base_end_of_command`]), and caps each released edge's
//! `maxSpeed` at the mode's top speed ([`edge_cap`]). A vehicle that
//! speeds up by one cell per HR-step while it can still stop at the base
//! end, never above the edge's cap, then runs the mode's profile cell for
//! cell (Mvx: 1,2,2,2,2,1 under cap 2; Mxx: 1,2,3,4,4,3,2,1 to two grids;
//! Mvv to 5 and on as the base grows; Mvz braking as late as possible).
//!
//! Back to the controller, a moving vehicle's state carries a mode and
//! phase only when they are *consistent with its commitment*: the mode's
//! stopping point is the base end ([`infer_motion`]). Then the claims the
//! controller derives from the state cover everything the vehicle may
//! still drive to. Otherwise the adapter marks the AGV held, which
//! freezes its claims, until it is again at rest or consistent.

use hr_model::map::{CoarseMap, Dir, GridId};
use hr_model::velocity_modes::{Motion, VelocityMode, brake_stop_distance};
use shm_types::{AgvCommand, AgvState, HR_RESOLUTION, MAX_VELOCITY};

pub use hr_model::validate::lane_position;

/// Grids from `rear` along `dir` to `end` (0 when equal), if `end` lies
/// on that line within `max` grids.
pub fn grids_to(map: &CoarseMap, rear: GridId, dir: Dir, end: GridId, max: u32) -> Option<u32> {
    (0..=max).find(|&k| map.grid_ahead(rear, dir, k) == Some(end))
}

/// Top speed of a mode's profile: the `maxSpeed` of the edges it is
/// released on, so that a vehicle driving as fast as it may runs the
/// profile (Mvx's gentle 2; the others are shaped by the base end).
pub fn edge_cap(mode: VelocityMode) -> u8 {
    match mode {
        VelocityMode::Mvx => 2,
        _ => MAX_VELOCITY,
    }
}

/// Where the motion commanded by `cmd` to a vehicle last seen in `state`
/// comes to rest if every later decision is "stop": the base end the
/// adapter releases. Never beyond `cmd.advance_limit_node` (the claim);
/// the current grid when the command does not move the vehicle or is
/// inconsistent with the state.
pub fn base_end_of_command(map: &CoarseMap, state: &AgvState, cmd: &AgvCommand) -> Option<GridId> {
    let dir = Dir::from_code(cmd.heading)?;
    let (rear, offset) = lane_position(map, state.x_cells, state.y_cells, dir)?;
    let v = cmd.target_velocity.min(MAX_VELOCITY);
    let after = offset + u32::from(v);
    let remaining = match VelocityMode::from_code(cmd.velocity_mode)? {
        VelocityMode::Idle => 0,
        VelocityMode::Brake => brake_stop_distance(v, after % HR_RESOLUTION as u32),
        mode => Motion {
            mode,
            phase: cmd.mode_phase,
            velocity: v,
        }
        .stop_distance(),
    };
    let total = after + remaining;
    let limit = grids_to(map, rear, dir, cmd.advance_limit_node, 8);
    if !total.is_multiple_of(HR_RESOLUTION as u32) {
        return Some(rear);
    }
    let k = total / HR_RESOLUTION as u32;
    let k = limit.map_or(k, |l| k.min(l));
    map.grid_ahead(rear, dir, k).or(Some(rear))
}

/// The mode and phase to report for a vehicle at `(rear, offset)` heading
/// `dir`, having moved `v` cells in its last HR-step, whose base ends
/// `to_end` cells ahead: one whose stopping point is exactly the base end
/// (the commanded `hint` first), else braking when its earliest stop is
/// the base end. None: no HR motion is consistent with what the vehicle
/// may still do (it is held until it is).
pub fn infer_motion(
    offset: u32,
    v: u8,
    to_end: u32,
    hint: Option<VelocityMode>,
) -> Option<(VelocityMode, u8)> {
    if v == 0 {
        return (offset == 0 && to_end == 0).then_some((VelocityMode::Idle, 0));
    }
    let order = [
        hint,
        Some(VelocityMode::Mvv),
        Some(VelocityMode::Mxx),
        Some(VelocityMode::Mvx),
        Some(VelocityMode::Mvz),
    ];
    for mode in order.into_iter().flatten() {
        for (phase, &pv) in mode.profile().iter().enumerate() {
            let m = Motion {
                mode,
                phase: phase as u8,
                velocity: v,
            };
            let decides = m.decision_point() != hr_model::velocity_modes::DecisionPoint::None;
            if pv == v && m.stop_distance() == to_end && (!decides || offset == 0) {
                return Some((mode, phase as u8));
            }
        }
    }
    (brake_stop_distance(v, offset) == to_end).then_some((VelocityMode::Brake, 0))
}

/// Cells from `(rear, offset)` along `dir` to the center of `end`; None
/// when `end` is not ahead on that line (within 8 grids).
pub fn cells_to(map: &CoarseMap, rear: GridId, offset: u32, dir: Dir, end: GridId) -> Option<u32> {
    let k = grids_to(map, rear, dir, end, 8)?;
    (k * HR_RESOLUTION as u32).checked_sub(offset)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hr_model::velocity_modes::{MVV, MVX, MXX};

    /// Drives a vehicle that speeds up by one while it can still stop at
    /// `end` cells, capped at `cap`, braking as late as possible.
    fn drive(end: u32, cap: u8) -> Vec<u8> {
        let (mut pos, mut v, mut out) = (0u32, 0u8, Vec::new());
        while pos < end {
            let stop = |n: u8| u32::from(n) * u32::from(n.saturating_sub(1)) / 2;
            let n = (v.saturating_sub(1)..=(v + 1).min(cap))
                .rev()
                .find(|&n| n > 0 && pos + u32::from(n) + stop(n) <= end)
                .unwrap();
            pos += u32::from(n);
            v = n;
            out.push(v);
        }
        out
    }

    #[test]
    fn driving_to_the_base_end_under_the_cap_runs_the_profiles() {
        assert_eq!(
            drive(10, edge_cap(VelocityMode::Mvx)),
            MVX[1..MVX.len() - 1]
        );
        assert_eq!(
            drive(20, edge_cap(VelocityMode::Mxx)),
            MXX[1..MXX.len() - 1]
        );
        assert_eq!(&drive(40, 5)[..6], &MVV[1..]);
    }

    #[test]
    fn the_inferred_motion_stops_at_the_base_end() {
        // Mvx, one grid: every phase's stop is the next center.
        let mut pos = 0;
        for (ph, &v) in MVX.iter().enumerate().skip(1).take(MVX.len() - 2) {
            pos += u32::from(v);
            let got = infer_motion(pos % 10, v, 10 - pos, Some(VelocityMode::Mvx));
            assert_eq!(got, Some((VelocityMode::Mvx, ph as u8)), "phase {ph}");
        }
        // At rest with nothing more released: idle; with base ahead: none.
        assert_eq!(infer_motion(0, 0, 0, None), Some((VelocityMode::Idle, 0)));
        assert_eq!(infer_motion(0, 0, 10, None), None);
        // Faster than any mode that stops at the base end: none.
        assert_eq!(infer_motion(5, 5, 5, None), None);
    }

    #[test]
    fn the_base_end_of_a_command_is_its_stopping_grid() {
        let map = CoarseMap::new_free("m", 10, 1).unwrap();
        let rest = AgvState {
            x_cells: 5,
            y_cells: 5,
            heading: Dir::Right.code(),
            ..AgvState::default()
        };
        let cmd = |mode: VelocityMode, limit| AgvCommand {
            heading: Dir::Right.code(),
            target_velocity: 1,
            velocity_mode: mode.code(),
            mode_phase: 1,
            advance_limit_node: limit,
            ..AgvCommand::default()
        };
        assert_eq!(
            base_end_of_command(&map, &rest, &cmd(VelocityMode::Mvx, 1)),
            Some(1)
        );
        assert_eq!(
            base_end_of_command(&map, &rest, &cmd(VelocityMode::Mxx, 2)),
            Some(2)
        );
        // Never past the claim.
        assert_eq!(
            base_end_of_command(&map, &rest, &cmd(VelocityMode::Mxx, 1)),
            Some(1)
        );
    }
}
