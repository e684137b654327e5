//! `agv-driver`: one vehicle-driver process of the multi-process loop
//! (the link: [`shm_types::link`]). It owns the contiguous AGV range
//! `driver_range(agents, drivers, d)`, starts them at rest on the
//! scenario's start grids (the same seeded scenario the controller
//! builds), publishes their states as one `[AgvState]` slice per HR-step
//! and notifies the controller; on each command frame it advances every
//! vehicle with [`crate::vehicle::integrate`], whose watchdog brakes a
//! vehicle whose command is missing, stale or foreign.
//!
//! Step protocol: the first frame (step 0, "hello") is published at once;
//! on the first command the driver adopts the controller's step (this is
//! also how a restarted driver rejoins). A command frame for step `s`
//! advances the vehicles to `s`; if steps were skipped (wall clock, or a
//! restart), the skipped ones run under the watchdog. A command for a step
//! before the last one applied can only come from a controller that counts
//! from a lower step (a new run or a restarted controller): the driver
//! adopts it too. An end-of-run frame ends the process; so do SIGINT/SIGTERM
//! and a silent controller (`--idle-exit`).
//!
//! # Lost and repeated samples
//! `--drop-states P` does not publish a state frame with probability P,
//! `--dup-states P` publishes it twice, `--drop-commands P` receives a
//! command frame and discards it as if it were lost (seeded by
//! `--fault-seed`; the end-of-run frame is never dropped, a lost one is
//! covered by `--idle-exit`). Recovery makes a lost sample cost latency,
//! not the driver:
//! - **Heartbeat**: when no new command arrived for [`HEARTBEAT`], the
//!   driver publishes its last state frame again, same step, and repeats
//!   that every [`HEARTBEAT`]. Before the first command this is the
//!   repeated hello; later it is what a restarted controller sees first.
//! - A dropped state frame of step `s` reaches the controller with the
//!   first heartbeat: it was waiting for `s`, it takes it and goes on.
//! - A dropped command frame for `s` leaves the driver at `s - 1`; its
//!   heartbeat repeats `s - 1`, which the controller recognises as "never
//!   got `s`" and answers by sending the command frame for `s` again
//!   (`controller::runtime::control_loop`, same section).
//! - Duplicates are harmless on both sides: the controller ignores a frame
//!   for a step it already has from that driver, the driver a command for
//!   a step it already applied.
//!
//! # Vehicle faults
//! `--faults PCT` puts one [`FaultLayer`] over this driver's AGVs, applied
//! exactly as the in-process [`crate::runner::Episode`] does: commands go
//! through [`FaultLayer::filter_commands`] before integration, states
//! through [`FaultLayer::mark_states`] after. Halters, delayers and (with
//! `--late K`) late vehicles all come from the layer. Its seed is
//! `--fault-seed` (default `--seed`) mixed with the driver id, so the
//! drivers of a run pick different vehicles.
//!
//! # Kill and restart
//! With `--vehicle-state FILE` the driver writes its vehicles' states to
//! FILE after every step it integrates, before publishing them
//! ([`state_file`]: temp file + rename). A driver started with an existing
//! FILE resumes from it: the vehicles are where they were at the saved
//! step. It publishes nothing until the first command arrives (or the
//! first heartbeat is due): the controller kept publishing commands to the
//! lost driver, so the next one tells the driver how far the run went; the
//! HR-steps in between run under the vehicles' own watchdog (they brake to
//! a stop), then the command is applied and the driver rejoins with states
//! that are true for the controller's step. Before opening its ports the
//! driver removes the stale iceoryx2 resources of a dead node of its own
//! name (its killed predecessor), so that the controller's dead-node scan
//! does not take the new driver for the dead one. FILE is removed at the
//! end of the run. A foreign or broken FILE is an error naming the file
//! and what is wrong.
//!
//! The file is written every step rather than every ~100 ms on purpose: a
//! restart from an older state would put vehicles back on grids they had
//! left, which the rest of the fleet may have entered since. The driver
//! simulates vehicles; it is not the controller's real-time window (the
//! cost per write is in the summary: `persist_max_us`).
//!
//! Fault injection for tests: `--inject-garbage AGV@STEP` publishes an
//! invalid heading for that AGV at that step, `--inject-foreign-id AGV@STEP`
//! publishes another driver's AGV id in that AGV's slot (the vehicles
//! themselves are unaffected).

