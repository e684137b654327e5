//! Command line of `agv-sim`.

use crate::runner::{Episode, EpisodeLimits, EpisodeReport};
use crate::scenario;
use agv_driver::faults::{FaultConfig, check_tolerated, parse_fraction};
use clap::{Args, Parser, Subcommand};
use controller::dvc::{Controller, ControllerConfig, Scheduler};
use controller::policy::fallback::FALLBACK_AFTER;
use controller::policy::{GreedyGuidancePolicy, LearnedPolicy, LearnedWithFallback, MacroPolicy};
use hr_model::map::spec::MapSpec;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// HiRAD fleet simulator.
#[derive(Parser, Debug)]
#[command(name = "agv-sim", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run one episode in process (controller + simulated vehicles, lockstep).
    Eval(EvalCmd),
    /// Write a self-contained HTML viewer for a replay file.
    View(crate::viewer::ViewArgs),
    /// Vehicle-driver process of the multi-process loop (iceoryx2).
    Drive(agv_driver::driver::DriveArgs),
    /// Controller process of the multi-process loop, with tasks and monitor.
    Control(crate::demo::ControlArgs),
    /// Multi-process demo: controller + driver processes over iceoryx2.
    Demo(crate::demo::DemoArgs),
    /// Scores of the learned policy: SR1 (single agent) and SR2 (fleet).
    EvalPolicy(crate::policy_eval::EvalPolicyArgs),
    /// Figures (PNG + SVG) from experiment-suite results.
    Plot(crate::plot::PlotArgs),
}

/// `agv-sim eval`: the episode options plus recording.
#[derive(Args, Debug, Clone)]
pub struct EvalCmd {
    /// Episode options.
    #[command(flatten)]
    pub args: EvalArgs,
    /// Write a replay of the run to FILE (view it with `agv-sim view FILE`).
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Experiment suites (`--suite random|warehouse|movingai`).
    #[command(flatten)]
    pub suite: crate::suite::SuiteArgs,
}

/// Options of `agv-sim eval`.
#[derive(Args, Debug, Clone)]
pub struct EvalArgs {
    /// random:SIZE:DENSITY, warehouse-a:g1, warehouse-a:g2, or a .map file.
    #[arg(long, default_value = "random:40:0.1")]
    pub map: MapSpec,
    /// Scenario for a .map file.
    #[arg(long)]
    pub scen: Option<PathBuf>,
    /// Fleet size.
    #[arg(long, default_value_t = 64)]
    pub agents: usize,
    /// Seed of map, starts, goals and tasks.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// asy (Asy-DVC) or alt (Alt-DVC).
    #[arg(long, default_value = "asy")]
    pub mode: Scheduler,
    /// Macro policy: greedy (heuristic baseline) or learned.
    #[arg(long, default_value = "learned")]
    pub policy: PolicyName,
    /// Lifelong tasks to complete (warehouse maps).
    #[arg(long, default_value_t = 15_000)]
    pub tasks: u32,
    /// Hard cap on HR-steps.
    #[arg(long, default_value_t = 200_000)]
    pub max_steps: u64,
    /// Endurance limit in HR-steps without a new arrival.
    #[arg(long, default_value_t = 3_000)]
    pub endurance: u64,
    /// Print one JSON object as the last line.
    #[arg(long)]
    pub json: bool,
    /// HR-steps a vehicle may execute a command late; granted paths stay
    /// claimed that long (`ControllerConfig::command_latency_steps`).
    #[arg(long, default_value_t = ControllerConfig::default().command_latency_steps)]
    pub command_latency: u32,
    /// Fault injection: this share of AGVs halts, starts late or (with
    /// `--late`) executes commands late, e.g. `10%`.
    #[arg(long)]
    pub faults: Option<String>,
    /// With `--faults`: a third of the faulty AGVs execute every command
    /// this many HR-steps late (needs `--command-latency` >= K).
    #[arg(long, default_value_t = 0)]
    pub late: u32,
}

impl EvalArgs {
    /// The fault layer's configuration, if `--faults` was given.
    pub fn fault_config(&self) -> Result<Option<FaultConfig>, Box<dyn std::error::Error>> {
        let Some(text) = self.faults.as_deref() else {
            return Ok(None);
        };
        let mut c = FaultConfig::with_fraction(parse_fraction(text)?, self.seed);
        c.late_steps = self.late;
        c.validate()?;
        check_tolerated(self.late, self.command_latency)?;
        Ok(Some(c))
    }
}

/// Selectable macro policies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PolicyName {
    /// Greedy descent of the shortest-path field (heuristic baseline).
    Greedy,
    /// The shipped burn-trained policy; an AGV stalled for 150 HR-steps is
    /// routed by the greedy heuristic until it makes progress (default).
    Learned,
    /// The shipped burn-trained policy alone, no fallback.
    LearnedOnly,
}

