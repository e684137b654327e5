//! What the simulator needs from a fleet controller: HiRAD's
//! [`Controller`], or the PIBT baseline of "Random Map Testing"
//! ([`crate::baselines::PibtFleet`]).

use controller::dvc::{Controller, GoalError, StepError, StepStats};
use hr_model::map::{CoarseMap, GridId};
use shm_types::{AgvCommand, AgvState};

/// A fleet controller the runner and the task dispatcher can drive.
pub trait FleetControl {
    /// The map.
    fn map(&self) -> &CoarseMap;
    /// Fleet size.
    fn agents(&self) -> usize;
    /// The goal of `agv`, if it has one.
    fn goal(&self, agv: u32) -> Option<GridId>;
    /// Sets the goal of `agv`.
    fn set_goal(&mut self, agv: u32, goal: GridId) -> Result<(), GoalError>;
    /// Removes the goal of `agv`.
    fn clear_goal(&mut self, agv: u32);
    /// One HR-step: states after step `t` in, commands for `t + 1` out.
    fn step(
        &mut self,
        t: u64,
        states: &[AgvState],
        commands: &mut [AgvCommand],
    ) -> Result<StepStats, StepError>;
}

impl FleetControl for Controller {
    fn map(&self) -> &CoarseMap {
        Controller::map(self)
    }
    fn agents(&self) -> usize {
        Controller::agents(self)
    }
    fn goal(&self, agv: u32) -> Option<GridId> {
        Controller::goal(self, agv)
    }
    fn set_goal(&mut self, agv: u32, goal: GridId) -> Result<(), GoalError> {
        Controller::set_goal(self, agv, goal)
    }
    fn clear_goal(&mut self, agv: u32) {
        Controller::clear_goal(self, agv)
    }
    fn step(
        &mut self,
        t: u64,
        states: &[AgvState],
        commands: &mut [AgvCommand],
    ) -> Result<StepStats, StepError> {
        Controller::step(self, t, states, commands)
    }
}
