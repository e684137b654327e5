//! Compact binary replays of a run (issue 7): the map, then per HR-step the
//! controller latency and every AGV's position, heading, velocity, velocity
//! mode and flags, plus events (task done, fault, deadline miss).
//!
//! Recording never blocks the real-time side in [`OnFull::Drop`] mode: the
//! caller copies states into preallocated frames that travel to a writer
//! thread through `rtrb` ring buffers; the writer does the file I/O and
//! hands the frame back. [`Replay::read`] validates a file and names the
//! byte offset of any truncation or corruption.
//!
//! File layout (little endian):
//!
//! | bytes | field |
//! |---|---|
//! | 8 | magic `HIRADRP\0` |
//! | 2 | version (1) |
//! | 1 | coordinate width in bytes (2 or 4) |
//! | 1 | reserved (0) |
//! | 4 + 4 | map width, height in grids |
//! | 4 | AGV count n |
//! | 4 | deadline in µs (latency above it is a deadline miss; 0 = none) |
//! | ceil(w h / 8) | obstacle bitmap, bit g (LSB first) = grid `row*w+col` blocked |
//!
//! then records, each starting with a tag byte: `1` frame (step u64, latency
//! µs u32, n x (x, y, heading u8, velocity u8, mode u8, flags u16)), `2`
//! event (step u64, kind u8, agv u32, value u32), and a final `0xFF` end
//! record (frames u64, dropped frames u64, dropped events u64).

mod reader;
mod writer;

pub use reader::{AgvSample, FrameMeta, Replay};
pub use writer::{OnFull, PushError, RecorderConfig, ReplaySink, ReplaySummary};

use hr_model::map::CoarseMap;
use std::path::PathBuf;

/// First bytes of every replay file.
pub const MAGIC: [u8; 8] = *b"HIRADRP\0";
/// Format version written and accepted.
pub const VERSION: u16 = 1;
/// Tag of a frame record.
const TAG_FRAME: u8 = 1;
/// Tag of an event record.
const TAG_EVENT: u8 = 2;
/// Tag of the end record.
const TAG_END: u8 = 0xFF;
/// Bytes of the fixed header before the obstacle bitmap.
const HEADER_BYTES: usize = 28;
/// Largest map (grids) a reader accepts, against absurd allocations.
const MAX_GRIDS: u64 = 1 << 26;
/// Largest fleet a reader accepts.
const MAX_AGENTS: u32 = 1 << 20;

/// Event kinds.
pub mod event_kind {
    /// An AGV finished a task; `value` is the task id.
    pub const TASK_DONE: u8 = 1;
    /// An AGV's fault flag went up; `value` is its flags.
    pub const FAULT: u8 = 2;
    /// The controller step exceeded the deadline; `value` is the latency in
    /// µs, `agv` is [`shm_types::NONE_ID`].
    pub const DEADLINE_MISS: u8 = 3;
    /// Highest known kind.
    pub(crate) const LAST: u8 = DEADLINE_MISS;
}

/// One event of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReplayEvent {
    /// HR-step it happened at.
    pub step: u64,
    /// An [`event_kind`] code.
    pub kind: u8,
    /// AGV concerned, or [`shm_types::NONE_ID`].
    pub agv: u32,
    /// Kind-specific value (task id, flags, latency).
    pub value: u32,
}

/// What a recording lost, as its end record counts it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Dropped {
    /// Frames dropped because the ring was full.
    pub frames: u64,
    /// Events dropped because a frame's event buffer was full.
    pub events: u64,
}

/// The static part of a replay: map and fleet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReplayHeader {
    /// Map width in grids.
    pub width: u32,
    /// Map height in grids.
    pub height: u32,
    /// Blocked flag per grid, `row * width + col`.
    pub blocked: Vec<bool>,
    /// Fleet size.
    pub agents: u32,
    /// Deadline in µs (0: none).
    pub deadline_us: u32,
    /// 2 or 4: bytes per stored coordinate.
    pub coord_bytes: u8,
}

impl ReplayHeader {
    /// Header for `agents` AGVs on `map`; coordinates take 2 bytes when the
    /// map's cell range fits an `i16` with room to spare.
    pub fn new(map: &CoarseMap, agents: usize, deadline_us: u32) -> ReplayHeader {
        let hr = map.hr();
        let fits = hr.width_cells().max(hr.height_cells()) <= i16::MAX as i32 / 2;
        ReplayHeader {
            width: map.width(),
            height: map.height(),
            blocked: map.blocked_mask().to_vec(),
            agents: agents as u32,
            deadline_us,
            coord_bytes: if fits { 2 } else { 4 },
        }
    }

    /// Bytes of one AGV sample in a frame record.
    pub fn agent_bytes(&self) -> usize {
        2 * self.coord_bytes as usize + 5
    }

    /// Bytes of one frame record, tag included.
    pub fn frame_bytes(&self) -> usize {
        1 + 8 + 4 + self.agents as usize * self.agent_bytes()
    }

    /// Encodes the header and bitmap.
    fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(HEADER_BYTES + self.blocked.len() / 8 + 1);
        b.extend_from_slice(&MAGIC);
        b.extend_from_slice(&VERSION.to_le_bytes());
        b.push(self.coord_bytes);
        b.push(0);
        for v in [self.width, self.height, self.agents, self.deadline_us] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        let mut bits = vec![0u8; self.blocked.len().div_ceil(8)];
        for (g, _) in self.blocked.iter().enumerate().filter(|(_, b)| **b) {
            bits[g / 8] |= 1 << (g % 8);
        }
        b.extend_from_slice(&bits);
        b
    }
}

/// Errors reading or writing a replay; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// Opening, reading or writing failed.
    #[error("replay {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file ends inside a record or before the end record.
    #[error("replay {path}: truncated at byte {offset}: {what}")]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Offset where data ran out.
        offset: u64,
        /// What was being read.
        what: String,
    },
    /// A field holds a value the format does not allow.
    #[error("replay {path}: corrupt at byte {offset}: {what}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// Offset of the bad field.
        offset: u64,
        /// What is wrong.
        what: String,
    },
    /// States pushed with a different fleet size than the header's.
    #[error("replay {path}: {frames} frame(s) had {got} states for a fleet of {expected}")]
    AgentCount {
        /// The file.
        path: PathBuf,
        /// Fleet size of the header.
        expected: u32,
        /// States of the last bad push.
        got: usize,
        /// Frames rejected.
        frames: u64,
    },
    /// The writer thread panicked.
    #[error("replay {path}: writer thread panicked")]
    WriterPanic {
        /// The file.
        path: PathBuf,
    },
}

#[cfg(test)]
mod tests;
