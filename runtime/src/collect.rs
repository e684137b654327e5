//! Collecting the drivers' state frames of one HR-step into the fleet's
//! state slice: each frame's header and elements are checked
//! ([`shm_types::link::frames`]), accepted states are restamped for the
//! step being decided, and the AGVs of a lost driver or of a rejected
//! element are held at their last state, flagged `FAULT`, so the decision
//! core treats them as obstacles. Everything here runs in the waiting
//! phase, before the real-time window opens.
//!
//! # Lost and repeated samples
//! A live driver's frame for a step the loop already has from it (same
//! header step as the last accepted one) is a *repeat*: a duplicated
//! sample, or the driver's heartbeat (the driver re-publishes its last
//! state frame when no new command arrived for 200 ms). Repeats are
//! ignored and counted ([`Event::Repeat`]), with one exception. In
//! lockstep, a repeat from a driver that has not yet delivered the step
//! being collected, arriving at least [`RESEND_AFTER`] after the loop
//! began collecting it (its commands went out then), means the driver
//! never got the commands for this step (lost command frame): [`Collector::intake`] publishes that driver's
//! command frame for the step again ([`Event::Retransmit`]), at most once
//! per [`RESEND_AFTER`]. `Collector::cmds` still holds exactly those commands
//! (they change only in the next control step), so nothing is copied.
//! This happens in the waiting phase: the driver has not delivered, so
//! the real-time window has not begun. A lost state frame needs nothing
//! here: the driver's heartbeat delivers it. Repeats do not refresh the
//! driver's liveness: a driver that keeps repeating and never delivers is
//! lost after the driver timeout like a silent one. The wall clock does
//! not retransmit: the next tick's commands supersede a lost frame.
//!
//! A driver that rejoins (lockstep) with a frame for an earlier step than
//! the one being collected then answers the commands published while it
//! was lost: frames after its join frame and before the step being
//! collected are catch-up, ignored like repeats (and remembered as its last
//! step, so that a repeat of them still triggers a retransmit).

use super::clock::Clock;
use super::config::RuntimeConfig;
use super::telemetry::{Event, LossReason, TelemetryTx};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use shm_types::link::{
    ControllerPorts, DriverLink, FrameFault, check_element, check_header, driver_of_node,
};
use shm_types::{AgvCommand, AgvState, NONE_ID, state_flags};
use std::ops::Range;
use std::time::{Duration, Instant};

/// A repeat of a driver's last frame arriving this long after the loop
/// began collecting the step (i.e. after that step's commands went out) is
/// the heartbeat of a driver still waiting for its commands; a duplicate,
/// or a heartbeat that crossed the commands, arrives sooner. Also the
/// shortest time between two retransmits to one driver.
pub const RESEND_AFTER: Duration = Duration::from_millis(50);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum DriverStatus {
    /// No frame yet.
    Waiting,
    Live,
    Lost,
}

#[derive(Debug, Clone)]
pub(crate) struct Slot {
    pub(crate) range: Range<usize>,
    pub(crate) status: DriverStatus,
    /// Header step of the last accepted frame.
    pub(crate) last_step: Option<u64>,
    /// A frame for the step being collected was accepted.
    pub(crate) fresh: bool,
    last_seen: Instant,
    /// Last retransmit of commands to this driver.
    resent_at: Option<Instant>,
}

/// What [`Collector::accept`] made of a valid frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Accepted {
    /// Its states were taken.
    Used,
    /// A repeat of the last accepted frame: ignored.
    Repeat,
    /// A repeat from a driver waiting for the commands of the step being
    /// collected: send them again.
    Resend,
}

/// The fleet's states as the drivers' frames deliver them, and the
/// commands of the last step; every buffer sized at construction.
pub(crate) struct Collector {
    clock: Clock,
    drivers: u32,
    pub(crate) slots: Vec<Slot>,
    pub(crate) states: Vec<AgvState>,
    pub(crate) cmds: Vec<AgvCommand>,
    pub(crate) held: Vec<bool>,
    /// Instant the last needed frame of the current step arrived.
    pub(crate) complete_at: Instant,
    /// Newest `sent_ns` among the current step's frames: when the last
    /// state of the step was published (0: none yet).
    pub(crate) newest_sent_ns: u64,
    /// Largest `peer_ns` among them: the whole loop of the previous step
    /// as the slowest driver saw it (0: unknown).
    pub(crate) loop_ns: u64,
    /// Step of the last `intake` call, and when its collection began
    /// (just after its commands were published).
    collecting: Option<u64>,
    collecting_since: Instant,
    /// Start-up is over: joining frames may no longer be ahead.
    running: bool,
}

