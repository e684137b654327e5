//! The controller-side hook of a simulated run: task dispatch + monitor.

use super::monitor_thread::MonitorThread;
use crate::checkpoint::{Checkpoint, MonitorTotals, Progress};
use crate::dispatch::{Dispatcher, steer};
use crate::journal::JournalEvent;
use crate::journal::{self, JournalError, JournalHeader, JournalWriter, Recovered};
use crate::monitor::SafetyMonitor;
use crate::replay::{ReplayError, ReplayEvent, ReplaySink, ReplaySummary, event_kind};
use crate::scenario::Workload;
use crate::tasks::{Ledger, TaskSource};
use controller::dvc::Controller;
use hirad_runtime::{Flow, HookError, StepHook, StepView};
use hr_model::map::CoarseMap;
use shm_types::AgvState;
use std::path::Path;

/// Task dispatch and the safety monitor inside `agv-sim control`.
pub struct SimHook {
    workload: Workload,
    dispatcher: Dispatcher,
    monitor: MonitorThread,
    prev: Vec<AgvState>,
    cur: Vec<AgvState>,
    /// Cells moved by non-held AGVs while some AGV was held.
    pub moved_while_held: u64,
    /// Which AGVs were held at the previous step.
    prev_held: Vec<bool>,
    /// Per AGV: its motion this step was observed (kinematics checkable).
    observed: Vec<bool>,
    /// Per AGV: the decision core rejected its state this step.
    invalid: Vec<bool>,
    /// AGVs that came back from a hold (lost driver, rejected element,
    /// driver behind at start): their unobserved transition is checked
    /// for collisions at the new place only, not for kinematics.
    pub rejoins: u64,
    progress_every: u64,
    journal: Option<JournalWriter>,
    /// `--record`: the replay sink (frames go to its writer thread).
    recorder: Option<ReplaySink>,
    recovered: Recovered,
    /// Step the run started at (the drivers' step after a restart).
    start_step: u64,
    /// Monitor totals of the last `checkpoint` line.
    last_checkpoint: MonitorTotals,
    /// Most AGVs in one step waiting for their guidance field.
    pub guidance_pending_max: u32,
    /// Most AGVs in one step without a field (guidance memory spent).
    pub guidance_degraded_max: u32,
    /// AGVs without a field at the last step.
    pub guidance_degraded_last: u32,
    /// AGVs still waiting for their field at the last step.
    pub guidance_pending_last: u32,
    /// First step with no AGV waiting for its field (after some did).
    pub guidance_all_in_at: Option<u64>,
}

impl SimHook {
    /// The monitor also counts pairs inside a clearance margin of `cells`.
    pub fn with_clearance(mut self, cells: u32) -> SimHook {
        if let Some(m) = self.monitor.idle_mut() {
            m.set_clearance(cells);
        }
        self
    }

    /// A hook over `workload` on `map` for `agents` AGVs.
    pub fn new(map: &CoarseMap, workload: Workload, agents: usize, progress_every: u64) -> SimHook {
        SimHook {
            monitor: MonitorThread::new(SafetyMonitor::new(map, agents), agents),
            dispatcher: Dispatcher::new(agents, workload.is_one_shot()),
            prev: Vec::with_capacity(agents),
            cur: Vec::with_capacity(agents),
            moved_while_held: 0,
            prev_held: vec![false; agents],
            observed: vec![true; agents],
            invalid: vec![false; agents],
            rejoins: 0,
            workload,
            progress_every,
            journal: None,
            recorder: None,
            recovered: Recovered::default(),
            start_step: 0,
            last_checkpoint: MonitorTotals::default(),
            guidance_pending_max: 0,
            guidance_degraded_max: 0,
            guidance_degraded_last: 0,
            guidance_pending_last: 0,
            guidance_all_in_at: None,
        }
    }

