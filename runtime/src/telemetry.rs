//! Lock-free hand-off of telemetry from the real-time loop to a non-RT
//! thread: the loop pushes small `Copy` events into an `rtrb` ring (a full
//! ring drops the event and counts it, never blocks); the telemetry thread
//! pops them, records per-step latency (state received -> commands
//! published), control-step time and lockstep round trip in HDR
//! histograms, counts deadline misses, faults, driver events, repeated
//! frames and command retransmits, and prints faults naming driver, AGV
//! and field. Totals are exact even when the ring overflows: every event is
//! first counted in [`Counters`] (`counters.rs`), and the report takes its
//! totals from there; the ring carries details (latencies, messages).

use super::counters::{Counters, Rejections};
use hdrhistogram::Histogram as Hdr;
use prometheus_client::metrics::histogram::Histogram;
use shm_types::NONE_ID;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::thread::JoinHandle;
use std::time::Duration;

pub use super::events::{Event, LossReason};

/// The loop's end of the ring.
pub struct TelemetryTx {
    tx: rtrb::Producer<Event>,
    counters: Arc<Counters>,
}

impl TelemetryTx {
    /// Counts an event, then pushes it; a full ring drops the event (its
    /// count stays) and counts the drop.
    #[inline]
    pub fn send(&mut self, e: Event) {
        self.counters.count(&e);
        if self.tx.push(e).is_err() {
            self.counters.dropped_events.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Stores the step hook's count of completed tasks.
    #[inline]
    pub fn set_tasks_completed(&self, n: u64) {
        self.counters.tasks_completed.store(n, Ordering::Relaxed);
    }

    /// The exact totals, readable from any thread while the run goes on.
    pub fn counters(&self) -> Arc<Counters> {
        self.counters.clone()
    }

    /// Sends the end event (waiting for room: not for the real-time path).
    pub fn finish(mut self) {
        let mut e = Event::End;
        for _ in 0..10_000 {
            match self.tx.push(e) {
                Ok(()) => return,
                Err(rtrb::PushError::Full(back)) => {
                    e = back;
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
        }
    }
}

/// Totals of a run, from the telemetry thread.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TelemetryReport {
    /// Steps recorded.
    pub steps: u64,
    /// Latency (newest state published, or the tick -> commands
    /// published) p50, us.
    pub step_p50_us: u64,
    /// p99, us.
    pub step_p99_us: u64,
    /// Max, us.
    pub step_max_us: u64,
    /// `Controller::step` p50, us.
    pub control_p50_us: u64,
    /// `Controller::step` p99, us.
    pub control_p99_us: u64,
    /// Lockstep round trip (commands sent -> next states in) p50, us.
    pub round_trip_p50_us: u64,
    /// p99, us.
    pub round_trip_p99_us: u64,
    /// Max, us.
    pub round_trip_max_us: u64,
    /// The whole loop measured by the drivers (the step's window opened
    /// -> the last driver received its commands) p50, us.
    pub loop_p50_us: u64,
    /// p99, us.
    pub loop_p99_us: u64,
    /// Max, us.
    pub loop_max_us: u64,
    /// Steps over the deadline.
    pub deadline_misses: u64,
    /// Rejected frames or frame elements.
    pub frame_faults: u64,
    /// States rejected by the decision core.
    pub state_faults: u64,
    /// Driver-lost events.
    pub drivers_lost: u64,
    /// Driver (re)join events, including the initial joins.
    pub drivers_joined: u64,
    /// Wall clock: driver frames missing at a tick.
    pub stale_frames: u64,
    /// Repeated frames (duplicates, heartbeats) ignored.
    pub repeated_frames: u64,
    /// Command frames published again to a driver that missed them.
    pub retransmits: u64,
    /// Retransmits that could not be published.
    pub retransmit_failures: u64,
    /// Events dropped on a full ring (their counts are in the totals).
    pub dropped_events: u64,
    /// AGVs given to the macro policy, over all steps.
    pub inferences: u64,
    /// Of those, rows that ran the network.
    pub network_rows: u64,
    /// Rejections by driver and field, exact.
    pub rejections: Vec<Rejections>,
    /// The first faults, formatted (at most [`MAX_KEPT`]).
    pub first_faults: Vec<String>,
}

/// Fault messages kept in the report (and printed).
pub const MAX_KEPT: usize = 32;

/// Creates the ring and the counters of `drivers` drivers and starts the
/// telemetry thread. `log` prints faults and driver events to stderr as
/// they arrive (at most [`MAX_KEPT`] faults, then only counts).
pub fn start(
    capacity: usize,
    drivers: u32,
    log: bool,
) -> (TelemetryTx, JoinHandle<TelemetryReport>) {
    start_with(capacity, drivers, log, None)
}

/// [`start`], also observing every step's latency (seconds) into
/// `latency`, the histogram `/metrics` serves.
pub fn start_with(
    capacity: usize,
    drivers: u32,
    log: bool,
    latency: Option<Histogram>,
) -> (TelemetryTx, JoinHandle<TelemetryReport>) {
    let (tx, rx) = rtrb::RingBuffer::new(capacity.max(16));
    let counters = Arc::new(Counters::new(drivers));
    let totals = counters.clone();
    let handle = std::thread::Builder::new()
        .name("hirad-telemetry".into())
        .spawn(move || {
            let mut r = consume(rx, log, latency.as_ref());
            r.take_totals(&totals);
            r
        })
        .expect("spawning the telemetry thread");
    (TelemetryTx { tx, counters }, handle)
}

impl TelemetryReport {
    /// Replaces the ring's counts by the exact totals (the loop has
    /// finished sending when the thread ends).
    fn take_totals(&mut self, c: &Counters) {
        let get = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
        self.steps = get(&c.steps);
        self.deadline_misses = get(&c.deadline_misses);
        (self.frame_faults, self.state_faults) = c.rejected_total();
        self.drivers_lost = get(&c.drivers_lost);
        self.drivers_joined = get(&c.drivers_joined);
        self.stale_frames = get(&c.stale_frames);
        self.repeated_frames = get(&c.repeated_frames);
        self.retransmits = get(&c.retransmits);
        self.retransmit_failures = get(&c.retransmit_failures);
        self.dropped_events = get(&c.dropped_events);
        self.inferences = get(&c.inferences);
        self.network_rows = get(&c.network_rows);
        self.rejections = c.rejections();
    }
}

fn histogram() -> Hdr<u64> {
    Hdr::new_with_bounds(1, 3_600_000_000, 3).expect("static histogram bounds")
}

fn consume(
    mut rx: rtrb::Consumer<Event>,
    log: bool,
    seconds: Option<&Histogram>,
) -> TelemetryReport {
    let mut r = TelemetryReport::default();
    let (mut lat, mut ctl, mut rt) = (histogram(), histogram(), histogram());
    let mut lp = histogram();
    let note = |r: &mut TelemetryReport, msg: String| {
        if r.first_faults.len() < MAX_KEPT {
            if log {
                tracing::warn!(target: "hirad_runtime", "{msg}");
            }
            r.first_faults.push(msg);
        }
    };
    loop {
        let e = match rx.pop() {
            Ok(e) => e,
            Err(_) if rx.is_abandoned() => break,
            Err(_) => {
                std::thread::sleep(Duration::from_millis(2));
                continue;
            }
        };
        match e {
            Event::Step {
                latency_ns,
                control_ns,
                round_trip_ns,
                loop_ns,
                ..
            } => {
                if loop_ns > 0 {
                    lp.saturating_record((loop_ns / 1000).max(1));
                }
                lat.saturating_record((latency_ns / 1000).max(1));
                if let Some(h) = seconds {
                    h.observe(latency_ns as f64 * 1e-9);
                }
                ctl.saturating_record((control_ns / 1000).max(1));
                if round_trip_ns > 0 {
                    rt.saturating_record((round_trip_ns / 1000).max(1));
                }
            }
            Event::Frame {
                step,
                driver,
                agv,
                fault,
            } => {
                let who = if agv == NONE_ID {
                    String::from("frame")
                } else {
                    format!("AGV {agv}")
                };
                note(
                    &mut r,
                    format!("step {step}: driver {driver}: {who}: rejected: {fault}"),
                );
            }
            Event::State {
                step,
                driver,
                error,
            } => {
                note(
                    &mut r,
                    format!("step {step}: driver {driver}: {error}; held as obstacle"),
                );
            }
            Event::DriverLost {
                step,
                driver,
                reason,
            } => {
                let why = match reason {
                    LossReason::DeadNode => "node dead",
                    LossReason::Timeout => "timed out",
                    LossReason::Publish => "its commands could not be published",
                    LossReason::StepWindow => "its step is far from the fleet's",
                };
                if log {
                    tracing::warn!(
                        target: "hirad_runtime",
                        step, driver, reason = why,
                        "driver lost; its AGVs are held as obstacles"
                    );
                }
            }
            Event::DriverJoined { step, driver } => {
                if log && step > 0 {
                    tracing::info!(target: "hirad_runtime", step, driver, "driver joined");
                }
            }
            Event::Retransmit { step, driver, sent } => {
                if !sent {
                    note(
                        &mut r,
                        format!("step {step}: driver {driver}: retransmitting commands failed"),
                    );
                }
            }
            // Totals come from the counters (`take_totals`).
            Event::DeadlineMiss { .. } | Event::Stale { .. } | Event::Repeat { .. } => {}
            Event::End => break,
        }
    }
    r.step_p50_us = lat.value_at_quantile(0.5);
    r.step_p99_us = lat.value_at_quantile(0.99);
    r.step_max_us = lat.max();
    r.control_p50_us = ctl.value_at_quantile(0.5);
    r.control_p99_us = ctl.value_at_quantile(0.99);
    r.round_trip_p50_us = rt.value_at_quantile(0.5);
    r.round_trip_p99_us = rt.value_at_quantile(0.99);
    r.round_trip_max_us = rt.max();
    r.loop_p50_us = lp.value_at_quantile(0.5);
    r.loop_p99_us = lp.value_at_quantile(0.99);
    r.loop_max_us = lp.max();
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use hr_model::validate::StateError;
    use hr_model::validate::StateFault;
    use shm_types::link::FrameFault;

    #[test]
    fn thread_aggregates_events() {
        let (mut tx, h) = start(64, 2, false);
        for (i, us) in [10u64, 20, 30, 4_000].iter().enumerate() {
            tx.send(Event::Step {
                step: i as u64,
                latency_ns: us * 1000,
                control_ns: us * 500,
                round_trip_ns: 0,
                loop_ns: 0,
                moving: 1,
                inferences: 2,
                network_rows: 1,
            });
        }
        tx.send(Event::DeadlineMiss {
            step: 3,
            latency_ns: 4_000_000,
        });
        tx.send(Event::State {
            step: 2,
            driver: 1,
            error: StateError {
                agv: 7,
                fault: StateFault::Heading(9),
            },
        });
        tx.send(Event::Frame {
            step: 2,
            driver: 0,
            agv: NONE_ID,
            fault: FrameFault::Version { got: 3 },
        });
        tx.send(Event::Repeat { step: 4, driver: 1 });
        tx.send(Event::Retransmit {
            step: 5,
            driver: 1,
            sent: true,
        });
        tx.send(Event::Retransmit {
            step: 6,
            driver: 0,
            sent: false,
        });
        tx.finish();
        let r = h.join().unwrap();
        assert_eq!(r.steps, 4);
        assert_eq!((r.inferences, r.network_rows), (8, 4));
        assert_eq!(r.deadline_misses, 1);
        assert_eq!(r.state_faults, 1);
        assert_eq!(r.frame_faults, 1);
        assert_eq!(r.round_trip_p50_us, 0, "no round trips recorded");
        assert!(r.step_max_us >= 3_990 && r.step_max_us <= 4_010);
        assert!(r.first_faults[0].contains("AGV 7") && r.first_faults[0].contains("heading"));
        assert!(r.first_faults[1].contains("protocol_version"));
        assert_eq!((r.repeated_frames, r.retransmits), (1, 2));
        assert_eq!(r.retransmit_failures, 1);
        assert!(r.first_faults[2].contains("driver 0") && r.first_faults[2].contains("retransmit"));
    }

    #[test]
    fn a_full_ring_loses_details_never_counts() {
        let (mut tx, h) = start(16, 3, false);
        // The consumer drains concurrently; whatever it misses, the totals
        // are exact.
        for i in 0..10_000u64 {
            tx.send(Event::Stale { step: i, driver: 0 });
            tx.send(Event::DeadlineMiss {
                step: i,
                latency_ns: 1,
            });
            tx.send(Event::Frame {
                step: i,
                driver: 2,
                agv: 5,
                fault: FrameFault::StepAhead {
                    got: i + 9,
                    want: i,
                },
            });
        }
        tx.send(Event::State {
            step: 1,
            driver: 1,
            error: StateError {
                agv: 4,
                fault: StateFault::Heading(7),
            },
        });
        let live = tx.counters();
        tx.finish();
        let r = h.join().unwrap();
        assert!(r.dropped_events > 0, "the ring of 16 overflowed");
        assert_eq!((r.stale_frames, r.deadline_misses), (10_000, 10_000));
        assert_eq!((r.frame_faults, r.state_faults), (10_000, 1));
        assert_eq!(live.rejected(2, "step_ahead"), 10_000);
        assert_eq!(live.rejected(1, "state.heading"), 1);
        assert_eq!(r.rejections.len(), 2, "{:?}", r.rejections);
    }
}
