//! Task journal of `agv-sim control --ledger FILE`: the task source's
//! ledger as an append-only file of events, so that a killed controller
//! process can be restarted without losing or duplicating a task.
//!
//! # Format
//! One event per line, each ending in ` *` and the CRC-32 (8 hex digits)
//! of the text before it:
//!
//! ```text
//! hirad-task-journal v1 agents=30 seed=1 workload=lifelong tasks=1000000 map=warehouse-a:g1 *1a2b3c4d
//! I <step> <agv> <task> <pickup|-> <goal> *...    task issued to (and assigned to) AGV
//! P <step> <agv> <task> <grid> *...               pick-up leg reached
//! C <step> <agv> <task> <grid> *...               task completed
//! ```
//!
//! # Replay
//! A task source only changes state in `assign` (returning a task) and in
//! `arrive` (returning `PickedUp` or `Completed`); the journal records
//! exactly those calls, in call order, with their arguments. Replaying
//! them through the same calls on a freshly built source of the same
//! scenario (the header must match) re-executes the source
//! deterministically: the seeded stream draws the same stations (it
//! depends only on the RNG and the busy stations, both rebuilt), so the
//! next task id, every AGV's in-progress task and leg, and the completed
//! set come back exactly. Every replayed call is checked against the line
//! (same task, same stations, same arrival kind): a journal of another
//! scenario or a garbled line is an error naming `file:line`.
//!
//! Bad input: a final line without its newline is a write torn by the
//! crash: it is discarded (and cut off the file before appending), the
//! intact prefix is recovered. Any complete line that does not parse, fails
//! its checksum or contradicts the replay is an error naming `file:line`;
//! nothing is guessed.
//!
//! # Why a lost tail neither loses nor duplicates a task
//! The journal is always a prefix of the event sequence (events are
//! written in order; after a full ring every later event is dropped too,
//! see below), so replay yields the source exactly as it was at some
//! earlier step, while the vehicles may be further on. Whatever the tail
//! held:
//! - *Lost completion* (`C`): the journal still has the task in progress on
//!   that AGV with the goal as target. The restarted controller sends the
//!   AGV to that goal; it is standing there (or, if it already set off for
//!   its next task, returns), arrives and completes the task, which is
//!   journaled then: completed once.
//! - *Lost pick-up* (`P`): the AGV is sent back to the pick-up, reaches it
//!   (journaled now), then goes on to the goal. Nothing completes twice.
//! - *Lost issue* (`I`): the task id was never journaled, so it was never
//!   completed in the journal either (its `C` would come later). The
//!   replayed stream's next id is that same id; the restarted controller
//!   hands it to whichever free AGV asks first. Reissuing it is safe: it
//!   is issued once in the journal, and the AGV that had it in the lost
//!   tail is free in the journal and simply gets a task.
//!
//! In every case the journal's ledger stays exact (each id issued once,
//! completed at most once, `issued == completed + in_progress`); the cost of
//! a lost tail is repeated travel, never a lost or double-counted task.
//!
//! # Writing
//! The hook runs in the loop thread: it only pushes fixed-size events into
//! a preallocated `rtrb` ring ([`JournalWriter::push`], wait-free, no
//! allocation, no syscall). A writer thread formats and appends them,
//! hands every drained batch to the OS with one `write` (enough to survive
//! a SIGKILL of the process) and `fdatasync`s at least every
//! [`FSYNC_EVERY_EVENTS`] events or [`FSYNC_EVERY`] (enough to survive a
//! machine crash with at most that much lost tail). If the ring is full the
//! event is not written and neither is any later one (the journal stays a
//! prefix, so the argument above still holds); the count is reported as
//! `journal_events_dropped` and the writer warns on stderr. A write error
//! likewise ends journaling and is reported; the fleet keeps running.

use crate::tasks::{Arrival, Task, TaskSource};
use hr_model::map::GridId;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// First word of the header line.
const MAGIC: &str = "hirad-task-journal";
/// Format version written and accepted.
const VERSION: &str = "v1";
/// The writer fsyncs at least every this many events...
pub const FSYNC_EVERY_EVENTS: u64 = 256;
/// ...and at least this often while events are pending.
pub const FSYNC_EVERY: Duration = Duration::from_millis(100);
/// Events the ring holds (a few per HR-step are usual).
pub const RING_CAPACITY: usize = 1 << 15;
/// How long the writer sleeps when the ring is empty.
const IDLE_SLEEP: Duration = Duration::from_millis(1);

