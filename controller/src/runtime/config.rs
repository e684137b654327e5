//! Configuration of a real-time run, built in code (iceoryx2 style): the
//! iceoryx2 [`Config`] with the run's prefix, the service limits sized for
//! the fleet, the clock and the liveness timings.

use super::clock::Clock;
use super::driver_range;
use iceoryx2::prelude::*;
use std::time::Duration;

/// Limits of every state/command service of a run. The creator of a
/// service fixes them; an opener must ask for the same, so both sides take
/// them from here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceLimits {
    /// Publishers per pub/sub service: the owner, plus a restarted owner
    /// that may appear before the dead one is cleaned up.
    pub max_publishers: usize,
    /// Subscribers per pub/sub service (the peer plus diagnostic tools).
    pub max_subscribers: usize,
    /// Nodes per service.
    pub max_nodes: usize,
    /// Samples a subscriber buffers; the loop drains every wake-up.
    pub subscriber_buffer: usize,
    /// Samples replayed to a late subscriber.
    pub history: usize,
    /// Notifiers / listeners per event service.
    pub max_event_ports: usize,
}

impl ServiceLimits {
    /// Limits for a run (independent of the fleet size: one service pair
    /// per driver, slice length = that driver's AGVs).
    pub const fn for_run() -> ServiceLimits {
        ServiceLimits {
            max_publishers: 2,
            max_subscribers: 4,
            max_nodes: 8,
            subscriber_buffer: 8,
            history: 1,
            max_event_ports: 4,
        }
    }
}

impl Default for ServiceLimits {
    fn default() -> Self {
        ServiceLimits::for_run()
    }
}

/// Errors of [`RuntimeConfigBuilder::build`] and [`iceoryx_config`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RuntimeConfigError {
    /// No AGVs.
    #[error("a run needs at least one AGV")]
    NoAgents,
    /// No drivers, or more drivers than AGVs.
    #[error("{drivers} drivers for {agents} AGVs: need 1..={agents} drivers")]
    Drivers {
        /// Drivers asked for.
        drivers: u32,
        /// Fleet size.
        agents: usize,
    },
    /// The prefix is not a valid iceoryx2 file name prefix.
    #[error("prefix {0:?} is not usable: 1..=64 characters of [A-Za-z0-9_.-]")]
    Prefix(String),
    /// A timing is zero.
    #[error("{0} must be greater than zero")]
    ZeroDuration(&'static str),
}

/// Everything the controller loop and the drivers need to agree on, plus
/// the controller's own timings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RuntimeConfig {
    /// iceoryx2 file prefix and service-name prefix of the run.
    pub prefix: String,
    /// Fleet size.
    pub agents: usize,
    /// Driver processes.
    pub drivers: u32,
    /// When a step runs.
    pub clock: Clock,
    /// HR-steps to run (the hook may stop earlier).
    pub max_steps: u64,
    /// How long the loop waits for every driver's first frame.
    pub startup_timeout: Duration,
    /// A live driver silent for this long is treated as lost.
    pub driver_timeout: Duration,
    /// How often dead nodes are looked for and cleaned up.
    pub liveness_period: Duration,
    /// End the run when no driver has been live for this long.
    pub all_lost_timeout: Duration,
    /// Latency above which a step counts as a deadline miss.
    pub deadline: Duration,
    /// Capacity of the telemetry ring, in events.
    pub telemetry_capacity: usize,
    /// Print faults and driver events as they happen (telemetry thread).
    pub log_events: bool,
    /// Service limits.
    pub limits: ServiceLimits,
}

impl RuntimeConfig {
    /// Starts a configuration for `agents` AGVs split over `drivers` drivers.
    pub fn builder(agents: usize, drivers: u32) -> RuntimeConfigBuilder {
        RuntimeConfigBuilder {
            config: RuntimeConfig {
                prefix: "hirad_".into(),
                agents,
                drivers,
                clock: Clock::Lockstep,
                max_steps: 3_000,
                startup_timeout: Duration::from_secs(20),
                driver_timeout: Duration::from_secs(2),
                liveness_period: Duration::from_secs(1),
                all_lost_timeout: Duration::from_secs(5),
                deadline: Clock::DEFAULT_PERIOD,
                telemetry_capacity: 1 << 14,
                log_events: true,
                limits: ServiceLimits::for_run(),
            },
        }
    }

    /// AGV range of driver `d`.
    pub fn range(&self, d: u32) -> std::ops::Range<usize> {
        driver_range(self.agents, self.drivers, d)
    }

