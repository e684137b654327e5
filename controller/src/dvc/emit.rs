//! Command emission (paper, "Micro Velocity-Control Layer" and appendix
//! proof of Theorem "HRS-Continuous Equivalence"): the granted request of
//! each AGV becomes the velocity mode, heading and advance limit of its
//! command for the next HR-step; an AGV not under control brakes to the
//! nearest grid center within its claims.

use super::{AgvStatus, Controller, StepStats};
use crate::micro;
use hr_model::map::{Dir, GridId};
use hr_model::velocity_modes::{
    DecisionPoint, ModeChoice, Motion, VelocityMode, brake_stop_distance, brake_velocity,
};
use hr_model::view::AgvView;
use shm_types::{AgvCommand, NONE_ID, command_flags};

impl Controller {
    /// Writes every AGV's command for HR-step `next`, records its path as an
    /// outstanding grant and updates its waiting time.
    pub(super) fn emit(&mut self, next: u64, commands: &mut [AgvCommand], stats: &mut StepStats) {
        for (i, slot) in commands.iter_mut().enumerate() {
            let cmd = self.command(i, next);
            // The STOP of a conflict too: it is what the vehicle executes.
            if self.reporting[i]
                && let (Some(v), Some(h)) = (self.views[i], Dir::from_code(cmd.heading))
            {
                self.grants
                    .record(&self.map, i, &v, h, cmd.advance_limit_node);
            }
            if cmd.target_velocity > 0 {
                stats.moving += 1;
            }
            let moved = cmd.target_velocity > 0;
            let at_goal = self.views[i].is_some_and(|v| v.rear == self.goal[i] && v.offset == 0);
            self.waits.record(
                i,
                moved,
                at_goal || self.goal[i] == NONE_ID || !self.at_rest(i),
            );
            *slot = cmd;
        }
    }

    fn command(&self, i: usize, next: u64) -> AgvCommand {
        let base = AgvCommand {
            step: next,
            agv_id: i as u32,
            advance_limit_node: NONE_ID,
            ..AgvCommand::default()
        };
        let Some(v) = self.views[i] else {
            return AgvCommand {
                flags: command_flags::STOP,
                velocity_mode: VelocityMode::Brake.code(),
                ..base
            };
        };
        let stop_grid = v.ahead(&self.map, v.span()).unwrap_or(v.rear);
        if self.status[i] != AgvStatus::Active {
            // STOP, not PAUSE: a vehicle reports `paused` only for its own
            // (local) pause, which the controller then honours as a hold.
            return brake_command(&v, stop_grid, command_flags::STOP, base);
        }
        let r = &self.requests[i];
        let (motion, heading, limit) = match v.motion.decision_point() {
            DecisionPoint::AtRest => {
                let choice = micro::realised(r.want, r.granted as u32);
                if choice == ModeChoice::Hold {
                    (Motion::REST, v.heading, v.rear)
                } else {
                    (
                        v.motion.next(choice),
                        r.dir,
                        r.grids[r.granted as usize - 1],
                    )
                }
            }
            DecisionPoint::Cruising if r.granted > 0 => {
                (v.motion.next(ModeChoice::Mvv), v.heading, r.grids[0])
            }
            DecisionPoint::Cruising => (v.motion.next(ModeChoice::Stop), v.heading, stop_grid),
            DecisionPoint::None
                if matches!(v.motion.mode, VelocityMode::Brake | VelocityMode::Idle) =>
            {
                return brake_command(&v, stop_grid, 0, base);
            }
            DecisionPoint::None => (v.motion.next(ModeChoice::Hold), v.heading, stop_grid),
        };
        AgvCommand {
            advance_limit_node: limit,
            heading: heading.code(),
            target_velocity: motion.velocity,
            velocity_mode: motion.mode.code(),
            mode_phase: motion.phase,
            ..base
        }
    }
}

