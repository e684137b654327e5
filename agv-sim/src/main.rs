//! `agv-sim`: evaluation harness and demo of the HiRAD controller. This
//! file only parses the command line and dispatches; every program is a
//! library module.

use agv_sim::{control, demo, eval, plot, policy_eval, suite, viewer};
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[cfg(feature = "count-allocs")]
#[global_allocator]
static GLOBAL: hirad_runtime::alloc_count::CountingAlloc =
    hirad_runtime::alloc_count::CountingAlloc;

/// HiRAD fleet simulator.
#[derive(Parser, Debug)]
#[command(name = "agv-sim", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    log: hirad_config::log::LogArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run one episode in process (controller + simulated vehicles, lockstep).
    Eval(EvalCmd),
    /// Write a self-contained HTML viewer for a replay file.
    View(viewer::ViewArgs),
    /// Vehicle-driver process of the multi-process loop (iceoryx2).
    Drive(agv_driver::driver::DriveArgs),
    /// Controller process of the multi-process loop, with tasks and monitor.
    Control(control::ControlArgs),
    /// Multi-process demo: controller + driver processes over iceoryx2.
    Demo(demo::DemoArgs),
    /// Scores of the learned policy: SR1 (single agent) and SR2 (fleet).
    EvalPolicy(policy_eval::EvalPolicyArgs),
    /// Figures (PNG + SVG) from experiment-suite results.
    Plot(plot::PlotArgs),
    /// VDA 5050 adapter: a vehicle-driver process whose vehicles speak
    /// VDA 5050 over an MQTT broker.
    #[command(name = "vda5050-adapter")]
    Vda5050Adapter(agv_driver::vda5050::adapter::AdapterArgs),
    /// Simulated VDA 5050 vehicles (one MQTT connection each).
    #[command(name = "vda5050-vehicles")]
    Vda5050Vehicles(agv_driver::vda5050::vehicles::VehiclesArgs),
}

/// `agv-sim eval`: the episode options plus recording and suites.
#[derive(Args, Debug, Clone)]
struct EvalCmd {
    /// Episode options.
    #[command(flatten)]
    args: eval::EvalArgs,
    /// Write a replay of the run to FILE (view it with `agv-sim view FILE`).
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// Experiment suites (`--suite random|warehouse|movingai`).
    #[command(flatten)]
    suite: suite::SuiteArgs,
}

fn main() -> ExitCode {
    let cli: Cli = hirad_config::parse_or_exit("agv-sim");
    hirad_config::log::init(cli.log.log_format);
    let result = match cli.command {
        Command::Eval(a) if a.suite.suite.is_some() => suite::run_suite(&a.args, &a.suite),
        Command::Eval(a) => eval::eval_main(&a.args, a.record.as_deref()),
        Command::Plot(a) => plot::plot_main(&a),
        Command::View(a) => viewer::view_main(&a),
        Command::Drive(a) => agv_driver::driver::drive_main(&a).map_err(Into::into),
        Command::Control(a) => control::control_main(&a).map_err(Into::into),
        Command::Demo(a) => demo::demo_main(&a, cli.log).map_err(Into::into),
        Command::EvalPolicy(a) => policy_eval::eval_policy_main(&a),
        Command::Vda5050Adapter(a) => {
            agv_driver::vda5050::adapter::adapter_main(&a).map_err(Into::into)
        }
        Command::Vda5050Vehicles(a) => agv_driver::vda5050::vehicles::run_vehicles(&a)
            .map(|()| ExitCode::SUCCESS)
            .map_err(Into::into),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
