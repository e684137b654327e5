//! Task dispatch, shared by the in-process runner ([`crate::runner`]) and
//! the controller process ([`crate::control`]): every AGV at rest on a grid
//! center reports its arrival to the task source, finished AGVs get their
//! next task, and the controller is pointed at each AGV's current target.

use crate::fleet::FleetControl;
use crate::journal::JournalEvent;
use crate::tasks::{Arrival, Completion, TaskError, TaskSource};
use controller::dvc::GoalError;
use shm_types::AgvState;

/// Why dispatch failed.
#[derive(Debug, thiserror::Error)]
pub enum DispatchError {
    /// The task source failed.
    #[error("task source: {0}")]
    Task(#[from] TaskError),
    /// The controller refused a target as goal.
    #[error(transparent)]
    Goal(#[from] GoalError),
}

/// Arrivals, completions and new tasks; remembers each AGV's first arrival.
#[derive(Debug, Clone)]
pub struct Dispatcher {
    one_shot: bool,
    arrived_at: Vec<Option<u64>>,
}

impl Dispatcher {
    /// For `agents` AGVs; `one_shot` workloads give an AGV no task after
    /// its first arrival and keep its goal set.
    pub fn new(agents: usize, one_shot: bool) -> Dispatcher {
        Dispatcher {
            one_shot,
            arrived_at: vec![None; agents],
        }
    }

    /// HR-step of each AGV's first completed task.
    pub fn arrived_at(&self) -> &[Option<u64>] {
        &self.arrived_at
    }

    /// Takes the first arrivals from tasks completed before this run (a
    /// replayed journal).
    pub fn recover(&mut self, completed: &[Completion]) {
        for c in completed {
            self.arrived_at[c.agv as usize].get_or_insert(c.completed_at);
        }
    }

    /// One dispatch round at `step` over every AGV at rest on a center and
    /// not `held` (missing entries count as not held). Every change of the
    /// task source is handed to `changed`, in call order.
    pub fn dispatch<C: FleetControl + ?Sized>(
        &mut self,
        step: u64,
        states: &[AgvState],
        held: &[bool],
        tasks: &mut dyn TaskSource,
        ctl: &mut C,
        mut changed: impl FnMut(JournalEvent),
    ) -> Result<(), DispatchError> {
        for (i, s) in states.iter().enumerate() {
            if held.get(i).copied().unwrap_or(false) || s.velocity != 0 || !s.at_grid_center() {
                continue;
            }
            let Some(g) = ctl.map().hr().grid_at_center(s.x_cells, s.y_cells) else {
                continue;
            };
            let agv = i as u32;
            let arrival = tasks.arrive(agv, g, step);
            if let Some(ev) = JournalEvent::of_arrival(arrival, agv, g, step) {
                changed(ev);
            }
            if let Arrival::Completed(_) = arrival {
                self.arrived_at[i].get_or_insert(step);
                if !self.one_shot {
                    ctl.clear_goal(agv);
                }
            }
            if tasks.target(agv).is_none()
                && (!self.one_shot || self.arrived_at[i].is_none())
                && let Some(task) = tasks.assign(agv, step)?
            {
                changed(JournalEvent::Issued { step, agv, task });
            }
            steer(tasks, ctl, agv)?;
        }
        Ok(())
    }
}

/// Points the controller at `agv`'s current target, if it has one.
pub fn steer<C: FleetControl + ?Sized>(
    tasks: &dyn TaskSource,
    ctl: &mut C,
    agv: u32,
) -> Result<(), GoalError> {
    if let Some(target) = tasks.target(agv)
        && ctl.goal(agv) != Some(target)
    {
        ctl.set_goal(agv, target)?;
    }
    Ok(())
}
