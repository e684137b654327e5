//! `agv-sim eval`: one episode in process (controller + simulated vehicles,
//! lockstep) through [`crate::runner`], printed as text and optionally JSON.

use crate::bounds::Bounds;
use crate::policy::{GuidePlanning, PolicyName};
use crate::runner::{Episode, EpisodeLimits, EpisodeReport};
use crate::scenario::{self, Workload};
use agv_driver::faults::{FaultConfig, check_tolerated, parse_fraction};
use clap::Args;
use controller::dvc::{Controller, ControllerConfig, Following, Scheduler};
use controller::policy::guide_path::GuidePathConfig;
use hr_model::fleet_args::FleetArgs;
use std::path::Path;
use std::process::ExitCode;

/// Options of `agv-sim eval`.
#[derive(Args, Debug, Clone)]
// Pinned here so that published eval numbers do not move with the shared
// defaults.
#[command(
    mut_arg("map", |a| a.default_value("random:40:0.1")),
    mut_arg("agents", |a| a.default_value("64")),
    mut_arg("seed", |a| a.default_value("1"))
)]
pub struct EvalArgs {
    /// Map, scenario, fleet size and seed.
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// asy (Asy-DVC) or alt (Alt-DVC).
    #[arg(long, alias = "mode", default_value = "asy")]
    pub scheduler: Scheduler,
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
    /// `--late`) executes commands late, `10%` or `0.1`.
    #[arg(long, value_parser = parse_fraction)]
    pub faults: Option<f64>,
    /// With `--faults`: a third of the faulty AGVs execute every command
    /// this many HR-steps late (needs `--command-latency` >= K).
    #[arg(long, default_value_t = 0)]
    pub late: u32,
    /// Site clearance margin in grids: AGVs are granted no grid within
    /// this many grids of another's claims; the monitor counts pairs that
    /// come closer than `(1 + K) * 10` cells.
    #[arg(long, default_value_t = 0, value_name = "K")]
    pub clearance: u32,
    /// Turn platoon following off: a follower waits until its leader's
    /// claim on the grid it leaves is released (the rule before it).
    #[arg(long)]
    pub no_following: bool,
    /// No congestion-aware guide paths (`controller::policy::guide_path`,
    /// the rule before them): greedy rows descend the free-flow field and
    /// the network's u points at the goal.
    #[arg(long)]
    pub free_flow: bool,
    /// Where guide paths are planned (`controller::policy::guide_planner`).
    #[arg(long, value_enum, default_value_t = GuidePlanning::Lockstep)]
    pub planning: GuidePlanning,
    /// Guide-path entries ahead of a network row where its guidance vector
    /// u points (0: at its goal, as the network was trained).
    #[arg(long, default_value_t = 2, value_name = "N")]
    pub waypoint_ahead: u32,
    /// HR-steps after its last ask when the guide path of an AGV that
    /// waited since is planned again (0: never, the rule before).
    #[arg(long, default_value_t = GuidePathConfig::default().replan_after, value_name = "N")]
    pub replan_after: u32,
}

impl EvalArgs {
    /// The fault layer's configuration for the run seeded `seed`, if
    /// `--faults` was given.
    pub fn fault_config(
        &self,
        seed: u64,
    ) -> Result<Option<FaultConfig>, Box<dyn std::error::Error>> {
        let Some(fraction) = self.faults else {
            return Ok(None);
        };
        let mut c = FaultConfig::with_fraction(fraction, seed);
        c.late_steps = self.late;
        c.validate()?;
        Ok(Some(c))
    }

