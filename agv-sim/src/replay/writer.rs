//! Replay recording: [`ReplaySink`] (the real-time side) fills preallocated
//! frames and passes them through an `rtrb` ring to a writer thread that
//! encodes them into a `BufWriter`; emptied frames come back through a second
//! ring, so recording allocates nothing after [`ReplaySink::create`].

use super::{
    Dropped, ReplayError, ReplayEvent, ReplayHeader, TAG_END, TAG_EVENT, TAG_FRAME, event_kind,
};
use hr_model::map::CoarseMap;
use rtrb::{Consumer, Producer, RingBuffer};
use shm_types::{AgvState, NONE_ID, state_flags};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// What [`ReplaySink::push_states`] does when every frame is in flight.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnFull {
    /// Count a dropped frame and return at once (real-time loops).
    Drop,
    /// Wait for the writer (offline runs that want every frame).
    Wait,
}

/// Recorder settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecorderConfig {
    /// Frames preallocated (ring capacity).
    pub frames_in_flight: usize,
    /// Events buffered per frame; more are counted as dropped.
    pub events_per_frame: usize,
    /// Behaviour when the ring is full.
    pub on_full: OnFull,
    /// Latency above which a deadline-miss event is recorded (0: never).
    pub deadline_us: u32,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        RecorderConfig {
            frames_in_flight: 64,
            events_per_frame: 256,
            on_full: OnFull::Drop,
            deadline_us: 100_000,
        }
    }
}

/// Why one push was not recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PushError {
    /// Every frame was in flight ([`OnFull::Drop`]); counted.
    Dropped,
    /// Wrong number of states; counted, reported by [`ReplaySink::finish`].
    WrongCount,
    /// The writer thread stopped (I/O error); see [`ReplaySink::finish`].
    WriterGone,
}

/// Totals of a finished recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReplaySummary {
    /// Frames written.
    pub frames: u64,
    /// What was lost.
    pub dropped: Dropped,
    /// Bytes of the file.
    pub bytes: u64,
}

/// One preallocated frame.
struct Frame {
    step: u64,
    latency_us: u32,
    states: Vec<AgvState>,
    events: Vec<ReplayEvent>,
}

/// Counters shared with the writer thread (read once at the end).
#[derive(Default)]
struct Shared {
    dropped_frames: AtomicU64,
    dropped_events: AtomicU64,
}

/// Real-time side of a recording. Drop or [`finish`](ReplaySink::finish) it
/// to complete the file.
pub struct ReplaySink {
    path: PathBuf,
    agents: usize,
    config: RecorderConfig,
    free: Consumer<Box<Frame>>,
    full: Option<Producer<Box<Frame>>>,
    pending: Vec<ReplayEvent>,
    prev_flags: Vec<u16>,
    shared: Arc<Shared>,
    wrong_count: (u64, usize),
    writer: Option<JoinHandle<Result<ReplaySummary, ReplayError>>>,
}

impl ReplaySink {
    /// Creates `path`, writes the header and starts the writer thread.
    pub fn create(
        path: &Path,
        header: ReplayHeader,
        config: RecorderConfig,
    ) -> Result<ReplaySink, ReplayError> {
        let io = |source| ReplayError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut out = BufWriter::with_capacity(1 << 20, File::create(path).map_err(io)?);
        out.write_all(&header.encode()).map_err(io)?;
        let agents = header.agents as usize;
        let slots = config.frames_in_flight.max(1);
        let (mut give, free) = RingBuffer::new(slots);
        let (full, take) = RingBuffer::new(slots);
        for _ in 0..slots {
            let frame = Frame::with_capacity(agents, config.events_per_frame);
            give.push(Box::new(frame))
                .expect("ring sized for every frame");
        }
        let shared = Arc::new(Shared::default());
        let writer = WriterThread {
            path: path.to_path_buf(),
            out,
            header,
            take,
            give,
            shared: shared.clone(),
        };
        let handle = std::thread::Builder::new()
            .name("replay-writer".into())
            .spawn(move || writer.run())
            .map_err(io)?;
        Ok(ReplaySink {
            path: path.to_path_buf(),
            agents,
            pending: Vec::with_capacity(config.events_per_frame),
            prev_flags: vec![0; agents],
            config,
            free,
            full: Some(full),
            shared,
            wrong_count: (0, 0),
            writer: Some(handle),
        })
    }

