//! Real-time loop of the HiRAD controller over iceoryx2 shared memory
//! (paper, "HiRAD AGV Routing Framework": the controller closes the loop
//! with the vehicles once per HR-step).
//!
//! # Processes and services
//! - Each **vehicle driver** process `d` owns the contiguous AGV range
//!   [`driver_range`]`(agents, drivers, d)` (computed identically on both
//!   sides) and runs one iceoryx2 node `hirad-driver-<d>`.
//! - The **controller** process runs one node `hirad-controller`.
//! - Per driver two publish/subscribe services carry one slice sample per
//!   HR-step with a [`FrameHeader`](shm_types::FrameHeader) user header:
//!   `states/<d>` (`[AgvState]`, driver -> controller) and `commands/<d>`
//!   (`[AgvCommand]`, controller -> driver). Each is paired with an event
//!   service of the same name: the sender notifies after `send()`, the
//!   receiver sleeps in a WaitSet on the listener. Limits are sized in code
//!   ([`config::ServiceLimits`]); every run lives under its own iceoryx2
//!   prefix ([`config::iceoryx_config`]).
//!
//! # One step
//! The controller waits for the state frames of step `t`
//! ([`clock::Clock::Lockstep`]: until every live driver reported `t`;
//! [`clock::Clock::WallClock`]: until the next period tick, taking the
//! newest frame of each driver), validates every frame ([`frames`]), runs
//! [`Controller::step`](crate::dvc::Controller::step) and publishes the
//! commands for `t + 1`. Between the arrival of the last needed frame and
//! the last `send()` nothing allocates, locks or blocks; telemetry (latency,
//! faults, driver losses) goes over an `rtrb` ring to a non-real-time
//! thread ([`telemetry`]). After publishing, a [`StepHook`] runs (outside
//! the measured window).
//!
//! # Where tasks live
//! The controller crate knows nothing about task streams or simulated
//! vehicles. Goal assignment is the [`StepHook`] seam:
//! [`control_loop::run`] calls it once after the start frames and after
//! every step with the states the controller used. `hirad run` uses a hook
//! that sets one-shot goals from the map spec's start/goal pairs and stops
//! when every AGV is at its goal; `agv-sim control` (the controller process
//! of the demo) uses a hook that drives the lifelong task source and a
//! safety monitor over the whole fleet. Drivers own no tasks.
//!
//! # Liveness
//! A driver is *lost* when its node is reported dead (periodic
//! `Node::list`, followed by `try_cleanup_dead_nodes`) or when it misses
//! the driver timeout. Its AGVs stay where they were last seen, flagged
//! `FAULT`, so the decision core holds them as obstacles; the rest of the
//! fleet keeps moving. Any valid frame from a lost (or restarted) driver
//! makes it rejoin: its states are taken as current and the loop goes on.
//!
//! # Shutdown
//! At the end the controller sends every driver an end-of-run frame
//! (header step [`END_OF_RUN`], no elements); drivers exit on it.

pub mod cli;
pub mod clock;
pub mod config;
pub mod control_loop;
pub mod frames;
pub mod operator;
pub mod ports;
pub mod telemetry;

pub use clock::Clock;
pub use config::{RuntimeConfig, RuntimeConfigBuilder, RuntimeConfigError, ServiceLimits};
pub use control_loop::{Flow, HookError, RunError, RunReport, StepHook, StepView, run};
pub use telemetry::TelemetryReport;

use std::ops::Range;

/// Header step of the frame that ends a run.
pub const END_OF_RUN: u64 = u64::MAX;

/// Node name of the controller.
pub const CONTROLLER_NODE: &str = "hirad-controller";

/// Node name of driver `d`.
pub fn driver_node_name(d: u32) -> String {
    format!("hirad-driver-{d}")
}

/// The driver a node name belongs to, if it is a driver node.
pub fn driver_of_node(name: &str) -> Option<u32> {
    name.strip_prefix("hirad-driver-")?.parse().ok()
}

/// AGV range of driver `d` when `agents` AGVs are split over `drivers`
/// drivers: contiguous, sizes differ by at most one, lower ids first.
/// Empty when `d >= drivers` or `drivers == 0`.
///
/// ```
/// use controller::runtime::driver_range;
/// assert_eq!(driver_range(10, 4, 0), 0..3);
/// assert_eq!(driver_range(10, 4, 1), 3..6);
/// assert_eq!(driver_range(10, 4, 3), 8..10);
/// ```
pub fn driver_range(agents: usize, drivers: u32, d: u32) -> Range<usize> {
    if drivers == 0 || d >= drivers {
        return 0..0;
    }
    let (k, d) = (drivers as usize, d as usize);
    let base = agents / k;
    let extra = agents % k;
    let start = d * base + d.min(extra);
    let len = base + usize::from(d < extra);
    start..start + len
}

/// The driver owning AGV `agv`.
pub fn driver_of_agv(agents: usize, drivers: u32, agv: u32) -> Option<u32> {
    (0..drivers).find(|&d| driver_range(agents, drivers, d).contains(&(agv as usize)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_partition_the_fleet() {
        for agents in [1usize, 7, 200, 2048] {
            for drivers in 1..=9u32 {
                if drivers as usize > agents {
                    continue;
                }
                let mut next = 0;
                for d in 0..drivers {
                    let r = driver_range(agents, drivers, d);
                    assert_eq!(r.start, next);
                    assert!(!r.is_empty());
                    next = r.end;
                    assert_eq!(driver_of_agv(agents, drivers, r.start as u32), Some(d));
                }
                assert_eq!(next, agents);
            }
        }
        assert!(driver_range(10, 2, 2).is_empty());
    }

    #[test]
    fn driver_node_names_round_trip() {
        assert_eq!(driver_of_node(&driver_node_name(17)), Some(17));
        assert_eq!(driver_of_node(CONTROLLER_NODE), None);
    }
}