impl Collector {
    pub(crate) fn new(cfg: &RuntimeConfig) -> Collector {
        let now = Instant::now();
        Collector {
            clock: cfg.clock,
            drivers: cfg.link.drivers,
            slots: (0..cfg.link.drivers)
                .map(|d| Slot {
                    range: cfg.link.range(d),
                    status: DriverStatus::Waiting,
                    last_step: None,
                    fresh: false,
                    last_seen: now,
                    resent_at: None,
                })
                .collect(),
            states: (0..cfg.link.agents)
                .map(|i| AgvState {
                    agv_id: i as u32,
                    flags: state_flags::FAULT,
                    ..AgvState::default()
                })
                .collect(),
            cmds: vec![AgvCommand::default(); cfg.link.agents],
            held: vec![true; cfg.link.agents],
            complete_at: now,
            newest_sent_ns: 0,
            loop_ns: 0,
            collecting: None,
            collecting_since: now,
            running: false,
        }
    }

    /// Ends start-up: adopts the fleet's step (see the module docs) and
    /// refuses drivers outside `window` of it. Returns the step.
    pub(crate) fn adopt_fleet_step(&mut self, window: u64, tel: &mut TelemetryTx) -> u64 {
        let reported: Vec<(u64, usize)> = self
            .slots
            .iter()
            .filter_map(|s| s.last_step.map(|t| (t, s.range.len())))
            .collect();
        // The window [lo, lo + window] holding the most AGVs; ties keep
        // the earliest lo, which also keeps the smaller step.
        let mut best: Option<(usize, u64)> = None;
        for &(lo, _) in &reported {
            let agvs: usize = reported
                .iter()
                .filter(|&&(t, _)| t >= lo && t - lo <= window)
                .map(|&(_, n)| n)
                .sum();
            if best.is_none_or(|(n, l)| agvs > n || (agvs == n && lo < l)) {
                best = Some((agvs, lo));
            }
        }
        let Some((_, lo)) = best else {
            self.running = true;
            return 0;
        };
        let within = |t: u64| t >= lo && t - lo <= window;
        let fleet = reported
            .iter()
            .map(|&(t, _)| t)
            .filter(|&t| within(t))
            .max()
            .unwrap_or(lo);
        for d in 0..self.slots.len() {
            let Some(got) = self.slots[d].last_step.filter(|&t| !within(t)) else {
                continue;
            };
            tel.send(Event::Frame {
                step: fleet,
                driver: d as u32,
                agv: NONE_ID,
                fault: FrameFault::StepOutOfWindow { got, fleet, window },
            });
            self.lose(d as u32, fleet, LossReason::StepWindow, tel);
            self.slots[d].last_step = None;
        }
        self.running = true;
        fleet
    }

    pub(crate) fn live(&self) -> usize {
        self.slots
            .iter()
            .filter(|s| s.status == DriverStatus::Live)
            .count()
    }

    /// Every live driver delivered the step being collected (and one is live).
    pub(crate) fn complete(&self) -> bool {
        self.live() > 0
            && self
                .slots
                .iter()
                .all(|s| s.status != DriverStatus::Live || s.fresh)
    }

    /// Drains driver `d`'s subscriber, accepting or rejecting each frame.
    pub(crate) fn intake(
        &mut self,
        ports: &ControllerPorts,
        d: u32,
        t: u64,
        tel: &mut TelemetryTx,
    ) {
        if self.collecting != Some(t) {
            self.collecting = Some(t);
            self.collecting_since = Instant::now();
            self.newest_sent_ns = 0;
            self.loop_ns = 0;
        }
        let link = &ports.links[d as usize];
        loop {
            let sample = match link.states.subscriber.receive() {
                Ok(Some(s)) => s,
                Ok(None) => return,
                Err(_) => {
                    tel.send(Event::Frame {
                        step: t,
                        driver: d,
                        agv: NONE_ID,
                        fault: FrameFault::Receive,
                    });
                    return;
                }
            };
            let header = *sample.user_header();
            let payload = sample.payload();
            match self.accept(d, t, &header, payload, tel) {
                Ok(Accepted::Used) => {}
                Ok(Accepted::Repeat) => tel.send(Event::Repeat { step: t, driver: d }),
                Ok(Accepted::Resend) => self.resend(link, d, t, tel),
                Err(fault) => tel.send(Event::Frame {
                    step: t,
                    driver: d,
                    agv: NONE_ID,
                    fault,
                }),
            }
        }
    }