    /// The episode limits.
    pub fn limits(&self) -> EpisodeLimits {
        EpisodeLimits {
            max_steps: self.max_steps,
            endurance_steps: self.endurance,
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
    let f = &a.fleet;
    let mut sc = scenario::build_fleet(f, a.tasks)?;
    let config = ControllerConfig {
        scheduler: a.scheduler,
        command_latency_steps: a.command_latency,
        clearance_grids: a.clearance,
        following: if a.no_following {
            Following::Off
        } else {
            Following::WithinDrivers(1)
        },
        ..ControllerConfig::default()
    };
    let faults = a.fault_config(f.seed)?;
    if faults.is_some() {
        check_tolerated(a.late, a.command_latency)?;
    }
    let bounds = match &sc.workload {
        Workload::OneShot(t) => {
            let pairs = t.starts().iter().copied().zip(t.goals().iter().copied());
            Some(Bounds::one_shot(&sc.map, pairs))
        }
        Workload::Lifelong(_) => None,
    };
    let ctl = Controller::builder(sc.map.clone(), f.agents)
        .config(config)
        .policy(a.policy.make_with_traffic(
            f.agents,
            None,
            (!a.free_flow).then_some(GuidePathConfig {
                planning: a.planning.into(),
                waypoint_ahead: a.waypoint_ahead,
                replan_after: a.replan_after,
                ..GuidePathConfig::default()
            }),
        )?)
        .build()?;
    let one_shot = sc.workload.is_one_shot();
    let mut sink = match record {
        Some(path) => Some(crate::replay::ReplaySink::create_offline(
            path, &sc.map, f.agents,
        )?),
        None => None,
    };
    let mut episode =
        Episode::new(ctl, &sc.starts, sc.workload.source(), one_shot)?.with_clearance(a.clearance);
    if let Some(sink) = sink.as_mut() {
        episode = episode.with_recorder(sink);
    }
    if let Some(c) = faults {
        episode = episode.with_faults(c);
    }
    if let Some(b) = bounds {
        episode = episode.with_bounds(b);
    }
    let report = episode.run(a.limits())?;
    if let Some(sink) = sink {
        let path = sink.path().to_path_buf();
        let s = sink.finish()?;
        tracing::info!(
            "replay {}: {} frames, {:.1} MB",
            path.display(),
            s.frames,
            s.bytes as f64 / 1e6
        );
    }
    Ok(report)
}

/// Runs `agv-sim eval` (one episode) and prints its report; exit code 2
/// when the monitor saw a collision or kinematic violation.
pub fn eval_main(
    a: &EvalArgs,
    record: Option<&Path>,
) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let r = run_eval_recorded(a, record)?;
    let (map, mode, seed) = (a.fleet.map.to_string(), a.scheduler, a.fleet.seed);
    println!(
        "map {map}  agents {}  mode {mode}  seed {seed}  policy {:?}",
        r.agents, a.policy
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
    let (b, q) = (&r.bounds, r.ratios());
    let ratio = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{x:.3}"));
    if let (Some(ms), Some(ft)) = (b.makespan_lb_steps, b.flowtime_lb_steps) {
        println!(
            "LB MS {ms} HR-steps  LB FT {ft} HR-steps  MS/LB {}  FT/LB {}",
            ratio(q.makespan_over_lb),
            ratio(q.flowtime_over_lb)
        );
    }
    if let (Some(mean), Some(ub)) = (b.task_lb_steps_mean, b.throughput_ub_per_1000) {
        println!(
            "throughput {:.2} tasks/1k HR-steps  UB {ub:.2} (task LB mean {mean:.1} HR-steps)  throughput/UB {}",
            r.throughput_per_1000(),
            ratio(q.throughput_over_ub)
        );
    }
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
    if r.guidance_degraded_max > 0 {
        println!(
            "guidance: up to {} AGVs at once routed by Manhattan distance (guidance memory spent; raise the budget)",
            r.guidance_degraded_max
        );
    }
    if a.json {
        let j = serde_json::json!({
            "map": map,
            "agents": r.agents,
            "mode": mode.label(),
            "seed": seed,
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
            "clearance_violations": r.safety.clearance,
            "runtime_s": r.runtime_s,
            "step_p50_us": r.step_p50_us,
            "step_p99_us": r.step_p99_us,
            "step_max_us": r.step_max_us,
            "inferences": r.inferences,
            "network_rows": r.network_rows,
            "followed": r.followed,
            "turned_in": r.turned_in,
            "claim_conflicts": r.claim_conflicts,
            "guidance_degraded_max": r.guidance_degraded_max,
            "makespan_lb_steps": b.makespan_lb_steps,
            "flowtime_lb_steps": b.flowtime_lb_steps,
            "task_lb_steps_mean": b.task_lb_steps_mean,
            "throughput_ub_per_1000": b.throughput_ub_per_1000,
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

#[cfg(test)]
mod tests {
    use super::*;
    use clap::FromArgMatches;

    fn parse(args: &[&str]) -> EvalArgs {
        let cmd = EvalArgs::augment_args(clap::Command::new("eval").no_binary_name(true));
        EvalArgs::from_arg_matches(&cmd.try_get_matches_from(args).unwrap()).unwrap()
    }

    #[test]
    fn defaults_and_the_mode_alias() {
        let a = parse(&[]);
        assert_eq!(a.fleet.map.to_string(), "random:40:0.1");
        assert_eq!((a.fleet.agents, a.fleet.seed), (64, 1));
        assert_eq!((a.scheduler, a.faults), (Scheduler::Asy, None));
        let a = parse(&["--mode", "alt", "--faults", "10%"]);
        assert_eq!((a.scheduler, a.faults), (Scheduler::Alt, Some(0.1)));
    }
}