    /// The iceoryx2 configuration of this run.
    pub fn iceoryx(&self) -> Result<Config, RuntimeConfigError> {
        iceoryx_config(&self.prefix)
    }
}

/// Builder of [`RuntimeConfig`].
#[derive(Debug, Clone)]
pub struct RuntimeConfigBuilder {
    config: RuntimeConfig,
}

impl RuntimeConfigBuilder {
    /// iceoryx2 prefix of the run (isolates runs and tests).
    pub fn prefix(mut self, p: &str) -> Self {
        self.config.prefix = p.into();
        self
    }
    /// Lockstep or wall clock.
    pub fn clock(mut self, c: Clock) -> Self {
        self.config.clock = c;
        self.config.deadline = c.period();
        self
    }
    /// HR-steps to run.
    pub fn max_steps(mut self, n: u64) -> Self {
        self.config.max_steps = n;
        self
    }
    /// Wait for the first frame of every driver.
    pub fn startup_timeout(mut self, d: Duration) -> Self {
        self.config.startup_timeout = d;
        self
    }
    /// Silence after which a driver is lost.
    pub fn driver_timeout(mut self, d: Duration) -> Self {
        self.config.driver_timeout = d;
        self
    }
    /// Dead-node scan period.
    pub fn liveness_period(mut self, d: Duration) -> Self {
        self.config.liveness_period = d;
        self
    }
    /// End the run after this long without any live driver.
    pub fn all_lost_timeout(mut self, d: Duration) -> Self {
        self.config.all_lost_timeout = d;
        self
    }
    /// Latency deadline (default: the clock's period).
    pub fn deadline(mut self, d: Duration) -> Self {
        self.config.deadline = d;
        self
    }
    /// Telemetry ring capacity.
    pub fn telemetry_capacity(mut self, n: usize) -> Self {
        self.config.telemetry_capacity = n.max(16);
        self
    }
    /// Print events as they happen.
    pub fn log_events(mut self, on: bool) -> Self {
        self.config.log_events = on;
        self
    }
    /// Checks and returns the configuration.
    pub fn build(self) -> Result<RuntimeConfig, RuntimeConfigError> {
        let c = self.config;
        if c.agents == 0 {
            return Err(RuntimeConfigError::NoAgents);
        }
        if c.drivers == 0 || c.drivers as usize > c.agents {
            return Err(RuntimeConfigError::Drivers {
                drivers: c.drivers,
                agents: c.agents,
            });
        }
        for (name, d) in [
            ("startup_timeout", c.startup_timeout),
            ("driver_timeout", c.driver_timeout),
            ("liveness_period", c.liveness_period),
            ("all_lost_timeout", c.all_lost_timeout),
            ("deadline", c.deadline),
            ("clock period", c.clock.period()),
        ] {
            if d.is_zero() {
                return Err(RuntimeConfigError::ZeroDuration(name));
            }
        }
        iceoryx_config(&c.prefix)?;
        Ok(c)
    }
}

/// The iceoryx2 [`Config`] of a run: the default one with `prefix` as the
/// file prefix (passed to `NodeBuilder::config`, so no config file is read).
pub fn iceoryx_config(prefix: &str) -> Result<Config, RuntimeConfigError> {
    let ok = !prefix.is_empty()
        && prefix.len() <= 64
        && prefix
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.');
    if !ok {
        return Err(RuntimeConfigError::Prefix(prefix.into()));
    }
    let name =
        FileName::new(prefix.as_bytes()).map_err(|_| RuntimeConfigError::Prefix(prefix.into()))?;
    let mut config = Config::default();
    config.global.prefix = name;
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builder_checks_fleet_and_prefix() {
        assert!(RuntimeConfig::builder(10, 2).prefix("t_1").build().is_ok());
        assert_eq!(
            RuntimeConfig::builder(0, 1).build(),
            Err(RuntimeConfigError::NoAgents)
        );
        assert!(matches!(
            RuntimeConfig::builder(2, 3).build(),
            Err(RuntimeConfigError::Drivers { .. })
        ));
        assert!(matches!(
            RuntimeConfig::builder(2, 1).prefix("a/b").build(),
            Err(RuntimeConfigError::Prefix(_))
        ));
        assert!(matches!(
            RuntimeConfig::builder(2, 1)
                .driver_timeout(Duration::ZERO)
                .build(),
            Err(RuntimeConfigError::ZeroDuration("driver_timeout"))
        ));
    }

    #[test]
    fn iceoryx_config_carries_prefix() {
        let c = iceoryx_config("hirad_x_").unwrap();
        assert_eq!(c.global.prefix.as_str(), "hirad_x_");
    }
}