mod options;
mod report;

use crate::faults::{FaultConfig, FaultLayer};
use crate::state_file::{RunIdentity, StateFile};
use crate::vehicle::{integrate, rest_state};
use hr_model::map::CoarseMap;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
pub use options::{DriveArgs, DriveError, Injection};
use options::{check_args, driver_seed};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use report::summary_json;
pub use report::{DriveEnd, DriveReport};
use shm_types::link::{DriverPorts, END_OF_RUN, LinkConfig, check_header, driver_node_name};
use shm_types::{AgvCommand, AgvState, heading, state_flags};
use std::ops::Range;
use std::time::{Duration, Instant};

/// With no new command for this long, the driver re-publishes its last
/// state frame (and again every period): recovery of lost samples, and
/// the heartbeat a (re)started controller sees. Twice the default
/// wall-clock period, so that a driver on the wall clock does not repeat
/// itself between two regular ticks.
pub const HEARTBEAT: Duration = Duration::from_millis(200);

/// Longest sleep in the WaitSet between checks of heartbeat and idle exit.
const WAIT_SLICE: Duration = Duration::from_millis(20);

/// Seeded loss and duplication of samples on the vehicle link.
struct LinkFaults {
    rng: ChaCha8Rng,
    drop_states: f64,
    dup_states: f64,
    drop_commands: f64,
}

impl LinkFaults {
    fn roll(&mut self, p: f64) -> bool {
        p > 0.0 && self.rng.random_bool(p)
    }
}

/// One driver: its vehicles, their faults, the link and the counters.
struct Driver<'a> {
    a: &'a DriveArgs,
    cfg: LinkConfig,
    range: Range<usize>,
    map: CoarseMap,
    /// Vehicles after HR-step `own`.
    states: Vec<AgvState>,
    /// The commands being applied (copied from the frame, then filtered).
    cmds: Vec<AgvCommand>,
    /// The last state frame, as published (or dropped), and its step.
    out: Vec<AgvState>,
    out_step: u64,
    /// Last step integrated; None until the first command (fresh start).
    own: Option<u64>,
    faults: Option<FaultLayer>,
    link: LinkFaults,
    file: Option<StateFile>,
    report: DriveReport,
    /// Last new command applied (or the start): heartbeat timer.
    last_new: Instant,
    /// Last heartbeat.
    last_beat: Instant,
    /// Last valid command frame of any step: idle timer.
    last_any: Instant,
    /// Latency of the last command frame applied, reported in the next
    /// state frame ([`shm_types::FrameHeader::peer_ns`]).
    loop_ns: u64,
}

/// Runs one driver until the end of the run.
pub fn run_drive(a: &DriveArgs) -> Result<DriveReport, DriveError> {
    let d = a.driver;
    let mut drv = Driver::new(a)?;
    drv.report.cleaned_predecessors = clean_dead_predecessor(&drv.cfg, d);
    let ports =
        DriverPorts::open(&drv.cfg, d).map_err(|source| DriveError::Open { driver: d, source })?;
    let ws_err = |e: &dyn std::fmt::Debug| DriveError::WaitSet {
        driver: d,
        reason: format!("{e:?}"),
    };
    let ws = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| ws_err(&e))?;
    let _guard = ws
        .attach_notification(&ports.commands.listener)
        .map_err(|e| ws_err(&e))?;
    let idle = Duration::from_secs_f64(a.idle_exit);
    drv.start(&ports)?;
    loop {
        let r = ws
            .wait_and_process_once_with_timeout(
                |_| {
                    let _ = ports.commands.listener.try_wait(|_| {});
                    CallbackProgression::Continue
                },
                WAIT_SLICE,
            )
            .map_err(|e| ws_err(&e))?;
        if matches!(
            r,
            WaitSetRunResult::Interrupt | WaitSetRunResult::TerminationRequest
        ) {
            return Ok(drv.finish(DriveEnd::Signal));
        }
        if let Some(end) = drv.drain(&ports)? {
            return Ok(drv.finish(end));
        }
        drv.heartbeat(&ports)?;
        if drv.last_any.elapsed() > idle {
            tracing::warn!(
                "driver {d}: no command for {:.1} s, exiting",
                idle.as_secs_f64()
            );
            return Ok(drv.finish(DriveEnd::Idle));
        }
    }
}

