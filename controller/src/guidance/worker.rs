//! The guidance preparer: a thread that computes distance fields off the
//! real-time loop, so a new goal (start-up, dispatch, an operator) never
//! costs the loop a BFS. Jobs go out and fields come back over `rtrb`
//! rings sized at start-up; field buffers circulate (the loop copies a
//! finished field into its slot and hands the buffer back), so the loop
//! neither allocates nor frees.
//!
//! The worker reads the routing map from a shared copy of its blocked
//! flags, stamped by an epoch the loop bumps after every operator change.
//! A field computed while the epoch moved may miss a change; the loop then
//! installs it as stale and asks again.

use super::pack_residues;
use hr_model::map::{CoarseMap, GridId, PaddedBfs};
use rtrb::{Consumer, Producer, RingBuffer};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;
use sync_wrapper::SyncWrapper;

/// A field to compute: for `goal`, into slot `slot`, as computation
/// `ticket` (tickets tell a late answer from a slot's current job).
#[derive(Debug, Clone, Copy)]
pub(super) struct Job {
    pub slot: u32,
    pub ticket: u32,
    pub goal: GridId,
}

/// A computed field.
pub(super) struct Done {
    pub slot: u32,
    pub ticket: u32,
    /// Map epoch the BFS read, None if the map changed during it.
    pub epoch: Option<u64>,
    pub field: Box<[u64]>,
}

/// The blocked flags of the routing map, shared with the worker.
struct SharedMap {
    blocked: Box<[AtomicBool]>,
    width: u32,
    height: u32,
    epoch: AtomicU64,
}

/// The loop's end of the preparer.
pub(super) struct Worker {
    /// Ring ends, used through `&mut` only: the step's parallel phases
    /// share the fields (`&GuidanceFields`) across threads, never these.
    rings: SyncWrapper<Rings>,
    map: Arc<SharedMap>,
    thread: Option<JoinHandle<()>>,
}

struct Rings {
    jobs: Producer<Job>,
    done: Consumer<Done>,
    spent: Producer<Box<[u64]>>,
}

/// How long an idle worker sleeps before it looks for jobs again.
const IDLE: Duration = Duration::from_micros(500);

impl Worker {
    /// Starts a worker for fields of `words` words on `map`, with room for
    /// `jobs` jobs in flight.
    pub fn spawn(map: &CoarseMap, words: usize, jobs: usize) -> std::io::Result<Worker> {
        let shared = Arc::new(SharedMap {
            blocked: map
                .blocked_mask()
                .iter()
                .map(|&b| AtomicBool::new(b))
                .collect(),
            width: map.width(),
            height: map.height(),
            epoch: AtomicU64::new(0),
        });
        let (jobs_tx, jobs_rx) = RingBuffer::new(jobs.max(1));
        let (done_tx, done_rx) = RingBuffer::new(jobs.max(1));
        let (spent_tx, spent_rx) = RingBuffer::new(jobs.max(1));
        let for_thread = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("hirad-guidance".into())
            .spawn(move || run(for_thread, words, jobs_rx, done_tx, spent_rx))?;
        Ok(Worker {
            rings: SyncWrapper::new(Rings {
                jobs: jobs_tx,
                done: done_rx,
                spent: spent_tx,
            }),
            map: shared,
            thread: Some(thread),
        })
    }

    /// Queues a job; false when the ring is full (never, with one job per
    /// slot in flight and a ring as large as the pool).
    pub fn submit(&mut self, job: Job) -> bool {
        self.rings.get_mut().jobs.push(job).is_ok()
    }

    /// The next finished field, if any.
    pub fn poll(&mut self) -> Option<Done> {
        self.rings.get_mut().done.pop().ok()
    }

    /// Hands a field buffer back for reuse (dropped if the ring is full,
    /// which cannot happen: buffers in circulation never exceed its size).
    pub fn recycle(&mut self, buffer: Box<[u64]>) {
        let _ = self.rings.get_mut().spent.push(buffer);
    }

    /// Mirrors an operator change of the routing map.
    pub fn set_blocked(&self, g: GridId, blocked: bool) {
        self.map.blocked[g as usize].store(blocked, Ordering::Relaxed);
        self.map.epoch.fetch_add(1, Ordering::Release);
    }

    /// The map epoch (changes so far).
    pub fn epoch(&self) -> u64 {
        self.map.epoch.load(Ordering::Acquire)
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        // Dropping the job producer abandons the ring; the worker sees it
        // and ends after its current job.
        let (tx, _) = RingBuffer::new(1);
        drop(std::mem::replace(&mut self.rings.get_mut().jobs, tx));
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn run(
    map: Arc<SharedMap>,
    words: usize,
    mut jobs: Consumer<Job>,
    mut done: Producer<Done>,
    mut spent: Consumer<Box<[u64]>>,
) {
    let grids = map.blocked.len();
    let mut dist = vec![u16::MAX; grids];
    let mut bfs = PaddedBfs::new(map.width as usize, map.height as usize);
    let mut template_epoch = None;
    loop {
        let Ok(job) = jobs.pop() else {
            if jobs.is_abandoned() {
                return;
            }
            std::thread::sleep(IDLE);
            continue;
        };
        let before = map.epoch.load(Ordering::Acquire);
        if template_epoch != Some(before) {
            bfs.load(|g| map.blocked[g].load(Ordering::Relaxed));
            template_epoch = Some(before);
        }
        bfs.run(job.goal, &mut dist);
        let after = map.epoch.load(Ordering::Acquire);
        let mut field = spent
            .pop()
            .unwrap_or_else(|_| vec![0u64; words].into_boxed_slice());
        pack_residues(&dist, &mut field);
        let mut answer = Done {
            slot: job.slot,
            ticket: job.ticket,
            epoch: (before == after).then_some(before),
            field,
        };
        loop {
            match done.push(answer) {
                Ok(()) => break,
                Err(rtrb::PushError::Full(back)) => {
                    if done.is_abandoned() {
                        return;
                    }
                    answer = back;
                    std::thread::sleep(IDLE);
                }
            }
        }
    }
}
