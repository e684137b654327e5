//! Operator controls applied to the decision core: pause and resume one
//! AGV or all, block and free grids (maintenance zones), take AGVs out of
//! service. The transport (services, the controller's ports, the client
//! behind `hirad operator`) is [`shm_types::link::operator`].
//!
//! The loop drains requests once per HR-step in its waiting phase, after
//! the hook and before it collects the next states, so a request takes
//! effect in the decisions of the next HR-step and never inside the
//! real-time window. The decision core keeps the safety invariant for every
//! control: a paused AGV brakes within its claims, a blocked grid is no
//! longer granted (an AGV on it leaves), an out-of-service AGV holds like an
//! obstacle.

use controller::dvc::{Controller, OperatorError};
use shm_types::{OperatorCommand, operator_op, operator_status};

/// Applies one request to the decision core; returns an [`operator_status`].
pub fn apply(ctl: &mut Controller, req: &OperatorCommand) -> u8 {
    let t = req.target;
    let r = match req.op {
        operator_op::PAUSE => ctl.set_paused(t, true),
        operator_op::RESUME => ctl.set_paused(t, false),
        operator_op::PAUSE_ALL => {
            ctl.set_pause_all(true);
            Ok(())
        }
        operator_op::RESUME_ALL => {
            ctl.set_pause_all(false);
            Ok(())
        }
        operator_op::BLOCK_GRID => ctl.set_grid_blocked(t, true),
        operator_op::UNBLOCK_GRID => ctl.set_grid_blocked(t, false),
        operator_op::OUT_OF_SERVICE => ctl.set_out_of_service(t, true),
        operator_op::IN_SERVICE => ctl.set_out_of_service(t, false),
        _ => return operator_status::UNKNOWN_OP,
    };
    match r {
        Ok(()) => operator_status::OK,
        Err(OperatorError::UnknownAgv(_)) => operator_status::UNKNOWN_AGV,
        Err(OperatorError::UnknownGrid(_)) => operator_status::UNKNOWN_GRID,
        Err(OperatorError::StaticObstacle(_)) => operator_status::STATIC_OBSTACLE,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hr_model::map::CoarseMap;

    fn req(op: u8, target: u32) -> OperatorCommand {
        OperatorCommand {
            request_id: 1,
            target,
            op,
            reserved: [0; 3],
        }
    }

    /// What must hold in the decision core after a request.
    type Holds = fn(&Controller) -> bool;

    #[test]
    fn requests_reach_the_decision_core_or_name_what_is_wrong() {
        use operator_op::*;
        let mut blocked = vec![false; 16];
        blocked[5] = true;
        let map = CoarseMap::from_blocked("t", 4, 4, blocked).unwrap();
        let mut ctl = Controller::builder(map, 3).build().unwrap();
        // In order: each request is applied and leaves the core as checked.
        let applied: [(u8, u32, Holds); 7] = [
            (PAUSE, 2, |c| c.is_operator_held(2)),
            (RESUME, 2, |c| !c.is_operator_held(2)),
            (PAUSE_ALL, 0, |c| {
                c.is_operator_held(0) && c.is_operator_held(1)
            }),
            (RESUME_ALL, 0, |c| {
                !c.is_operator_held(0) && !c.is_operator_held(1)
            }),
            (BLOCK_GRID, 6, |c| c.map().is_blocked(6)),
            (UNBLOCK_GRID, 6, |c| !c.map().is_blocked(6)),
            (OUT_OF_SERVICE, 1, |c| c.is_operator_held(1)),
        ];
        for (op, target, holds) in applied {
            assert_eq!(apply(&mut ctl, &req(op, target)), operator_status::OK);
            assert!(holds(&ctl), "after op {op} on {target}");
        }
        let refused = [
            (PAUSE, 3, operator_status::UNKNOWN_AGV),
            (BLOCK_GRID, 16, operator_status::UNKNOWN_GRID),
            (UNBLOCK_GRID, 5, operator_status::STATIC_OBSTACLE),
            (99, 0, operator_status::UNKNOWN_OP),
        ];
        for (op, target, status) in refused {
            assert_eq!(apply(&mut ctl, &req(op, target)), status, "op {op}");
        }
    }
}
