//! Configuration of a real-time run, built in code (iceoryx2 style): what
//! the link's both ends agree on ([`LinkConfig`]: prefix, fleet, drivers,
//! service limits), plus the controller's clock and liveness timings.

use super::clock::Clock;
use crate::rt::RtConfig;
use shm_types::link::{LinkConfig, LinkConfigBuilder, LinkConfigError};
use std::net::SocketAddr;
use std::time::Duration;

/// Errors of [`RuntimeConfigBuilder::build`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RuntimeConfigError {
    /// Fleet, drivers or prefix are unusable.
    #[error(transparent)]
    Link(#[from] LinkConfigError),
    /// A timing is zero.
    #[error("{0} must be greater than zero")]
    ZeroDuration(&'static str),
}

/// Everything the controller loop and the drivers need to agree on, plus
/// the controller's own timings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RuntimeConfig {
    /// Prefix, fleet, drivers and service limits, shared with the drivers.
    pub link: LinkConfig,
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
    /// At start-up, drivers whose step is more than this many HR-steps
    /// from the step most of the fleet reports are refused (held as lost,
    /// free to rejoin with a valid step).
    pub step_window: u64,
    /// Capacity of the telemetry ring, in events.
    pub telemetry_capacity: usize,
    /// Print faults and driver events as they happen (telemetry thread).
    pub log_events: bool,
    /// Serve the live view and its operator buttons here ([`crate::site`]).
    pub web: Option<SocketAddr>,
    /// Serve Prometheus metrics here ([`crate::site`]).
    pub metrics: Option<SocketAddr>,
    /// Real-time set-up of the loop ([`crate::rt`]; none: not tried).
    pub rt: Option<RtConfig>,
}

impl RuntimeConfig {
    /// Starts a configuration for `agents` AGVs split over `drivers` drivers.
    pub fn builder(agents: usize, drivers: u32) -> RuntimeConfigBuilder {
        RuntimeConfigBuilder {
            link: LinkConfig::builder(agents, drivers),
            config: RuntimeConfig {
                // Replaced by the checked link in `build`.
                link: LinkConfig {
                    prefix: String::new(),
                    agents,
                    drivers,
                    limits: Default::default(),
                },
                clock: Clock::Lockstep,
                max_steps: 3_000,
                startup_timeout: Duration::from_secs(20),
                driver_timeout: Duration::from_secs(2),
                liveness_period: Duration::from_secs(1),
                all_lost_timeout: Duration::from_secs(5),
                deadline: Clock::DEFAULT_PERIOD,
                step_window: 1_000,
                telemetry_capacity: 1 << 14,
                log_events: true,
                web: None,
                metrics: None,
                rt: None,
            },
        }
    }
}

/// Setters that store their value in the configuration as given (checked
/// in `build`).
macro_rules! stored {
    ($($(#[doc = $doc:literal])* $field:ident: $ty:ty,)*) => {
        $(
            $(#[doc = $doc])*
            pub fn $field(mut self, v: $ty) -> Self {
                self.config.$field = v;
                self
            }
        )*
    };
}

/// Builder of [`RuntimeConfig`].
#[derive(Debug, Clone)]
pub struct RuntimeConfigBuilder {
    link: LinkConfigBuilder,
    config: RuntimeConfig,
}

impl RuntimeConfigBuilder {
    /// iceoryx2 prefix of the run (isolates runs and tests).
    pub fn prefix(mut self, p: &str) -> Self {
        self.link = self.link.prefix(p);
        self
    }
    /// Lockstep or wall clock.
    pub fn clock(mut self, c: Clock) -> Self {
        self.config.clock = c;
        self.config.deadline = c.period();
        self
    }
    stored! {
        /// HR-steps to run.
        max_steps: u64,
        /// Wait for the first frame of every driver.
        startup_timeout: Duration,
        /// Silence after which a driver is lost.
        driver_timeout: Duration,
        /// Dead-node scan period.
        liveness_period: Duration,
        /// End the run after this long without any live driver.
        all_lost_timeout: Duration,
        /// Latency deadline (default: the clock's period).
        deadline: Duration,
        /// Start-up: largest step distance from the fleet's step.
        step_window: u64,
        /// Print events as they happen.
        log_events: bool,
        /// Address of the live view (none: not served).
        web: Option<SocketAddr>,
        /// Address of the metrics endpoint (none: not served).
        metrics: Option<SocketAddr>,
        /// Real-time set-up of the loop (none: not tried).
        rt: Option<RtConfig>,
    }
    /// Telemetry ring capacity.
    pub fn telemetry_capacity(mut self, n: usize) -> Self {
        self.config.telemetry_capacity = n.max(16);
        self
    }
    /// Checks and returns the configuration.
    pub fn build(self) -> Result<RuntimeConfig, RuntimeConfigError> {
        let mut c = self.config;
        c.link = self.link.build()?;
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
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builder_passes_link_errors_on_and_checks_timings() {
        assert!(RuntimeConfig::builder(10, 2).prefix("t_1").build().is_ok());
        let too_many = LinkConfigError::Drivers {
            drivers: 3,
            agents: 2,
        };
        let bad_links = [
            (0, 1, "t_1", LinkConfigError::NoAgents),
            (2, 3, "t_1", too_many),
            (2, 1, "a/b", LinkConfigError::Prefix("a/b".into())),
        ];
        for (agents, drivers, prefix, e) in bad_links {
            assert_eq!(
                RuntimeConfig::builder(agents, drivers)
                    .prefix(prefix)
                    .build(),
                Err(RuntimeConfigError::Link(e))
            );
        }
        assert!(matches!(
            RuntimeConfig::builder(2, 1)
                .driver_timeout(Duration::ZERO)
                .build(),
            Err(RuntimeConfigError::ZeroDuration("driver_timeout"))
        ));
    }
}
