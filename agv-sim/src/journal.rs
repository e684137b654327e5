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

mod format;
mod writer;

pub use format::{JournalEvent, JournalHeader, Reached};
pub use writer::{FSYNC_EVERY, FSYNC_EVERY_EVENTS, JournalWriter, RING_CAPACITY, WriterStats};

use crate::tasks::TaskSource;
use format::{seal, unseal};
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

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
        r.last_step = ev.step();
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
        JournalEvent::PickedUp(r) | JournalEvent::Completed(r) => {
            let arrival = source.arrive(r.agv, r.grid, r.step);
            if JournalEvent::of_arrival(arrival, r.agv, r.grid, r.step) == Some(ev) {
                return Ok(());
            }
            let what = match ev {
                JournalEvent::PickedUp(_) => "pick-up",
                _ => "completion",
            };
            Err(format!(
                "AGV {} reaching grid {} is {arrival:?}, the journal says {what} of task {}",
                r.agv, r.grid, r.task
            ))
        }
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
    Ok((JournalWriter::start(file).map_err(io)?, recovered))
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

#[cfg(test)]
mod tests;
