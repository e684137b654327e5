//! `agv-sim control`: the controller process of a simulated run. It is the
//! library loop [`hirad_runtime::run`] with a [`SimHook`] that owns the
//! scenario's task source (lifelong warehouse stream or one-shot goals),
//! dispatches goals with the same [`crate::dispatch::Dispatcher`] as the
//! in-process [`crate::runner::Episode`] (one HR-step later: the hook runs
//! after the commands are published, outside the latency window), and runs
//! the [`crate::monitor::SafetyMonitor`] over every HR-step transition of
//! the whole fleet. It prints [`crate::checkpoint`] lines (`progress` at
//! every `--progress-every` steps, `checkpoint` at those and whenever a
//! monitor total changes) and, last, one JSON report.
//!
//! With `--ledger FILE` every change of the task source is journaled
//! ([`crate::journal`]); an existing journal is replayed first, so a
//! restarted controller continues the task stream where it ended, and the
//! runtime takes over the running drivers at their step. The monitor
//! starts at that step; the one transition between the killed
//! predecessor's last check and the new start is not observed.
//!
//! The controller crate cannot depend on the simulator, hence this split:
//! `hirad run` serves static one-shot goals, `agv-sim control` everything
//! that needs the simulator's task sources and monitor.

mod hook;
mod monitor_thread;

pub use hook::SimHook;

use crate::journal::{JournalError, JournalHeader};
use crate::replay::ReplaySink;
use crate::scenario;
use clap::{Args, FromArgMatches};
use controller::dvc::Controller;
use hirad_runtime::cli::{ControllerArgs, ControllerArgsError};
use hr_model::fleet_args::FleetArgs;
use shm_types::link::LinkArgs;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// The defaults `agv-sim control` and `agv-sim demo` (which starts it)
/// share over the generic ones of the fleet and link options: the
/// warehouse demo run.
pub(crate) fn demo_defaults(a: clap::Arg) -> clap::Arg {
    let value = match a.get_id().as_str() {
        "map" => "warehouse-a:g1",
        "agents" => "200",
        "drivers" => "4",
        _ => return a,
    };
    // A default makes the option optional (the demo's own --drivers).
    a.default_value(value).required(false)
}

/// Options of `agv-sim control`.
#[derive(Args, Debug, Clone, PartialEq)]
#[command(mut_args(demo_defaults))]
pub struct ControlArgs {
    /// Prefix and drivers of the run (the drivers use the same).
    #[command(flatten)]
    pub link: LinkArgs,
    /// Map, scenario, fleet size and seed (the drivers use the same).
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// Clock, deadline, scheduler, policy, vehicle latency, clearance,
    /// live view and metrics.
    #[command(flatten)]
    pub controller: ControllerArgs,
    /// HR-steps to run (one-shot runs stop when every AGV arrived).
    #[arg(long, default_value_t = 3_000)]
    pub steps: u64,
    /// Lifelong tasks in the stream.
    #[arg(long, default_value_t = 1_000_000)]
    pub tasks: u32,
    /// Print `progress <steps>` every this many steps (0: never).
    #[arg(long, default_value_t = 0)]
    pub progress_every: u64,
    /// Task journal: replayed on start if it exists (the run continues
    /// where the journal ends), appended to while running.
    #[arg(long)]
    pub ledger: Option<PathBuf>,
    /// Events between two compactions of the task journal (header +
    /// snapshot replace the file; 0: never). Small values are for tests.
    #[arg(long, default_value_t = crate::journal::COMPACT_EVERY)]
    pub journal_compact_every: u64,
    /// Record the run to FILE (view it with `agv-sim view FILE`): states
    /// go to a writer thread over a ring; a frame the writer cannot take
    /// in time is dropped and counted, never waited for.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
}

impl ControlArgs {
    /// Parses the options of `agv-sim control` (without the subcommand).
    pub fn parse_args<I, T>(args: I) -> Result<ControlArgs, clap::Error>
    where
        I: IntoIterator<Item = T>,
        T: Into<std::ffi::OsString> + Clone,
    {
        let cmd = ControlArgs::augment_args(clap::Command::new("control").no_binary_name(true));
        ControlArgs::from_arg_matches(&cmd.try_get_matches_from(args)?)
    }

