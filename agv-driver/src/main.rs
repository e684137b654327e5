//! `agv-driver`: one vehicle-driver process of the multi-process loop; the
//! work is [`agv_driver::driver::drive_main`].

use agv_driver::driver::{DriveArgs, drive_main};
use clap::Parser;

/// A range of simulated AGVs behind the iceoryx2 link.
#[derive(Parser, Debug)]
#[command(name = "agv-driver", version, about)]
struct Cli {
    #[command(flatten)]
    args: DriveArgs,
    #[command(flatten)]
    log: hirad_config::log::LogArgs,
}

fn main() -> std::process::ExitCode {
    let cli: Cli = hirad_config::parse_or_exit("agv-driver");
    hirad_config::log::init(cli.log.log_format);
    match drive_main(&cli.args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