/// One journaled change of the task source.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JournalEvent {
    /// `assign(agv, step)` returned `task`.
    Issued {
        /// HR-step.
        step: u64,
        /// The AGV.
        agv: u32,
        /// The task.
        task: Task,
    },
    /// `arrive(agv, grid, step)` returned `PickedUp(task)`.
    PickedUp {
        /// HR-step.
        step: u64,
        /// The AGV.
        agv: u32,
        /// Task id.
        task: u32,
        /// The pick-up grid.
        grid: GridId,
    },
    /// `arrive(agv, grid, step)` returned `Completed(task)`.
    Completed {
        /// HR-step.
        step: u64,
        /// The AGV.
        agv: u32,
        /// Task id.
        task: u32,
        /// The goal grid.
        grid: GridId,
    },
}

impl JournalEvent {
    /// The event for an arrival that changed the source, if any.
    pub fn of_arrival(arrival: Arrival, agv: u32, grid: GridId, step: u64) -> Option<JournalEvent> {
        match arrival {
            Arrival::PickedUp(t) => Some(JournalEvent::PickedUp {
                step,
                agv,
                task: t.id,
                grid,
            }),
            Arrival::Completed(t) => Some(JournalEvent::Completed {
                step,
                agv,
                task: t.id,
                grid,
            }),
            Arrival::NotTarget | Arrival::Idle => None,
        }
    }

    fn body(&self) -> String {
        match *self {
            JournalEvent::Issued { step, agv, task } => {
                let pickup = task.pickup.map_or("-".to_string(), |p| p.to_string());
                format!("I {step} {agv} {} {pickup} {}", task.id, task.goal)
            }
            JournalEvent::PickedUp {
                step,
                agv,
                task,
                grid,
            } => format!("P {step} {agv} {task} {grid}"),
            JournalEvent::Completed {
                step,
                agv,
                task,
                grid,
            } => format!("C {step} {agv} {task} {grid}"),
        }
    }

    fn parse(body: &str) -> Result<JournalEvent, String> {
        let f: Vec<&str> = body.split(' ').collect();
        let num = |i: usize, what: &str| -> Result<u64, String> {
            f.get(i)
                .ok_or_else(|| format!("missing {what}"))?
                .parse::<u64>()
                .map_err(|_| format!("bad {what} {:?}", f[i]))
        };
        let small = |i: usize, what: &str| -> Result<u32, String> {
            u32::try_from(num(i, what)?).map_err(|_| format!("{what} out of range"))
        };
        let want = |n: usize| -> Result<(), String> {
            if f.len() == n {
                Ok(())
            } else {
                Err(format!("{} fields, expected {n}", f.len()))
            }
        };
        let (step, agv) = (num(1, "step")?, small(2, "AGV id")?);
        match f[0] {
            "I" => {
                want(6)?;
                let pickup = match f[4] {
                    "-" => None,
                    _ => Some(small(4, "pick-up grid")?),
                };
                let task = Task {
                    id: small(3, "task id")?,
                    pickup,
                    goal: small(5, "goal grid")?,
                };
                Ok(JournalEvent::Issued { step, agv, task })
            }
            "P" | "C" => {
                want(5)?;
                let (task, grid) = (small(3, "task id")?, small(4, "grid")?);
                Ok(if f[0] == "P" {
                    JournalEvent::PickedUp {
                        step,
                        agv,
                        task,
                        grid,
                    }
                } else {
                    JournalEvent::Completed {
                        step,
                        agv,
                        task,
                        grid,
                    }
                })
            }
            other => Err(format!("unknown event kind {other:?}")),
        }
    }
}

/// What a journal was written for; a replay must match it exactly.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JournalHeader {
    /// Fleet size.
    pub agents: usize,
    /// Scenario seed.
    pub seed: u64,
    /// `lifelong` or `one-shot`.
    pub workload: String,
    /// Tasks in the lifelong stream.
    pub tasks: u32,
    /// Map spec as given on the command line.
    pub map: String,
}

