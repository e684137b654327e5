//! What both ends of a run agree on, built in code (iceoryx2 style): the
//! iceoryx2 [`Config`] with the run's prefix, the fleet and its split over
//! drivers, and the service limits.

use super::driver_range;
use iceoryx2::prelude::*;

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

/// Errors of [`LinkConfigBuilder::build`] and [`iceoryx_config`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LinkConfigError {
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
}

/// The run as both ends of the link see it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkConfig {
    /// iceoryx2 file prefix and service-name prefix of the run.
    pub prefix: String,
    /// Fleet size.
    pub agents: usize,
    /// Driver processes.
    pub drivers: u32,
    /// Service limits.
    pub limits: ServiceLimits,
}

impl LinkConfig {
    /// Starts a configuration for `agents` AGVs split over `drivers` drivers.
    ///
    /// ```
    /// use shm_types::link::LinkConfig;
    /// let cfg = LinkConfig::builder(10, 4).prefix("hirad_doc_").build().unwrap();
    /// assert_eq!(cfg.range(1), 3..6);
    /// assert!(LinkConfig::builder(2, 3).build().is_err(), "more drivers than AGVs");
    /// ```
    pub fn builder(agents: usize, drivers: u32) -> LinkConfigBuilder {
        LinkConfigBuilder {
            config: LinkConfig {
                prefix: "hirad_".into(),
                agents,
                drivers,
                limits: ServiceLimits::for_run(),
            },
        }
    }

    /// AGV range of driver `d`.
    pub fn range(&self, d: u32) -> std::ops::Range<usize> {
        driver_range(self.agents, self.drivers, d)
    }

    /// The iceoryx2 configuration of this run.
    pub fn iceoryx(&self) -> Result<Config, LinkConfigError> {
        iceoryx_config(&self.prefix)
    }
}

/// Builder of [`LinkConfig`].
#[derive(Debug, Clone)]
pub struct LinkConfigBuilder {
    config: LinkConfig,
}

impl LinkConfigBuilder {
    /// iceoryx2 prefix of the run (isolates runs and tests).
    pub fn prefix(mut self, p: &str) -> Self {
        self.config.prefix = p.into();
        self
    }
    /// Checks and returns the configuration.
    pub fn build(self) -> Result<LinkConfig, LinkConfigError> {
        let c = self.config;
        if c.agents == 0 {
            return Err(LinkConfigError::NoAgents);
        }
        if c.drivers == 0 || c.drivers as usize > c.agents {
            return Err(LinkConfigError::Drivers {
                drivers: c.drivers,
                agents: c.agents,
            });
        }
        iceoryx_config(&c.prefix)?;
        Ok(c)
    }
}

/// The iceoryx2 [`Config`] of a run: the default one with `prefix` as the
/// file prefix (passed to `NodeBuilder::config`, so no config file is read).
pub fn iceoryx_config(prefix: &str) -> Result<Config, LinkConfigError> {
    let ok = !prefix.is_empty()
        && prefix.len() <= 64
        && prefix
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.');
    if !ok {
        return Err(LinkConfigError::Prefix(prefix.into()));
    }
    let name =
        FileName::new(prefix.as_bytes()).map_err(|_| LinkConfigError::Prefix(prefix.into()))?;
    let mut config = Config::default();
    config.global.prefix = name;
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builder_checks_fleet_and_prefix() {
        assert!(LinkConfig::builder(10, 2).prefix("t_1").build().is_ok());
        assert_eq!(
            LinkConfig::builder(0, 1).build(),
            Err(LinkConfigError::NoAgents)
        );
        assert!(matches!(
            LinkConfig::builder(2, 3).build(),
            Err(LinkConfigError::Drivers { .. })
        ));
        assert!(matches!(
            LinkConfig::builder(2, 1).prefix("a/b").build(),
            Err(LinkConfigError::Prefix(_))
        ));
    }

    #[test]
    fn iceoryx_config_carries_prefix() {
        let c = iceoryx_config("hirad_x_").unwrap();
        assert_eq!(c.global.prefix.as_str(), "hirad_x_");
    }
}
