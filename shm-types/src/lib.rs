//! Zero-copy types that cross the process boundary between vehicle drivers
//! and the HiRAD controller (shared memory through iceoryx2).
//!
//! Everything here is `#[repr(C)]`, fixed size, pointer free and carries an
//! explicit `#[type_name]`, so a driver built from another crate path still
//! matches. Field names follow the VDA 5050 `state` topic where the concept is
//! the same (`driving`, `paused`, `operating_mode`, `last_node_id`).
//!
//! Units: positions are integer HR-cells (the coarse grid split into
//! `HR_RESOLUTION` x `HR_RESOLUTION` cells); grid `(row, col)` has its center at
//! cell `(col * c + c/2, row * c + c/2)`. Velocities are cells per HR-step.
//! Enumerations travel as `u8` codes so that garbage bytes can be rejected by
//! the controller's validator instead of being undefined behaviour.
//!
//! ```
//! use shm_types::*;
//! let s = AgvState { agv_id: 7, x_cells: 15, y_cells: 25, ..AgvState::default() };
//! assert_eq!(s.grid_col(), 1);
//! assert_eq!(s.grid_row(), 2);
//! assert!(s.at_grid_center());
//! ```

use iceoryx2::prelude::*;

pub mod link;

/// Bumped whenever a type below changes layout or meaning.
pub const PROTOCOL_VERSION: u32 = 2;

/// HR-Map resolution c: each coarse grid is c x c cells, each decision
/// interval c HR-steps (paper, "High-Resolution Spatiotemporal Modeling").
pub const HR_RESOLUTION: i32 = 10;

/// Largest velocity of any velocity mode, in cells per HR-step (0.5 grid).
pub const MAX_VELOCITY: u8 = 5;

/// Marker for "no grid" / "no task" in `u32` id fields.
pub const NONE_ID: u32 = u32::MAX;

/// Heading codes; also the order of the macro actions (up, right, down, left, stay).
pub mod heading {
    /// Towards row - 1.
    pub const UP: u8 = 0;
    /// Towards col + 1.
    pub const RIGHT: u8 = 1;
    /// Towards row + 1.
    pub const DOWN: u8 = 2;
    /// Towards col - 1.
    pub const LEFT: u8 = 3;
}

/// Velocity-mode codes (paper, "Micro Velocity-Control Layer").
pub mod velocity_mode {
    /// Standing still at a grid center.
    pub const IDLE: u8 = 0;
    /// Move to next grid: [0,1,2,2,2,2,1,0].
    pub const MVX: u8 = 1;
    /// Continuous motion: [0,1,2,3,4,5,5,...].
    pub const MVV: u8 = 2;
    /// Move to zero from cruise: [5,4,3,2,1,0].
    pub const MVZ: u8 = 3;
    /// Move to second grid: [0,1,2,3,4,4,3,2,1,0].
    pub const MXX: u8 = 4;
    /// Watchdog or emergency braking profile planned by the vehicle itself.
    pub const BRAKE: u8 = 5;
}

/// Bits of [`AgvState::flags`].
pub mod state_flags {
    /// VDA 5050 `driving`: the vehicle is moving.
    pub const DRIVING: u16 = 1 << 0;
    /// VDA 5050 `paused`: held by an operator or the controller.
    pub const PAUSED: u16 = 1 << 1;
    /// A fault is active (mechanical, localization, ...).
    pub const FAULT: u16 = 1 << 2;
    /// Emergency stop engaged.
    pub const E_STOP: u16 = 1 << 3;
    /// Position is trusted (VDA 5050 `positionInitialized`).
    pub const LOCALIZED: u16 = 1 << 4;
    /// The vehicle is braking on its own because no fresh command arrived.
    pub const WATCHDOG: u16 = 1 << 5;
    /// The driver has no new observation of this vehicle since its last
    /// frame: the element repeats the last known state (a remote
    /// vehicle's report missed the frame, or its link is down). Always
    /// set with [`FAULT`], so the AGV is held; a monitor checks it for
    /// collisions at that place but not for motion it did not see.
    pub const STALE: u16 = 1 << 6;
}

/// Bits of [`AgvCommand::flags`].
pub mod command_flags {
    /// Stop at the next reachable grid center and hold.
    pub const STOP: u8 = 1 << 0;
    /// Hold: the controller pauses this vehicle (operator or fault handling).
    pub const PAUSE: u8 = 1 << 1;
}