impl JournalHeader {
    fn body(&self) -> String {
        format!(
            "{MAGIC} {VERSION} agents={} seed={} workload={} tasks={} map={}",
            self.agents, self.seed, self.workload, self.tasks, self.map
        )
    }

    fn parse(body: &str) -> Result<JournalHeader, String> {
        let rest = body
            .strip_prefix(MAGIC)
            .and_then(|r| r.strip_prefix(' '))
            .ok_or_else(|| format!("not a task journal (no {MAGIC:?} header)"))?;
        let rest = rest
            .strip_prefix(VERSION)
            .and_then(|r| r.strip_prefix(' '))
            .ok_or_else(|| format!("unsupported journal version (want {VERSION})"))?;
        let (fields, map) = rest
            .split_once(" map=")
            .ok_or_else(|| "header lacks map=".to_string())?;
        let mut h = JournalHeader {
            agents: 0,
            seed: 0,
            workload: String::new(),
            tasks: 0,
            map: map.to_string(),
        };
        for kv in fields.split(' ') {
            let (k, v) = kv
                .split_once('=')
                .ok_or_else(|| format!("bad header field {kv:?}"))?;
            let bad = || format!("bad header value {kv:?}");
            match k {
                "agents" => h.agents = v.parse().map_err(|_| bad())?,
                "seed" => h.seed = v.parse().map_err(|_| bad())?,
                "workload" => h.workload = v.to_string(),
                "tasks" => h.tasks = v.parse().map_err(|_| bad())?,
                _ => return Err(format!("unknown header field {k:?}")),
            }
        }
        Ok(h)
    }
}

/// Errors reading, replaying or opening a journal.
#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    /// The file could not be read, created or written.
    #[error("journal {path}: {source}")]
    Io {
        /// The journal file.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// A line is bad or contradicts the replay.
    #[error("journal {path}:{line}: {reason}")]
    Line {
        /// The journal file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
}

/// CRC-32: detection of a garbled line.
fn checksum(s: &str) -> u32 {
    crc32fast::hash(s.as_bytes())
}

fn seal(body: &str) -> String {
    format!("{body} *{:08x}\n", checksum(body))
}

/// The text of a line without its checksum, if the checksum matches.
fn unseal(line: &str) -> Result<&str, String> {
    let (body, sum) = line
        .rsplit_once(" *")
        .ok_or_else(|| "no checksum".to_string())?;
    let want = u32::from_str_radix(sum, 16).map_err(|_| format!("bad checksum {sum:?}"))?;
    if sum.len() != 8 || checksum(body) != want {
        return Err("checksum mismatch (garbled line)".into());
    }
    Ok(body)
}

/// A journal file as read from disk.
#[derive(Debug, Clone)]
pub struct Journal {
    /// The file.
    pub path: PathBuf,
    /// Its header.
    pub header: JournalHeader,
    /// Events with their 1-based line numbers.
    pub events: Vec<(usize, JournalEvent)>,
    /// Bytes of complete lines (where appending continues).
    pub intact_len: u64,
    /// Bytes of a torn final line that were discarded.
    pub torn_bytes: u64,
}

/// Reads and parses `path`. Ok(None) for a missing file or one without a
/// complete header line (a crash before the header was written).
pub fn read(path: &Path) -> Result<Option<Journal>, JournalError> {
    let io = |source| JournalError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut bytes = Vec::new();
    match File::open(path) {
        Ok(mut f) => f.read_to_end(&mut bytes).map_err(io)?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io(e)),
    };
    let intact = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let torn_bytes = (bytes.len() - intact) as u64;
    let bad = |line: usize, reason: String| JournalError::Line {
        path: path.to_path_buf(),
        line,
        reason,
    };
    let text = std::str::from_utf8(&bytes[..intact]).map_err(|e| {
        let line = 1 + bytes[..e.valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count();
        bad(line, "not UTF-8 text (garbled line)".into())
    })?;
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    let Some((_, first)) = lines.next() else {
        return Ok(None);
    };
    let header = unseal(first)
        .and_then(JournalHeader::parse)
        .map_err(|r| bad(1, r))?;
    let mut events = Vec::new();
    for (n, l) in lines {
        let ev = unseal(l)
            .and_then(JournalEvent::parse)
            .map_err(|r| bad(n, r))?;
        events.push((n, ev));
    }
    Ok(Some(Journal {
        path: path.to_path_buf(),
        header,
        events,
        intact_len: intact as u64,
        torn_bytes,
    }))
}

/// What a replay rebuilt.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Recovered {
    /// Events replayed.
    pub events: u64,
    /// Tasks issued in the journal.
    pub issued: u64,
    /// Tasks completed in the journal.
    pub completed: u64,
    /// Tasks in progress at the end of the journal.
    pub in_progress: u64,
    /// HR-step of the last event (0 for none).
    pub last_step: u64,
    /// Bytes of a torn final line that were discarded.
    pub torn_bytes: u64,
}

