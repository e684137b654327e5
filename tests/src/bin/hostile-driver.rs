//! `hostile-driver`: a driver process that attacks a running fleet
//! ([`hirad_tests::hostile`]); prints what it sent as one JSON line.

use clap::Parser;
use hirad_tests::hostile::{HostileArgs, run};
use std::process::ExitCode;

fn main() -> ExitCode {
    let a = HostileArgs::parse();
    match run(&a) {
        Ok(sent) => {
            println!("{}", sent.to_json());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("hostile-driver {}: {e}", a.driver);
            ExitCode::FAILURE
        }
    }
}