/// VDA 5050 `operatingMode` codes.
pub mod operating_mode {
    /// Controller in full control.
    pub const AUTOMATIC: u8 = 0;
    /// Controller may command, a human may intervene.
    pub const SEMIAUTOMATIC: u8 = 1;
    /// Manual: the controller must treat the vehicle as an obstacle.
    pub const MANUAL: u8 = 2;
    /// Service: out of service, obstacle.
    pub const SERVICE: u8 = 3;
}

/// State of one AGV at one HR-step, published by its driver.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("hirad::AgvState")]
pub struct AgvState {
    /// HR-step this state belongs to (the vehicle's position after that step).
    pub step: u64,
    /// Fleet-wide AGV id.
    pub agv_id: u32,
    /// Center x in HR-cells (column direction).
    pub x_cells: i32,
    /// Center y in HR-cells (row direction, row 0 at the top).
    pub y_cells: i32,
    /// Last grid center reached, as `row * width + col` (VDA 5050 `lastNodeId`).
    pub last_node_id: u32,
    /// Task the vehicle is executing, or [`NONE_ID`].
    pub task_id: u32,
    /// Bit set of [`state_flags`].
    pub flags: u16,
    /// A [`heading`] code.
    pub heading: u8,
    /// Cells moved during `step` (0..=[`MAX_VELOCITY`]).
    pub velocity: u8,
    /// A [`velocity_mode`] code: the profile being executed.
    pub velocity_mode: u8,
    /// Index into that profile of the velocity just executed.
    pub mode_phase: u8,
    /// An [`operating_mode`] code.
    pub operating_mode: u8,
    /// Keeps the layout free of implicit padding.
    pub reserved: [u8; 5],
}

/// Command for one AGV for one HR-step, published by the controller.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("hirad::AgvCommand")]
pub struct AgvCommand {
    /// HR-step this command is for.
    pub step: u64,
    /// Fleet-wide AGV id.
    pub agv_id: u32,
    /// Furthest grid (`row * width + col`) the vehicle may advance to: the end
    /// of its exclusive claim. A vehicle never passes it, whatever happens.
    pub advance_limit_node: u32,
    /// A [`heading`] code; may differ from the current one only at rest.
    pub heading: u8,
    /// Cells to move during `step`.
    pub target_velocity: u8,
    /// A [`velocity_mode`] code.
    pub velocity_mode: u8,
    /// Profile index of `target_velocity` within that mode.
    pub mode_phase: u8,
    /// Bit set of [`command_flags`].
    pub flags: u8,
    /// Keeps the layout free of implicit padding.
    pub reserved: [u8; 3],
}

/// User header of every state or command slice sample.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("hirad::FrameHeader")]
pub struct FrameHeader {
    /// Must equal [`PROTOCOL_VERSION`].
    pub protocol_version: u32,
    /// The driver process that owns the AGVs in the slice.
    pub driver_id: u32,
    /// HR-step of every element in the slice.
    pub step: u64,
    /// Number of elements in the slice.
    pub count: u32,
    /// Keeps the layout free of implicit padding.
    pub reserved: u32,
    /// The publisher's [`monotonic_ns`] when it published the frame (both
    /// ends of a link share the host's clock).
    pub sent_ns: u64,
    /// State frames: the driver's latency for the last command frame it
    /// applied, its receipt's [`monotonic_ns`] minus that frame's
    /// `peer_ns` (0: unknown). Command frames: the [`monotonic_ns`] at
    /// which the step's window opened, the newest state frame's `sent_ns`
    /// in lockstep, the tick on a wall clock (0: a resend). So the
    /// drivers measure the whole loop: states published to commands in.
    pub peer_ns: u64,
}

/// The host's monotonic clock (`CLOCK_MONOTONIC`, what
/// [`std::time::Instant`] reads on Linux) in nanoseconds, comparable
/// across the processes of one host. Read from the vDSO: no system call.
pub fn monotonic_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

/// An operator's request to the controller (service
/// [`service_names::operator`]): pause, resume, block a grid, take an AGV
/// out of service. Applied before the next HR-step's decisions.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("hirad::OperatorCommand")]
pub struct OperatorCommand {
    /// Chosen by the sender; the reply carries it back.
    pub request_id: u64,
    /// AGV id or grid id (`row * width + col`), per [`operator_op`].
    pub target: u32,
    /// An [`operator_op`] code.
    pub op: u8,
    /// Keeps the layout free of implicit padding.
    pub reserved: [u8; 3],
}

/// The controller's answer to one [`OperatorCommand`] (service
/// [`service_names::operator_replies`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("hirad::OperatorReply")]
pub struct OperatorReply {
    /// The request's id.
    pub request_id: u64,
    /// HR-step whose decisions first honour the request.
    pub effective_step: u64,
    /// The request's target.
    pub target: u32,
    /// An [`operator_status`] code.
    pub status: u8,
    /// The request's op.
    pub op: u8,
    /// Keeps the layout free of implicit padding.
    pub reserved: [u8; 2],
}

