//! `agv-sim`: evaluation harness and demo of the HiRAD controller.

use agv_sim::cli;
use clap::Parser;

fn main() -> std::process::ExitCode {
    cli::run(cli::Cli::parse())
}