impl<'a> Driver<'a> {
    /// Checks the options, builds the vehicles (from the scenario or the
    /// state file) and their fault layer.
    fn new(a: &'a DriveArgs) -> Result<Driver<'a>, DriveError> {
        let d = a.driver;
        check_args(a)?;
        let cfg = a
            .link
            .config(a.fleet.agents)
            .map_err(|source| DriveError::Config { driver: d, source })?;
        let placed = a
            .fleet
            .place()
            .map_err(|source| DriveError::Scenario { driver: d, source })?;
        let starts = placed.starts();
        let range = cfg.range(d);
        for inj in [a.inject_garbage, a.inject_foreign_id]
            .into_iter()
            .flatten()
        {
            if !range.contains(&(inj.agv as usize)) {
                return Err(DriveError::Injection {
                    driver: d,
                    agv: inj.agv,
                });
            }
        }
        let map = placed.map;
        let mut states: Vec<AgvState> = range
            .clone()
            .map(|i| rest_state(&map, i as u32, starts[i], heading::UP, 0))
            .collect();
        let mut report = DriveReport::default();
        let mut own = None;
        let file = a.vehicle_state.as_deref().map(|p| {
            StateFile::new(
                p,
                RunIdentity {
                    map: a.fleet.map.to_string(),
                    seed: a.fleet.seed,
                    agents: a.fleet.agents,
                    drivers: a.link.drivers,
                    driver: d,
                },
            )
        });
        if let Some(f) = &file {
            let saved = f
                .load(&map, &range)
                .map_err(|source| DriveError::StateFile { driver: d, source })?;
            if let Some(saved) = saved {
                tracing::info!(
                    "driver {d}: resuming {} vehicles from {} at step {}",
                    saved.states.len(),
                    f.path().display(),
                    saved.step
                );
                states = saved.states;
                // The fault layer restarts with the process and re-decides
                // who is halted; a FAULT flag of the old layer would
                // otherwise stick forever (nobody left to clear it).
                for v in &mut states {
                    v.flags &= !shm_types::state_flags::FAULT;
                }
                own = Some(saved.step);
                report.resumed_from = Some(saved.step);
            }
        }
        let seed = driver_seed(a.fault_seed.unwrap_or(a.fleet.seed), d);
        let faults = a.faults.map(|fraction| {
            let config = FaultConfig {
                late_steps: a.late,
                ..FaultConfig::with_fraction(fraction, seed)
            };
            FaultLayer::new(config, range.len())
        });
        let now = Instant::now();
        Ok(Driver {
            a,
            cfg,
            cmds: vec![AgvCommand::default(); range.len()],
            out: states.clone(),
            out_step: own.unwrap_or(0),
            range,
            map,
            states,
            own,
            faults,
            link: LinkFaults {
                rng: ChaCha8Rng::seed_from_u64(seed ^ 0x11CC_D0D0),
                drop_states: a.drop_states,
                dup_states: a.dup_states,
                drop_commands: a.drop_commands,
            },
            file,
            report,
            last_new: now,
            last_beat: now,
            last_any: now,
            loop_ns: 0,
        })
    }

    /// A fresh driver says hello at once; a resumed one waits for the
    /// first command (or heartbeat) so that it never presents vehicles at
    /// an old step as current.
    fn start(&mut self, ports: &DriverPorts) -> Result<(), DriveError> {
        if self.own.is_none() {
            self.publish(ports)?;
        }
        self.last_new = Instant::now();
        self.last_beat = self.last_new;
        Ok(())
    }

    /// Drains the command subscriber, applying every command frame in
    /// order, then publishes one state frame for the newest step applied:
    /// after a restart (or a stall) several frames are queued, and the
    /// controller only wants the states of the step it is collecting.
    /// Some when the run ended.
    fn drain(&mut self, ports: &DriverPorts) -> Result<Option<DriveEnd>, DriveError> {
        let before = self.own;
        let end = self.apply_queued(ports)?;
        if end.is_none()
            && let Some(s) = self.own.filter(|_| self.own != before)
        {
            self.publish_step(ports, s)?;
        }
        Ok(end)
    }

    /// Applies the queued command frames; Some when the run ended.
    fn apply_queued(&mut self, ports: &DriverPorts) -> Result<Option<DriveEnd>, DriveError> {
        let d = self.a.driver;
        loop {
            let sample = match ports.commands.subscriber.receive() {
                Ok(Some(s)) => s,
                Ok(None) => return Ok(None),
                Err(e) => {
                    tracing::error!("driver {d}: receiving commands failed: {e:?}");
                    return Ok(None);
                }
            };
            let h = *sample.user_header();
            if h.step == END_OF_RUN {
                return Ok(Some(DriveEnd::EndOfRun));
            }
            if self.link.roll(self.link.drop_commands) {
                self.report.dropped_commands += 1;
                continue;
            }
            let cmds: &[AgvCommand] = sample.payload();
            if let Err(fault) = check_header(&h, cmds.len(), d, &self.range) {
                self.report.rejected += 1;
                tracing::warn!(
                    "driver {d}: command frame for step {} rejected: {fault}",
                    h.step
                );
                continue;
            }
            self.last_any = Instant::now();
            // The whole loop as this driver sees it: from the state frame
            // that opened the controller's window to these commands here.
            if h.peer_ns > 0 {
                self.loop_ns = shm_types::monotonic_ns().saturating_sub(h.peer_ns);
            }
            self.cmds.copy_from_slice(cmds);
            drop(sample);
            self.on_command(h.step);
        }
    }

    /// Applies the command frame (in `self.cmds`) for step `s`.
    fn on_command(&mut self, s: u64) {
        let cur = match self.own {
            None => s.saturating_sub(1),
            Some(c) if s < c => {
                tracing::warn!(
                    "driver {}: controller at step {s}, vehicles at {c}: adopting the controller's step",
                    self.a.driver
                );
                self.report.adopted += 1;
                s - 1
            }
            Some(c) => c,
        };
        if s <= cur {
            self.report.stale_commands += 1;
            return;
        }
        self.report.first_command.get_or_insert(s);
        self.watchdog_steps(cur + 1..s);
        self.apply(s);
        self.own = Some(s);
        self.last_new = Instant::now();
        self.report.step = s;
        self.report.frames += 1;
    }

    /// Persists and publishes the vehicles' states of step `s`.
    fn publish_step(&mut self, ports: &DriverPorts, s: u64) -> Result<(), DriveError> {
        self.persist(s)?;
        self.out.copy_from_slice(&self.states);
        self.out_step = s;
        inject(self.a, &self.range, s, &mut self.out);
        if self.a.delay_ms > 0 {
            std::thread::sleep(Duration::from_millis(self.a.delay_ms));
        }
        self.publish(ports)
    }

    /// HR-steps without a command: the vehicles' watchdog brakes them.
    fn watchdog_steps(&mut self, steps: Range<u64>) {
        for k in steps {
            for v in self.states.iter_mut() {
                *v = integrate(&self.map, v, None, k);
            }
            self.report.watchdog_steps += self.states.len() as u64;
        }
    }

    /// One commanded HR-step, through the fault layer as in `Episode::step`.
    fn apply(&mut self, s: u64) {
        if let Some(f) = self.faults.as_mut() {
            f.filter_commands(s, &self.states, &mut self.cmds);
        }
        for (v, c) in self.states.iter_mut().zip(&self.cmds) {
            let next = integrate(&self.map, v, Some(c), s);
            if next.has_flag(state_flags::WATCHDOG) {
                self.report.watchdog_steps += 1;
            }
            self.report.moved_cells += next.velocity as u64;
            *v = next;
        }
        if let Some(f) = self.faults.as_mut() {
            f.mark_states(&mut self.states);
        }
    }

    /// Writes the vehicles to the state file (before they are published:
    /// the file is never behind what the controller knows).
    fn persist(&mut self, s: u64) -> Result<(), DriveError> {
        let Some(f) = self.file.as_mut() else {
            return Ok(());
        };
        let t0 = Instant::now();
        f.save(s, &self.states)
            .map_err(|source| DriveError::StateFile {
                driver: self.a.driver,
                source,
            })?;
        let us = t0.elapsed().as_micros() as u64;
        self.report.persisted += 1;
        self.report.persist_total_us += us;
        self.report.persist_max_us = self.report.persist_max_us.max(us);
        Ok(())
    }

    /// Publishes the last state frame, subject to the simulated link.
    fn publish(&mut self, ports: &DriverPorts) -> Result<(), DriveError> {
        if self.link.roll(self.link.drop_states) {
            self.report.dropped_states += 1;
            return Ok(());
        }
        ports
            .states
            .send_with(self.out_step, &self.out, self.loop_ns)?;
        self.report.published += 1;
        if self.link.roll(self.link.dup_states) {
            ports
                .states
                .send_with(self.out_step, &self.out, self.loop_ns)?;
            self.report.published += 1;
            self.report.duplicated_states += 1;
        }
        Ok(())
    }

    /// Re-publishes the last state frame when no new command came for
    /// [`HEARTBEAT`] (and then every [`HEARTBEAT`]).
    fn heartbeat(&mut self, ports: &DriverPorts) -> Result<(), DriveError> {
        let now = Instant::now();
        let since = now.duration_since(self.last_new.max(self.last_beat));
        if since < HEARTBEAT {
            return Ok(());
        }
        self.last_beat = now;
        self.report.heartbeats += 1;
        self.publish(ports)
    }

    /// The summary; removes the state file at the end of the run.
    fn finish(mut self, end: DriveEnd) -> DriveReport {
        self.report.end = Some(end);
        if let Some(f) = &self.faults {
            self.report.faults = f.stats();
        }
        if end == DriveEnd::EndOfRun
            && let Some(f) = &self.file
            && let Err(e) = f.remove()
        {
            tracing::error!("driver {}: {e}", self.a.driver);
        }
        self.report
    }
}

/// Removes the stale resources of dead nodes named like this driver (a
/// killed predecessor); returns how many. Best effort: failures only mean
/// the controller's own dead-node scan will find them.
fn clean_dead_predecessor(cfg: &LinkConfig, d: u32) -> u64 {
    let Ok(config) = cfg.iceoryx() else {
        return 0;
    };
    let name = driver_node_name(d);
    let mut cleaned = 0;
    let _ = Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Dead(view) = state {
            let ours = view
                .details()
                .as_ref()
                .is_some_and(|x| x.name().as_str() == name);
            if ours && view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    });
    cleaned
}

