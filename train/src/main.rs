//! `hirad-train`: curriculum training of the Macro-RL-Routing policy
//! (paper, appendix "Macro-RL-Routing Training"); the work is
//! [`hirad_train::train`].

use clap::{Args, Parser};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(name = "hirad-train", about = "Train HiRAD's macro routing policy")]
struct Cli {
    #[command(flatten)]
    args: TrainArgs,
}

#[derive(Args, Debug)]
struct TrainArgs {
    /// Checkpoint and log directory.
    #[arg(long, default_value = "target/hirad-train")]
    out: PathBuf,
    /// Continue from the checkpoint in --out.
    #[arg(long)]
    resume: bool,
    /// Start from this network (a burnpack file, e.g. the shipped
    /// controller/weights/policy.bpk) with a fresh optimiser.
    #[arg(long, conflicts_with = "resume")]
    init: Option<PathBuf>,
    /// Wall-clock budget in minutes.
    #[arg(long, default_value_t = 55.0)]
    minutes: f64,
    /// Stop after this many updates in total.
    #[arg(long)]
    updates: Option<u64>,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Parallel worlds per update.
    #[arg(long, default_value_t = 64)]
    lanes: usize,
    /// Of which act greedily (the rest sample).
    #[arg(long, default_value_t = 32)]
    greedy_lanes: usize,
    /// Decisions per lane per update.
    #[arg(long, default_value_t = 32)]
    horizon: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// Imitation weight.
    #[arg(long, default_value_t = 1.0)]
    bc: f32,
    /// Policy-gradient weight.
    #[arg(long, default_value_t = 0.05)]
    pg: f32,
    /// Value-loss weight.
    #[arg(long, default_value_t = 0.02)]
    vf: f32,
    /// Entropy weight.
    #[arg(long, default_value_t = 0.001)]
    ent: f32,
    /// Extra imitation weight of steps taken from already visited grids.
    #[arg(long, default_value_t = 0.0)]
    loop_weight: f32,
    /// Share of new episodes that replay a world a greedy lane failed
    /// (prioritized level replay; 0 = off).
    #[arg(long, default_value_t = 0.0)]
    replay_share: f64,
    /// Failed worlds kept for replay.
    #[arg(long, default_value_t = 256)]
    replay_capacity: usize,
    /// Curriculum stage SIZE:DENSITY:AGV_DENSITY:GOAL_REWARD:MAX_UPDATES,
    /// repeated in order (default: 10:0 -> 20:0.1 -> 40:0.1 -> 40:0.2 ->
    /// 70:0.2 -> 100:0.2 with rewards 5, 5, 25, 25, 55, 55).
    #[arg(long = "stage")]
    stages: Vec<String>,
    /// Updates between SR1 evaluations on the last stage.
    #[arg(long, default_value_t = 400)]
    eval_every: u64,
    /// Episodes per SR1 evaluation.
    #[arg(long, default_value_t = 300)]
    eval_episodes: usize,
    /// Copy the best network here at the end.
    #[arg(long)]
    ship: Option<PathBuf>,
}

fn main() -> ExitCode {
    match train(Cli::parse().args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("hirad-train: {e}");
            ExitCode::FAILURE
        }
    }
}

fn train(a: TrainArgs) -> Result<(), String> {
    use hirad_train::{TrainConfig, default_stages, train};
    let mut cfg = TrainConfig::new(a.out);
    cfg.resume = a.resume;
    cfg.init = a.init;
    cfg.minutes = a.minutes;
    cfg.max_updates = a.updates.unwrap_or(u64::MAX);
    cfg.seed = a.seed;
    cfg.lanes = a.lanes;
    cfg.greedy_lanes = a.greedy_lanes;
    cfg.horizon = a.horizon;
    cfg.lr = a.lr;
    cfg.loss.bc = a.bc;
    cfg.loss.pg = a.pg;
    cfg.loss.vf = a.vf;
    cfg.loss.ent = a.ent;
    cfg.loop_weight = a.loop_weight;
    cfg.replay_share = a.replay_share;
    cfg.replay_capacity = a.replay_capacity;
    cfg.eval_every = a.eval_every.max(1);
    cfg.eval_episodes = a.eval_episodes;
    cfg.ship = a.ship;
    if !a.stages.is_empty() {
        cfg.stages = a
            .stages
            .iter()
            .map(|s| s.parse())
            .collect::<Result<_, _>>()
            .map_err(|e: hirad_train::StageError| e.to_string())?;
    } else {
        cfg.stages = default_stages();
    }
    let s = train(cfg).map_err(|e| e.to_string())?;
    println!(
        "trained {} updates in {:.0} s, stage {}",
        s.progress.updates, s.progress.seconds, s.progress.stage
    );
    if let Some(r) = s.best {
        println!(
            "best SR1 {:.4} steps {:.2} shortest {:.2} ratio {:.4}",
            r.success_rate, r.mean_steps, r.mean_shortest, r.steps_ratio
        );
    }
    Ok(())
}