/// Replays `journal` into `source` (freshly built for `expect`), checking
/// every call against its line.
pub fn replay(
    journal: &Journal,
    expect: &JournalHeader,
    source: &mut dyn TaskSource,
) -> Result<Recovered, JournalError> {
    let bad = |line: usize, reason: String| JournalError::Line {
        path: journal.path.clone(),
        line,
        reason,
    };
    if journal.header != *expect {
        return Err(bad(
            1,
            format!(
                "written for `{}`, this run is `{}`",
                journal.header.body(),
                expect.body()
            ),
        ));
    }
    let mut r = Recovered {
        torn_bytes: journal.torn_bytes,
        ..Recovered::default()
    };
    for &(line, ev) in &journal.events {
        apply(ev, source).map_err(|reason| bad(line, reason))?;
        r.events += 1;
        r.last_step = match ev {
            JournalEvent::Issued { step, .. }
            | JournalEvent::PickedUp { step, .. }
            | JournalEvent::Completed { step, .. } => step,
        };
    }
    let l = source.ledger();
    (r.issued, r.completed, r.in_progress) = (l.issued, l.completed, l.in_progress);
    Ok(r)
}

/// Re-executes one event on `source`; Err says how it disagrees.
fn apply(ev: JournalEvent, source: &mut dyn TaskSource) -> Result<(), String> {
    match ev {
        JournalEvent::Issued { step, agv, task } => match source.assign(agv, step) {
            Ok(Some(t)) if t == task => Ok(()),
            Ok(Some(t)) => Err(format!(
                "task stream issues {t:?} to AGV {agv} here, the journal {task:?} \
                 (journal of another scenario?)"
            )),
            Ok(None) => Err(format!("task stream has no task left for AGV {agv}")),
            Err(e) => Err(e.to_string()),
        },
        JournalEvent::PickedUp {
            step,
            agv,
            task,
            grid,
        } => match source.arrive(agv, grid, step) {
            Arrival::PickedUp(t) if t.id == task => Ok(()),
            other => Err(format!(
                "AGV {agv} reaching grid {grid} is {other:?}, the journal says pick-up of task {task}"
            )),
        },
        JournalEvent::Completed {
            step,
            agv,
            task,
            grid,
        } => match source.arrive(agv, grid, step) {
            Arrival::Completed(t) if t.id == task => Ok(()),
            other => Err(format!(
                "AGV {agv} reaching grid {grid} is {other:?}, the journal says completion of task {task}"
            )),
        },
    }
}

/// Totals of a journal's writer.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WriterStats {
    /// Events appended.
    pub written: u64,
    /// Events not written because the ring was full (or journaling had
    /// ended after a full ring or a write error).
    pub dropped: u64,
    /// fdatasync calls.
    pub fsyncs: u64,
    /// The first write error, if any.
    pub error: Option<String>,
}

/// The loop-thread end of an open journal.
pub struct JournalWriter {
    tx: rtrb::Producer<JournalEvent>,
    /// Set on the first full ring: later events are dropped too.
    broken: bool,
    dropped: Arc<AtomicU64>,
    thread: Option<JoinHandle<WriterStats>>,
}

impl JournalWriter {
    /// Queues `ev` for the writer thread. Wait-free and allocation-free;
    /// on a full ring the event and every later one are dropped (counted).
    pub fn push(&mut self, ev: JournalEvent) {
        if !self.broken && self.tx.push(ev).is_ok() {
            return;
        }
        self.broken = true;
        self.dropped.fetch_add(1, Ordering::Relaxed);
    }