impl PolicyName {
    /// Builds the policy for a fleet of `agents`.
    pub fn make(self, agents: usize) -> Result<Box<dyn MacroPolicy>, Box<dyn std::error::Error>> {
        Ok(match self {
            PolicyName::Greedy => Box::new(GreedyGuidancePolicy::new()),
            PolicyName::Learned => Box::new(LearnedWithFallback::new(
                LearnedPolicy::load_default(agents)?,
                FALLBACK_AFTER,
            )),
            PolicyName::LearnedOnly => Box::new(LearnedPolicy::load_default(agents)?),
        })
    }
    /// Lower-case name.
    pub fn label(self) -> &'static str {
        match self {
            PolicyName::Greedy => "greedy",
            PolicyName::Learned => "learned",
            PolicyName::LearnedOnly => "learned-only",
        }
    }
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> ExitCode {
    let result = match cli.command {
        Command::Eval(a) if a.suite.suite.is_some() => crate::suite::run_suite(&a.args, &a.suite),
        Command::Eval(a) => eval(&a.args, a.record.as_deref()),
        Command::Plot(a) => crate::plot::plot_main(&a),
        Command::View(a) => crate::viewer::view_main(&a),
        Command::Drive(a) => agv_driver::driver::drive_main(&a).map_err(Into::into),
        Command::Control(a) => crate::demo::control_main(&a).map_err(Into::into),
        Command::Demo(a) => crate::demo::demo_main(&a).map_err(Into::into),
        Command::EvalPolicy(a) => crate::policy_eval::eval_policy_main(&a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Runs one episode and returns its report.
pub fn run_eval(a: &EvalArgs) -> Result<EpisodeReport, Box<dyn std::error::Error>> {
    run_eval_recorded(a, None)
}

/// Runs one episode, recording a replay to `record` when given.
pub fn run_eval_recorded(
    a: &EvalArgs,
    record: Option<&Path>,
) -> Result<EpisodeReport, Box<dyn std::error::Error>> {
    let mut sc = scenario::build(&a.map, a.scen.as_deref(), a.agents, a.seed, a.tasks)?;
    let config = ControllerConfig {
        scheduler: a.mode,
        command_latency_steps: a.command_latency,
        ..ControllerConfig::default()
    };
    let faults = a.fault_config()?;
    let ctl = Controller::builder(sc.map.clone(), a.agents)
        .config(config)
        .policy(a.policy.make(a.agents)?)
        .build()?;
    let one_shot = sc.workload.is_one_shot();
    let mut sink = match record {
        Some(path) => Some(crate::replay::ReplaySink::create_offline(
            path, &sc.map, a.agents,
        )?),
        None => None,
    };
    let mut episode = Episode::new(ctl, &sc.starts, sc.workload.source(), one_shot)?;
    if let Some(sink) = sink.as_mut() {
        episode = episode.with_recorder(sink);
    }
    if let Some(f) = faults {
        episode = episode.with_faults(f);
    }
    let limits = EpisodeLimits {
        max_steps: a.max_steps,
        endurance_steps: a.endurance,
    };
    let report = episode.run(limits)?;
    if let Some(sink) = sink {
        let path = sink.path().to_path_buf();
        let s = sink.finish()?;
        eprintln!(
            "replay {}: {} frames, {:.1} MB",
            path.display(),
            s.frames,
            s.bytes as f64 / 1e6
        );
    }
    Ok(report)
}

fn eval(a: &EvalArgs, record: Option<&Path>) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let r = run_eval_recorded(a, record)?;
    let mode = match a.mode {
        Scheduler::Alt => "alt",
        Scheduler::Asy => "asy",
    };
    let map = map_label(&a.map);
    println!(
        "map {map}  agents {}  mode {mode}  seed {}  policy {:?}",
        r.agents, a.seed, a.policy
    );
    println!(
        "MS {} HR-steps  FP {} grids  FT {} HR-steps  SN {}/{}  tasks {}  finished {}",
        r.makespan_steps,
        r.flowpath_grids,
        r.flowtime_steps,
        r.success,
        r.agents,
        r.tasks_completed,
        r.finished
    );
    println!(
        "CA {}  kinematic {}  obstacle {}  off-map {}  RT {:.2} s  step p50/p99/max {}/{}/{} us",
        r.safety.collisions,
        r.safety.kinematic_violations,
        r.safety.obstacle_hits,
        r.safety.off_map,
        r.runtime_s,
        r.step_p50_us,
        r.step_p99_us,
        r.step_max_us
    );
    if a.json {
        let j = serde_json::json!({
            "map": map,
            "agents": r.agents,
            "mode": mode,
            "seed": a.seed,
            "policy": a.policy.label(),
            "steps": r.steps,
            "makespan_steps": r.makespan_steps,
            "flowpath_grids": r.flowpath_grids,
            "flowtime_steps": r.flowtime_steps,
            "success": r.success,
            "tasks_completed": r.tasks_completed,
            "finished": r.finished,
            "collisions": r.safety.collisions,
            "kinematic_violations": r.safety.kinematic_violations,
            "obstacle_hits": r.safety.obstacle_hits,
            "off_map": r.safety.off_map,
            "runtime_s": r.runtime_s,
            "step_p50_us": r.step_p50_us,
            "step_p99_us": r.step_p99_us,
            "step_max_us": r.step_max_us,
            "inferences": r.inferences,
        });
        println!("{j}");
    }
    let safe = r.safety.collisions == 0 && r.safety.kinematic_violations == 0;
    Ok(if safe {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

fn map_label(spec: &MapSpec) -> String {
    match spec {
        MapSpec::Random { size, density } => format!("random:{size}:{density}"),
        MapSpec::WarehouseA(s) => format!("warehouse-a:{}", s.label()),
        MapSpec::File(p) => p.display().to_string(),
    }
}
