//! Fork-join over helper threads for the step's per-AGV phases (paper,
//! "Inference Efficiency Optimization": the decisions of one HR-step are
//! independent per AGV once the claims are known, so they split over cores).
//!
//! [`Workers::run`] hands chunk indices `0..chunks` to the calling thread
//! and to every helper that shows up in time, and returns when all of them
//! are done. Each chunk index runs exactly once per call, so a job that
//! writes only its own chunk of per-AGV buffers ([`Disjoint`]) gives the
//! same bytes whatever the number of helpers: decisions never depend on it.
//!
//! Real-time rules: `run` allocates nothing and takes no lock. It wakes a
//! parked helper with a futex wake (a non-blocking system call), and only
//! waits for helpers that started on this job. A helper the OS has not
//! scheduled yet is closed out when the caller finishes the chunks itself,
//! so a descheduled helper never delays the step. Helpers spin for
//! [`SPIN`] after a job (the next phase comes within a millisecond), then
//! park until the next one.
//!
//! What it cannot hide: a helper preempted in the middle of a chunk holds
//! the step until it runs again. With one helper, every run of the
//! deadline bench on this shared 2-core machine showed one step of 29-37
//! ms in 300 at 2,048 AGVs (never with the loop thread alone); its cause
//! is not found yet. A busy background thread at normal priority does the
//! same, so the guide-path planner runs idle off the step
//! (`policy::guide_planner`). Helpers are off by default.
//!
//! No crate fit: rayon's calling thread blocks on a mutex and condition
//! variable when it is not a pool thread, paralight's pool synchronises
//! through an `RwLock`, and both wait for every worker of a job; this is
//! the smallest fork-join with the closing rule above.

use crossbeam_utils::CachePadded;
use std::cell::UnsafeCell;
use std::marker::PhantomData;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long an idle helper spins before parking.
pub const SPIN: Duration = Duration::from_millis(2);

/// Gate bits: epoch in the high 32, closed flag, helpers that entered.
const CLOSED: u64 = 1 << 31;
const ENTERED: u64 = CLOSED - 1;

/// The job of one epoch: a borrowed closure with its lifetime erased.
#[derive(Clone, Copy)]
struct Job {
    f: *const (dyn Fn(usize) + Sync),
    chunks: usize,
}

struct Shared {
    gate: CachePadded<AtomicU64>,
    next: CachePadded<AtomicUsize>,
    left: CachePadded<AtomicUsize>,
    /// Written by `run` only while no helper is inside a job (see `run`).
    job: UnsafeCell<Job>,
    sleeping: Box<[AtomicBool]>,
    panicked: AtomicBool,
    stop: AtomicBool,
}

// SAFETY: `job` is written only by the thread in `run` while the gate is
// closed and every helper that entered has left; helpers read it only
// between entering (Acquire on the gate, after `run`'s Release store) and
// leaving. The closure it points to is `Sync`.
unsafe impl Sync for Shared {}
// SAFETY: as above; the raw pointer is only dereferenced under that rule.
unsafe impl Send for Shared {}

/// A pool of helper threads for [`Workers::run`]. With no helpers, `run`
/// calls the job inline.
///
/// ```
/// use controller::workers::Workers;
/// let workers = Workers::new(1).unwrap();
/// let mut out = vec![0u32; 1000];
/// workers.for_chunks(&mut out, 64, |first, chunk| {
///     for (j, x) in chunk.iter_mut().enumerate() {
///         *x = (first + j) as u32 * 2;
///     }
/// });
/// assert!(out.iter().enumerate().all(|(i, &x)| x == 2 * i as u32));
///
/// let (mut a, mut b) = (vec![1u64; 700], vec![0u8; 700]);
/// workers.zip_each(&mut a, &mut b, 256, |i, x, y| {
///     *x += i as u64;
///     *y = (i % 7) as u8;
/// });
/// assert!(a.iter().enumerate().all(|(i, &x)| x == 1 + i as u64));
/// ```
pub struct Workers {
    shared: Arc<Shared>,
    handles: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for Workers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Workers")
            .field("helpers", &self.handles.len())
            .finish()
    }
}

impl Default for Workers {
    /// No helpers: jobs run on the caller's thread.
    fn default() -> Workers {
        Workers::new(0).expect("no thread to start")
    }
}

fn noop(_: usize) {}

