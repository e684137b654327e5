//! Replay reading with full validation: magic, version, header ranges, every
//! record's tag and fields, step order, and the end record's counts. Errors
//! name the file and the byte offset; nothing here panics on bad input.

use super::{
    Dropped, HEADER_BYTES, MAGIC, MAX_AGENTS, MAX_GRIDS, ReplayError, ReplayEvent, ReplayHeader,
    TAG_END, TAG_EVENT, TAG_FRAME, VERSION, event_kind,
};
use shm_types::{MAX_VELOCITY, velocity_mode};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

/// Step and controller latency of one recorded frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameMeta {
    /// HR-step.
    pub step: u64,
    /// Controller latency of that step, µs.
    pub latency_us: u32,
}

/// One AGV in one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AgvSample {
    /// x in HR-cells.
    pub x: i32,
    /// y in HR-cells.
    pub y: i32,
    /// Heading code.
    pub heading: u8,
    /// Cells per HR-step.
    pub velocity: u8,
    /// Velocity-mode code.
    pub mode: u8,
    /// State flags.
    pub flags: u16,
}

/// A validated replay in memory; AGV samples kept for every `stride`-th frame.
#[derive(Debug, Clone)]
pub struct Replay {
    /// Map and fleet.
    pub header: ReplayHeader,
    /// Every frame's step and latency.
    pub frames: Vec<FrameMeta>,
    /// Every event.
    pub events: Vec<ReplayEvent>,
    /// Samples are kept for frames `0, stride, 2 stride, ...`.
    pub stride: usize,
    /// What the recorder lost.
    pub dropped: Dropped,
    samples: Vec<AgvSample>,
}

impl Replay {
    /// Reads and validates `path`, keeping every frame.
    pub fn read(path: &Path) -> Result<Replay, ReplayError> {
        Replay::read_strided(path, 1)
    }

    /// Reads and validates `path`, keeping AGV samples of every `stride`-th
    /// frame (all frames are still validated; latency is kept for all).
    pub fn read_strided(path: &Path, stride: usize) -> Result<Replay, ReplayError> {
        let mut input = Input::open(path)?;
        let header = input.header()?;
        let mut replay = Replay {
            header,
            frames: Vec::new(),
            events: Vec::new(),
            stride: stride.max(1),
            dropped: Dropped::default(),
            samples: Vec::new(),
        };
        replay.read_records(&mut input)?;
        Ok(replay)
    }

    /// Header and an estimate of the frame count from the file size (for
    /// choosing a stride before reading).
    pub fn probe(path: &Path) -> Result<(ReplayHeader, u64), ReplayError> {
        let mut input = Input::open(path)?;
        let header = input.header()?;
        let frames = input.len.saturating_sub(input.off) / header.frame_bytes() as u64;
        Ok((header, frames))
    }

    /// Frames whose samples were kept.
    pub fn kept_frames(&self) -> usize {
        self.samples.len() / (self.header.agents as usize).max(1)
    }

    /// Frame meta and AGV samples of kept frame `k` (frame `k * stride`).
    pub fn kept(&self, k: usize) -> Option<(FrameMeta, &[AgvSample])> {
        let n = self.header.agents as usize;
        let meta = *self.frames.get(k * self.stride)?;
        let samples = self.samples.get(k * n..(k + 1) * n)?;
        Some((meta, samples))
    }

    fn read_records(&mut self, input: &mut Input) -> Result<(), ReplayError> {
        loop {
            let at = input.off;
            match input.u8("record tag (no end record: the recorder did not finish)")? {
                TAG_FRAME => self.read_frame(input, at)?,
                TAG_EVENT => self.read_event(input, at)?,
                TAG_END => return self.read_end(input, at),
                t => return Err(input.corrupt(at, format!("unknown record tag {t:#04x}"))),
            }
        }
    }

    fn read_frame(&mut self, input: &mut Input, at: u64) -> Result<(), ReplayError> {
        let index = self.frames.len();
        let need = self.header.frame_bytes() - 1;
        let what = format!("frame {index} (record at byte {at}) needs {need} bytes");
        let mut buf = vec![0u8; need];
        input.fill(&mut buf, &what)?;
        let step = u64::from_le_bytes(buf[0..8].try_into().expect("8 bytes"));
        let latency_us = u32::from_le_bytes(buf[8..12].try_into().expect("4 bytes"));
        if let Some(prev) = self.frames.last()
            && step <= prev.step
        {
            let msg = format!("frame {index} has step {step} after step {}", prev.step);
            return Err(input.corrupt(at + 1, msg));
        }
        let keep = index.is_multiple_of(self.stride);
        let body_at = at + 13;
        self.read_samples(&buf[12..], keep, body_at, input)?;
        self.frames.push(FrameMeta { step, latency_us });
        Ok(())
    }

    fn read_samples(
        &mut self,
        body: &[u8],
        keep: bool,
        at: u64,
        input: &Input,
    ) -> Result<(), ReplayError> {
        let size = self.header.agent_bytes();
        let cb = self.header.coord_bytes as usize;
        for (i, rec) in body.chunks_exact(size).enumerate() {
            let s = AgvSample {
                x: decode_coord(&rec[..cb]),
                y: decode_coord(&rec[cb..2 * cb]),
                heading: rec[2 * cb],
                velocity: rec[2 * cb + 1],
                mode: rec[2 * cb + 2],
                flags: u16::from_le_bytes([rec[2 * cb + 3], rec[2 * cb + 4]]),
            };
            if let Some(why) = invalid_sample(&s) {
                let off = at + (i * size) as u64;
                return Err(input.corrupt(off, format!("AGV {i}: {why}")));
            }
            if keep {
                self.samples.push(s);
            }
        }
        Ok(())
    }

