//! The learned macro policy decides without allocating in the steady state
//! (paper, "Inference Efficiency Optimization": decisions on the real-time
//! thread). Counts allocations of this thread around `decide` calls.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use controller::guidance::GuidanceFields;
use controller::observe::{Empty, OBS_LEN, write_observation};
use controller::policy::{BatchRow, LearnedPolicy, MacroAction, MacroBatch, MacroPolicy};
use hr_model::map::{CoarseMap, random_map};

struct Counting;

thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator, only counting calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> usize {
    ALLOCS.with(Cell::get)
}

fn rows(map: &CoarseMap, n: usize, obs: &mut [f32]) -> Vec<BatchRow> {
    let free: Vec<u32> = (0..map.len() as u32)
        .filter(|&g| !map.is_blocked(g))
        .collect();
    (0..n)
        .map(|i| {
            let (pos, goal) = (free[i * 7 % free.len()], free[(i * 13 + 5) % free.len()]);
            let o = &mut obs[i * OBS_LEN..(i + 1) * OBS_LEN];
            let valid = write_observation(map, &Empty, pos, goal, o);
            BatchRow {
                agv: i as u32,
                pos,
                goal,
                dist: u32::MAX,
                waited: 0,
                stall: 0,
                valid,
            }
        })
        .collect()
}

#[test]
fn decide_does_not_allocate_in_the_steady_state() {
    let n = 64;
    let map = random_map(40, 0.2, 3).unwrap();
    let guidance = GuidanceFields::new(&map, 1);
    let mut obs = vec![0.0; n * OBS_LEN];
    let rows = rows(&map, n, &mut obs);
    let batch = MacroBatch {
        map: &map,
        guidance: &guidance,
        rows: &rows,
        obs: &obs,
        step: 0,
        workers: None,
    };
    let mut policy = LearnedPolicy::load_default(n).unwrap();
    let mut out = vec![MacroAction::Stay; n];
    policy.decide(&batch, &mut out);
    let before = allocations();
    for _ in 0..20 {
        policy.decide(&batch, &mut out);
        policy.reset_agent(3);
    }
    assert_eq!(allocations() - before, 0);
    // The counter does see this thread's allocations.
    let probe = std::hint::black_box(vec![1u8; 16]);
    assert!(allocations() > before && probe.len() == 16);
    for (a, r) in out.iter().zip(&rows) {
        assert!(r.valid[*a as usize]);
    }
}
