//! Task journal of `agv-sim control --ledger FILE`: the task source's
//! ledger as an append-only file of events, compacted from time to time to
//! a snapshot of the source's state, so that a killed controller process
//! can be restarted without losing or duplicating a task, and the file
//! stays bounded over a lifelong run.
//!
//! # Format
//! One record per line, each ending in ` *` and the CRC-32 (8 hex digits)
//! of the text before it: the header, optionally a snapshot (its S, A and
//! D lines, [`snapshot`] gives their fields), then events:
//!
//! ```text
//! hirad-task-journal v1 agents=30 seed=1 workload=lifelong tasks=1000000 map=warehouse-a:g1 *1a2b3c4d
//! S step=812 events=4096 agents=30 issued=1370 ... active=28 done=30 *...  snapshot (after a compaction)
//! A <agv> <task> <pickup|-> <goal> <issued_at> <picked_at|-> *...         ...its tasks in flight
//! D <agv> <task> <pickup|-> <goal> <issued_at> <picked_at|-> <done_at> *...  ...its kept completions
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
//! A snapshot is the source's complete state after the events it covers
//! ([`crate::tasks::SourceState`]: ledger counters, every AGV's task in
//! flight and leg, the kept completions, the stream generator's key and
//! word position; busy stations follow from the tasks in flight). Recovery
//! restores it into the fresh source, checked (fleet size, seed, stations,
//! ledger identity: a snapshot of another scenario is an error naming the
//! S line), and replays the events after it as above.
//!
//! Bad input: a final line without its newline is a write torn by the
//! crash: it is discarded (and cut off the file before appending), the
//! intact prefix is recovered. Any complete line that does not parse, fails
//! its checksum or contradicts the replay, and a snapshot cut short, is an
//! error naming `file:line`; nothing is guessed.
//!
//! # Why a lost tail neither loses nor duplicates a task
//! The journal always describes a prefix of the event sequence (events are
//! written in order; after a full ring every later event is dropped too,
//! see below; a snapshot stands for exactly the events before it), so
//! recovery yields the source exactly as it was at some earlier step,
//! while the vehicles may be further on. Whatever the tail held:
//! - *Lost completion* (`C`): the journal still has the task in progress on
//!   that AGV with the goal as target. The restarted controller sends the
//!   AGV to that goal; it is standing there (or, if it already set off for
//!   its next task, returns), arrives and completes the task, which is
//!   journaled then: completed once.
//! - *Lost pick-up* (`P`): the AGV is sent back to the pick-up, reaches it
//!   (journaled now), then goes on to the goal. Nothing completes twice.
//! - *Lost issue* (`I`): the task id was never journaled, so it was never
//!   completed in the journal either (its `C` would come later). The
//!   recovered stream's next id is that same id; the restarted controller
//!   hands it to whichever free AGV asks first. Reissuing it is safe: it
//!   is issued once in the journal, and the AGV that had it in the lost
//!   tail is free in the journal and simply gets a task.
//!
//! In every case the journal's ledger stays exact (each id issued once,
//! completed at most once, `issued == completed + in_progress`); the cost of
//! a lost tail is repeated travel, never a lost or double-counted task.
//!
//! # Compaction, and why a SIGKILL during it loses nothing
//! Every `compact_every` events ([`COMPACT_EVERY`] = 4096 by default,
//! `agv-sim control --journal-compact-every N`) the writer thread writes
//! `FILE.tmp` = header + snapshot, fsyncs it, `rename`s it over `FILE`,
//! fsyncs the directory and appends the following events to the new file.
//! Between snapshot and rename it writes nothing else (events wait in the
//! ring), so the snapshot stands for exactly the events in the old `FILE`.
//! A kill at any point:
//! - *before the rename* (`FILE.tmp` missing, partly or wholly written):
//!   `FILE` is the old journal, untouched by the compaction; the start-up
//!   removes the leftover `FILE.tmp` (it holds nothing `FILE` lacks: the
//!   same state, as a snapshot) and recovers from `FILE`;
//! - *after it* (`rename` is atomic, so `FILE` is old or new, never
//!   neither): the new `FILE` is complete, as it was fsynced before the
//!   rename; no `FILE.tmp` is left. A machine crash before the directory
//!   fsync may bring back the old name, which is again the old journal.
//!
//! Either way recovery sees one of two files describing the same prefix,
//! and the argument above holds unchanged. The test
//! `a_crash_at_every_step_of_compaction_recovers_exactly` replays every
//! byte cut of `FILE.tmp`, the complete one and the renamed one.
//!
//! Where the writer gets the state: it keeps a replica of the source (a
//! clone made after recovery) and applies every event it writes to it,
//! with the same checked calls as a replay. The alternative, the loop
//! thread copying its source into a buffer at snapshot time, would put an
//! O(fleet) copy and a hand-over into the real-time step; the replica
//! costs the loop thread nothing (it still only pushes fixed-size events)
//! and the writer one more source (O(fleet + stations) memory) and a
//! replay's work per event. A replica that disagreed with an event (a
//! bug) ends compaction, reported as `journal_compaction_error`.
//!
//! # Bound
//! With the controller's sources keeping each AGV's first completion only
//! ([`crate::tasks::Retain::FirstPerAgv`]), the file never exceeds
//! [`size_bound`]: header + S line + n x (A + D line) + `compact_every` x
//! event line at their widest, i.e. about `450 + 217 n + 77 N` bytes for n
//! AGVs and N = `compact_every` (0.53 MB for n = 1,000, N = 4,096; the
//! transient `FILE.tmp` is at most the snapshot part of that). Real lines
//! are shorter (about 35 bytes an event).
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
//! likewise ends journaling and is reported; the fleet keeps running. A
//! failed compaction keeps the old file and ends compaction only.

