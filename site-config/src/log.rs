//! Structured logs of every program (`tracing`): levels and targets from
//! `RUST_LOG` (default `info`), written to stderr as text or, with
//! `--log-format json` (key `log.format`), as one JSON object per line.
//! The real-time loop itself never logs: its events go to the telemetry
//! thread, which does.

use tracing_subscriber::EnvFilter;

/// How log lines are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    #[default]
    Text,
    /// One JSON object per line (for log shippers).
    Json,
}

impl LogFormat {
    /// The option's value for this format (for child processes).
    pub fn label(self) -> &'static str {
        match self {
            LogFormat::Text => "text",
            LogFormat::Json => "json",
        }
    }
}

/// The log option every program has (`#[command(flatten)]` at the top).
#[derive(clap::Args, Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LogArgs {
    /// Log lines as text or json (levels: RUST_LOG, default info).
    #[arg(long, global = true, value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
}

/// Installs the process's subscriber (first call wins; later calls, as in
/// tests, change nothing).
pub fn init(format: LogFormat) {
    // The demo's embedded MQTT broker (rumqttd) logs every client that
    // disconnects as an error; RUST_LOG=rumqttd=info brings it back.
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,rumqttd=off"));
    let b = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    let _ = match format {
        LogFormat::Text => b.try_init(),
        LogFormat::Json => b.json().try_init(),
    };
}
