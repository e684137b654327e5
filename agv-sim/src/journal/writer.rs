//! The writing end of a journal: a wait-free ring from the loop thread to
//! a writer thread that appends, hands every batch to the OS, fsyncs and
//! compacts ([`super::compact`]).

use super::compact::{Compactor, Failed};
use super::format::{JournalEvent, seal};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The writer fsyncs at least every this many events...
pub const FSYNC_EVERY_EVENTS: u64 = 256;
/// ...and at least this often while events are pending.
pub const FSYNC_EVERY: Duration = Duration::from_millis(100);
/// Events the ring holds (a few per HR-step are usual).
pub const RING_CAPACITY: usize = 1 << 15;
/// How long the writer sleeps when the ring is empty.
const IDLE_SLEEP: Duration = Duration::from_millis(1);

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
    /// Compactions done (journal replaced by header + snapshot).
    pub compactions: u64,
    /// The first write error, if any.
    pub error: Option<String>,
    /// Why compaction stopped, if it did (journaling goes on, unbounded).
    pub compaction_error: Option<String>,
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
    /// Starts the writer thread appending to `file` (and compacting it
    /// with `compactor`).
    pub(super) fn start(
        file: File,
        compactor: Option<Compactor>,
    ) -> std::io::Result<JournalWriter> {
        let (tx, rx) = rtrb::RingBuffer::new(RING_CAPACITY);
        let dropped = Arc::new(AtomicU64::new(0));
        let seen = dropped.clone();
        let thread = std::thread::Builder::new()
            .name("hirad-journal".into())
            .spawn(move || write_loop(rx, file, compactor, seen))?;
        Ok(JournalWriter {
            tx,
            broken: false,
            dropped,
            thread: Some(thread),
        })
    }

    /// Queues `ev` for the writer thread. Wait-free and allocation-free;
    /// on a full ring the event and every later one are dropped (counted).
    pub fn push(&mut self, ev: JournalEvent) {
        if !self.broken && self.tx.push(ev).is_ok() {
            return;
        }
        self.broken = true;
        self.dropped.fetch_add(1, Ordering::Relaxed);
    }

    /// Events queued and not yet taken by the writer thread.
    pub fn queued(&self) -> usize {
        RING_CAPACITY - self.tx.slots()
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

/// The writer thread's output and counters.
struct Out {
    out: BufWriter<File>,
    s: WriterStats,
    /// Events in the buffer.
    batch: u64,
    /// Events handed to the OS and not fsynced.
    unsynced: u64,
}

/// The writer thread: drain, append, hand to the OS, fsync on schedule,
/// compact every so many events.
fn write_loop(
    mut rx: rtrb::Consumer<JournalEvent>,
    file: File,
    mut compactor: Option<Compactor>,
    dropped: Arc<AtomicU64>,
) -> WriterStats {
    let mut o = Out {
        out: BufWriter::with_capacity(1 << 16, file),
        s: WriterStats::default(),
        batch: 0,
        unsynced: 0,
    };
    let mut synced_at = Instant::now();
    let mut warned = false;
    loop {
        let mut any = false;
        while let Ok(ev) = rx.pop() {
            any = true;
            if o.s.error.is_none()
                && let Err(e) = o.out.write_all(seal(&ev.body()).as_bytes())
            {
                o.s.error = Some(e.to_string());
            }
            if o.s.error.is_some() {
                o.s.dropped += 1;
                continue;
            }
            o.batch += 1;
            let due = compactor.as_mut().map(|c| c.apply(ev));
            match due {
                Some(Ok(true)) => {
                    o.flush();
                    if o.s.error.is_none() && compact(&mut o, &mut compactor) {
                        synced_at = Instant::now();
                    }
                }
                Some(Err(reason)) => (o.s.compaction_error, compactor) = (Some(reason), None),
                Some(Ok(false)) | None => {}
            }
        }
        let done = rx.is_abandoned() && rx.is_empty();
        // One write(2) per batch: from here a SIGKILL loses nothing.
        o.flush();
        let due = o.unsynced >= FSYNC_EVERY_EVENTS || synced_at.elapsed() >= FSYNC_EVERY || done;
        if o.unsynced > 0 && due && o.s.error.is_none() {
            match o.out.get_ref().sync_data() {
                Ok(()) => o.s.fsyncs += 1,
                Err(e) => o.s.error = Some(e.to_string()),
            }
            (o.unsynced, synced_at) = (0, Instant::now());
        }
        if !warned && dropped.load(Ordering::Relaxed) > 0 {
            warned = true;
            tracing::error!("journal: event ring full, journaling stopped (journal is a prefix)");
        }
        if done {
            return o.s;
        }
        if !any {
            std::thread::sleep(IDLE_SLEEP);
        }
    }
}

impl Out {
    /// Hands the buffered events to the OS.
    fn flush(&mut self) {
        if self.batch == 0 || self.s.error.is_some() {
            return;
        }
        match self.out.flush() {
            Ok(()) => {
                self.s.written += self.batch;
                self.unsynced += self.batch;
            }
            Err(e) => self.s.error = Some(e.to_string()),
        }
        self.batch = 0;
    }
}

/// One compaction; true when the journal was replaced (and is fsynced:
/// the new file was synced before its rename).
fn compact(o: &mut Out, compactor: &mut Option<Compactor>) -> bool {
    let Some(c) = compactor.as_mut() else {
        return false;
    };
    let (file, failed) = match c.compact() {
        Ok(f) => (Some(f), None),
        Err(Failed::Kept(e)) => (None, Some(format!("compaction failed, journal kept: {e}"))),
        Err(Failed::Installed(f, e)) => (Some(f), Some(format!("directory fsync: {e}"))),
    };
    if failed.is_some() {
        (o.s.compaction_error, *compactor) = (failed, None);
    }
    let Some(file) = file else {
        return false;
    };
    o.out = BufWriter::with_capacity(1 << 16, file);
    o.unsynced = 0;
    o.s.compactions += 1;
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::journal::Reached;

    #[test]
    fn full_ring_drops_that_event_and_every_later_one_and_counts_them() {
        // A ring of 2 nobody drains: the third push finds it full.
        let (tx, mut rx) = rtrb::RingBuffer::new(2);
        let mut w = JournalWriter {
            tx,
            broken: false,
            dropped: Arc::new(AtomicU64::new(0)),
            thread: None,
        };
        let ev = |step| {
            JournalEvent::Completed(Reached {
                step,
                agv: 1,
                task: 2,
                grid: 3,
            })
        };
        for step in 0..3 {
            w.push(ev(step));
        }
        assert_eq!(w.dropped(), 1);
        // Room again, but the journal must stay a prefix: still dropped.
        assert_eq!(rx.pop(), Ok(ev(0)));
        w.push(ev(3));
        assert_eq!(w.dropped(), 2);
        assert_eq!(rx.pop(), Ok(ev(1)));
        assert!(rx.pop().is_err(), "nothing after the first drop was queued");
        assert_eq!(w.finish().dropped, 2);
    }
}