impl Workers {
    /// A pool of `helpers` threads besides the caller's.
    ///
    /// # Errors
    /// When the OS refuses a thread (those started are stopped again).
    pub fn new(helpers: usize) -> std::io::Result<Workers> {
        let noop: &'static (dyn Fn(usize) + Sync) = &noop;
        let shared = Arc::new(Shared {
            gate: CachePadded::new(AtomicU64::new(CLOSED)),
            next: CachePadded::new(AtomicUsize::new(0)),
            left: CachePadded::new(AtomicUsize::new(0)),
            job: UnsafeCell::new(Job {
                f: noop as *const _,
                chunks: 0,
            }),
            sleeping: (0..helpers).map(|_| AtomicBool::new(false)).collect(),
            panicked: AtomicBool::new(false),
            stop: AtomicBool::new(false),
        });
        let mut workers = Workers {
            shared,
            handles: Vec::with_capacity(helpers),
        };
        for i in 0..helpers {
            let s = Arc::clone(&workers.shared);
            let h = std::thread::Builder::new()
                .name(format!("hirad-worker-{i}"))
                .spawn(move || helper(&s, i))?;
            workers.handles.push(h);
        }
        Ok(workers)
    }

    /// Helper threads (the caller is one more).
    pub fn helpers(&self) -> usize {
        self.handles.len()
    }

    /// Runs `job(k)` for every `k` in `0..chunks`, each exactly once, on
    /// the calling thread and the helpers; returns when all are done.
    ///
    /// # Panics
    /// When the job panicked on a helper (a bug in the job).
    pub fn run(&self, chunks: usize, job: &(dyn Fn(usize) + Sync)) {
        if self.handles.is_empty() || chunks <= 1 {
            (0..chunks).for_each(job);
            return;
        }
        let s = &*self.shared;
        // SAFETY: the lifetime is erased only for the helpers' reads, which
        // all end before this function returns (it waits for every helper
        // that entered, and closed the gate to the rest).
        let f: *const (dyn Fn(usize) + Sync) = unsafe {
            std::mem::transmute::<&(dyn Fn(usize) + Sync), &'static (dyn Fn(usize) + Sync)>(job)
        };
        let epoch = (s.gate.load(Ordering::Relaxed) >> 32) + 1;
        // SAFETY: the gate is closed and every helper of the last job has
        // left (the wait below), so nobody reads `job` now.
        unsafe { *s.job.get() = Job { f, chunks } };
        s.next.store(0, Ordering::Relaxed);
        s.left.store(0, Ordering::Relaxed);
        s.gate.store(epoch << 32, Ordering::SeqCst);
        for (i, h) in self.handles.iter().enumerate() {
            if s.sleeping[i].load(Ordering::SeqCst) {
                h.thread().unpark();
            }
        }
        // Helpers may still be inside `job`: close and wait before any
        // unwinding leaves this frame.
        let mine =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| take_chunks(s, job, chunks)));
        let entered = (s.gate.fetch_or(CLOSED, Ordering::AcqRel) & ENTERED) as usize;
        while s.left.load(Ordering::Acquire) < entered {
            std::hint::spin_loop();
        }
        if let Err(p) = mine {
            std::panic::resume_unwind(p);
        }
        if s.panicked.swap(false, Ordering::Relaxed) {
            panic!("a worker's job panicked");
        }
    }

    /// Runs `f(first, chunk)` for every chunk of `size` elements of
    /// `slice` (`first`: the chunk's first index), over the workers.
    pub fn for_chunks<T, F>(&self, slice: &mut [T], size: usize, f: F)
    where
        T: Send,
        F: Fn(usize, &mut [T]) + Sync,
    {
        let parts = Disjoint::new(slice);
        self.run(parts.chunks(size), &|k| {
            // SAFETY: `run` calls each chunk index once.
            let (first, chunk) = unsafe { parts.chunk(k, size) };
            f(first, chunk);
        });
    }

    /// Runs `f(i, &mut a[i], &mut b[i])` for every index of `a` and `b`
    /// (up to the shorter), in chunks of `size` indices over the workers.
    pub fn zip_each<A, B, F>(&self, a: &mut [A], b: &mut [B], size: usize, f: F)
    where
        A: Send,
        B: Send,
        F: Fn(usize, &mut A, &mut B) + Sync,
    {
        let n = a.len().min(b.len());
        let (a, b) = (Disjoint::new(&mut a[..n]), Disjoint::new(&mut b[..n]));
        self.run(a.chunks(size), &|k| {
            // SAFETY: `run` calls each chunk index once.
            let ((first, a), (_, b)) = unsafe { (a.chunk(k, size), b.chunk(k, size)) };
            for (j, (x, y)) in a.iter_mut().zip(b.iter_mut()).enumerate() {
                f(first + j, x, y);
            }
        });
    }
}

fn take_chunks(s: &Shared, job: &(dyn Fn(usize) + Sync), chunks: usize) {
    loop {
        let k = s.next.fetch_add(1, Ordering::Relaxed);
        if k >= chunks {
            return;
        }
        job(k);
    }
}

