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
use hr_model::map::{CoarseMap, GridId};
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
            bfs.load(&map);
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

/// Distance markers of [`PaddedBfs`], above every distance it writes.
const UNSEEN: u16 = u16::MAX;
const WALL: u16 = u16::MAX - 1;

/// BFS over the grid with a border of walls, so the inner loop has no
/// bounds or obstacle tests of its own: a neighbour is enqueued iff it is
/// still [`UNSEEN`] (2.4x faster than [`CoarseMap::bfs_distances`] on
/// random:400:0.1, 0.87 against 2.06 ms per field). Distances saturate at
/// `WALL - 1` (what [`CoarseMap::bfs_distances`] does at `WALL`; only maps
/// an operator made longer than `MAX_DISTANCE` tell them apart).
struct PaddedBfs {
    width: usize,
    height: usize,
    /// Walls on the border and at obstacles, [`UNSEEN`] elsewhere.
    template: Vec<u16>,
    dist: Vec<u16>,
    queue: Vec<u32>,
}

impl PaddedBfs {
    fn new(width: usize, height: usize) -> PaddedBfs {
        let padded = (width + 2) * (height + 2);
        PaddedBfs {
            width,
            height,
            template: vec![WALL; padded],
            dist: vec![WALL; padded],
            queue: vec![0; width * height],
        }
    }

    /// The obstacles of the shared flags, now.
    fn load(&mut self, map: &SharedMap) {
        let pw = self.width + 2;
        for (r, flags) in map.blocked.chunks(self.width).enumerate() {
            let row = &mut self.template[(r + 1) * pw + 1..(r + 1) * pw + 1 + self.width];
            for (t, b) in row.iter_mut().zip(flags) {
                *t = if b.load(Ordering::Relaxed) {
                    WALL
                } else {
                    UNSEEN
                };
            }
        }
    }

    /// Distances to `goal` into `out` (one per grid, `u16::MAX` where
    /// unreachable or blocked), as [`CoarseMap::bfs_distances`] gives them.
    fn run(&mut self, goal: GridId, out: &mut [u16]) {
        let (w, pw) = (self.width, self.width + 2);
        out.fill(u16::MAX);
        let (r, c) = (goal as usize / w, goal as usize % w);
        let start = (r + 1) * pw + c + 1;
        if r >= self.height || self.template[start] == WALL {
            return;
        }
        self.dist.copy_from_slice(&self.template);
        self.dist[start] = 0;
        self.queue[0] = start as u32;
        let (mut head, mut tail) = (0, 1);
        // Up, down, left, right; the border keeps every index in range.
        let offsets = [pw.wrapping_neg(), pw, usize::MAX, 1];
        while head < tail {
            let p = self.queue[head] as usize;
            head += 1;
            let next = (self.dist[p] + 1).min(WALL - 1);
            for o in offsets {
                let n = p.wrapping_add(o);
                if self.dist[n] == UNSEEN {
                    self.dist[n] = next;
                    // Each free grid is enqueued once: the queue holds them all.
                    self.queue[tail] = n as u32;
                    tail += 1;
                }
            }
        }
        for (row, o) in out.chunks_mut(w).enumerate() {
            let d = &self.dist[(row + 1) * pw + 1..(row + 1) * pw + 1 + w];
            for (o, &d) in o.iter_mut().zip(d) {
                *o = if d >= WALL { u16::MAX } else { d };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hr_model::map::random_map;

    /// Exactly the distances of `CoarseMap::bfs_distances`, on square and
    /// oblong maps, from every kind of goal, and after an operator block.
    #[test]
    fn padded_bfs_equals_the_map_bfs() {
        let mut maps = vec![random_map(40, 0.2, 3).unwrap()];
        let mut oblong = CoarseMap::new_free("oblong", 13, 5).unwrap();
        for g in [14, 15, 16, 40, 53] {
            oblong.set_blocked(g, true);
        }
        maps.push(oblong);
        for mut map in maps {
            let shared = |m: &CoarseMap| SharedMap {
                blocked: m.blocked_mask().into_iter().map(AtomicBool::new).collect(),
                width: m.width(),
                height: m.height(),
                epoch: AtomicU64::new(0),
            };
            let mut bfs = PaddedBfs::new(map.width() as usize, map.height() as usize);
            let (mut want, mut got) = (vec![0; map.len()], vec![0; map.len()]);
            let mut queue = vec![0; map.len()];
            for round in 0..2 {
                bfs.load(&shared(&map));
                for goal in 0..map.len() as GridId {
                    map.bfs_distances(goal, &mut want, &mut queue);
                    bfs.run(goal, &mut got);
                    assert_eq!(got, want, "{} round {round} goal {goal}", map.name());
                }
                let g = (0..map.len() as GridId)
                    .find(|&g| !map.is_blocked(g))
                    .unwrap();
                map.set_blocked(g, true);
            }
        }
    }
}