/// [`OperatorCommand::op`] codes.
pub mod operator_op {
    /// Pause AGV `target`: it brakes to a grid center and holds.
    pub const PAUSE: u8 = 1;
    /// Resume AGV `target`.
    pub const RESUME: u8 = 2;
    /// Pause the whole fleet (`target` ignored).
    pub const PAUSE_ALL: u8 = 3;
    /// Resume the whole fleet (`target` ignored).
    pub const RESUME_ALL: u8 = 4;
    /// Mark grid `target` blocked (maintenance zone).
    pub const BLOCK_GRID: u8 = 5;
    /// Mark grid `target` free again.
    pub const UNBLOCK_GRID: u8 = 6;
    /// Take AGV `target` out of service (holds, goal cleared).
    pub const OUT_OF_SERVICE: u8 = 7;
    /// Return AGV `target` to service.
    pub const IN_SERVICE: u8 = 8;
}

/// [`OperatorReply::status`] codes.
pub mod operator_status {
    /// Applied.
    pub const OK: u8 = 0;
    /// `op` is not an [`super::operator_op`] code.
    pub const UNKNOWN_OP: u8 = 1;
    /// `target` is not an AGV of the fleet.
    pub const UNKNOWN_AGV: u8 = 2;
    /// `target` is not a grid of the map.
    pub const UNKNOWN_GRID: u8 = 3;
    /// `target` is a static obstacle.
    pub const STATIC_OBSTACLE: u8 = 4;
}

const _: () = {
    assert!(std::mem::size_of::<OperatorCommand>() == 16);
    assert!(std::mem::size_of::<OperatorReply>() == 24);
    assert!(std::mem::size_of::<AgvState>() == 40);
    assert!(std::mem::align_of::<AgvState>() == 8);
    assert!(std::mem::size_of::<AgvCommand>() == 24);
    assert!(std::mem::align_of::<AgvCommand>() == 8);
    assert!(std::mem::size_of::<FrameHeader>() == 40);
    assert!(std::mem::align_of::<FrameHeader>() == 8);
};

impl AgvState {
    /// Coarse column of the grid whose cell range holds the center.
    pub fn grid_col(&self) -> i32 {
        self.x_cells.div_euclid(HR_RESOLUTION)
    }
    /// Coarse row of the grid whose cell range holds the center.
    pub fn grid_row(&self) -> i32 {
        self.y_cells.div_euclid(HR_RESOLUTION)
    }
    /// True when the center sits exactly on a grid center.
    pub fn at_grid_center(&self) -> bool {
        self.x_cells.rem_euclid(HR_RESOLUTION) == HR_RESOLUTION / 2
            && self.y_cells.rem_euclid(HR_RESOLUTION) == HR_RESOLUTION / 2
    }
    /// True when the given [`state_flags`] bit is set.
    pub fn has_flag(&self, flag: u16) -> bool {
        self.flags & flag != 0
    }
}

impl AgvCommand {
    /// True when the given [`command_flags`] bit is set.
    pub fn has_flag(&self, flag: u8) -> bool {
        self.flags & flag != 0
    }
}

/// Names of the iceoryx2 services: one state and one command service per
/// driver, all under a run prefix so that runs and tests stay isolated.
pub mod service_names {
    /// State service of driver `driver_id`.
    pub fn states(prefix: &str, driver_id: u32) -> String {
        format!("{prefix}/states/{driver_id}")
    }
    /// Command service of driver `driver_id`.
    pub fn commands(prefix: &str, driver_id: u32) -> String {
        format!("{prefix}/commands/{driver_id}")
    }
    /// Operator requests to the controller.
    pub fn operator(prefix: &str) -> String {
        format!("{prefix}/operator")
    }
    /// The controller's replies to operator requests.
    pub fn operator_replies(prefix: &str) -> String {
        format!("{prefix}/operator/replies")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_center_detection() {
        let s = AgvState {
            x_cells: 5,
            y_cells: 5,
            ..Default::default()
        };
        assert!(s.at_grid_center());
        let s = AgvState {
            x_cells: 10,
            y_cells: 5,
            ..Default::default()
        };
        assert!(!s.at_grid_center());
        assert_eq!(s.grid_col(), 1);
    }

    #[test]
    fn service_names_are_prefixed_and_numbered() {
        assert_eq!(service_names::states("hirad", 12), "hirad/states/12");
        assert_eq!(service_names::commands("x", 0), "x/commands/0");
    }
}
