//! The steady-state control step allocates nothing: a counting global
//! allocator watches every `Controller::step` of episodes on a random map and
//! on Warehouse Layout-A, for both schedulers, with the greedy and the
//! learned policy, on the loop thread alone and with helper threads (whose
//! allocations count too: the allocator is global).

use agv_sim::runner::Episode;
use agv_sim::scenario;
use controller::dvc::{Controller, Scheduler};
use controller::policy::LearnedPolicy;
use hr_model::map::spec::MapSpec;
use shm_types::AgvCommand;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Steps a controller on states produced by a whole episode: the episode is
/// run once to record states, then the controller under test replays the
/// decisions with counting on. Only `step` runs while counting.
fn allocations_in_steps(spec: &str, agents: usize, scheduler: Scheduler, steps: u64) -> usize {
    allocations_with(spec, agents, scheduler, steps, false, 0)
}

fn allocations_with(
    spec: &str,
    agents: usize,
    scheduler: Scheduler,
    steps: u64,
    learned: bool,
    workers: usize,
) -> usize {
    let spec: MapSpec = spec.parse().unwrap();
    let mut sc = scenario::build(&spec, None, agents, 3, 500).unwrap();
    let ctl = Controller::builder(sc.map.clone(), agents)
        .scheduler(scheduler)
        .build()
        .unwrap();
    let mut ep = Episode::new(ctl, &sc.starts, sc.workload.source(), true).unwrap();
    let mut recorded = Vec::new();
    for _ in 0..steps {
        recorded.push((
            ep.step_no(),
            ep.states().to_vec(),
            goals(ep.controller(), agents),
        ));
        ep.step().unwrap();
    }
    let mut b = Controller::builder(sc.map.clone(), agents)
        .scheduler(scheduler)
        .workers(workers);
    if learned {
        b = b.policy(Box::new(LearnedPolicy::load_default(agents).unwrap()));
    }
    let mut ctl = b.build().unwrap();
    let mut cmds = vec![AgvCommand::default(); agents];
    let mut total = 0;
    for (t, states, goals) in &recorded {
        for (i, g) in goals.iter().enumerate() {
            match g {
                Some(g) if ctl.goal(i as u32) != Some(*g) => ctl.set_goal(i as u32, *g).unwrap(),
                _ => {}
            }
        }
        ALLOCATIONS.store(0, Ordering::SeqCst);
        COUNTING.store(true, Ordering::SeqCst);
        let r = ctl.step(*t, states, &mut cmds);
        COUNTING.store(false, Ordering::SeqCst);
        r.unwrap();
        total += ALLOCATIONS.load(Ordering::SeqCst);
    }
    total
}

fn goals(ctl: &Controller, agents: usize) -> Vec<Option<u32>> {
    (0..agents as u32).map(|i| ctl.goal(i)).collect()
}

/// One test function, so no other test thread allocates while counting.
#[test]
fn control_step_allocates_nothing() {
    // The counter itself works.
    ALLOCATIONS.store(0, Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    let v: Vec<u64> = std::hint::black_box(Vec::with_capacity(16));
    COUNTING.store(false, Ordering::SeqCst);
    drop(v);
    assert!(
        ALLOCATIONS.load(Ordering::SeqCst) >= 1,
        "counting allocator is not counting"
    );

    for scheduler in [Scheduler::Asy, Scheduler::Alt] {
        let n = allocations_in_steps("random:40:0.1", 120, scheduler, 400);
        assert_eq!(n, 0, "{scheduler:?} on random:40:0.1 allocated {n} times");
        let n = allocations_in_steps("warehouse-a:g1", 100, scheduler, 300);
        assert_eq!(n, 0, "{scheduler:?} on warehouse-a:g1 allocated {n} times");
    }
    // The learned policy inside the whole step; a fleet large enough that
    // the phases split over the helpers (chunks of 256 AGVs, 32 rows).
    for workers in [0, 1] {
        let n = allocations_with("random:60:0.1", 700, Scheduler::Asy, 150, true, workers);
        assert_eq!(
            n, 0,
            "learned, {workers} helpers, on random:60:0.1 allocated {n} times"
        );
    }
}
