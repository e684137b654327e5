//! The iceoryx2 node of a process and the errors of opening nodes,
//! services and ports, shared by every port set of the link.

use super::config::{LinkConfig, LinkConfigError};
use iceoryx2::prelude::*;
use std::fmt::Debug;

/// Errors opening nodes, services and ports.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OpenError {
    /// The run configuration is unusable.
    #[error("configuration: {0}")]
    Config(#[from] LinkConfigError),
    /// The node could not be created.
    #[error("node {node}: {reason}")]
    Node {
        /// Node name.
        node: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// A service could not be opened or created.
    #[error("service {service}: {reason}")]
    Service {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// A port could not be created.
    #[error("{port} of service {service}: {reason}")]
    Port {
        /// Port kind.
        port: &'static str,
        /// Service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
}

/// The iceoryx2 node of a process, configured for the run.
pub fn open_node(cfg: &LinkConfig, name: &str) -> Result<Node<ipc::Service>, OpenError> {
    let config = cfg.iceoryx()?;
    let node_name: NodeName = name.try_into().map_err(|e| OpenError::Node {
        node: name.into(),
        reason: format!("{e:?}"),
    })?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .create::<ipc::Service>()
        .map_err(|e| OpenError::Node {
            node: name.into(),
            reason: format!("{e:?}"),
        })
}

pub(crate) fn service_name(name: &str) -> Result<ServiceName, OpenError> {
    name.try_into().map_err(|e| service_err(name, e))
}

pub(crate) fn service_err(service: &str, e: impl Debug) -> OpenError {
    OpenError::Service {
        service: service.into(),
        reason: format!("{e:?}"),
    }
}

pub(crate) fn port_err(port: &'static str, service: &str, e: impl Debug) -> OpenError {
    OpenError::Port {
        port,
        service: service.into(),
        reason: format!("{e:?}"),
    }
}