/// A command that brakes to the nearest reachable center (or holds).
fn brake_command(v: &AgvView, stop_grid: GridId, flags: u8, base: AgvCommand) -> AgvCommand {
    let remaining = brake_stop_distance(v.motion.velocity, v.offset);
    let vel = brake_velocity(v.motion.velocity, remaining).unwrap_or(0);
    let mode = if vel == 0 && v.offset == 0 {
        VelocityMode::Idle
    } else {
        VelocityMode::Brake
    };
    AgvCommand {
        advance_limit_node: stop_grid,
        heading: v.heading.code(),
        target_velocity: if v.motion.velocity == 0 { 0 } else { vel },
        velocity_mode: mode.code(),
        flags,
        ..base
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hr_model::map::CoarseMap;

    /// AGV 0 on a corridor of 8, in `status` at `view`.
    fn one(status: AgvStatus, view: Option<AgvView>) -> Controller {
        let map = CoarseMap::new_free("t", 8, 1).unwrap();
        let mut ctl = Controller::builder(map, 1).build().unwrap();
        ctl.status[0] = status;
        ctl.views[0] = view;
        ctl
    }

    fn view(rear: GridId, offset: u32, motion: Motion, stop_distance: u32) -> AgvView {
        AgvView {
            rear,
            heading: Dir::Right,
            offset,
            motion,
            stop_distance,
        }
    }

    #[test]
    fn a_held_cruising_agv_brakes_as_late_as_it_can_to_its_stop_grid() {
        // Half a grid past 2 at v = 5: the nearest stop is 15 cells on, on 4.
        let cruise = Motion {
            mode: VelocityMode::Mvv,
            phase: 5,
            velocity: 5,
        };
        let c = one(AgvStatus::Held, Some(view(2, 5, cruise, 15))).command(0, 7);
        assert_eq!((c.step, c.agv_id), (7, 0));
        assert_eq!(c.flags, command_flags::STOP);
        assert_eq!(c.velocity_mode, VelocityMode::Brake.code());
        assert_eq!(c.target_velocity, 5, "15 cells left: no need to slow yet");
        assert_eq!(c.advance_limit_node, 4);
        assert_eq!(c.heading, Dir::Right.code());
    }

    #[test]
    fn a_held_agv_at_rest_idles_where_it_stands() {
        let c = one(AgvStatus::Held, Some(view(3, 0, Motion::REST, 0))).command(0, 1);
        assert_eq!(c.flags, command_flags::STOP);
        assert_eq!(c.velocity_mode, VelocityMode::Idle.code());
        assert_eq!((c.target_velocity, c.advance_limit_node), (0, 3));
    }

    #[test]
    fn an_agv_without_a_valid_state_gets_stop_and_no_limit() {
        let c = one(AgvStatus::Invalid, None).command(0, 1);
        assert_eq!(c.flags, command_flags::STOP);
        assert_eq!(c.velocity_mode, VelocityMode::Brake.code());
        assert_eq!((c.target_velocity, c.advance_limit_node), (0, NONE_ID));
    }

    #[test]
    fn an_active_agv_braking_on_its_own_keeps_braking_without_stop() {
        // v = 3, 4 cells past 1: stops on 2, 6 cells on.
        let braking = Motion {
            mode: VelocityMode::Brake,
            phase: 0,
            velocity: 3,
        };
        let c = one(AgvStatus::Active, Some(view(1, 4, braking, 6))).command(0, 1);
        assert_eq!(c.flags, 0);
        assert_eq!(c.velocity_mode, VelocityMode::Brake.code());
        assert_eq!((c.target_velocity, c.advance_limit_node), (3, 2));
    }

    #[test]
    fn emit_counts_waiting_only_for_an_agv_under_control() {
        for (status, waited) in [(AgvStatus::Active, 1), (AgvStatus::Held, 0)] {
            let mut ctl = one(status, Some(view(3, 0, Motion::REST, 0)));
            ctl.set_goal(0, 6).unwrap();
            let mut cmds = [AgvCommand::default()];
            let mut stats = StepStats::default();
            ctl.emit(5, &mut cmds, &mut stats);
            assert_eq!(cmds[0], ctl.command(0, 5));
            assert_eq!((cmds[0].target_velocity, stats.moving), (0, 0));
            assert_eq!(ctl.waited(0), waited, "{status:?} short of its goal");
        }
    }
}
