//! The controller's real-time loop: collect the state frames of step `t`
//! (lockstep or wall clock), validate them, run the decision core, publish
//! the commands for `t + 1`, hand telemetry to the non-RT thread, then call
//! the [`StepHook`] (goal assignment, monitoring) outside the measured
//! window. Between "last needed frame received" and "last command sent"
//! the loop allocates nothing and takes no lock of its own (iceoryx2's
//! `send`/`notify` are lock-free shared-memory operations; the WaitSet wait
//! and the periodic dead-node scan happen before, in the waiting phase).
//!
//! # Lost and repeated samples
//! A live driver's frame for a step the loop already has from it (same
//! header step as the last accepted one) is a *repeat*: a duplicated
//! sample, or the driver's heartbeat (`agv-sim drive` re-publishes its last
//! state frame when no new command arrived for 200 ms). Repeats are
//! ignored and counted ([`Event::Repeat`]), with one exception. In
//! lockstep, a repeat from a driver that has not yet delivered the step
//! being collected, arriving at least [`RESEND_AFTER`] after the loop
//! began collecting it (its commands went out then), means the driver
//! never got the commands for this step (lost command frame): [`Fleet::intake`] publishes that driver's
//! command frame for the step again ([`Event::Retransmit`]), at most once
//! per [`RESEND_AFTER`]. `fleet.cmds` still holds exactly those commands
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
use super::telemetry::{self, Event, LossReason, TelemetryReport, TelemetryTx};
use controller::dvc::{Controller, StepError};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use shm_types::link::ports::DEAD_NOTIFIER_EVENT;
use shm_types::link::{
    ControllerPorts, DriverLink, FrameFault, OpenError, SendFrameError, check_element,
    check_header, driver_of_agv, driver_of_node,
};
use shm_types::{AgvCommand, AgvState, NONE_ID, command_flags, state_flags};
use std::ops::Range;
use std::time::{Duration, Instant};

/// A repeat of a driver's last frame arriving this long after the loop
/// began collecting the step (i.e. after that step's commands went out) is
/// the heartbeat of a driver still waiting for its commands; a duplicate,
/// or a heartbeat that crossed the commands, arrives sooner. Also the
/// shortest time between two retransmits to one driver.
pub const RESEND_AFTER: Duration = Duration::from_millis(50);

/// Error type of hooks.
pub type HookError = Box<dyn std::error::Error + Send + Sync>;

/// Whether the run goes on after a hook call.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Keep stepping.
    Continue,
    /// End the run after this step.
    Stop,
}

/// What a hook sees: the states the controller used for `step`.
#[derive(Debug, Clone, Copy)]
pub struct StepView<'a> {
    /// HR-step of the states.
    pub step: u64,
    /// One state per AGV (fleet order).
    pub states: &'a [AgvState],
    /// True for AGVs held as obstacles this step: their driver is lost or
    /// their element of the frame was rejected (states are the last known).
    pub held: &'a [bool],
}