    /// Recorder for an offline (lockstep) run on `map`: waits for the writer
    /// rather than dropping frames, so the replay is complete.
    pub fn create_offline(
        path: &Path,
        map: &CoarseMap,
        agents: usize,
    ) -> Result<ReplaySink, ReplayError> {
        let config = RecorderConfig {
            on_full: OnFull::Wait,
            ..RecorderConfig::default()
        };
        ReplaySink::create(
            path,
            ReplayHeader::new(map, agents, config.deadline_us),
            config,
        )
    }

    /// Recorder for a real-time loop on `map` with the given deadline:
    /// never blocks, drops (and counts) frames when the writer is behind.
    pub fn create_realtime(
        path: &Path,
        map: &CoarseMap,
        agents: usize,
        deadline_us: u32,
    ) -> Result<ReplaySink, ReplayError> {
        let config = RecorderConfig {
            on_full: OnFull::Drop,
            deadline_us,
            ..RecorderConfig::default()
        };
        ReplaySink::create(path, ReplayHeader::new(map, agents, deadline_us), config)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Queues an event for the next frame; never allocates (counted as
    /// dropped when the buffer is full).
    pub fn push_event(&mut self, ev: ReplayEvent) {
        if self.pending.len() < self.pending.capacity() {
            self.pending.push(ev);
        } else {
            self.shared.dropped_events.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Records the states after HR-step `step` and the controller latency of
    /// that step; adds fault (rising flag) and deadline-miss events.
    pub fn push_states(
        &mut self,
        step: u64,
        latency_us: u64,
        states: &[AgvState],
    ) -> Result<(), PushError> {
        if states.len() != self.agents {
            self.wrong_count = (self.wrong_count.0 + 1, states.len());
            return Err(PushError::WrongCount);
        }
        let latency_us = latency_us.min(u32::MAX as u64) as u32;
        self.derive_events(step, latency_us, states);
        let mut frame = self.take_free_frame()?;
        frame.step = step;
        frame.latency_us = latency_us;
        frame.states.clear();
        frame.states.extend_from_slice(states);
        std::mem::swap(&mut frame.events, &mut self.pending);
        self.pending.clear();
        if let Some(full) = self.full.as_mut() {
            full.push(frame).map_err(|_| PushError::WriterGone)?;
        }
        Ok(())
    }

    /// Completes the file (end record, flush) and returns its totals.
    pub fn finish(mut self) -> Result<ReplaySummary, ReplayError> {
        let summary = self.close()?;
        if self.wrong_count.0 > 0 {
            return Err(ReplayError::AgentCount {
                path: self.path.clone(),
                expected: self.agents as u32,
                got: self.wrong_count.1,
                frames: self.wrong_count.0,
            });
        }
        Ok(summary)
    }

    fn close(&mut self) -> Result<ReplaySummary, ReplayError> {
        self.full.take();
        let Some(handle) = self.writer.take() else {
            return Ok(ReplaySummary::default());
        };
        handle.join().map_err(|_| ReplayError::WriterPanic {
            path: self.path.clone(),
        })?
    }

    fn derive_events(&mut self, step: u64, latency_us: u32, states: &[AgvState]) {
        let deadline = self.config.deadline_us;
        if deadline > 0 && latency_us > deadline {
            self.push_event(ReplayEvent {
                step,
                kind: event_kind::DEADLINE_MISS,
                agv: NONE_ID,
                value: latency_us,
            });
        }
        for (i, s) in states.iter().enumerate() {
            let was = self.prev_flags[i] & state_flags::FAULT != 0;
            if s.has_flag(state_flags::FAULT) && !was {
                self.push_event(ReplayEvent {
                    step,
                    kind: event_kind::FAULT,
                    agv: i as u32,
                    value: s.flags as u32,
                });
            }
            self.prev_flags[i] = s.flags;
        }
    }

    fn take_free_frame(&mut self) -> Result<Box<Frame>, PushError> {
        loop {
            if let Ok(frame) = self.free.pop() {
                return Ok(frame);
            }
            if self.free.is_abandoned() {
                return Err(PushError::WriterGone);
            }
            if self.config.on_full == OnFull::Drop {
                self.shared.dropped_frames.fetch_add(1, Ordering::Relaxed);
                return Err(PushError::Dropped);
            }
            std::thread::sleep(Duration::from_micros(100));
        }
    }
}

impl Drop for ReplaySink {
    fn drop(&mut self) {
        // Errors surface only through `finish`; dropping still completes
        // the file as far as the writer can.
        let _ = self.close();
    }
}

impl Frame {
    fn with_capacity(agents: usize, events: usize) -> Frame {
        Frame {
            step: 0,
            latency_us: 0,
            states: Vec::with_capacity(agents),
            events: Vec::with_capacity(events),
        }
    }
}

/// The writer thread's state.
struct WriterThread {
    path: PathBuf,
    out: BufWriter<File>,
    header: ReplayHeader,
    take: Consumer<Box<Frame>>,
    give: Producer<Box<Frame>>,
    shared: Arc<Shared>,
}

impl WriterThread {
    fn run(mut self) -> Result<ReplaySummary, ReplayError> {
        let mut frames = 0u64;
        let mut buf = Vec::with_capacity(self.header.frame_bytes());
        loop {
            let closed = self.take.is_abandoned();
            let Ok(mut frame) = self.take.pop() else {
                if closed {
                    break;
                }
                std::thread::sleep(Duration::from_micros(500));
                continue;
            };
            buf.clear();
            encode_frame(&self.header, &frame, &mut buf);
            self.write(&buf)?;
            frames += 1;
            frame.events.clear();
            // Cannot fail: there are exactly as many frames as slots.
            let _ = self.give.push(frame);
        }
        self.write_end(frames)
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), ReplayError> {
        self.out.write_all(bytes).map_err(|source| ReplayError::Io {
            path: self.path.clone(),
            source,
        })
    }

    fn write_end(mut self, frames: u64) -> Result<ReplaySummary, ReplayError> {
        let dropped = Dropped {
            frames: self.shared.dropped_frames.load(Ordering::Relaxed),
            events: self.shared.dropped_events.load(Ordering::Relaxed),
        };
        let mut end = vec![TAG_END];
        for v in [frames, dropped.frames, dropped.events] {
            end.extend_from_slice(&v.to_le_bytes());
        }
        self.write(&end)?;
        let io = |source| ReplayError::Io {
            path: self.path.clone(),
            source,
        };
        let file = self.out.into_inner().map_err(|e| io(e.into_error()))?;
        file.sync_data().map_err(io)?;
        let bytes = file.metadata().map_err(io)?.len();
        Ok(ReplaySummary {
            frames,
            dropped,
            bytes,
        })
    }
}

/// Appends the frame's events, then the frame record, to `buf`.
fn encode_frame(h: &ReplayHeader, f: &Frame, buf: &mut Vec<u8>) {
    for e in &f.events {
        buf.push(TAG_EVENT);
        buf.extend_from_slice(&e.step.to_le_bytes());
        buf.push(e.kind);
        buf.extend_from_slice(&e.agv.to_le_bytes());
        buf.extend_from_slice(&e.value.to_le_bytes());
    }
    buf.push(TAG_FRAME);
    buf.extend_from_slice(&f.step.to_le_bytes());
    buf.extend_from_slice(&f.latency_us.to_le_bytes());
    for s in &f.states {
        encode_coord(h.coord_bytes, s.x_cells, buf);
        encode_coord(h.coord_bytes, s.y_cells, buf);
        buf.extend_from_slice(&[s.heading, s.velocity, s.velocity_mode]);
        buf.extend_from_slice(&s.flags.to_le_bytes());
    }
}

/// 2-byte coordinates saturate: a position that far off a map whose cell
/// range fits half an `i16` is garbage the monitor reports anyway.
fn encode_coord(bytes: u8, v: i32, buf: &mut Vec<u8>) {
    if bytes == 2 {
        let v = v.clamp(i16::MIN as i32, i16::MAX as i32) as i16;
        buf.extend_from_slice(&v.to_le_bytes());
    } else {
        buf.extend_from_slice(&v.to_le_bytes());
    }
}
