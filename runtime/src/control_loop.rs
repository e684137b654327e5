//! The controller's real-time loop: collect the state frames of step `t`
//! (lockstep or wall clock), validate them, run the decision core, publish
//! the commands for `t + 1`, hand telemetry to the non-RT thread, then call
//! the [`StepHook`] (goal assignment, monitoring) outside the measured
//! window. Between "last needed frame received" and "last command sent"
//! the loop allocates nothing and takes no lock of its own (iceoryx2's
//! `send`/`notify` are lock-free shared-memory operations; the WaitSet wait
//! and the periodic dead-node scan happen before, in the waiting phase).
//! Frames are collected, checked and held by the collector (`collect.rs`).

use super::clock::Clock;
use super::collect::{Collector, DriverStatus};
use super::config::RuntimeConfig;
use super::site::{self, LiveTx, Site, SiteError, SiteInputs};
use super::telemetry::{self, Event, TelemetryReport, TelemetryTx};
use crate::alloc_count;
use crate::rt::{self, Outcome, RtReport};
use controller::dvc::{Controller, StepError};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use shm_types::link::ports::DEAD_NOTIFIER_EVENT;
use shm_types::link::{ControllerPorts, OpenError, driver_of_agv};
use shm_types::{AgvState, NONE_ID};
use std::time::{Duration, Instant};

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
    /// The step's latency, last state published -> last command out, ns (0 for
    /// the start view).
    pub latency_ns: u64,
}