    /// Journals the task source to `path`, compacted every
    /// `compact_every` events (0: never); an existing journal is replayed
    /// first, so the source continues where it ended. The source keeps
    /// only each AGV's first completion (all the dispatcher needs), so
    /// neither it nor the journal grows with the tasks done.
    pub fn with_journal(
        mut self,
        path: &Path,
        header: &JournalHeader,
        compact_every: u64,
    ) -> Result<SimHook, JournalError> {
        match &mut self.workload {
            Workload::OneShot(t) => t.retain_first_completions(),
            Workload::Lifelong(t) => t.retain_first_completions(),
        }
        let (w, r) = journal::open_with(path, header, self.workload.source(), compact_every)?;
        self.dispatcher.recover(self.workload.source().completed());
        self.journal = Some(w);
        self.recovered = r;
        Ok(self)
    }

    /// Records every step (states, task completions, faults, deadline
    /// misses) into `sink`.
    pub fn with_recorder(mut self, sink: ReplaySink) -> SimHook {
        self.recorder = Some(sink);
        self
    }

    /// Ends the recording: the writer drains and closes the file.
    pub fn finish_recorder(&mut self) -> Option<Result<ReplaySummary, ReplayError>> {
        self.recorder.take().map(ReplaySink::finish)
    }

    /// What the journal replay rebuilt (all zero without a journal).
    pub fn recovered(&self) -> Recovered {
        self.recovered
    }

    /// Step the run started at.
    pub fn start_step(&self) -> u64 {
        self.start_step
    }

    /// The task source's ledger (journal history included).
    pub fn ledger(&self) -> Ledger {
        match &self.workload {
            Workload::OneShot(t) => t.ledger(),
            Workload::Lifelong(t) => t.ledger(),
        }
    }

    /// Ends journaling: drains, fsyncs and returns the writer's totals.
    pub fn finish_journal(&mut self) -> Option<journal::WriterStats> {
        self.journal.take().map(JournalWriter::finish)
    }

    /// Prints `checkpoint` at progress lines and whenever a monitor total
    /// changes, so that the demo can account for a run that gets killed.
    fn checkpoint(&mut self, done: u64, progress: bool) {
        let totals = self.monitor.totals();
        if progress || totals != self.last_checkpoint {
            let completed = self.tasks_completed();
            println!(
                "{}",
                Checkpoint {
                    step: done,
                    totals,
                    completed
                }
            );
            self.last_checkpoint = totals;
        }
    }

    /// Waits for the safety monitor to check every transition handed to
    /// it; returns its totals and the number of transitions checked.
    pub fn finish_monitor(&mut self) -> (MonitorTotals, u64) {
        let totals = self.monitor.finish();
        (totals, self.monitor.steps_checked())
    }
    /// Tasks completed.
    pub fn tasks_completed(&self) -> u64 {
        self.ledger().completed
    }
    /// AGVs that reached their (first) goal.
    pub fn arrived(&self) -> usize {
        self.dispatcher.arrived_at().iter().flatten().count()
    }
    /// One-shot: the AGVs that have not reached their goal (at most 32).
    pub fn not_arrived(&self) -> Vec<u32> {
        if !self.workload.is_one_shot() {
            return Vec::new();
        }
        let arrived_at = self.dispatcher.arrived_at();
        (0..arrived_at.len() as u32)
            .filter(|&i| arrived_at[i as usize].is_none())
            .take(32)
            .collect()
    }

    /// The shared dispatch, skipping AGVs held as obstacles; journals
    /// every change of the task source.
    fn dispatch(&mut self, view: &StepView<'_>, ctl: &mut Controller) -> Result<(), HookError> {
        let (journal, recorder) = (&mut self.journal, &mut self.recorder);
        self.dispatcher.dispatch(
            view.step,
            view.states,
            view.held,
            self.workload.source(),
            ctl,
            |ev| {
                if let (Some(rec), JournalEvent::Completed(r)) = (recorder.as_mut(), &ev) {
                    rec.push_event(ReplayEvent {
                        step: view.step,
                        kind: event_kind::TASK_DONE,
                        agv: r.agv,
                        value: r.task,
                    });
                }
                if let Some(w) = journal.as_mut() {
                    w.push(ev);
                }
            },
        )?;
        Ok(())
    }
}

