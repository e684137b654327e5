//! Validation of incoming state frames, before anything reaches the
//! decision core: protocol version, driver id and element count of the
//! header; per element the AGV id (must belong to the publishing driver, in
//! order) and the step (must equal the header's). Field-level checks of
//! position, velocity and mode are the HR model's
//! (`hr_model::validate`). Everything here is allocation-free.

use crate::{AgvState, FrameHeader, PROTOCOL_VERSION};
use std::ops::Range;

/// Largest HR-step a frame may carry: 2^48 steps are 89,000 years at
/// 10 ms, so an honest fleet never gets near it, and step arithmetic
/// (`step + latency + 1`) on an accepted step cannot overflow.
pub const MAX_STEP: u64 = 1 << 48;

/// What is wrong with a frame or one of its elements.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameFault {
    /// Header `protocol_version` differs from [`PROTOCOL_VERSION`].
    #[error("header field protocol_version: {got}, expected {PROTOCOL_VERSION}")]
    Version {
        /// In the header.
        got: u32,
    },
    /// Header `driver_id` is not the driver of the service.
    #[error("header field driver_id: {got}, expected {want}")]
    DriverId {
        /// In the header.
        got: u32,
        /// The service's driver.
        want: u32,
    },
    /// Header `count` or the slice length is not the driver's AGV count.
    #[error("header field count: {got} (slice length {len}), expected {want}")]
    Count {
        /// In the header.
        got: u32,
        /// Elements in the slice.
        len: usize,
        /// AGVs of the driver.
        want: usize,
    },
    /// Element `agv_id` is not the AGV of that slot.
    #[error("field agv_id: {got}, expected {want} (owned by this driver)")]
    AgvId {
        /// In the element.
        got: u32,
        /// The slot's AGV.
        want: u32,
    },
    /// Element `step` differs from the header's.
    #[error("field step: {got}, header says {want}")]
    ElementStep {
        /// In the element.
        got: u64,
        /// In the header.
        want: u64,
    },
    /// Header `step` is not larger than the last accepted one.
    #[error("header field step: {got} is not after the last accepted step {last}")]
    StepNotIncreasing {
        /// In the header.
        got: u64,
        /// Last accepted.
        last: u64,
    },
    /// Header `step` is ahead of the controller.
    #[error("header field step: {got} is ahead of the controller's step {want}")]
    StepAhead {
        /// In the header.
        got: u64,
        /// The controller's expected step.
        want: u64,
    },
    /// Header `step` is not the lockstep step being collected.
    #[error("header field step: {got}, lockstep expects {want}")]
    StepUnexpected {
        /// In the header.
        got: u64,
        /// Expected.
        want: u64,
    },
    /// Header `step` is beyond [`MAX_STEP`].
    #[error("header field step: {got} is beyond the largest HR-step {MAX_STEP}")]
    StepOutOfRange {
        /// In the header.
        got: u64,
    },
    /// At start-up, header `step` is too far from the steps the other
    /// drivers report to be the fleet's.
    #[error(
        "header field step: {got} is more than {window} HR-steps from the fleet's step {fleet}"
    )]
    StepOutOfWindow {
        /// In the header.
        got: u64,
        /// The step the other drivers agree on.
        fleet: u64,
        /// The allowed distance.
        window: u64,
    },
    /// The subscriber failed to receive.
    #[error("receive failed")]
    Receive,
}

impl FrameFault {
    /// Number of fault kinds (see [`FrameFault::kind`]).
    pub const KINDS: usize = 11;
    /// Names of the kinds, by [`FrameFault::kind`]: the field at fault.
    pub const KIND_NAMES: [&'static str; FrameFault::KINDS] = [
        "protocol_version",
        "driver_id",
        "count",
        "agv_id",
        "element_step",
        "step_not_increasing",
        "step_ahead",
        "step_unexpected",
        "step_out_of_range",
        "step_out_of_window",
        "receive",
    ];