/// Called by [`run`] around the control steps, in the controller process.
pub trait StepHook {
    /// Once, with the first frames of every driver, before the first
    /// control step: set the initial goals here. `view.step` is 0 on a
    /// fresh run and the drivers' step when taking over a running fleet.
    fn on_start(&mut self, view: &StepView<'_>, ctl: &mut Controller) -> Result<Flow, HookError>;
    /// After the commands for `view.step + 1` were published.
    fn after_step(&mut self, view: &StepView<'_>, ctl: &mut Controller) -> Result<Flow, HookError>;
    /// Tasks completed so far (goals reached), for the live view and
    /// `hirad_tasks_completed_total`; read after every `after_step` while
    /// either is served.
    fn tasks_completed(&self) -> u64 {
        0
    }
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
    /// How the real-time set-up went (none: `--rt` not given).
    pub rt: Option<RtReport>,
    /// Allocations on the loop thread inside the real-time windows of the
    /// steps after the first [`STEADY_AFTER`] (none: the process does not
    /// run on [`crate::alloc_count::CountingAlloc`]).
    pub window_allocations: Option<WindowAllocations>,
}

/// Allocations inside the real-time windows, by phase.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WindowAllocations {
    /// In [`Controller::step`]: the decision core's own (0 by design).
    pub decide: u64,
    /// Publishing the command frames: iceoryx2 0.10 puts the shared state
    /// of every loaned sample in an `Rc` (upstream issue
    /// eclipse-iceoryx/iceoryx2#101), one heap allocation per frame.
    pub publish: u64,
    /// Command frames published in those windows.
    pub frames: u64,
}

/// Steps after which the loop counts as in steady state.
pub const STEADY_AFTER: u64 = 20;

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
    /// The live view or metrics address could not be served.
    #[error(transparent)]
    Site(#[from] SiteError),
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
    let served = cfg.web.is_some() || cfg.metrics.is_some();
    let latency = served.then(site::latency_histogram);
    let (mut tel, telemetry_thread) = telemetry::start_with(
        cfg.telemetry_capacity,
        cfg.link.drivers,
        cfg.log_events,
        latency.clone(),
    );
    let mut site = None;
    if let Some(latency) = latency {
        let inputs = SiteInputs {
            link: cfg.link.clone(),
            map: ctl.base_map().clone(),
            deadline_us: cfg.deadline.as_micros() as u64,
            counters: tel.counters(),
            latency,
        };
        match Site::start(cfg.web, cfg.metrics, inputs) {
            Ok(s) => site = Some(s),
            Err(e) => {
                tel.finish();
                let _ = telemetry_thread.join();
                return Err(e.into());
            }
        }
    }
    let (server, mut live) = site.map_or((None, None), |(s, l)| (Some(s), Some(l)));
    // After the telemetry and site threads: they must not inherit the
    // real-time class.
    let rt = cfg.rt.as_ref().map(rt::setup);
    for part in rt.iter().flat_map(|r| [&r.memory, &r.scheduler, &r.cpu]) {
        match part {
            Outcome::Applied(s) => tracing::info!("--rt: {s}"),
            Outcome::Refused(s) => tracing::warn!("--rt: {s}"),
        }
    }
    let mut window_allocations = WindowAllocations::default();
    let result = run_with(
        cfg,
        &ports,
        ctl,
        hook,
        &mut tel,
        live.as_mut(),
        &mut window_allocations,
    );
    for link in &ports.links {
        let _ = link.send_end();
    }
    drop(server);
    tel.finish();
    let telemetry = telemetry_thread.join().unwrap_or_default();
    let (steps, end, lost_drivers) = result?;
    Ok(RunReport {
        steps,
        end,
        lost_drivers,
        telemetry,
        rt,
        window_allocations: alloc_count::installed().then_some(window_allocations),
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
    mut live: Option<&mut LiveTx>,
    window_allocations: &mut WindowAllocations,
) -> Result<(u64, EndReason, Vec<u32>), RunError> {
    let ws = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(ws_err)?;
    let mut guards = Vec::with_capacity(ports.links.len());
    for link in &ports.links {
        guards.push(
            ws.attach_notification(&link.states.listener)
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
                        let _ = link.states.listener.try_wait(|a| {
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

    let mut fleet = Collector::new(cfg);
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
        let all_live = fleet.slots.iter().all(|s| s.status == DriverStatus::Live);
        if all_live && changed_at.elapsed() >= STARTUP_SETTLE {
            break;
        }
        if start.elapsed() > cfg.startup_timeout {
            let missing = (0..cfg.link.drivers)
                .filter(|&d| fleet.slots[d as usize].status != DriverStatus::Live)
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
    // The fleet's step: what the largest group of drivers agrees on (a
    // driver far from it is refused, see `collect.rs`). A driver behind
    // it (predecessor killed mid-publish, driver restarted from older
    // vehicle states) runs the missing steps under its vehicles' watchdog:
    // its AGVs are held as obstacles until it reports the step they are
    // really at.
    let t0 = fleet.adopt_fleet_step(cfg.step_window, tel);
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
        latency_ns: 0,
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
        // The window opens when the last state of the step was published
        // (lockstep: the drivers' clock, so time this loop spent before
        // taking the frames in counts) or at the tick.
        let received = match cfg.clock {
            Clock::Lockstep => fleet.complete_at,
            Clock::WallClock { .. } => Instant::now(),
        };
        let now_ns = shm_types::monotonic_ns();
        let opened_ns = match cfg.clock {
            Clock::Lockstep if fleet.newest_sent_ns > 0 && fleet.newest_sent_ns <= now_ns => {
                fleet.newest_sent_ns
            }
            Clock::Lockstep => now_ns.saturating_sub(received.elapsed().as_nanos() as u64),
            Clock::WallClock { .. } => now_ns,
        };
        let round_trip_ns = match (cfg.clock, published_at) {
            (Clock::Lockstep, Some(p)) => received.saturating_duration_since(p).as_nanos() as u64,
            _ => 0,
        };
        let allocs_before = alloc_count::thread_allocations();
        let c0 = Instant::now();
        let stats = ctl.step(t, &fleet.states, &mut fleet.cmds)?;
        let allocs_decided = alloc_count::thread_allocations();
        let control_ns = c0.elapsed().as_nanos() as u64;
        // A driver whose port fails is lost; the others are served.
        for (d, link) in ports.links.iter().enumerate() {
            let range = fleet.slots[d].range.clone();
            if link
                .commands
                .publish_with(t + 1, &fleet.cmds[range], opened_ns)
                .is_err()
            {
                fleet.lose_publisher(d as u32, t, tel);
            }
        }
        for (d, link) in ports.links.iter().enumerate() {
            if link.commands.wake().is_err() {
                fleet.lose_publisher(d as u32, t, tel);
            }
        }
        let done = Instant::now();
        let latency_ns = shm_types::monotonic_ns().saturating_sub(opened_ns);
        if steps >= STEADY_AFTER {
            window_allocations.decide += allocs_decided - allocs_before;
            window_allocations.publish += alloc_count::thread_allocations() - allocs_decided;
            window_allocations.frames += ports.links.len() as u64;
        }
        published_at = Some(done);
        // ---- end of the real-time window ----
        steps += 1;
        tel.send(Event::Step {
            step: t,
            latency_ns,
            control_ns,
            round_trip_ns,
            loop_ns: fleet.loop_ns,
            moving: stats.moving,
            inferences: stats.inferences,
            network_rows: stats.network_rows,
        });
        if latency_ns > cfg.deadline.as_nanos() as u64 {
            tel.send(Event::DeadlineMiss {
                step: t,
                latency_ns,
            });
        }
        if stats.invalid_states > 0 {
            // A held AGV's state is the last one received, restamped: its
            // fault was reported when it arrived.
            for e in ctl
                .last_faults()
                .iter()
                .filter(|e| !fleet.held.get(e.agv as usize).copied().unwrap_or(false))
            {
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
            latency_ns,
        };
        if let Some(l) = live.as_deref_mut() {
            l.offer(t, latency_ns / 1000, &fleet.states, &fleet.held);
        }
        if hook.after_step(&view, ctl).map_err(RunError::Hook)? == Flow::Stop {
            stop = true;
        }
        // Only the live view and the metrics read it (a hook may count in
        // O(fleet)).
        if live.is_some() {
            tel.set_tasks_completed(hook.tasks_completed());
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