impl StepHook for SimHook {
    fn on_start(&mut self, view: &StepView<'_>, ctl: &mut Controller) -> Result<Flow, HookError> {
        self.start_step = view.step;
        self.prev.clear();
        self.prev.extend_from_slice(view.states);
        self.prev_held.copy_from_slice(view.held);
        // After a restart AGVs may be under way with a replayed task:
        // steer them at once, not only when they next come to rest.
        for agv in 0..view.states.len() as u32 {
            steer(self.workload.source(), ctl, agv)?;
        }
        self.dispatch(view, ctl)?;
        Ok(Flow::Continue)
    }

    fn after_step(&mut self, view: &StepView<'_>, ctl: &mut Controller) -> Result<Flow, HookError> {
        let g = ctl.guidance_status();
        self.guidance_pending_max = self.guidance_pending_max.max(g.pending);
        self.guidance_degraded_max = self.guidance_degraded_max.max(g.degraded);
        self.guidance_degraded_last = g.degraded;
        if g.pending == 0 && self.guidance_pending_last > 0 {
            self.guidance_all_in_at = Some(view.step);
        }
        self.guidance_pending_last = g.pending;
        // States of the start step were seen at start; the monitor checks
        // t-1 -> t.
        if view.step > self.start_step {
            self.cur.clear();
            self.cur.extend_from_slice(view.states);
            // A state the decision core rejected is no position: the AGV
            // is where its last valid state put it (it was told to stop),
            // held like a lost driver's.
            self.invalid.fill(false);
            for e in ctl.last_faults() {
                if let Some(x) = self.invalid.get_mut(e.agv as usize) {
                    *x = true;
                }
            }
            let mut any_held = false;
            for i in 0..self.cur.len() {
                self.observed[i] = true;
                // A driver's repeat of a state it did not observe again
                // (`STALE`) is held the same way.
                let held = view.held[i]
                    || self.invalid[i]
                    || self.cur[i].has_flag(shm_types::state_flags::STALE);
                if self.invalid[i] {
                    self.cur[i] = AgvState {
                        step: self.cur[i].step,
                        ..self.prev[i]
                    };
                }
                if self.prev_held[i] && !held {
                    // Steps passed unseen since the last known state.
                    self.rejoins += 1;
                    self.prev[i] = self.cur[i];
                    self.observed[i] = false;
                }
                if held {
                    // Held at its last known place: a parked disc, still
                    // checked for collisions with everybody else, but its
                    // motion is not observed (no kinematic rules).
                    any_held = true;
                    self.prev[i] = self.cur[i];
                    self.observed[i] = false;
                }
                self.prev_held[i] = held;
            }
            self.monitor.check(&self.prev, &self.cur, &self.observed);
            if any_held {
                self.moved_while_held += view
                    .states
                    .iter()
                    .zip(view.held)
                    .filter(|(_, h)| !**h)
                    .map(|(s, _)| s.velocity as u64)
                    .sum::<u64>();
            }
            std::mem::swap(&mut self.prev, &mut self.cur);
        }
        self.dispatch(view, ctl)?;
        if let Some(rec) = self.recorder.as_mut() {
            // The monitored states: a held AGV where its last valid state
            // put it, never a rejected state's fields. Drops are counted
            // inside the sink, never waited for.
            let _ = rec.push_states(view.step, view.latency_ns / 1000, &self.prev);
        }
        let done = view.step + 1;
        let progress = self.progress_every > 0 && done.is_multiple_of(self.progress_every);
        self.checkpoint(done, progress);
        if progress {
            println!("{}", Progress(done));
        }
        if self.workload.is_one_shot()
            && self
                .dispatcher
                .arrived_at()
                .iter()
                .zip(view.held)
                .all(|(a, h)| a.is_some() || *h)
        {
            return Ok(Flow::Stop);
        }
        Ok(Flow::Continue)
    }

    fn tasks_completed(&self) -> u64 {
        self.ledger().completed
    }
}