    /// Publishes driver `d`'s command frame for step `t` again: the one the
    /// last control step published, still in `self.cmds`.
    fn resend(&self, link: &DriverLink, d: u32, t: u64, tel: &mut TelemetryTx) {
        let range = self.slots[d as usize].range.clone();
        let sent = link.commands.send(t, &self.cmds[range]).is_ok();
        tel.send(Event::Retransmit {
            step: t,
            driver: d,
            sent,
        });
    }

    /// Lockstep, after a rejoin: the driver answers the commands the loop
    /// published while it was lost, so it reports steps after its join
    /// frame but before the one being collected. They are not faults.
    fn catching_up(&self, d: u32, t: u64, step: u64) -> bool {
        self.clock == Clock::Lockstep
            && step < t
            && self.slots[d as usize].last_step.is_some_and(|l| step > l)
    }

    /// A live driver repeated its last accepted frame: a duplicate, or (see
    /// the module docs) a driver that never got the commands for `t`.
    fn repeat(&mut self, d: u32, t: u64) -> Accepted {
        let now = Instant::now();
        let lockstep = self.clock == Clock::Lockstep;
        let quiet = |since: Instant| now.duration_since(since) >= RESEND_AFTER;
        // A heartbeat sent just before the commands arrived crosses them:
        // only a repeat well after they went out means they were lost.
        let commands_out_long_ago = quiet(self.collecting_since);
        let slot = &mut self.slots[d as usize];
        let waiting = lockstep
            && t > 0
            && !slot.fresh
            && commands_out_long_ago
            && slot.resent_at.is_none_or(quiet);
        if waiting {
            slot.resent_at = Some(now);
            Accepted::Resend
        } else {
            Accepted::Repeat
        }
    }

    fn accept(
        &mut self,
        d: u32,
        t: u64,
        header: &shm_types::FrameHeader,
        payload: &[AgvState],
        tel: &mut TelemetryTx,
    ) -> Result<Accepted, FrameFault> {
        let slot = &self.slots[d as usize];
        check_header(header, payload.len(), d, &slot.range)?;
        let joining = slot.status != DriverStatus::Live;
        if joining && self.running && header.step > t {
            return Err(FrameFault::StepAhead {
                got: header.step,
                want: t,
            });
        }
        if !joining {
            if slot.last_step == Some(header.step) {
                return Ok(self.repeat(d, t));
            }
            if self.catching_up(d, t, header.step) {
                self.slots[d as usize].last_step = Some(header.step);
                return Ok(Accepted::Repeat);
            }
            match self.clock {
                Clock::Lockstep if header.step != t => {
                    return Err(FrameFault::StepUnexpected {
                        got: header.step,
                        want: t,
                    });
                }
                Clock::WallClock { .. } if header.step > t => {
                    return Err(FrameFault::StepAhead {
                        got: header.step,
                        want: t,
                    });
                }
                Clock::WallClock { .. } => {
                    if let Some(last) = slot.last_step.filter(|&l| header.step < l) {
                        return Err(FrameFault::StepNotIncreasing {
                            got: header.step,
                            last,
                        });
                    }
                }
                Clock::Lockstep => {}
            }
        }
        let range = slot.range.clone();
        for (k, s) in payload.iter().enumerate() {
            let i = range.start + k;
            match check_element(s, k, header, &range) {
                Ok(()) => {
                    self.states[i] = AgvState { step: t, ..*s };
                    self.held[i] = false;
                }
                Err(fault) => {
                    tel.send(Event::Frame {
                        step: t,
                        driver: d,
                        agv: i as u32,
                        fault,
                    });
                    self.hold(i, t);
                }
            }
        }
        let slot = &mut self.slots[d as usize];
        slot.last_step = Some(header.step);
        slot.fresh = true;
        slot.last_seen = Instant::now();
        self.complete_at = slot.last_seen;
        self.newest_sent_ns = self.newest_sent_ns.max(header.sent_ns);
        self.loop_ns = self.loop_ns.max(header.peer_ns);
        if joining {
            slot.status = DriverStatus::Live;
            tel.send(Event::DriverJoined { step: t, driver: d });
        }
        Ok(Accepted::Used)
    }