    /// The same options as command-line arguments, for the demo's child.
    pub fn to_args(&self) -> Vec<String> {
        let mut a = self.link.to_args();
        a.extend(self.fleet.to_args());
        a.extend(self.controller.to_args());
        for (flag, value) in [
            ("--steps", self.steps.to_string()),
            ("--tasks", self.tasks.to_string()),
            ("--progress-every", self.progress_every.to_string()),
            (
                "--journal-compact-every",
                self.journal_compact_every.to_string(),
            ),
        ] {
            a.extend([flag.to_string(), value]);
        }
        for (flag, p) in [("--ledger", &self.ledger), ("--record", &self.record)] {
            if let Some(p) = p {
                a.extend([flag.to_string(), p.display().to_string()]);
            }
        }
        a
    }
}

impl Default for ControlArgs {
    fn default() -> ControlArgs {
        ControlArgs::parse_args::<_, &str>([]).expect("the defaults of agv-sim control parse")
    }
}

/// Errors of the controller process.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// Scenario.
    #[error("scenario: {0}")]
    Scenario(#[from] scenario::ScenarioError),
    /// Options.
    #[error(transparent)]
    Options(#[from] ControllerArgsError),
    /// Controller construction.
    #[error(transparent)]
    Build(#[from] controller::dvc::BuildError),
    /// The real-time loop.
    #[error(transparent)]
    Run(#[from] hirad_runtime::RunError),
    /// The macro policy could not be loaded.
    #[error("macro policy: {0}")]
    Policy(#[from] controller::policy::learned::PolicyLoadError),
    /// The replay file could not be written.
    #[error(transparent)]
    Record(#[from] crate::replay::ReplayError),
    /// The task journal is unusable.
    #[error(transparent)]
    Journal(#[from] JournalError),
}

/// Runs the controller process and prints its report (JSON last line).
pub fn control_main(a: &ControlArgs) -> Result<ExitCode, ControlError> {
    let f = &a.fleet;
    let c = &a.controller;
    let sc = scenario::build_fleet(f, a.tasks)?;
    let cfg = c.runtime_config(f.agents, &a.link, a.steps)?;
    let mut ctl = Controller::builder(sc.map.clone(), f.agents)
        .config(c.controller_config(a.link.drivers))
        .policy(c.policy(f.agents)?)
        .build()?;
    let header = JournalHeader {
        agents: f.agents,
        seed: f.seed,
        workload: if sc.workload.is_one_shot() {
            "one-shot"
        } else {
            "lifelong"
        }
        .into(),
        tasks: a.tasks,
        map: f.map.to_string(),
    };
    let mut hook = SimHook::new(&sc.map, sc.workload, f.agents, a.progress_every)
        .with_clearance(c.clearance * shm_types::HR_RESOLUTION as u32);
    if let Some(path) = &a.ledger {
        hook = hook.with_journal(path, &header, a.journal_compact_every)?;
    }
    if let Some(path) = &a.record {
        let deadline_us = cfg.deadline.as_micros().min(u32::MAX as u128) as u32;
        hook = hook.with_recorder(ReplaySink::create_realtime(
            path,
            &sc.map,
            f.agents,
            deadline_us,
        )?);
    }
    let t0 = Instant::now();
    let run = hirad_runtime::run(&cfg, &mut ctl, &mut hook);
    // Drained and fsynced even if the run failed.
    let journal = hook.finish_journal();
    let record = hook.finish_recorder().transpose()?;
    let (totals, monitored_steps) = hook.finish_monitor();
    let r = run?;
    let runtime_s = t0.elapsed().as_secs_f64();
    let tel = &r.telemetry;
    let ledger = hook.ledger();
    let recovered = hook.recovered();
    let tasks = ledger.completed;
    let this_run = tasks - recovered.completed;
    let throughput = if r.steps > 0 {
        this_run as f64 * 1000.0 / r.steps as f64
    } else {
        0.0
    };
    let journal = journal.unwrap_or_default();
    let base = serde_json::json!({
        "map": f.map.to_string(),
        "agents": f.agents,
        "drivers": a.link.drivers,
        "clock": c.clock.label(),
        "options": {
            "seed": f.seed,
            "scen": f.scen.as_ref().map(|p| p.display().to_string()),
            "scheduler": c.scheduler.to_string(),
            "policy": c.policy.label(),
            "weights": c.weights.as_ref().map(|p| p.display().to_string()),
            "deadline_us": cfg.deadline.as_micros() as u64,
            "driver_timeout_s": c.driver_timeout,
            "command_latency": c.command_latency,
            "clearance": c.clearance,
            "web": c.web.map(|a| a.to_string()),
            "metrics": c.metrics.map(|a| a.to_string()),
        },
        "steps": r.steps,
        "start_step": hook.start_step(),
        "end_step": hook.start_step() + r.steps,
        "end": format!("{:?}", r.end),
        "tasks_completed": tasks,
    });
    let ledger_j = serde_json::json!({
        "completed_this_run": this_run,
        "tasks_issued": ledger.issued,
        "tasks_in_progress": ledger.in_progress,
        "ledger_consistent": ledger.is_consistent(),
        "ledger": a.ledger.as_ref().map(|p| p.display().to_string()),
        "recovered_from_journal": recovered.events,
        "recovered_issued": recovered.issued,
        "recovered_completed": recovered.completed,
        "recovered_in_progress": recovered.in_progress,
        "journal_torn_bytes": recovered.torn_bytes,
        "journal_last_step": recovered.last_step,
        "journal_events_written": journal.written,
        "journal_events_dropped": journal.dropped,
        "journal_fsyncs": journal.fsyncs,
        "journal_error": journal.error,
        "journal_compactions": journal.compactions,
        "journal_compaction_error": journal.compaction_error,
        "journal_snapshot_events": recovered.snapshot_events,
        "journal_bytes": a.ledger.as_ref().and_then(|p| std::fs::metadata(p).ok()).map(|m| m.len()),
    });
    let mut j = serde_json::json!({
        "throughput_per_1000_steps": throughput,
        "arrived": hook.arrived(),
        "not_arrived": hook.not_arrived(),
        "monitored_steps": monitored_steps,
        "step_p50_us": tel.step_p50_us,
        "step_p99_us": tel.step_p99_us,
        "step_max_us": tel.step_max_us,
        "control_p50_us": tel.control_p50_us,
        "control_p99_us": tel.control_p99_us,
        "round_trip_p50_us": tel.round_trip_p50_us,
        "round_trip_p99_us": tel.round_trip_p99_us,
        "round_trip_max_us": tel.round_trip_max_us,
        "deadline_misses": tel.deadline_misses,
        "frame_faults": tel.frame_faults,
        "state_faults": tel.state_faults,
        "stale_frames": tel.stale_frames,
        "repeated_frames": tel.repeated_frames,
        "retransmits": tel.retransmits,
        "retransmit_failures": tel.retransmit_failures,
        "drivers_lost": tel.drivers_lost,
        "drivers_joined": tel.drivers_joined,
        "lost_at_end": r.lost_drivers,
        "moved_while_held": hook.moved_while_held,
        "monitor_rejoins": hook.rejoins,
        "dropped_events": tel.dropped_events,
        "first_faults": tel.first_faults,
        "rejections": tel
            .rejections
            .iter()
            .map(|r| serde_json::json!({"driver": r.driver, "field": r.field, "count": r.count}))
            .collect::<Vec<_>>(),
        "guidance_pending_max": hook.guidance_pending_max,
        "guidance_degraded_max": hook.guidance_degraded_max,
        "guidance_degraded_at_end": hook.guidance_degraded_last,
        "guidance_pending_at_end": hook.guidance_pending_last,
        "guidance_all_in_at_step": hook.guidance_all_in_at,
        "runtime_s": runtime_s,
        "record": record.map(|r| serde_json::json!({
            "file": a.record.as_ref().map(|p| p.display().to_string()),
            "frames": r.frames,
            "dropped_frames": r.dropped.frames,
            "dropped_events": r.dropped.events,
            "bytes": r.bytes,
        })),
    });
    let whole_loop = serde_json::json!({
        "loop_p50_us": tel.loop_p50_us,
        "loop_p99_us": tel.loop_p99_us,
        "loop_max_us": tel.loop_max_us,
        "inferences_per_step": tel.inferences as f64 / tel.steps.max(1) as f64,
        "network_rows_per_step": tel.network_rows as f64 / tel.steps.max(1) as f64,
        "rt": r.rt.as_ref().map(|rt| rt.to_json()),
        "window_allocations": r.window_allocations.map(|w| serde_json::json!({
            "decide": w.decide,
            "publish": w.publish,
            "frames": w.frames,
        })),
    });
    for part in [base, ledger_j, serde_json::json!(totals), whole_loop] {
        merge(&mut j, part);
    }
    println!("{j}");
    let _ = std::io::stdout().flush();
    Ok(ExitCode::SUCCESS)
}

/// Adds the keys of object `extra` to object `j` (the demo extends the
/// controller's report this way too).
pub fn merge(j: &mut serde_json::Value, extra: serde_json::Value) {
    if let (Some(j), serde_json::Value::Object(extra)) = (j.as_object_mut(), extra) {
        j.extend(extra);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::PolicyName;
    use controller::dvc::Scheduler;

    #[test]
    fn defaults_are_the_demos() {
        let a = ControlArgs::default();
        assert_eq!(a.fleet.map.to_string(), "warehouse-a:g1");
        assert_eq!((a.fleet.agents, a.link.drivers, a.steps), (200, 4, 3_000));
        assert_eq!(a.link.prefix, "hirad_");
    }

    #[test]
    fn to_args_parses_back_to_the_same_options() {
        let a = ControlArgs {
            link: LinkArgs {
                prefix: "hirad_test_".into(),
                drivers: 3,
            },
            fleet: FleetArgs {
                map: "random:20:0.1".parse().unwrap(),
                scen: None,
                stations: None,
                agents: 12,
                seed: 7,
            },
            controller: ControllerArgs {
                config: Some("/site/hirad.toml".into()),
                clock: "wall:20".parse().unwrap(),
                deadline_ms: Some(12.5),
                scheduler: Scheduler::Alt,
                policy: PolicyName::LearnedOnly,
                weights: Some("/site/w.bpk".into()),
                driver_timeout: 0.25,
                command_latency: 3,
                clearance: 1,
                workers: 2,
                rt: true,
                no_following: true,
                guide_planning: Some(crate::policy::GuidePlanning::OffStep),
                rt_priority: 42,
                rt_cpu: Some(1),
                web: Some("127.0.0.1:8080".parse().unwrap()),
                metrics: Some("127.0.0.1:9464".parse().unwrap()),
            },
            steps: 500,
            tasks: 40,
            progress_every: 10,
            ledger: Some("/tmp/x.journal".into()),
            journal_compact_every: 16,
            record: Some("/tmp/x.replay".into()),
        };
        assert_eq!(ControlArgs::parse_args(a.to_args()).unwrap(), a);
        assert_eq!(
            ControlArgs::parse_args(ControlArgs::default().to_args()).unwrap(),
            ControlArgs::default()
        );
    }

    #[test]
    fn mode_is_an_alias_of_scheduler() {
        let a = ControlArgs::parse_args(["--mode", "alt"]).unwrap();
        assert_eq!(a.controller.scheduler, Scheduler::Alt);
    }

    #[test]
    fn rt_options_out_of_range_are_refused_by_name() {
        for (bad, flag) in [
            ("--rt-priority=0", "--rt-priority"),
            ("--rt-priority=100", "--rt-priority"),
            ("--rt-cpu=-1", "--rt-cpu"),
        ] {
            let e = ControlArgs::parse_args([bad]).unwrap_err().to_string();
            assert!(e.contains(flag), "{bad}: {e}");
        }
    }
}