fn inject(a: &DriveArgs, range: &std::ops::Range<usize>, step: u64, out: &mut [AgvState]) {
    if let Some(inj) = a.inject_garbage.filter(|i| i.step == step) {
        out[inj.agv as usize - range.start].heading = 9;
    }
    if let Some(inj) = a.inject_foreign_id.filter(|i| i.step == step) {
        let foreign = if range.start > 0 { 0 } else { range.end as u32 };
        out[inj.agv as usize - range.start].agv_id = foreign;
    }
}

/// `agv-sim drive` entry: runs and prints a one-line summary (stderr;
/// with `--json` also one JSON object on stdout).
pub fn drive_main(a: &DriveArgs) -> Result<std::process::ExitCode, DriveError> {
    let r = run_drive(a)?;
    let end = r.end.unwrap_or(DriveEnd::Idle);
    tracing::info!(
        "driver {}: {:?} at step {}, {} command frames, {} rejected, {} watchdog vehicle-steps; \
         link: {} states dropped, {} duplicated, {} commands dropped, {} heartbeats",
        a.driver,
        end,
        r.step,
        r.frames,
        r.rejected,
        r.watchdog_steps,
        r.dropped_states,
        r.duplicated_states,
        r.dropped_commands,
        r.heartbeats
    );
    if a.json {
        println!("{}", summary_json(a, &r, end));
    }
    Ok(match end {
        DriveEnd::EndOfRun | DriveEnd::Signal => std::process::ExitCode::SUCCESS,
        DriveEnd::Idle => std::process::ExitCode::from(3),
    })
}

#[cfg(test)]
mod tests;