    /// Dense index of the fault's kind, for counters.
    pub fn kind(&self) -> usize {
        match self {
            FrameFault::Version { .. } => 0,
            FrameFault::DriverId { .. } => 1,
            FrameFault::Count { .. } => 2,
            FrameFault::AgvId { .. } => 3,
            FrameFault::ElementStep { .. } => 4,
            FrameFault::StepNotIncreasing { .. } => 5,
            FrameFault::StepAhead { .. } => 6,
            FrameFault::StepUnexpected { .. } => 7,
            FrameFault::StepOutOfRange { .. } => 8,
            FrameFault::StepOutOfWindow { .. } => 9,
            FrameFault::Receive => 10,
        }
    }
}

/// Checks a frame's header against the driver's AGV range. Step rules are
/// the loop's (they depend on the clock and on the driver's status).
pub fn check_header(
    header: &FrameHeader,
    len: usize,
    driver: u32,
    range: &Range<usize>,
) -> Result<(), FrameFault> {
    if header.protocol_version != PROTOCOL_VERSION {
        return Err(FrameFault::Version {
            got: header.protocol_version,
        });
    }
    if header.driver_id != driver {
        return Err(FrameFault::DriverId {
            got: header.driver_id,
            want: driver,
        });
    }
    if header.count as usize != range.len() || len != range.len() {
        return Err(FrameFault::Count {
            got: header.count,
            len,
            want: range.len(),
        });
    }
    if header.step > MAX_STEP {
        return Err(FrameFault::StepOutOfRange { got: header.step });
    }
    Ok(())
}

/// Checks element `k` of a frame whose header passed [`check_header`].
pub fn check_element(
    s: &AgvState,
    k: usize,
    header: &FrameHeader,
    range: &Range<usize>,
) -> Result<(), FrameFault> {
    let want = (range.start + k) as u32;
    if s.agv_id != want {
        return Err(FrameFault::AgvId {
            got: s.agv_id,
            want,
        });
    }
    if s.step != header.step {
        return Err(FrameFault::ElementStep {
            got: s.step,
            want: header.step,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(driver: u32, step: u64, count: u32) -> FrameHeader {
        FrameHeader {
            protocol_version: PROTOCOL_VERSION,
            driver_id: driver,
            step,
            count,
            reserved: 0,
            sent_ns: 0,
            peer_ns: 0,
        }
    }

    #[test]
    fn header_checks_name_the_field() {
        let r = 4..7;
        assert_eq!(check_header(&header(1, 0, 3), 3, 1, &r), Ok(()));
        let mut h = header(1, 0, 3);
        h.protocol_version = 99;
        assert_eq!(
            check_header(&h, 3, 1, &r),
            Err(FrameFault::Version { got: 99 })
        );
        assert_eq!(
            check_header(&header(2, 0, 3), 3, 1, &r),
            Err(FrameFault::DriverId { got: 2, want: 1 })
        );
        assert_eq!(
            check_header(&header(1, 0, 3), 2, 1, &r),
            Err(FrameFault::Count {
                got: 3,
                len: 2,
                want: 3
            })
        );
        let e = check_header(&header(1, 0, 9), 9, 1, &r).unwrap_err();
        assert!(e.to_string().contains("count"), "{e}");
        assert_eq!(
            check_header(&header(1, u64::MAX, 3), 3, 1, &r),
            Err(FrameFault::StepOutOfRange { got: u64::MAX })
        );
        assert_eq!(check_header(&header(1, MAX_STEP, 3), 3, 1, &r), Ok(()));
    }

    #[test]
    fn element_checks_id_ownership_and_step() {
        let r = 4..7;
        let h = header(1, 12, 3);
        let ok = AgvState {
            agv_id: 5,
            step: 12,
            ..Default::default()
        };
        assert_eq!(check_element(&ok, 1, &h, &r), Ok(()));
        let foreign = AgvState { agv_id: 0, ..ok };
        assert_eq!(
            check_element(&foreign, 1, &h, &r),
            Err(FrameFault::AgvId { got: 0, want: 5 })
        );
        let stale = AgvState { step: 11, ..ok };
        assert_eq!(
            check_element(&stale, 1, &h, &r),
            Err(FrameFault::ElementStep { got: 11, want: 12 })
        );
    }
}
