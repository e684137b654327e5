//! Compaction, run by the writer thread: it keeps a replica of the task
//! source by applying every event it writes, and every [`COMPACT_EVERY`]
//! events replaces the journal by header + snapshot of the replica:
//! written to `FILE.tmp`, fsynced, renamed over `FILE`, directory fsynced.
//! The module doc of [`crate::journal`] argues why a SIGKILL at any point
//! of this loses nothing.

use super::format::{JournalEvent, JournalHeader, seal};
use super::snapshot::Snapshot;
use crate::tasks::TaskSource;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Events between two snapshots by default (`--journal-compact-every`).
pub const COMPACT_EVERY: u64 = 4096;

/// `FILE.tmp`, where the next compacted journal is written.
pub fn tmp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Header + snapshot as `FILE.tmp`, fsynced; returns it open for
/// appending the events that follow.
pub(super) fn write_tmp(
    path: &Path,
    header: &JournalHeader,
    snap: &Snapshot,
) -> std::io::Result<File> {
    let tmp = tmp_path(path);
    let mut f = OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .open(&tmp)?;
    let mut text = seal(&header.body());
    text.push_str(&snap.text());
    f.write_all(text.as_bytes())?;
    f.sync_all()?;
    Ok(f)
}

/// How a compaction failed.
pub(super) enum Failed {
    /// Before the rename: `FILE` is the old journal, still appended to.
    Kept(std::io::Error),
    /// After it: the new file is in place (appended to from now on).
    Installed(File, std::io::Error),
}

/// The writer thread's replica of the source and its place in the file.
pub(super) struct Compactor {
    path: PathBuf,
    header: JournalHeader,
    replica: Box<dyn TaskSource + Send>,
    every: u64,
    /// Events in the file after its snapshot (or header).
    tail: u64,
    /// Events since the journal began, and the step of the last.
    events: u64,
    step: u64,
}

impl Compactor {
    /// For the journal at `path` whose replay left `replica` after
    /// `events` events (the last at `step`), `tail` of them after the
    /// snapshot; None when `every` is 0 or the source has no snapshots.
    pub(super) fn new(
        path: &Path,
        header: &JournalHeader,
        replica: Option<Box<dyn TaskSource + Send>>,
        every: u64,
        (events, step, tail): (u64, u64, u64),
    ) -> Option<Compactor> {
        let replica = replica.filter(|r| every > 0 && r.state().is_some())?;
        Some(Compactor {
            path: path.to_path_buf(),
            header: header.clone(),
            replica,
            every,
            tail,
            events,
            step,
        })
    }

    /// Applies a written event to the replica; Ok(true) when a compaction
    /// is due. Err (a replica that disagrees, a bug) ends compaction.
    pub(super) fn apply(&mut self, ev: JournalEvent) -> Result<bool, String> {
        super::apply(ev, &mut *self.replica).map_err(|r| format!("replica diverged: {r}"))?;
        self.tail += 1;
        self.events += 1;
        self.step = ev.step();
        Ok(self.tail >= self.every)
    }

    /// The replica's snapshot.
    pub(super) fn snapshot(&self) -> Option<Snapshot> {
        Some(Snapshot {
            step: self.step,
            events: self.events,
            state: self.replica.state()?,
        })
    }

    /// Replaces the journal by header + snapshot; the new file, open for
    /// appending, on success.
    pub(super) fn compact(&mut self) -> Result<File, Failed> {
        let Some(snap) = self.snapshot() else {
            let e = std::io::Error::other("source has no snapshot");
            return Err(Failed::Kept(e));
        };
        let f = write_tmp(&self.path, &self.header, &snap).map_err(|e| {
            let _ = std::fs::remove_file(tmp_path(&self.path));
            Failed::Kept(e)
        })?;
        // Atomic: FILE is the old journal or the new one, never neither.
        if let Err(e) = std::fs::rename(tmp_path(&self.path), &self.path) {
            let _ = std::fs::remove_file(tmp_path(&self.path));
            return Err(Failed::Kept(e));
        }
        self.tail = 0;
        // The rename survives a machine crash only once this is done.
        match sync_dir(&self.path) {
            Ok(()) => Ok(f),
            Err(e) => Err(Failed::Installed(f, e)),
        }
    }
}

/// Makes `path`'s directory entry durable.
pub(super) fn sync_dir(path: &Path) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    File::open(dir)?.sync_all()
}
