//! The safety monitor of `agv-sim control` on a thread of its own.
//!
//! The hook runs in the control loop's thread, between publishing one
//! step's commands and waiting for the next states; an O(fleet) check
//! there makes the next step start late whenever the drivers answer
//! sooner. So the hook only hands each HR-step's transition (previous and
//! current states, which AGVs were observed) over an `rtrb` ring, and the
//! check runs beside the loop. Frames come back over a second ring and
//! are reused: nothing is allocated per step. Every step is checked: when
//! the monitor is [`RING`] steps behind the hook waits for it. Violations
//! are logged by the monitor thread as they are found; totals are
//! published after every check for the hook's checkpoint lines.
//!
//! If the thread cannot be started, the hook checks inline as before.

use crate::checkpoint::MonitorTotals;
use crate::monitor::{Counts, SafetyMonitor};
use shm_types::AgvState;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;

/// Transitions in flight at most.
pub const RING: usize = 8;

/// One HR-step's transition.
struct Frame {
    prev: Vec<AgvState>,
    cur: Vec<AgvState>,
    observed: Vec<bool>,
}

/// Totals the monitor publishes after every check.
#[derive(Default)]
struct Shared {
    collisions: AtomicU64,
    kinematic: AtomicU64,
    obstacle: AtomicU64,
    off_map: AtomicU64,
    clearance: AtomicU64,
    steps: AtomicU64,
}

impl Shared {
    fn store(&self, m: &SafetyMonitor) {
        let c: Counts = m.totals();
        self.collisions.store(c.collisions, Ordering::Relaxed);
        self.kinematic
            .store(c.kinematic_violations, Ordering::Relaxed);
        self.obstacle.store(c.obstacle_hits, Ordering::Relaxed);
        self.off_map.store(c.off_map, Ordering::Relaxed);
        self.clearance.store(c.clearance, Ordering::Relaxed);
        self.steps.store(m.steps_checked(), Ordering::Release);
    }
}

struct Running {
    full: rtrb::Producer<Frame>,
    empty: rtrb::Consumer<Frame>,
    handle: JoinHandle<()>,
}

/// The monitor, started on its thread at the first transition.
pub struct MonitorThread {
    /// Before the first transition, or for good when the thread could not
    /// be started (then it checks inline).
    idle: Option<SafetyMonitor>,
    running: Option<Running>,
    shared: Arc<Shared>,
    agents: usize,
}

impl MonitorThread {
    /// `monitor` for a fleet of `agents`, not started yet.
    pub fn new(monitor: SafetyMonitor, agents: usize) -> MonitorThread {
        MonitorThread {
            idle: Some(monitor),
            running: None,
            shared: Arc::default(),
            agents,
        }
    }

    /// The monitor before it starts (to configure it), None once running.
    pub fn idle_mut(&mut self) -> Option<&mut SafetyMonitor> {
        self.idle.as_mut()
    }

    /// Checks `prev -> cur` (motions of AGVs not `observed` are not held
    /// to the kinematic rules), on the thread when it runs.
    pub fn check(&mut self, prev: &[AgvState], cur: &[AgvState], observed: &[bool]) {
        if self.running.is_none() {
            self.start();
        }
        let Some(run) = self.running.as_mut() else {
            if let Some(m) = self.idle.as_mut() {
                check_and_log(m, prev, cur, observed);
                self.shared.store(m);
            }
            return;
        };
        let mut frame = loop {
            match run.empty.pop() {
                Ok(f) => break f,
                // RING steps behind: wait for it, never skip a step.
                Err(_) => std::thread::yield_now(),
            }
        };
        for (dst, src) in [(&mut frame.prev, prev), (&mut frame.cur, cur)] {
            dst.clear();
            dst.extend_from_slice(src);
        }
        frame.observed.clear();
        frame.observed.extend_from_slice(observed);
        // A slot is free: this frame came out of the other ring.
        let _ = run.full.push(frame);
        run.handle.thread().unpark();
    }

    /// Totals so far (the thread's, a step or so behind the hook).
    pub fn totals(&self) -> MonitorTotals {
        let s = &self.shared;
        MonitorTotals {
            collisions: s.collisions.load(Ordering::Relaxed),
            kinematic_violations: s.kinematic.load(Ordering::Relaxed),
            obstacle_hits: s.obstacle.load(Ordering::Relaxed),
            off_map: s.off_map.load(Ordering::Relaxed),
            clearance_violations: s.clearance.load(Ordering::Relaxed),
        }
    }

    /// Transitions checked so far.
    pub fn steps_checked(&self) -> u64 {
        self.shared.steps.load(Ordering::Acquire)
    }

    /// Waits until every transition handed over is checked; the totals
    /// and [`MonitorThread::steps_checked`] are then the run's.
    pub fn finish(&mut self) -> MonitorTotals {
        if let Some(run) = self.running.take() {
            drop(run.full); // the thread drains the ring, then ends
            run.handle.thread().unpark();
            if run.handle.join().is_err() {
                tracing::error!("the safety monitor thread panicked; its totals end there");
            }
        }
        self.totals()
    }

    fn start(&mut self) {
        let (full_tx, mut full_rx) = rtrb::RingBuffer::<Frame>::new(RING);
        let (mut empty_tx, empty_rx) = rtrb::RingBuffer::<Frame>::new(RING);
        for _ in 0..RING {
            let _ = empty_tx.push(Frame {
                prev: Vec::with_capacity(self.agents),
                cur: Vec::with_capacity(self.agents),
                observed: Vec::with_capacity(self.agents),
            }); // RING slots, RING frames
        }
        // The monitor goes over once the thread runs, so that a failed
        // start keeps it here for inline checks.
        let (mut give, mut take) = rtrb::RingBuffer::<SafetyMonitor>::new(1);
        let shared = Arc::clone(&self.shared);
        let spawned = std::thread::Builder::new()
            .name("safety-monitor".into())
            .spawn(move || {
                let mut m = loop {
                    match take.pop() {
                        Ok(m) => break m,
                        Err(_) if take.is_abandoned() => return,
                        Err(_) => std::thread::park(),
                    }
                };
                loop {
                    match full_rx.pop() {
                        Ok(f) => {
                            check_and_log(&mut m, &f.prev, &f.cur, &f.observed);
                            shared.store(&m);
                            let _ = empty_tx.push(f); // its slot came free
                        }
                        Err(_) if full_rx.is_abandoned() => return,
                        Err(_) => std::thread::park(),
                    }
                }
            });
        let handle = match spawned {
            Ok(h) => h,
            Err(e) => {
                tracing::warn!("safety monitor thread not started ({e}); checking inline");
                return;
            }
        };
        if let Some(monitor) = self.idle.take() {
            let _ = give.push(monitor); // capacity 1, empty
        }
        handle.thread().unpark();
        self.running = Some(Running {
            full: full_tx,
            empty: empty_rx,
            handle,
        });
    }
}

/// Checks one transition and logs each violation: rare by construction,
/// each one is worth a line a soak run keeps even when the process is
/// killed before its report.
fn check_and_log(m: &mut SafetyMonitor, prev: &[AgvState], cur: &[AgvState], observed: &[bool]) {
    let report = m.check_observed(prev, cur, observed);
    for v in report.violations() {
        tracing::error!(
            target: "hirad_monitor",
            step = v.step,
            kind = ?v.kind,
            agv = v.agv,
            other = v.other,
            "safety violation (prev {:?} -> now {:?})",
            prev.get(v.agv as usize),
            cur.get(v.agv as usize)
        );
    }
}