mod compact;
mod format;
mod snapshot;
mod writer;

pub use compact::{COMPACT_EVERY, tmp_path};
pub use format::{JournalEvent, JournalHeader, Reached};
pub use snapshot::{Snapshot, size_bound};
pub use writer::{FSYNC_EVERY, FSYNC_EVERY_EVENTS, JournalWriter, RING_CAPACITY, WriterStats};

use crate::tasks::TaskSource;
use compact::Compactor;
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
    /// The snapshot after the header, if compacted, with its S line's
    /// 1-based number.
    pub snapshot: Option<(usize, Snapshot)>,
    /// Events after it (or the header) with their 1-based line numbers.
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
    let (mut events, mut snap) = (Vec::new(), None);
    let mut partial: Option<(usize, snapshot::Partial)> = None;
    let mut last = 1;
    for (n, l) in lines {
        last = n;
        let body = unseal(l).map_err(|r| bad(n, r))?;
        if let Some((_, p)) = partial.as_mut().filter(|(_, p)| !p.is_complete()) {
            p.add(body).map_err(|r| bad(n, format!("snapshot: {r}")))?;
            continue;
        }
        if let Some((at, p)) = partial.take() {
            snap = Some((at, p.finish()));
        }
        if n == 2 && body.starts_with("S ") {
            let p = snapshot::Partial::parse(body).map_err(|r| bad(n, r))?;
            partial = Some((n, p));
            continue;
        }
        if ["S ", "A ", "D "].iter().any(|k| body.starts_with(k)) {
            return Err(bad(n, "snapshot line not right after the header".into()));
        }
        let ev = JournalEvent::parse(body).map_err(|r| bad(n, r))?;
        events.push((n, ev));
    }
    if let Some((at, p)) = partial {
        if !p.is_complete() {
            let why = format!("snapshot of line {at} ends before its {}", p.expecting());
            return Err(bad(last + 1, why));
        }
        snap = Some((at, p.finish()));
    }
    Ok(Some(Journal {
        path: path.to_path_buf(),
        header,
        snapshot: snap,
        events,
        intact_len: intact as u64,
        torn_bytes,
    }))
}

/// What a replay rebuilt.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Recovered {
    /// Events recovered: covered by the snapshot plus replayed after it.
    pub events: u64,
    /// Of them, covered by the snapshot.
    pub snapshot_events: u64,
    /// Events in the file after its snapshot (or header).
    pub tail_events: u64,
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

/// Restores `journal`'s snapshot, if any, into `source` (freshly built for
/// `expect`) and replays its events, checking every call against its line.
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
    if let Some((line, snap)) = &journal.snapshot {
        source
            .restore(&snap.state)
            .map_err(|reason| bad(*line, format!("snapshot does not fit: {reason}")))?;
        (r.events, r.snapshot_events, r.last_step) = (snap.events, snap.events, snap.step);
    }
    for &(line, ev) in &journal.events {
        apply(ev, source).map_err(|reason| bad(line, reason))?;
        r.events += 1;
        r.tail_events += 1;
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

/// [`open_with`] compacting every [`COMPACT_EVERY`] events.
pub fn open(
    path: &Path,
    header: &JournalHeader,
    source: &mut dyn TaskSource,
) -> Result<(JournalWriter, Recovered), JournalError> {
    open_with(path, header, source, COMPACT_EVERY)
}

/// Opens the journal at `path` for the run described by `header`: a
/// leftover `FILE.tmp` of an interrupted compaction is removed; an
/// existing journal is read, checked and replayed into `source`, its torn
/// tail cut off; a missing or empty one is created with the header. Then
/// the writer thread starts, compacting every `compact_every` events (0:
/// never).
pub fn open_with(
    path: &Path,
    header: &JournalHeader,
    source: &mut dyn TaskSource,
    compact_every: u64,
) -> Result<(JournalWriter, Recovered), JournalError> {
    let io = |source| JournalError::Io {
        path: path.to_path_buf(),
        source,
    };
    match std::fs::remove_file(tmp_path(path)) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(io(e)),
        _ => {}
    }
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
            compact::sync_dir(path).map_err(io)?;
            Recovered::default()
        }
    };
    let file = OpenOptions::new().append(true).open(path).map_err(io)?;
    let at = (recovered.events, recovered.last_step, recovered.tail_events);
    let compactor = Compactor::new(path, header, source.replica(), compact_every, at);
    Ok((
        JournalWriter::start(file, compactor).map_err(io)?,
        recovered,
    ))
}

#[cfg(test)]
mod tests;
