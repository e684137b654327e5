//! A counting global allocator for a controller process: each thread's
//! allocations and reallocations are counted in a thread-local, so the
//! loop reports how many happened on its own thread inside its real-time
//! windows ([`crate::RunReport::window_allocations`]), whatever other
//! threads (telemetry, logging, the journal) do.
//!
//! A program installs it as its global allocator (`agv-sim` does behind
//! its default feature `count-allocs`):
//!
//! ```
//! use hirad_runtime::alloc_count::{self, CountingAlloc};
//!
//! #[global_allocator]
//! static GLOBAL: CountingAlloc = CountingAlloc;
//!
//! fn main() {
//!     let before = alloc_count::thread_allocations();
//!     let v = vec![7u8; 64];
//!     assert!(alloc_count::installed());
//!     assert_eq!(alloc_count::thread_allocations() - before, 1);
//!     assert_eq!(v.len(), 64);
//! }
//! ```
//!
//! Without it, [`installed`] is false and nothing is reported.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};

/// The system allocator, counting calls per thread.
pub struct CountingAlloc;

static INSTALLED: AtomicBool = AtomicBool::new(false);

thread_local! {
    // Const-initialised, no destructor: touching it never allocates.
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    INSTALLED.store(true, Ordering::Relaxed);
    // A thread being torn down has no counter left; its calls go uncounted.
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

// SAFETY: forwards every call to the system allocator unchanged; it only
// counts, in a thread-local that needs no allocation.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: the caller's contract, passed on.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: the caller's contract, passed on.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: the caller's contract, passed on.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Whether the process runs on [`CountingAlloc`] (it has allocated
/// through it).
pub fn installed() -> bool {
    INSTALLED.load(Ordering::Relaxed)
}

/// Allocations and reallocations of the calling thread so far (0 unless
/// [`installed`]).
pub fn thread_allocations() -> u64 {
    ALLOCATIONS.try_with(Cell::get).unwrap_or(0)
}
