//! Lossless totals beside the telemetry ring: the loop increments a plain
//! atomic counter for every event before it tries the ring, so a full ring
//! loses an event's details (its message, its latency sample), never its
//! count. Rejections are counted per driver and per field at fault.
//!
//! Each increment is one relaxed `fetch_add` on memory sized at start-up:
//! no allocation, no lock, no system call on the real-time path. Readers
//! (the end-of-run report, a metrics endpoint) may read at any time.

use super::events::Event;
use hr_model::validate::StateFault;
use shm_types::link::FrameFault;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Fields a rejection can name: a frame's header or element fields
/// ([`FrameFault::KIND_NAMES`]) followed by the state fields the decision
/// core checks ([`StateFault::KIND_NAMES`], prefixed `state.`).
pub const REJECTION_KINDS: usize = FrameFault::KINDS + StateFault::KINDS;

/// Name of rejection kind `k`.
pub fn rejection_name(k: usize) -> String {
    match k.checked_sub(FrameFault::KINDS) {
        None => FrameFault::KIND_NAMES[k].to_string(),
        Some(s) => format!("state.{}", StateFault::KIND_NAMES[s]),
    }
}

/// The run's exact totals.
#[derive(Debug)]
pub struct Counters {
    drivers: usize,
    /// Control steps published.
    pub steps: AtomicU64,
    /// Steps over the deadline.
    pub deadline_misses: AtomicU64,
    /// Driver-lost events.
    pub drivers_lost: AtomicU64,
    /// Driver (re)joins.
    pub drivers_joined: AtomicU64,
    /// Wall clock: live drivers without a fresh frame at a tick.
    pub stale_frames: AtomicU64,
    /// Repeated frames ignored.
    pub repeated_frames: AtomicU64,
    /// Command retransmits, and those that failed.
    pub retransmits: AtomicU64,
    /// Retransmits that could not be published.
    pub retransmit_failures: AtomicU64,
    /// Events that did not fit the ring (their counts are still here).
    pub dropped_events: AtomicU64,
    /// AGVs given to the macro policy.
    pub inferences: AtomicU64,
    /// Of those, rows that ran the network.
    pub network_rows: AtomicU64,
    /// Tasks completed, as the step hook counts them
    /// ([`StepHook::tasks_completed`](crate::StepHook::tasks_completed)).
    pub tasks_completed: AtomicU64,
    /// `drivers x REJECTION_KINDS` rejections.
    rejected: Vec<AtomicU64>,
    /// Per driver: live now (set on join, cleared on loss).
    up: Vec<AtomicBool>,
}

/// One non-zero rejection total.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rejections {
    /// Publishing (or owning) driver.
    pub driver: u32,
    /// Field at fault (see [`rejection_name`]).
    pub field: String,
    /// How many.
    pub count: u64,
}

fn bump(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

impl Counters {
    /// Zeroed counters for `drivers` drivers.
    pub fn new(drivers: u32) -> Counters {
        let drivers = drivers as usize;
        let zero = || AtomicU64::new(0);
        Counters {
            drivers,
            steps: zero(),
            deadline_misses: zero(),
            drivers_lost: zero(),
            drivers_joined: zero(),
            stale_frames: zero(),
            repeated_frames: zero(),
            retransmits: zero(),
            retransmit_failures: zero(),
            dropped_events: zero(),
            inferences: zero(),
            network_rows: zero(),
            tasks_completed: zero(),
            rejected: (0..drivers * REJECTION_KINDS).map(|_| zero()).collect(),
            up: (0..drivers).map(|_| AtomicBool::new(false)).collect(),
        }
    }

    /// Counts `e` (called by the loop before the ring).
    #[inline]
    pub fn count(&self, e: &Event) {
        match *e {
            Event::Step {
                inferences,
                network_rows,
                ..
            } => {
                bump(&self.steps);
                self.inferences
                    .fetch_add(inferences as u64, Ordering::Relaxed);
                self.network_rows
                    .fetch_add(network_rows as u64, Ordering::Relaxed);
            }
            Event::DeadlineMiss { .. } => bump(&self.deadline_misses),
            Event::Frame { driver, fault, .. } => self.reject(driver, fault.kind()),
            Event::State { driver, error, .. } => {
                self.reject(driver, FrameFault::KINDS + error.fault.kind())
            }
            Event::DriverLost { driver, .. } => {
                bump(&self.drivers_lost);
                self.set_up(driver, false);
            }
            Event::DriverJoined { driver, .. } => {
                bump(&self.drivers_joined);
                self.set_up(driver, true);
            }
            Event::Repeat { .. } => bump(&self.repeated_frames),
            Event::Retransmit { sent, .. } => {
                bump(&self.retransmits);
                if !sent {
                    bump(&self.retransmit_failures);
                }
            }
            Event::Stale { .. } => bump(&self.stale_frames),
            Event::End => {}
        }
    }

    /// The loop names a driver of the fleet; anything else counts under
    /// the last driver rather than being lost.
    fn reject(&self, driver: u32, kind: usize) {
        let d = (driver as usize).min(self.drivers.saturating_sub(1));
        if let Some(c) = self.rejected.get(d * REJECTION_KINDS + kind) {
            bump(c);
        }
    }

    fn set_up(&self, driver: u32, up: bool) {
        if let Some(u) = self.up.get(driver as usize) {
            u.store(up, Ordering::Relaxed);
        }
    }

    /// Whether `driver` is live now.
    pub fn driver_up(&self, driver: u32) -> bool {
        self.up
            .get(driver as usize)
            .is_some_and(|u| u.load(Ordering::Relaxed))
    }

    /// Every frame or element rejected, and every state rejected.
    pub fn rejected_total(&self) -> (u64, u64) {
        let (mut frames, mut states) = (0, 0);
        for (i, c) in self.rejected.iter().enumerate() {
            let n = c.load(Ordering::Relaxed);
            if i % REJECTION_KINDS < FrameFault::KINDS {
                frames += n;
            } else {
                states += n;
            }
        }
        (frames, states)
    }

    /// Non-zero rejection totals by driver and field.
    pub fn rejections(&self) -> Vec<Rejections> {
        let mut all = self.all_rejections();
        all.retain(|r| r.count > 0);
        all
    }

    /// Every driver's total for every field, zeros included (a metrics
    /// endpoint shows each series from the start).
    pub fn all_rejections(&self) -> Vec<Rejections> {
        self.rejected
            .iter()
            .enumerate()
            .map(|(i, c)| Rejections {
                driver: (i / REJECTION_KINDS) as u32,
                field: rejection_name(i % REJECTION_KINDS),
                count: c.load(Ordering::Relaxed),
            })
            .collect()
    }

    /// Rejections of `driver` for field `field`.
    pub fn rejected(&self, driver: u32, field: &str) -> u64 {
        (0..REJECTION_KINDS)
            .find(|&k| rejection_name(k) == field)
            .and_then(|k| {
                self.rejected
                    .get(driver as usize * REJECTION_KINDS + k)
                    .map(|c| c.load(Ordering::Relaxed))
            })
            .unwrap_or(0)
    }
}
