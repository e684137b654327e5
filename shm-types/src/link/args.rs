//! The command-line options both ends of a link share: the run's iceoryx2
//! prefix and the number of driver processes, flattened into each
//! program's own options (`#[command(flatten)]`).

use super::config::{LinkConfig, LinkConfigError};

/// Prefix and driver count of a run.
#[derive(clap::Args, Debug, Clone, PartialEq, Eq)]
pub struct LinkArgs {
    /// iceoryx2 prefix of the run (every process of the run uses the same).
    #[arg(long, default_value = "hirad_")]
    pub prefix: String,
    /// Driver processes; driver d owns a contiguous AGV range.
    #[arg(long, default_value_t = 2)]
    pub drivers: u32,
}

impl LinkArgs {
    /// The link of a run of `agents` AGVs.
    pub fn config(&self, agents: usize) -> Result<LinkConfig, LinkConfigError> {
        LinkConfig::builder(agents, self.drivers)
            .prefix(&self.prefix)
            .build()
    }

    /// The same options as command-line arguments, for a child process.
    pub fn to_args(&self) -> Vec<String> {
        vec![
            "--prefix".into(),
            self.prefix.clone(),
            "--drivers".into(),
            self.drivers.to_string(),
        ]
    }
}
