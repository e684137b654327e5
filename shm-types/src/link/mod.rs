//! The transport both ends of the loop use (iceoryx2 shared memory): which
//! driver owns which AGVs, the services and their limits, the ports of the
//! controller, of a driver and of diagnostic tools, the checks every
//! incoming frame passes, and the operator service. A vehicle driver links
//! this and the wire types, nothing of the decision core.
//!
//! # Processes and services
//! - Each **vehicle driver** process `d` owns the contiguous AGV range
//!   [`driver_range`]`(agents, drivers, d)` (computed identically on both
//!   sides) and runs one iceoryx2 node `hirad-driver-<d>`.
//! - The **controller** process runs one node [`CONTROLLER_NODE`].
//! - Per driver two publish/subscribe services carry one slice sample per
//!   HR-step with a [`FrameHeader`](crate::FrameHeader) user header:
//!   `states/<d>` (`[AgvState]`, driver -> controller) and `commands/<d>`
//!   (`[AgvCommand]`, controller -> driver). Each is paired with an event
//!   service of the same name: the sender notifies after `send()`, the
//!   receiver sleeps in a WaitSet on the listener. Limits are sized in code
//!   ([`ServiceLimits`]); every run lives under its own iceoryx2 prefix
//!   ([`iceoryx_config`]).
//! - At the end the controller sends every driver an end-of-run frame
//!   (header step [`END_OF_RUN`], no elements); drivers exit on it.

#[cfg(feature = "cli")]
pub mod args;
pub mod config;
pub mod frames;
mod node;
pub mod operator;
pub mod ports;

#[cfg(feature = "cli")]
pub use args::LinkArgs;
pub use config::{LinkConfig, LinkConfigBuilder, LinkConfigError, ServiceLimits, iceoryx_config};
pub use frames::{FrameFault, MAX_STEP, check_element, check_header};
pub use node::{OpenError, open_node};
pub use ports::{
    ControllerPorts, DriverLink, DriverPorts, FrameReceiver, FrameSender, ObserverPorts,
    SendFrameError,
};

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
/// use shm_types::link::driver_range;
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
    let (k, a) = (drivers as usize, agv as usize);
    if k == 0 || a >= agents {
        return None;
    }
    // The first `extra` drivers own `base + 1` AGVs each, the rest `base`.
    let (base, extra) = (agents / k, agents % k);
    let long = extra * (base + 1);
    let d = if a < long {
        a / (base + 1)
    } else {
        extra + (a - long) / base
    };
    Some(d as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_agv_has_the_driver_whose_range_holds_it() {
        for agents in [1usize, 5, 7, 200, 2049] {
            for drivers in 1..=9u32 {
                for d in 0..drivers {
                    for a in driver_range(agents, drivers, d) {
                        assert_eq!(driver_of_agv(agents, drivers, a as u32), Some(d));
                    }
                }
                assert_eq!(driver_of_agv(agents, drivers, agents as u32), None);
            }
        }
        assert_eq!(driver_of_agv(3, 0, 0), None);
    }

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