    fn read_event(&mut self, input: &mut Input, at: u64) -> Result<(), ReplayError> {
        let what = format!("event (record at byte {at})");
        let step = input.u64(&what)?;
        let kind = input.u8(&what)?;
        let agv = input.u32(&what)?;
        let value = input.u32(&what)?;
        if kind == 0 || kind > event_kind::LAST {
            return Err(input.corrupt(at + 9, format!("unknown event kind {kind}")));
        }
        self.events.push(ReplayEvent {
            step,
            kind,
            agv,
            value,
        });
        Ok(())
    }

    fn read_end(&mut self, input: &mut Input, at: u64) -> Result<(), ReplayError> {
        let frames = input.u64("end record")?;
        self.dropped = Dropped {
            frames: input.u64("end record")?,
            events: input.u64("end record")?,
        };
        if frames != self.frames.len() as u64 {
            let msg = format!(
                "end record counts {frames} frames, file holds {}",
                self.frames.len()
            );
            return Err(input.corrupt(at + 1, msg));
        }
        if input.off != input.len {
            let msg = format!("{} bytes after the end record", input.len - input.off);
            return Err(input.corrupt(input.off, msg));
        }
        Ok(())
    }
}

/// Why a sample is impossible, if it is.
fn invalid_sample(s: &AgvSample) -> Option<String> {
    if s.heading > 3 {
        return Some(format!("heading code {}", s.heading));
    }
    if s.velocity > MAX_VELOCITY {
        return Some(format!("velocity {} above {MAX_VELOCITY}", s.velocity));
    }
    if s.mode > velocity_mode::BRAKE {
        return Some(format!("velocity mode code {}", s.mode));
    }
    None
}

fn decode_coord(b: &[u8]) -> i32 {
    match b.len() {
        2 => i16::from_le_bytes([b[0], b[1]]) as i32,
        _ => i32::from_le_bytes([b[0], b[1], b[2], b[3]]),
    }
}

/// A file with a byte offset, for error messages.
struct Input {
    path: PathBuf,
    r: BufReader<File>,
    off: u64,
    len: u64,
}

impl Input {
    fn open(path: &Path) -> Result<Input, ReplayError> {
        let io = |source| ReplayError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        Ok(Input {
            path: path.to_path_buf(),
            r: BufReader::with_capacity(1 << 20, file),
            off: 0,
            len,
        })
    }

    fn header(&mut self) -> Result<ReplayHeader, ReplayError> {
        let mut fixed = [0u8; HEADER_BYTES];
        self.fill(&mut fixed, "header")?;
        if fixed[..8] != MAGIC {
            return Err(self.corrupt(0, "not a HiRAD replay (bad magic)".into()));
        }
        let version = u16::from_le_bytes([fixed[8], fixed[9]]);
        if version != VERSION {
            let msg = format!("format version {version}, this build reads {VERSION}");
            return Err(self.corrupt(8, msg));
        }
        let word = |i: usize| u32::from_le_bytes(fixed[i..i + 4].try_into().expect("4 bytes"));
        let (coord_bytes, width, height) = (fixed[10], word(12), word(16));
        let (agents, deadline_us) = (word(20), word(24));
        self.check_header(coord_bytes, width, height, agents)?;
        let grids = (width as u64 * height as u64) as usize;
        let mut bits = vec![0u8; grids.div_ceil(8)];
        self.fill(&mut bits, "obstacle bitmap")?;
        let blocked = (0..grids)
            .map(|g| bits[g / 8] >> (g % 8) & 1 == 1)
            .collect();
        Ok(ReplayHeader {
            width,
            height,
            blocked,
            agents,
            deadline_us,
            coord_bytes,
        })
    }

    fn check_header(&self, cb: u8, w: u32, h: u32, agents: u32) -> Result<(), ReplayError> {
        if cb != 2 && cb != 4 {
            return Err(self.corrupt(10, format!("coordinate width {cb} (expected 2 or 4)")));
        }
        let grids = w as u64 * h as u64;
        if w == 0 || h == 0 || grids > MAX_GRIDS {
            return Err(self.corrupt(12, format!("map size {w} x {h}")));
        }
        if agents > MAX_AGENTS {
            return Err(self.corrupt(20, format!("AGV count {agents}")));
        }
        Ok(())
    }

    fn fill(&mut self, buf: &mut [u8], what: &str) -> Result<(), ReplayError> {
        let left = self.len.saturating_sub(self.off);
        if (buf.len() as u64) > left {
            return Err(ReplayError::Truncated {
                path: self.path.clone(),
                offset: self.len,
                what: format!("{what}: {} bytes wanted, {left} left", buf.len()),
            });
        }
        self.r.read_exact(buf).map_err(|source| ReplayError::Io {
            path: self.path.clone(),
            source,
        })?;
        self.off += buf.len() as u64;
        Ok(())
    }

    fn u8(&mut self, what: &str) -> Result<u8, ReplayError> {
        let mut b = [0u8; 1];
        self.fill(&mut b, what)?;
        Ok(b[0])
    }
    fn u32(&mut self, what: &str) -> Result<u32, ReplayError> {
        let mut b = [0u8; 4];
        self.fill(&mut b, what)?;
        Ok(u32::from_le_bytes(b))
    }
    fn u64(&mut self, what: &str) -> Result<u64, ReplayError> {
        let mut b = [0u8; 8];
        self.fill(&mut b, what)?;
        Ok(u64::from_le_bytes(b))
    }

    fn corrupt(&self, offset: u64, what: String) -> ReplayError {
        ReplayError::Corrupt {
            path: self.path.clone(),
            offset,
            what,
        }
    }
}
