//! The command-line options every program of a run shares about the world:
//! map, scenario, fleet size and seed, flattened into each program's own
//! options (`#[command(flatten)]`). A program with other defaults overrides
//! them with `#[command(mut_arg("map", |a| a.default_value("...")))]`.

use crate::map::spec::MapSpec;
use crate::placement::{Placement, PlacementError, place_with};
use std::path::PathBuf;

/// Map, scenario, fleet size and seed of a run.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct FleetArgs {
    /// random:SIZE:DENSITY, warehouse-a:g1, warehouse-a:g2, or a .map file.
    #[arg(long, default_value = "random:40:0.1")]
    pub map: MapSpec,
    /// Scenario for a .map file (one-shot goals).
    #[arg(long)]
    pub scen: Option<PathBuf>,
    /// Station file for a .map file: lifelong tasks between its pick-up
    /// and drop-off stations (lines `pickup X Y` / `dropoff X Y`).
    #[arg(long, value_name = "FILE")]
    pub stations: Option<PathBuf>,
    /// Fleet size.
    #[arg(long, default_value_t = 64)]
    pub agents: usize,
    /// Seed of map, starts, goals and tasks.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

impl FleetArgs {
    /// Places the fleet ([`place`]).
    pub fn place(&self) -> Result<Placement, PlacementError> {
        place_with(
            &self.map,
            self.scen.as_deref(),
            self.stations.as_deref(),
            self.agents,
            self.seed,
        )
    }

    /// The same options as command-line arguments, for a child process.
    pub fn to_args(&self) -> Vec<String> {
        let mut a = vec![
            "--map".to_string(),
            self.map.to_string(),
            "--agents".into(),
            self.agents.to_string(),
            "--seed".into(),
            self.seed.to_string(),
        ];
        for (flag, p) in [("--scen", &self.scen), ("--stations", &self.stations)] {
            if let Some(p) = p {
                a.push(flag.into());
                a.push(p.display().to_string());
            }
        }
        a
    }
}