    /// Events dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Closes the ring, lets the writer drain and fsync, and returns its
    /// totals.
    pub fn finish(mut self) -> WriterStats {
        let thread = self.thread.take();
        let dropped = self.dropped();
        drop(self); // abandons the ring: the writer drains and exits
        let mut s = match thread {
            Some(t) => t.join().unwrap_or_else(|_| WriterStats {
                error: Some("journal writer thread panicked".into()),
                ..WriterStats::default()
            }),
            None => WriterStats::default(),
        };
        s.dropped += dropped;
        s
    }
}

/// Opens the journal at `path` for the run described by `header`: an
/// existing journal is read, checked and replayed into `source`, its torn
/// tail cut off; a missing or empty one is created with the header. Then
/// the writer thread starts.
pub fn open(
    path: &Path,
    header: &JournalHeader,
    source: &mut dyn TaskSource,
) -> Result<(JournalWriter, Recovered), JournalError> {
    let io = |source| JournalError::Io {
        path: path.to_path_buf(),
        source,
    };
    let recovered = match read(path)? {
        Some(j) => {
            let r = replay(&j, header, source)?;
            let f = OpenOptions::new().write(true).open(path).map_err(io)?;
            if j.torn_bytes > 0 {
                f.set_len(j.intact_len).map_err(io)?;
                f.sync_data().map_err(io)?;
            }
            r
        }
        None => {
            let mut f = File::create(path).map_err(io)?;
            f.write_all(seal(&header.body()).as_bytes()).map_err(io)?;
            f.sync_all().map_err(io)?;
            sync_parent(path);
            Recovered::default()
        }
    };
    let file = OpenOptions::new().append(true).open(path).map_err(io)?;
    let (tx, rx) = rtrb::RingBuffer::new(RING_CAPACITY);
    let dropped = Arc::new(AtomicU64::new(0));
    let seen = dropped.clone();
    let thread = std::thread::Builder::new()
        .name("hirad-journal".into())
        .spawn(move || write_loop(rx, file, seen))
        .map_err(io)?;
    Ok((
        JournalWriter {
            tx,
            broken: false,
            dropped,
            thread: Some(thread),
        },
        recovered,
    ))
}

/// Makes a new file's directory entry durable (best effort).
fn sync_parent(path: &Path) {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
}

/// The writer thread: drain, append, hand to the OS, fsync on schedule.
fn write_loop(
    mut rx: rtrb::Consumer<JournalEvent>,
    file: File,
    dropped: Arc<AtomicU64>,
) -> WriterStats {
    let mut s = WriterStats::default();
    let mut out = BufWriter::with_capacity(1 << 16, file);
    let (mut unsynced, mut synced_at) = (0u64, Instant::now());
    let mut warned = false;
    loop {
        let mut batch = 0u64;
        while let Ok(ev) = rx.pop() {
            if s.error.is_none()
                && let Err(e) = out.write_all(seal(&ev.body()).as_bytes())
            {
                s.error = Some(e.to_string());
            }
            if s.error.is_some() {
                s.dropped += 1;
            } else {
                batch += 1;
            }
        }
        let done = rx.is_abandoned() && rx.is_empty();
        if batch > 0 && s.error.is_none() {
            // One write(2) per batch: from here a SIGKILL loses nothing.
            if let Err(e) = out.flush() {
                s.error = Some(e.to_string());
            }
            s.written += batch;
            unsynced += batch;
        }
        let due = unsynced >= FSYNC_EVERY_EVENTS || synced_at.elapsed() >= FSYNC_EVERY || done;
        if unsynced > 0 && due && s.error.is_none() {
            match out.get_ref().sync_data() {
                Ok(()) => s.fsyncs += 1,
                Err(e) => s.error = Some(e.to_string()),
            }
            (unsynced, synced_at) = (0, Instant::now());
        }
        if !warned && dropped.load(Ordering::Relaxed) > 0 {
            warned = true;
            eprintln!("journal: event ring full, journaling stopped (journal is a prefix)");
        }
        if done {
            return s;
        }
        if batch == 0 {
            std::thread::sleep(IDLE_SLEEP);
        }
    }
}

#[cfg(test)]
mod tests;
