//! `hirad`: command-line entry of the HiRAD controller (paper, "HiRAD AGV
//! Routing Framework"). Subcommands: `train` (the Macro-RL-Routing training of
//! appendix "Macro-RL-Routing Training", needs the `train` feature) and
//! `score` (SR1 of the shipped policy, section "RL-Routing Training
//! Performance") and `run` (the real-time loop over iceoryx2,
//! [`controller::runtime`]).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use controller::policy::LearnedPolicy;
use controller::policy::learned::eval::single_agent_success;

#[derive(Parser, Debug)]
#[command(name = "hirad", about = "HiRAD fleet controller")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Train the macro routing policy.
    Train(TrainArgs),
    /// SR1 (single-agent success rate, mean steps vs shortest path) of a policy.
    Score(ScoreArgs),
    /// Real-time controller process over iceoryx2 with one-shot goals
    /// (drivers: `agv-sim drive`).
    Run(controller::runtime::cli::RunArgs),
    /// Operator controls of a running controller: pause/resume one AGV or
    /// all, block/unblock grids, take AGVs out of service.
    Operator(controller::runtime::cli::OperatorArgs),
}

#[derive(Args, Debug)]
struct TrainArgs {
    /// Checkpoint and log directory.
    #[arg(long, default_value = "target/hirad-train")]
    out: PathBuf,
    /// Continue from the checkpoint in --out.
    #[arg(long)]
    resume: bool,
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

#[derive(Args, Debug)]
struct ScoreArgs {
    /// Weights file (burnpack); default: the shipped weights.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Map side.
    #[arg(long, default_value_t = 100)]
    size: u32,
    /// Obstacle density.
    #[arg(long, default_value_t = 0.2)]
    density: f64,
    /// Episodes.
    #[arg(long, default_value_t = 1000)]
    episodes: usize,
    /// Seed of the evaluation worlds.
    #[arg(long, default_value_t = 7)]
    seed: u64,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train(a) => train(a),
        Command::Score(a) => score(a),
        Command::Run(a) => controller::runtime::cli::run_cli(&a).map_err(|e| e.to_string()),
        Command::Operator(a) => {
            controller::runtime::cli::operator_cli(&a).map_err(|e| e.to_string())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("hirad: {e}");
            ExitCode::FAILURE
        }
    }
}

fn score(a: ScoreArgs) -> Result<(), String> {
    let mut policy = match &a.weights {
        Some(p) => LearnedPolicy::load_file(p, 64),
        None => LearnedPolicy::load_default(64),
    }
    .map_err(|e| e.to_string())?;
    let t0 = std::time::Instant::now();
    let r = single_agent_success(&mut policy, a.size, a.density, a.episodes, a.seed)
        .map_err(|e| e.to_string())?;
    println!(
        "SR1 {:.4} ({} / {}) on {}x{} density {} seed {}: mean steps {:.2}, mean shortest {:.2}, steps/shortest {:.4} ({:.1} s)",
        r.success_rate,
        r.successes,
        r.episodes,
        a.size,
        a.size,
        a.density,
        a.seed,
        r.mean_steps,
        r.mean_shortest,
        r.steps_ratio,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

#[cfg(not(feature = "train"))]
fn train(_: TrainArgs) -> Result<(), String> {
    Err("this binary was built without the `train` feature: run `cargo run --release -p controller --features train -- train`".into())
}

#[cfg(feature = "train")]
fn train(a: TrainArgs) -> Result<(), String> {
    use controller::train::{TrainConfig, default_stages, train};
    let mut cfg = TrainConfig::new(a.out);
    cfg.resume = a.resume;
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
    cfg.eval_every = a.eval_every.max(1);
    cfg.eval_episodes = a.eval_episodes;
    cfg.ship = a.ship;
    if !a.stages.is_empty() {
        cfg.stages = a
            .stages
            .iter()
            .map(|s| parse_stage(s))
            .collect::<Result<_, _>>()?;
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

#[cfg(feature = "train")]
fn parse_stage(s: &str) -> Result<controller::train::Stage, String> {
    use controller::train::Stage;
    use controller::train::env::WorldSpec;
    let f: Vec<&str> = s.split(':').collect();
    let bad =
        || format!("bad --stage {s:?}: want SIZE:DENSITY:AGV_DENSITY:GOAL_REWARD:MAX_UPDATES");
    if f.len() != 5 {
        return Err(bad());
    }
    let max_updates: u64 = f[4].parse().map_err(|_| bad())?;
    Ok(Stage {
        world: WorldSpec {
            size: f[0].parse().map_err(|_| bad())?,
            density: f[1].parse().map_err(|_| bad())?,
            agv_density: f[2].parse().map_err(|_| bad())?,
            goal_reward: f[3].parse().map_err(|_| bad())?,
        },
        min_updates: (max_updates / 10).min(300),
        max_updates,
        target: 0.97,
        expert_prob: 0.0,
    })
}
