//! The writing end of a journal: a wait-free ring from the loop thread to
//! a writer thread that appends, hands every batch to the OS and fsyncs.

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
    /// Starts the writer thread appending to `file`.
    pub(super) fn start(file: File) -> std::io::Result<JournalWriter> {
        let (tx, rx) = rtrb::RingBuffer::new(RING_CAPACITY);
        let dropped = Arc::new(AtomicU64::new(0));
        let seen = dropped.clone();
        let thread = std::thread::Builder::new()
            .name("hirad-journal".into())
            .spawn(move || write_loop(rx, file, seen))?;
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