fn helper(s: &Shared, me: usize) {
    let mut seen = 0u64;
    let mut idle_since = Instant::now();
    loop {
        let g = s.gate.load(Ordering::Acquire);
        if s.stop.load(Ordering::Relaxed) {
            return;
        }
        let epoch = g >> 32;
        if epoch == seen || g & CLOSED != 0 {
            if idle_since.elapsed() < SPIN {
                std::hint::spin_loop();
            } else {
                // Dekker with `run`: one of the two sees the other's store.
                s.sleeping[me].store(true, Ordering::SeqCst);
                let g2 = s.gate.load(Ordering::SeqCst);
                if (g2 >> 32 == seen || g2 & CLOSED != 0) && !s.stop.load(Ordering::SeqCst) {
                    std::thread::park();
                }
                s.sleeping[me].store(false, Ordering::SeqCst);
            }
            continue;
        }
        seen = epoch;
        if s.gate
            .compare_exchange(g, g + 1, Ordering::AcqRel, Ordering::Acquire)
            .is_err()
        {
            // Closed meanwhile (or another helper entered first: retry).
            seen = epoch.wrapping_sub(1);
            continue;
        }
        // SAFETY: entered before the gate closed, so `run` has written the
        // job (Release via the gate) and waits for us before it returns.
        let job = unsafe { *s.job.get() };
        // SAFETY: the closure outlives this use (see `run`).
        let f = unsafe { &*job.f };
        let done = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            take_chunks(s, f, job.chunks)
        }));
        if done.is_err() {
            s.panicked.store(true, Ordering::Relaxed);
        }
        s.left.fetch_add(1, Ordering::Release);
        idle_since = Instant::now();
    }
}

impl Drop for Workers {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        for h in &self.handles {
            h.thread().unpark();
        }
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

/// A mutable slice whose fixed-size chunks may be written from different
/// threads of one [`Workers::run`].
pub struct Disjoint<'a, T> {
    ptr: *mut T,
    len: usize,
    _borrow: PhantomData<&'a mut [T]>,
}

// SAFETY: shares `&mut [T]` across threads only as disjoint chunks (the
// contract of `chunk`), which needs `T: Send`.
unsafe impl<T: Send> Sync for Disjoint<'_, T> {}

impl<'a, T> Disjoint<'a, T> {
    /// Borrows `slice` for the duration of the jobs.
    pub fn new(slice: &'a mut [T]) -> Disjoint<'a, T> {
        Disjoint {
            ptr: slice.as_mut_ptr(),
            len: slice.len(),
            _borrow: PhantomData,
        }
    }
    /// Number of chunks of `size` elements (the last may be shorter).
    pub fn chunks(&self, size: usize) -> usize {
        self.len.div_ceil(size.max(1))
    }
    /// Chunk `k` of `size` elements and its first index.
    ///
    /// # Safety
    /// No two live results may have the same `k` (with the same `size`):
    /// call it once per chunk index of one [`Workers::run`].
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn chunk(&self, k: usize, size: usize) -> (usize, &mut [T]) {
        let size = size.max(1);
        let lo = (k * size).min(self.len);
        let hi = (lo + size).min(self.len);
        // SAFETY: in bounds; disjoint from every other chunk index, and the
        // caller holds one result per index.
        (lo, unsafe {
            std::slice::from_raw_parts_mut(self.ptr.add(lo), hi - lo)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU32;

    #[test]
    fn every_chunk_runs_once_whatever_the_helpers() {
        for helpers in [0, 1, 3] {
            let w = Workers::new(helpers).unwrap();
            for round in 0..200 {
                let chunks = round % 37;
                let hits: Vec<AtomicU32> = (0..chunks).map(|_| AtomicU32::new(0)).collect();
                w.run(chunks, &|k| {
                    hits[k].fetch_add(1, Ordering::Relaxed);
                });
                assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 1));
            }
        }
    }

    #[test]
    fn helpers_park_and_wake_for_the_next_job() {
        let w = Workers::new(1).unwrap();
        let mut out = vec![0u64; 4096];
        for round in 0..3u64 {
            std::thread::sleep(SPIN * 2); // the helper parks
            w.for_chunks(&mut out, 100, |lo, c| {
                for (j, x) in c.iter_mut().enumerate() {
                    *x = (lo + j) as u64 + round;
                }
            });
            assert!(out.iter().enumerate().all(|(i, &x)| x == i as u64 + round));
        }
    }

    #[test]
    #[should_panic(expected = "a worker's job panicked")]
    fn a_panicking_job_is_reported_not_hung() {
        let w = Workers::new(1).unwrap();
        let t = std::thread::current().id();
        for _ in 0..1000 {
            w.run(64, &|_| {
                if std::thread::current().id() != t {
                    panic!("job bug");
                }
                std::thread::sleep(Duration::from_micros(50));
            });
        }
    }
}