    /// Last known state of AGV `i`, restamped for step `t`, flagged FAULT.
    pub(crate) fn hold(&mut self, i: usize, t: u64) {
        let s = &mut self.states[i];
        s.step = t;
        s.agv_id = i as u32;
        s.flags |= state_flags::FAULT;
        self.held[i] = true;
    }

    /// Driver `d`'s commands could not be published or its wake-up not
    /// raised: it is lost (its AGVs held from the next step), the rest of
    /// the fleet is served. Called inside the window: the latency clock
    /// is left alone.
    pub(crate) fn lose_publisher(&mut self, d: u32, t: u64, tel: &mut TelemetryTx) {
        let at = self.complete_at;
        self.lose(d, t, LossReason::Publish, tel);
        self.complete_at = at;
    }

    fn lose(&mut self, d: u32, t: u64, reason: LossReason, tel: &mut TelemetryTx) {
        let slot = &mut self.slots[d as usize];
        if slot.status == DriverStatus::Live {
            slot.status = DriverStatus::Lost;
            slot.fresh = false;
            // The step may now be complete: latency counts from here.
            self.complete_at = Instant::now();
            tel.send(Event::DriverLost {
                step: t,
                driver: d,
                reason,
            });
        }
    }

    /// Prepares the states of step `t` for the decision core: lost
    /// drivers' AGVs held at their last states; (wall clock) live drivers
    /// without a fresh frame keep their last states, restamped.
    pub(crate) fn prepare(&mut self, t: u64, tel: &mut TelemetryTx) {
        self.prepare_within(t, tel, u64::MAX);
    }

    /// [`Collector::prepare`], and a live driver whose newest frame is more
    /// than `tolerance` HR-steps old has its AGVs held: the decision core
    /// keeps their granted paths claimed for `command_latency_steps` only,
    /// so older positions may no longer be trusted as current.
    pub(crate) fn prepare_within(&mut self, t: u64, tel: &mut TelemetryTx, tolerance: u64) {
        for d in 0..self.slots.len() {
            let (status, fresh) = (self.slots[d].status, self.slots[d].fresh);
            let age = t.saturating_sub(self.slots[d].last_step.unwrap_or(0));
            if status == DriverStatus::Live && age > tolerance {
                for i in self.slots[d].range.clone() {
                    self.hold(i, t);
                }
            }
            if status == DriverStatus::Live && fresh {
                continue;
            }
            if status == DriverStatus::Live {
                tel.send(Event::Stale {
                    step: t,
                    driver: d as u32,
                });
            }
            for i in self.slots[d].range.clone() {
                if status == DriverStatus::Live {
                    self.states[i].step = t;
                } else {
                    self.hold(i, t);
                }
            }
        }
    }

    /// Driver timeouts of live drivers that have not delivered. Silence
    /// counts from the later of the driver's last frame and the moment
    /// this step's commands went out: a loop that waited for another
    /// driver must not blame this one for the wait.
    pub(crate) fn check_timeouts(&mut self, t: u64, timeout: Duration, tel: &mut TelemetryTx) {
        let now = Instant::now();
        let asked = self.collecting_since;
        for d in 0..self.drivers {
            let s = &self.slots[d as usize];
            if s.status == DriverStatus::Live
                && !s.fresh
                && now.duration_since(s.last_seen.max(asked)) > timeout
            {
                self.lose(d, t, LossReason::Timeout, tel);
            }
        }
    }

    /// Dead-node scan (not real-time: lists nodes, removes stale resources).
    pub(crate) fn scan_dead(&mut self, ports: &ControllerPorts, t: u64, tel: &mut TelemetryTx) {
        let mut dead = Vec::new();
        let _ = Node::<ipc::Service>::list(ports.node.config(), |state| {
            if let NodeState::Dead(view) = &state
                && let Some(details) = view.details()
                && let Some(d) = driver_of_node(details.name().as_str())
            {
                dead.push(d);
            }
            CallbackProgression::Continue
        });
        if !dead.is_empty() {
            ports.node.try_cleanup_dead_nodes();
        }
        for d in dead {
            if d < self.drivers {
                self.lose(d, t, LossReason::DeadNode, tel);
            }
        }
    }

    pub(crate) fn lost_drivers(&self) -> Vec<u32> {
        (0..self.drivers)
            .filter(|&d| self.slots[d as usize].status != DriverStatus::Live)
            .collect()
    }
}

#[cfg(test)]
mod tests;
