//! `agv-sim demo --vehicles vda5050`: the demo's vehicles speak VDA 5050
//! through an MQTT broker. Instead of driver processes it starts one
//! `agv-sim vda5050-adapter` (driver 0 of 1: it owns the whole fleet) and
//! one `agv-sim vda5050-vehicles` process, and an embedded broker on a
//! free 127.0.0.1 port ([`super::broker`]) unless `--broker` names one.
//! The controller runs on the wall clock (the vehicles keep their own
//! time; `lockstep` becomes `wall` at `--step-ms`) without platoon
//! following, since each vehicle's link can be lost on its own
//! ([`controller::dvc::Following`]). `--kill-driver-every N` restarts the
//! adapter. At the end the vehicles get SIGTERM (they say OFFLINE) and
//! the report gains the adapter's and the vehicles' figures.

use super::broker::EmbeddedBroker;
use super::procs::DemoFiles;
use super::{DemoArgs, DemoError};
use hirad_runtime::Clock;
use std::path::Path;
use std::process::Command;

/// The broker and the options both VDA 5050 processes get.
pub struct VdaRun {
    /// `HOST:PORT` of the broker.
    pub broker: String,
    /// The embedded broker, if this demo started it (lives until exit).
    pub embedded: Option<EmbeddedBroker>,
    /// Options of both processes (fleet, broker, scale).
    pub common: Vec<String>,
}

impl VdaRun {
    /// Starts the embedded broker unless `--broker` is given.
    pub fn start(a: &DemoArgs) -> Result<VdaRun, DemoError> {
        let (broker, embedded) = match &a.broker {
            Some(b) => (b.clone(), None),
            None => {
                let e = EmbeddedBroker::start(0).map_err(|e| DemoError::Broker(e.to_string()))?;
                (e.addr().to_string(), Some(e))
            }
        };
        let mut common = a.fleet.to_args();
        common.extend([
            "--broker".into(),
            broker.clone(),
            "--step-ms".into(),
            step_ms(a).to_string(),
        ]);
        Ok(VdaRun {
            broker,
            embedded,
            common,
        })
    }

    /// The adapter (it takes the drivers' place, so `--kill-driver-every`
    /// restarts it).
    pub fn adapter(&self, exe: &Path, link: &[String], files: &DemoFiles) -> Command {
        let mut c = Command::new(exe);
        c.arg("vda5050-adapter")
            .args(link)
            .args(&self.common)
            .args(["--driver", "0", "--json"])
            .stdout(out_file(&files.path("adapter.json")));
        c
    }

    /// The vehicles.
    pub fn vehicles(&self, exe: &Path, files: &DemoFiles) -> Command {
        let mut c = Command::new(exe);
        c.arg("vda5050-vehicles")
            .args(&self.common)
            .arg("--json")
            .stdout(out_file(&files.path("vehicles.json")));
        c
    }

    /// What the report gains: the adapter's and vehicles' summaries.
    pub fn json(&self, files: &DemoFiles) -> serde_json::Value {
        let read = |name: &str| {
            std::fs::read_to_string(files.path(name))
                .ok()
                .and_then(|t| t.lines().rev().find_map(|l| serde_json::from_str(l).ok()))
                .unwrap_or(serde_json::Value::Null)
        };
        let (ad, veh) = (read("adapter.json"), read("vehicles.json"));
        let pct = |k: &str, i: usize| ad[k][i].as_u64();
        serde_json::json!({
            "link": "vda5050",
            "broker": if self.embedded.is_some() {
                format!("embedded {}", self.broker)
            } else {
                self.broker.clone()
            },
            "orders_sent": ad["orders_sent"],
            "order_updates_sent": ad["order_updates_sent"],
            "states_received": ad["states_received"],
            "broker_state_latency_us": {"p50": pct("state_hop_us", 0), "p99": pct("state_hop_us", 1)},
            "state_to_command_latency_us": {
                "p50": pct("state_to_order_us", 0),
                "p99": pct("state_to_order_us", 1),
            },
            "vda5050_rejected": ad["rejected"],
            "adapter": ad,
            "vda5050_vehicles": veh,
        })
    }
}

/// The HR-step of the VDA 5050 run, ms: the wall clock's period.
pub fn step_ms(a: &DemoArgs) -> u64 {
    match a.controller.clock {
        Clock::WallClock { period } => period.as_millis().max(1) as u64,
        Clock::Lockstep => Clock::DEFAULT_PERIOD.as_millis() as u64,
    }
}

/// The controller's clock for a VDA 5050 run.
pub fn clock(a: &DemoArgs) -> Clock {
    Clock::WallClock {
        period: std::time::Duration::from_millis(step_ms(a)),
    }
}

fn out_file(p: &Path) -> std::process::Stdio {
    std::fs::File::create(p).map_or_else(|_| std::process::Stdio::null(), Into::into)
}
