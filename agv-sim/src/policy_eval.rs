//! Scores of the learned macro policy (paper, "RL-Routing Training
//! Performance", table "RL Training"): SR1, the single-agent success rate on
//! fresh random maps of the training settings with the mean steps against
//! the shortest path; SR2, the share of AGVs reaching their goals on a
//! 160 x 160 map with 1,024 AGVs inside the full controller.

use crate::eval::{EvalArgs, run_eval};
use crate::policy::PolicyName;
use clap::Args;
use controller::dvc::{ControllerConfig, Scheduler};
use controller::policy::LearnedPolicy;
use controller::policy::learned::eval::single_agent_success;
use hr_model::fleet_args::FleetArgs;
use hr_model::map::spec::MapSpec;
use std::process::ExitCode;

/// Options of `agv-sim eval-policy`.
#[derive(Args, Debug, Clone)]
pub struct EvalPolicyArgs {
    /// SR1 episodes.
    #[arg(long, default_value_t = 500)]
    pub episodes: usize,
    /// SR1 map size (the hardest training stage: 100).
    #[arg(long, default_value_t = 100)]
    pub size: u32,
    /// SR1 obstacle density (the hardest training stage: 0.2).
    #[arg(long, default_value_t = 0.2)]
    pub density: f64,
    /// SR2 fleet size.
    #[arg(long, default_value_t = 1024)]
    pub sr2_agents: usize,
    /// SR2 map (the paper: 160 x 160).
    #[arg(long, default_value = "random:160:0.1")]
    pub sr2_map: MapSpec,
    /// Seed of SR1 maps and of the SR2 instance.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print one JSON object as the last line.
    #[arg(long)]
    pub json: bool,
}

/// Runs SR1 and SR2 and prints them.
pub fn eval_policy_main(a: &EvalPolicyArgs) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let mut policy = LearnedPolicy::load_default(64)?;
    let sr1 = single_agent_success(&mut policy, a.size, a.density, a.episodes, a.seed)?;
    println!(
        "SR1 {:.1}% ({}/{} on {}x{} density {}), steps {:.1} vs shortest {:.1}: ratio {:.3}",
        sr1.success_rate * 100.0,
        sr1.successes,
        sr1.episodes,
        a.size,
        a.size,
        a.density,
        sr1.mean_steps,
        sr1.mean_shortest,
        sr1.steps_ratio
    );
    let eval = EvalArgs {
        fleet: FleetArgs {
            map: a.sr2_map.clone(),
            scen: None,
            stations: None,
            agents: a.sr2_agents,
            seed: a.seed,
        },
        scheduler: Scheduler::Asy,
        policy: PolicyName::LearnedOnly,
        tasks: 0,
        max_steps: 200_000,
        endurance: 3_000,
        json: false,
        command_latency: ControllerConfig::default().command_latency_steps,
        faults: None,
        late: 0,
        clearance: 0,
        no_following: false,
        free_flow: false,
        planning: crate::policy::GuidePlanning::Lockstep,
        waypoint_ahead: 2,
        replan_after: controller::policy::guide_path::GuidePathConfig::default().replan_after,
    };
    let r = run_eval(&eval)?;
    let sr2 = r.success as f64 / r.agents as f64;
    println!(
        "SR2 {:.1}% ({}/{} AGVs on {}, Asy-DVC), collisions {}, makespan {} HR-steps",
        sr2 * 100.0,
        r.success,
        r.agents,
        a.sr2_map,
        r.safety.collisions,
        r.makespan_steps
    );
    if a.json {
        let j = serde_json::json!({
            "sr1": sr1.success_rate,
            "steps_ratio": sr1.steps_ratio,
            "mean_steps": sr1.mean_steps,
            "mean_shortest": sr1.mean_shortest,
            "sr1_episodes": sr1.episodes,
            "sr2": sr2,
            "sr2_agents": r.agents,
            "sr2_collisions": r.safety.collisions,
        });
        println!("{j}");
    }
    Ok(ExitCode::SUCCESS)
}