/// Called by [`run`] around the control steps, in the controller process.
pub trait StepHook {
    /// Once, with the first frames of every driver, before the first
    /// control step: set the initial goals here. `view.step` is 0 on a
    /// fresh run and the drivers' step when taking over a running fleet.
    fn on_start(&mut self, view: &StepView<'_>, ctl: &mut Controller) -> Result<Flow, HookError>;
    /// After the commands for `view.step + 1` were published.
    fn after_step(&mut self, view: &StepView<'_>, ctl: &mut Controller) -> Result<Flow, HookError>;
}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndReason {
    /// `max_steps` control steps ran.
    MaxSteps,
    /// The hook asked to stop.
    Hook,
    /// SIGINT or SIGTERM.
    Signal,
    /// No driver was live for `all_lost_timeout`.
    AllDriversLost,
}

/// Result of a run.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// Control steps run.
    pub steps: u64,
    /// Why it ended.
    pub end: EndReason,
    /// Drivers not live at the end.
    pub lost_drivers: Vec<u32>,
    /// Latency, faults and driver events.
    pub telemetry: TelemetryReport,
}

/// Errors of [`run`].
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The controller was built for another fleet size.
    #[error("controller has {controller} AGVs, run configuration {config}")]
    FleetMismatch {
        /// Controller's fleet.
        controller: usize,
        /// Configuration's fleet.
        config: usize,
    },
    /// Ports could not be opened.
    #[error(transparent)]
    Open(#[from] OpenError),
    /// The WaitSet failed.
    #[error("waitset: {0}")]
    WaitSet(String),
    /// Some drivers never sent a first frame.
    #[error("drivers {missing:?} sent no frame within {timeout:?}")]
    Startup {
        /// Drivers missing.
        missing: Vec<u32>,
        /// The startup timeout.
        timeout: Duration,
    },
    /// The decision core failed.
    #[error(transparent)]
    Step(#[from] StepError),
    /// The hook failed.
    #[error("step hook: {0}")]
    Hook(HookError),
    /// Commands could not be published.
    #[error("publishing commands: {0}")]
    Send(#[from] SendFrameError),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Status {
    /// No frame yet.
    Waiting,
    Live,
    Lost,
}

#[derive(Debug, Clone)]
struct Slot {
    range: Range<usize>,
    status: Status,
    /// Header step of the last accepted frame.
    last_step: Option<u64>,
    /// A frame for the step being collected was accepted.
    fresh: bool,
    last_seen: Instant,
    /// Last retransmit of commands to this driver.
    resent_at: Option<Instant>,
}

/// What [`Fleet::accept`] made of a valid frame.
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

/// Loop state, every buffer sized at construction.
struct Fleet {
    clock: Clock,
    drivers: u32,
    slots: Vec<Slot>,
    states: Vec<AgvState>,
    cmds: Vec<AgvCommand>,
    held: Vec<bool>,
    /// Instant the last needed frame of the current step arrived.
    complete_at: Instant,
    /// Step of the last `intake` call, and when its collection began
    /// (just after its commands were published).
    collecting: Option<u64>,
    collecting_since: Instant,
}

impl Fleet {
    fn new(cfg: &RuntimeConfig) -> Fleet {
        let now = Instant::now();
        Fleet {
            clock: cfg.clock,
            drivers: cfg.link.drivers,
            slots: (0..cfg.link.drivers)
                .map(|d| Slot {
                    range: cfg.link.range(d),
                    status: Status::Waiting,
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
            collecting: None,
            collecting_since: now,
        }
    }

    fn live(&self) -> usize {
        self.slots
            .iter()
            .filter(|s| s.status == Status::Live)
            .count()
    }

    /// Every live driver delivered the step being collected (and one is live).
    fn complete(&self) -> bool {
        self.live() > 0
            && self
                .slots
                .iter()
                .all(|s| s.status != Status::Live || s.fresh)
    }

    /// Drains driver `d`'s subscriber, accepting or rejecting each frame.
    fn intake(&mut self, ports: &ControllerPorts, d: u32, t: u64, tel: &mut TelemetryTx) {
        if self.collecting != Some(t) {
            self.collecting = Some(t);
            self.collecting_since = Instant::now();
        }
        let link = &ports.links[d as usize];
        loop {
            let sample = match link.states.receive() {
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
        let sent = link.send_commands(t, &self.cmds[range]).is_ok();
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
        let joining = slot.status != Status::Live;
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
        if joining {
            slot.status = Status::Live;
            tel.send(Event::DriverJoined { step: t, driver: d });
        }
        Ok(Accepted::Used)
    }

    /// Last known state of AGV `i`, restamped for step `t`, flagged FAULT.
    fn hold(&mut self, i: usize, t: u64) {
        let s = &mut self.states[i];
        s.step = t;
        s.agv_id = i as u32;
        s.flags |= state_flags::FAULT;
        self.held[i] = true;
    }

    fn lose(&mut self, d: u32, t: u64, reason: LossReason, tel: &mut TelemetryTx) {
        let slot = &mut self.slots[d as usize];
        if slot.status == Status::Live {
            slot.status = Status::Lost;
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
    fn prepare(&mut self, t: u64, tel: &mut TelemetryTx) {
        self.prepare_within(t, tel, u64::MAX);
    }

    /// [`Fleet::prepare`], and a live driver whose newest frame is more
    /// than `tolerance` HR-steps old has its AGVs held: the decision core
    /// keeps their granted paths claimed for `command_latency_steps` only,
    /// so older positions may no longer be trusted as current.
    fn prepare_within(&mut self, t: u64, tel: &mut TelemetryTx, tolerance: u64) {
        for d in 0..self.slots.len() {
            let (status, fresh) = (self.slots[d].status, self.slots[d].fresh);
            let age = t.saturating_sub(self.slots[d].last_step.unwrap_or(0));
            if status == Status::Live && age > tolerance {
                for i in self.slots[d].range.clone() {
                    self.hold(i, t);
                }
            }
            if status == Status::Live && fresh {
                continue;
            }
            if status == Status::Live {
                tel.send(Event::Stale {
                    step: t,
                    driver: d as u32,
                });
            }
            for i in self.slots[d].range.clone() {
                if status == Status::Live {
                    self.states[i].step = t;
                } else {
                    self.hold(i, t);
                }
            }
        }
    }

    /// Driver timeouts of live drivers that have not delivered.
    fn check_timeouts(&mut self, t: u64, timeout: Duration, tel: &mut TelemetryTx) {
        let now = Instant::now();
        for d in 0..self.drivers {
            let s = &self.slots[d as usize];
            if s.status == Status::Live && !s.fresh && now.duration_since(s.last_seen) > timeout {
                self.lose(d, t, LossReason::Timeout, tel);
            }
        }
    }

    /// Dead-node scan (not real-time: lists nodes, removes stale resources).
    fn scan_dead(&mut self, ports: &ControllerPorts, t: u64, tel: &mut TelemetryTx) {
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

    /// The decision core answers a FAULT state with STOP | PAUSE, and a
    /// vehicle that reports PAUSED is held again: a latch. The loop's own
    /// holds (lost driver, rejected element) are about stale data, not an
    /// operator pause, so their commands keep STOP and drop PAUSE; the hold
    /// ends with the next valid state.
    fn unpause_held(&mut self) {
        for (c, &h) in self.cmds.iter_mut().zip(&self.held) {
            if h {
                c.flags &= !command_flags::PAUSE;
            }
        }
    }

    fn lost_drivers(&self) -> Vec<u32> {
        (0..self.drivers)
            .filter(|&d| self.slots[d as usize].status != Status::Live)
            .collect()
    }
}

/// Outcome of one wait.
enum Woke {
    Events { tick: bool, dead_event: bool },
    Signal,
}

/// Runs the control loop until `max_steps`, the hook stops it, a signal,
/// or every driver is lost. Opens the controller's node and ports itself.
pub fn run(
    cfg: &RuntimeConfig,
    ctl: &mut Controller,
    hook: &mut dyn StepHook,
) -> Result<RunReport, RunError> {
    if ctl.agents() != cfg.link.agents {
        return Err(RunError::FleetMismatch {
            controller: ctl.agents(),
            config: cfg.link.agents,
        });
    }
    let ports = ControllerPorts::open(&cfg.link)?;
    let (mut tel, telemetry_thread) = telemetry::start(cfg.telemetry_capacity, cfg.log_events);
    let result = run_with(cfg, &ports, ctl, hook, &mut tel);
    for link in &ports.links {
        let _ = link.send_end();
    }
    tel.finish();
    let telemetry = telemetry_thread.join().unwrap_or_default();
    let (steps, end, lost_drivers) = result?;
    Ok(RunReport {
        steps,
        end,
        lost_drivers,
        telemetry,
    })
}

fn ws_err(e: impl std::fmt::Debug) -> RunError {
    RunError::WaitSet(format!("{e:?}"))
}

fn run_with(
    cfg: &RuntimeConfig,
    ports: &ControllerPorts,
    ctl: &mut Controller,
    hook: &mut dyn StepHook,
    tel: &mut TelemetryTx,
) -> Result<(u64, EndReason, Vec<u32>), RunError> {
    let ws = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(ws_err)?;
    let mut guards = Vec::with_capacity(ports.links.len());
    for link in &ports.links {
        guards.push(
            ws.attach_notification(&link.states_listener)
                .map_err(ws_err)?,
        );
    }
    let tick_guard = match cfg.clock {
        Clock::WallClock { period } => Some(ws.attach_interval(period).map_err(ws_err)?),
        Clock::Lockstep => None,
    };
    let dead_id = EventId::new(DEAD_NOTIFIER_EVENT);
    let wait = |timeout: Duration| -> Result<Woke, RunError> {
        let (mut tick, mut dead_event) = (false, false);
        let r = ws
            .wait_and_process_once_with_timeout(
                |id| {
                    if tick_guard.as_ref().is_some_and(|g| id.has_event_from(g)) {
                        tick = true;
                    }
                    for link in &ports.links {
                        let _ = link.states_listener.try_wait(|a| {
                            if a.id == dead_id {
                                dead_event = true;
                            }
                        });
                    }
                    CallbackProgression::Continue
                },
                timeout,
            )
            .map_err(ws_err)?;
        Ok(match r {
            WaitSetRunResult::Interrupt | WaitSetRunResult::TerminationRequest => Woke::Signal,
            _ => Woke::Events { tick, dead_event },
        })
    };

    let mut fleet = Fleet::new(cfg);
    let slice = Duration::from_millis(50);

    // Startup: every driver's newest frame, whatever its step, so that a
    // restarted controller takes over running drivers. Nodes of a killed
    // predecessor are removed first so that its ports do not linger.
    // Once every driver reported, the steps must stay unchanged this long
    // (two driver heartbeats, 200 ms each) before the newest is adopted:
    // a command a killed predecessor published just before dying has then
    // been applied and reported.
    const STARTUP_SETTLE: Duration = Duration::from_millis(450);
    ports.node.try_cleanup_dead_nodes();
    let start = Instant::now();
    let mut changed_at = Instant::now();
    loop {
        let before: Vec<Option<u64>> = fleet.slots.iter().map(|s| s.last_step).collect();
        for d in 0..cfg.link.drivers {
            // A command of the predecessor may still be in flight: a live
            // driver's next frame may be one step on.
            let next = fleet.slots[d as usize].last_step.map_or(0, |s| s + 1);
            fleet.intake(ports, d, next, tel);
        }
        if fleet.slots.iter().map(|s| s.last_step).ne(before) {
            changed_at = Instant::now();
        }
        let all_live = fleet.slots.iter().all(|s| s.status == Status::Live);
        if all_live && changed_at.elapsed() >= STARTUP_SETTLE {
            break;
        }
        if start.elapsed() > cfg.startup_timeout {
            let missing = (0..cfg.link.drivers)
                .filter(|&d| fleet.slots[d as usize].status != Status::Live)
                .collect();
            return Err(RunError::Startup {
                missing,
                timeout: cfg.startup_timeout,
            });
        }
        if let Woke::Signal = wait(slice)? {
            return Ok((0, EndReason::Signal, fleet.lost_drivers()));
        }
    }
    // The newest step any driver reports. A driver behind it (predecessor
    // killed mid-publish, driver restarted from older vehicle states) runs
    // the missing steps under its vehicles' watchdog: its AGVs are held as
    // obstacles until it reports the step they are really at.
    let t0 = fleet
        .slots
        .iter()
        .filter_map(|s| s.last_step)
        .max()
        .unwrap_or(0);
    for s in &mut fleet.states {
        s.step = t0;
    }
    for d in 0..fleet.slots.len() {
        if fleet.slots[d].last_step.is_some_and(|s| s < t0) {
            for i in fleet.slots[d].range.clone() {
                fleet.hold(i, t0);
            }
        }
    }
    fleet.prepare(t0, tel);
    // The settle wait is not step latency: the first step counts from here.
    fleet.complete_at = Instant::now();
    let view = StepView {
        step: t0,
        states: &fleet.states,
        held: &fleet.held,
    };
    let mut stop = hook.on_start(&view, ctl).map_err(RunError::Hook)? == Flow::Stop;

    // A vehicle may still execute up to `command_latency_steps` commands
    // of a previous controller, whose grants this one never saw: grant
    // nothing until they are spent.
    ctl.hold_all_until(t0 + ctl.config().command_latency_steps as u64 + 1);
    let mut t = t0;
    let mut last_scan = Instant::now();
    let mut last_live = Instant::now();
    let mut published_at: Option<Instant> = None;
    let mut steps = 0u64;
    loop {
        // ---- real-time window: states of step t are in `fleet` ----
        let received = match cfg.clock {
            Clock::Lockstep => fleet.complete_at,
            Clock::WallClock { .. } => Instant::now(),
        };
        let round_trip_ns = match (cfg.clock, published_at) {
            (Clock::Lockstep, Some(p)) => received.saturating_duration_since(p).as_nanos() as u64,
            _ => 0,
        };
        let c0 = Instant::now();
        let stats = ctl.step(t, &fleet.states, &mut fleet.cmds)?;
        let control_ns = c0.elapsed().as_nanos() as u64;
        fleet.unpause_held();
        for (link, slot) in ports.links.iter().zip(&fleet.slots) {
            link.publish_commands(t + 1, &fleet.cmds[slot.range.clone()])?;
        }
        for link in &ports.links {
            link.wake()?;
        }
        let done = Instant::now();
        let latency_ns = done.duration_since(received).as_nanos() as u64;
        published_at = Some(done);
        // ---- end of the real-time window ----
        steps += 1;
        tel.send(Event::Step {
            step: t,
            latency_ns,
            control_ns,
            round_trip_ns,
            moving: stats.moving,
        });
        if latency_ns > cfg.deadline.as_nanos() as u64 {
            tel.send(Event::DeadlineMiss {
                step: t,
                latency_ns,
            });
        }
        if stats.invalid_states > 0 {
            for e in ctl.last_faults() {
                tel.send(Event::State {
                    step: t,
                    driver: driver_of_agv(cfg.link.agents, cfg.link.drivers, e.agv)
                        .unwrap_or(NONE_ID),
                    error: *e,
                });
            }
        }
        let view = StepView {
            step: t,
            states: &fleet.states,
            held: &fleet.held,
        };
        if hook.after_step(&view, ctl).map_err(RunError::Hook)? == Flow::Stop {
            stop = true;
        }
        if stop {
            return Ok((steps, EndReason::Hook, fleet.lost_drivers()));
        }
        if t + 1 >= cfg.max_steps {
            return Ok((steps, EndReason::MaxSteps, fleet.lost_drivers()));
        }
        t += 1;
        for s in &mut fleet.slots {
            s.fresh = false;
        }
        // Operator requests: honoured by the decisions of step t.
        ports
            .operator
            .drain(t, |req| super::operator::apply(ctl, req));

        // ---- waiting phase: collect the frames of step t ----
        loop {
            for d in 0..cfg.link.drivers {
                fleet.intake(ports, d, t, tel);
            }
            if fleet.live() > 0 {
                last_live = Instant::now();
            } else if last_live.elapsed() > cfg.all_lost_timeout {
                return Ok((steps, EndReason::AllDriversLost, fleet.lost_drivers()));
            }
            if cfg.clock == Clock::Lockstep {
                if fleet.complete() {
                    break;
                }
                fleet.check_timeouts(t, cfg.driver_timeout, tel);
                if fleet.complete() {
                    break;
                }
            }
            let (tick, dead_event) = match wait(slice.min(cfg.clock.period()))? {
                Woke::Signal => return Ok((steps, EndReason::Signal, fleet.lost_drivers())),
                Woke::Events { tick, dead_event } => (tick, dead_event),
            };
            if dead_event || last_scan.elapsed() > cfg.liveness_period {
                fleet.scan_dead(ports, t, tel);
                last_scan = Instant::now();
            }
            if tick {
                for d in 0..cfg.link.drivers {
                    fleet.intake(ports, d, t, tel);
                }
                fleet.check_timeouts(t, cfg.driver_timeout, tel);
                break;
            }
        }
        fleet.prepare_within(t, tel, ctl.config().command_latency_steps as u64);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::{FrameHeader, PROTOCOL_VERSION};

    /// Driver 0's frame (AGVs 0..2 of a fleet of 4) for `step`.
    fn frame(step: u64) -> (FrameHeader, Vec<AgvState>) {
        let header = FrameHeader {
            protocol_version: PROTOCOL_VERSION,
            driver_id: 0,
            step,
            count: 2,
            reserved: 0,
        };
        let states = (0..2)
            .map(|i| AgvState {
                agv_id: i,
                step,
                ..AgvState::default()
            })
            .collect();
        (header, states)
    }

    fn fleet(clock: Clock) -> Fleet {
        let cfg = RuntimeConfig::builder(4, 2).clock(clock).build().unwrap();
        Fleet::new(&cfg)
    }

    fn offer(
        f: &mut Fleet,
        t: u64,
        step: u64,
        tel: &mut TelemetryTx,
    ) -> Result<Accepted, FrameFault> {
        let (h, p) = frame(step);
        f.accept(0, t, &h, &p, tel)
    }

    /// The loop stepped: collecting `t`, whose commands just went out.
    fn next_step(f: &mut Fleet, t: u64) {
        f.slots[0].fresh = false;
        f.collecting = Some(t);
        f.collecting_since = Instant::now();
    }

    #[test]
    fn lockstep_repeat_long_after_the_commands_went_out_is_a_retransmit() {
        let (mut tel, h) = telemetry::start(64, false);
        let mut f = fleet(Clock::Lockstep);
        assert_eq!(offer(&mut f, 4, 4, &mut tel), Ok(Accepted::Used));
        assert_eq!(offer(&mut f, 4, 4, &mut tel), Ok(Accepted::Repeat), "fresh");
        next_step(&mut f, 5);
        // A duplicate, or a heartbeat that crossed the commands: ignored.
        assert_eq!(offer(&mut f, 5, 4, &mut tel), Ok(Accepted::Repeat));
        f.collecting_since -= RESEND_AFTER;
        assert_eq!(offer(&mut f, 5, 4, &mut tel), Ok(Accepted::Resend));
        assert_eq!(
            offer(&mut f, 5, 4, &mut tel),
            Ok(Accepted::Repeat),
            "rate limit"
        );
        f.slots[0].resent_at = f.slots[0].resent_at.map(|r| r - RESEND_AFTER);
        assert_eq!(offer(&mut f, 5, 4, &mut tel), Ok(Accepted::Resend));
        assert_eq!(offer(&mut f, 5, 5, &mut tel), Ok(Accepted::Used));
        assert_eq!(offer(&mut f, 5, 5, &mut tel), Ok(Accepted::Repeat));
        assert!(f.slots[0].fresh && f.slots[0].last_step == Some(5));
        tel.finish();
        h.join().unwrap();
    }

    #[test]
    fn wall_clock_ignores_repeats_without_retransmitting() {
        let (mut tel, h) = telemetry::start(64, false);
        let mut f = fleet(Clock::WallClock {
            period: Duration::from_millis(100),
        });
        assert_eq!(offer(&mut f, 4, 4, &mut tel), Ok(Accepted::Used));
        next_step(&mut f, 5);
        f.collecting_since -= RESEND_AFTER;
        assert_eq!(offer(&mut f, 5, 4, &mut tel), Ok(Accepted::Repeat));
        tel.finish();
        h.join().unwrap();
    }

    #[test]
    fn rejoined_driver_catching_up_is_ignored_not_a_fault() {
        let (mut tel, h) = telemetry::start(64, false);
        let mut f = fleet(Clock::Lockstep);
        // Rejoins at step 10 with its frame of step 7.
        assert_eq!(offer(&mut f, 10, 7, &mut tel), Ok(Accepted::Used));
        assert_eq!(f.states[1].step, 10, "taken as current");
        next_step(&mut f, 11);
        // Answers to commands 8..=10, published while it was lost.
        assert_eq!(offer(&mut f, 11, 9, &mut tel), Ok(Accepted::Repeat));
        assert_eq!(offer(&mut f, 11, 10, &mut tel), Ok(Accepted::Repeat));
        assert_eq!(f.slots[0].last_step, Some(10));
        assert!(!f.slots[0].fresh, "catch-up frames are not step 11");
        // A repeat of the newest catch-up frame can still ask for step 11.
        f.collecting_since -= RESEND_AFTER;
        assert_eq!(offer(&mut f, 11, 10, &mut tel), Ok(Accepted::Resend));
        assert_eq!(offer(&mut f, 11, 11, &mut tel), Ok(Accepted::Used));
        next_step(&mut f, 12);
        assert_eq!(
            offer(&mut f, 12, 9, &mut tel),
            Err(FrameFault::StepUnexpected { got: 9, want: 12 }),
            "going back is still a fault"
        );
        tel.finish();
        h.join().unwrap();
    }
}
