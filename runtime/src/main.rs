//! `hirad`: command-line entry of the HiRAD controller (paper, "HiRAD AGV
//! Routing Framework"). Subcommands: `run` (the real-time loop over
//! iceoryx2, [`hirad_runtime`]), `operator` (operator controls of a running
//! controller) and `score` (SR1 of the shipped policy, section "RL-Routing
//! Training Performance"). Training is `hirad-train`.

use std::path::PathBuf;
use std::process::ExitCode;

#[cfg(feature = "count-allocs")]
#[global_allocator]
static GLOBAL: hirad_runtime::alloc_count::CountingAlloc =
    hirad_runtime::alloc_count::CountingAlloc;

use clap::{Args, Parser, Subcommand};
use controller::policy::LearnedPolicy;
use controller::policy::learned::eval::single_agent_success;

#[derive(Parser, Debug)]
#[command(name = "hirad", about = "HiRAD fleet controller")]
struct Cli {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    log: hirad_config::log::LogArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// SR1 (single-agent success rate, mean steps vs shortest path) of a policy.
    Score(ScoreArgs),
    /// Real-time controller process over iceoryx2 with one-shot goals
    /// (drivers: `agv-sim drive`).
    Run(Box<hirad_runtime::cli::RunArgs>),
    /// Operator controls of a running controller: pause/resume one AGV or
    /// all, block/unblock grids, take AGVs out of service.
    Operator(hirad_runtime::cli::OperatorArgs),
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
    let cli: Cli = hirad_config::parse_or_exit("hirad");
    hirad_config::log::init(cli.log.log_format);
    let result = match cli.command {
        Command::Score(a) => score(a),
        Command::Run(a) => hirad_runtime::cli::run_cli(&a).map_err(|e| e.to_string()),
        Command::Operator(a) => hirad_runtime::cli::operator_cli(&a).map_err(|e| e.to_string()),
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
