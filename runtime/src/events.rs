//! The events the real-time loop hands to the telemetry thread: small
//! `Copy` values, so pushing one into the `rtrb` ring never allocates.

use hr_model::validate::StateError;
use shm_types::link::FrameFault;

/// Why a driver was declared lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LossReason {
    /// iceoryx2 reported its node dead.
    DeadNode,
    /// It did not report within the driver timeout.
    Timeout,
    /// Its commands could not be published or its wake-up not raised.
    Publish,
    /// At start-up its step was too far from the fleet's.
    StepWindow,
}

/// One telemetry event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// A control step was published.
    Step {
        /// HR-step.
        step: u64,
        /// The step's window, ns: from the newest state frame's publish
        /// (lockstep; the tick on a wall clock) to the last command sent.
        latency_ns: u64,
        /// `Controller::step` alone, ns.
        control_ns: u64,
        /// Lockstep: commands of the previous step sent -> last state
        /// frame of this step received, ns (0 when not measured).
        round_trip_ns: u64,
        /// The previous step's whole loop as the slowest driver saw it:
        /// its window opened -> its commands received there, ns (0 when
        /// unknown).
        loop_ns: u64,
        /// AGVs moving after the step.
        moving: u32,
        /// AGVs given to the macro policy in the step.
        inferences: u32,
        /// Of those, rows that ran the network.
        network_rows: u32,
    },
    /// A step's latency exceeded the deadline.
    DeadlineMiss {
        /// HR-step.
        step: u64,
        /// Its latency, ns.
        latency_ns: u64,
    },
    /// A frame or one element of it was rejected.
    Frame {
        /// Controller step.
        step: u64,
        /// Publishing driver.
        driver: u32,
        /// AGV slot concerned, or [`NONE_ID`] for the whole frame.
        agv: u32,
        /// What was wrong.
        fault: FrameFault,
    },
    /// The decision core rejected a state.
    State {
        /// Controller step.
        step: u64,
        /// Owning driver.
        driver: u32,
        /// AGV and field.
        error: StateError,
    },
    /// A driver was declared lost; its AGVs are held as obstacles.
    DriverLost {
        /// Controller step.
        step: u64,
        /// The driver.
        driver: u32,
        /// Why.
        reason: LossReason,
    },
    /// A driver (re)joined.
    DriverJoined {
        /// Controller step.
        step: u64,
        /// The driver.
        driver: u32,
    },
    /// A live driver repeated the frame it last delivered (a duplicated
    /// sample or a heartbeat); ignored.
    Repeat {
        /// Controller step.
        step: u64,
        /// The driver.
        driver: u32,
    },
    /// Lockstep: a driver repeated its previous frame, so it never got the
    /// commands for `step`; they were published again.
    Retransmit {
        /// The step of the commands.
        step: u64,
        /// The driver.
        driver: u32,
        /// False when publishing failed.
        sent: bool,
    },
    /// Wall clock: a live driver had no fresh frame at the tick.
    Stale {
        /// Controller step.
        step: u64,
        /// The driver.
        driver: u32,
    },
    /// Last event of a run (the drops are in the counters).
    End,
}
