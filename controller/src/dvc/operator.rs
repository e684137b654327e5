//! Operator controls (not in the paper; what a warehouse operator needs
//! around it): maintenance blocks on the map, pauses of one AGV or the whole
//! fleet, taking an AGV out of service. Each is called between steps and
//! takes effect at the next one; a held AGV brakes and holds, and the others
//! treat it as an obstacle.

use super::{Controller, OperatorError};
use hr_model::map::GridId;

impl Controller {
    /// Operator control: marks a grid blocked or free at run time
    /// (maintenance zones). Takes effect at the next step: no AGV is granted
    /// it any more; an AGV already holding it keeps its claim, stops as usual
    /// and leaves. A goal inside a blocked grid becomes unreachable (the task
    /// layer should reassign it). Static obstacles cannot be freed.
    pub fn set_grid_blocked(&mut self, g: GridId, blocked: bool) -> Result<(), OperatorError> {
        if g as usize >= self.map.len() {
            return Err(OperatorError::UnknownGrid(g));
        }
        if self.base_map.is_blocked(g) {
            return Err(OperatorError::StaticObstacle(g));
        }
        if self.map.is_blocked(g) != blocked {
            self.map.set_blocked(g, blocked);
            self.occupancy.map_changed(g, blocked);
            // Under a parked AGV's wall routing sees no change.
            if self.parked.operator_changed(g, blocked) {
                let routing = self.parked.routing();
                super::reroute(&mut self.guidance, &mut *self.policy, routing, g, blocked);
            }
        }
        Ok(())
    }

    /// Operator control: pauses (true) or resumes one AGV. A paused AGV
    /// brakes to the nearest grid center within its claims and holds there;
    /// the others route around it. Takes effect at the next step.
    pub fn set_paused(&mut self, agv: u32, paused: bool) -> Result<(), OperatorError> {
        *self
            .held
            .get_mut(agv as usize)
            .ok_or(OperatorError::UnknownAgv(agv))? = paused;
        Ok(())
    }

    /// Holds every AGV (brake, hold, nothing granted) for the decisions of
    /// HR-steps before `step`. A controller taking over a running fleet
    /// calls it so that commands of its predecessor a late vehicle may
    /// still execute are spent before it grants anything.
    pub fn hold_all_until(&mut self, step: u64) {
        self.hold_until = step;
    }

    /// Operator control: pauses or resumes the whole fleet.
    pub fn set_pause_all(&mut self, paused: bool) {
        self.pause_all = paused;
    }

    /// Operator control: takes an AGV out of service (it stops, holds, and
    /// loses its goal) or puts it back (without a goal).
    pub fn set_out_of_service(&mut self, agv: u32, out: bool) -> Result<(), OperatorError> {
        let slot = self
            .out_of_service
            .get_mut(agv as usize)
            .ok_or(OperatorError::UnknownAgv(agv))?;
        *slot = out;
        if out {
            self.clear_goal(agv);
        }
        Ok(())
    }

    /// True while `agv` is held by an operator (paused, fleet paused, or out
    /// of service).
    pub fn is_operator_held(&self, agv: u32) -> bool {
        let i = agv as usize;
        self.pause_all
            || self.held.get(i).copied().unwrap_or(false)
            || self.out_of_service.get(i).copied().unwrap_or(false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hr_model::map::CoarseMap;

    fn fleet() -> Controller {
        let mut map = CoarseMap::new_free("t", 4, 1).unwrap();
        map.set_blocked(3, true);
        Controller::builder(map, 2).build().unwrap()
    }

    #[test]
    fn controls_refuse_unknown_agvs_and_grids_and_static_obstacles() {
        let mut ctl = fleet();
        assert_eq!(
            ctl.set_grid_blocked(4, true),
            Err(OperatorError::UnknownGrid(4))
        );
        assert_eq!(
            ctl.set_grid_blocked(3, false),
            Err(OperatorError::StaticObstacle(3))
        );
        assert_eq!(ctl.set_paused(2, true), Err(OperatorError::UnknownAgv(2)));
        assert_eq!(
            ctl.set_out_of_service(2, true),
            Err(OperatorError::UnknownAgv(2))
        );
        ctl.set_grid_blocked(1, true).unwrap();
        assert!(ctl.map().is_blocked(1) && !ctl.base_map().is_blocked(1));
        ctl.set_grid_blocked(1, false).unwrap();
        assert!(!ctl.map().is_blocked(1));
    }

    #[test]
    fn a_pause_the_fleet_pause_and_out_of_service_each_hold() {
        let mut ctl = fleet();
        ctl.set_paused(0, true).unwrap();
        assert!(ctl.is_operator_held(0) && !ctl.is_operator_held(1));
        ctl.set_paused(0, false).unwrap();
        ctl.set_goal(1, 2).unwrap();
        ctl.set_out_of_service(1, true).unwrap();
        assert!(!ctl.is_operator_held(0) && ctl.is_operator_held(1));
        assert_eq!(ctl.goal(1), None, "out of service loses its goal");
        ctl.set_out_of_service(1, false).unwrap();
        ctl.set_pause_all(true);
        assert!(ctl.is_operator_held(0) && ctl.is_operator_held(1));
    }
}
