//! The operator service over iceoryx2, both ends: the controller's
//! [`OperatorPorts`] (it subscribes to [`service_names::operator`] and
//! answers on [`service_names::operator_replies`]) and an operator tool's
//! [`OperatorClient`], which sends one request and waits for the reply with
//! its `request_id`. What a request does is the controller's business
//! (`hirad_runtime::operator`).
//!
//! ```no_run
//! use shm_types::link::LinkConfig;
//! use shm_types::link::operator::OperatorClient;
//! use shm_types::operator_op;
//! use std::time::Duration;
//!
//! let cfg = LinkConfig::builder(64, 2).prefix("hirad_").build().unwrap();
//! let client = OperatorClient::open(&cfg).unwrap();
//! let reply = client.request(operator_op::PAUSE, 7, Duration::from_secs(2)).unwrap();
//! println!("AGV 7 held from HR-step {}", reply.effective_step);
//! ```

use super::LinkConfig;
use super::node::{OpenError, open_node, port_err, service_err, service_name};
use crate::{OperatorCommand, OperatorReply, operator_status, service_names};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::fmt::Debug;
use std::time::{Duration, Instant};

/// Requests buffered between two HR-steps.
const REQUEST_BUFFER: usize = 64;
/// Operator tools that may be connected at once.
const MAX_CLIENTS: usize = 4;

type Factory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

/// One operator service with room for `publishers` and `subscribers`:
/// opened, or with `create` opened or created.
fn service<T: Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    publishers: usize,
    subscribers: usize,
    create: bool,
) -> Result<Factory<T>, OpenError> {
    let builder = node
        .service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .max_publishers(publishers)
        .max_subscribers(subscribers)
        .max_nodes(MAX_CLIENTS + 2)
        .subscriber_max_buffer_size(REQUEST_BUFFER);
    if create {
        builder.open_or_create().map_err(|e| service_err(name, e))
    } else {
        builder.open().map_err(|e| service_err(name, e))
    }
}

/// The request and the reply service: operator tools send requests and
/// read replies, the controller (and a restarted one) the other way round.
fn open_services(
    node: &Node<ipc::Service>,
    prefix: &str,
    create: bool,
) -> Result<(Factory<OperatorCommand>, Factory<OperatorReply>), OpenError> {
    let req = service_names::operator(prefix);
    let rep = service_names::operator_replies(prefix);
    let requests = service(node, &req, MAX_CLIENTS, 2, create)?;
    let replies = service(node, &rep, 2, MAX_CLIENTS, create)?;
    Ok((requests, replies))
}

/// The controller's end of the operator service.
pub struct OperatorPorts {
    requests: Subscriber<ipc::Service, OperatorCommand, ()>,
    replies: Publisher<ipc::Service, OperatorReply, ()>,
}

impl OperatorPorts {
    /// Opens (or creates) the operator services on the controller's node.
    pub fn open(node: &Node<ipc::Service>, prefix: &str) -> Result<OperatorPorts, OpenError> {
        let (req, rep) = open_services(node, prefix, true)?;
        Ok(OperatorPorts {
            requests: req
                .subscriber_builder()
                .create()
                .map_err(|e| port_err("subscriber", &service_names::operator(prefix), e))?,
            replies: rep
                .publisher_builder()
                .create()
                .map_err(|e| port_err("publisher", &service_names::operator_replies(prefix), e))?,
        })
    }

    /// Hands every pending request to `apply` (which returns an
    /// [`operator_status`]), effective from HR-step `next`, and answers
    /// each. Returns the requests handled.
    pub fn drain(&self, next: u64, mut apply: impl FnMut(&OperatorCommand) -> u8) -> u32 {
        let mut handled = 0;
        while let Ok(Some(sample)) = self.requests.receive() {
            let req = *sample;
            drop(sample);
            let status = apply(&req);
            let _ = self.replies.send_copy(OperatorReply {
                request_id: req.request_id,
                effective_step: next,
                target: req.target,
                status,
                op: req.op,
                reserved: [0; 2],
            });
            handled += 1;
        }
        handled
    }
}

/// Errors of [`OperatorClient::request`].
#[derive(Debug, thiserror::Error)]
pub enum OperatorRequestError {
    /// The services could not be opened: is a controller running under
    /// this prefix?
    #[error("no controller reachable under prefix {prefix:?}: {source}")]
    Open {
        /// The run prefix.
        prefix: String,
        /// Cause.
        source: OpenError,
    },
    /// The request could not be sent.
    #[error("sending the request failed: {0}")]
    Send(String),
    /// No reply in time.
    #[error("the controller did not answer within {0:?}")]
    Timeout(Duration),
    /// The controller refused the request.
    #[error("refused: {0}")]
    Refused(&'static str),
}

/// Text of an [`operator_status`] code.
pub fn status_text(status: u8) -> &'static str {
    match status {
        operator_status::OK => "ok",
        operator_status::UNKNOWN_OP => "unknown operation",
        operator_status::UNKNOWN_AGV => "no such AGV in the fleet",
        operator_status::UNKNOWN_GRID => "no such grid on the map",
        operator_status::STATIC_OBSTACLE => "the grid is a static obstacle",
        _ => "unknown status",
    }
}

/// A driver's view of the operator's decisions: every reply the
/// controller publishes, so that a driver of remote vehicles can tell
/// them (the VDA 5050 adapter turns pause and resume into instant
/// actions). Opens the running controller's services; never creates them.
pub struct OperatorWatch {
    replies: Subscriber<ipc::Service, OperatorReply, ()>,
}

impl OperatorWatch {
    /// Subscribes to the replies of the controller of run `prefix`.
    pub fn open(node: &Node<ipc::Service>, prefix: &str) -> Result<OperatorWatch, OpenError> {
        let (_, rep) = open_services(node, prefix, false)?;
        let replies = rep
            .subscriber_builder()
            .create()
            .map_err(|e| port_err("subscriber", &service_names::operator_replies(prefix), e))?;
        Ok(OperatorWatch { replies })
    }

    /// Hands every reply received since the last call to `f`.
    pub fn drain(&self, mut f: impl FnMut(&OperatorReply)) {
        while let Ok(Some(r)) = self.replies.receive() {
            f(&r);
        }
    }
}

/// An operator tool's end of the service.
pub struct OperatorClient {
    _node: Node<ipc::Service>,
    requests: Publisher<ipc::Service, OperatorCommand, ()>,
    replies: Subscriber<ipc::Service, OperatorReply, ()>,
}

impl OperatorClient {
    /// Connects to the controller of the run `cfg` (which must be running).
    pub fn open(cfg: &LinkConfig) -> Result<OperatorClient, OperatorRequestError> {
        let wrap = |source| OperatorRequestError::Open {
            prefix: cfg.prefix.clone(),
            source,
        };
        let node =
            open_node(cfg, &format!("hirad-operator-{}", std::process::id())).map_err(wrap)?;
        let (req, rep) = open_services(&node, &cfg.prefix, false).map_err(wrap)?;
        let replies = rep.subscriber_builder().create().map_err(|e| {
            wrap(port_err(
                "subscriber",
                &service_names::operator_replies(&cfg.prefix),
                e,
            ))
        })?;
        let requests = req.publisher_builder().create().map_err(|e| {
            wrap(port_err(
                "publisher",
                &service_names::operator(&cfg.prefix),
                e,
            ))
        })?;
        Ok(OperatorClient {
            _node: node,
            requests,
            replies,
        })
    }

    /// Sends one request and waits up to `timeout` for its reply.
    pub fn request(
        &self,
        op: u8,
        target: u32,
        timeout: Duration,
    ) -> Result<OperatorReply, OperatorRequestError> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let request_id = (std::process::id() as u64) << 32 ^ nanos;
        self.requests
            .send_copy(OperatorCommand {
                request_id,
                target,
                op,
                reserved: [0; 3],
            })
            .map_err(|e| OperatorRequestError::Send(format!("{e:?}")))?;
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            while let Ok(Some(r)) = self.replies.receive() {
                if r.request_id == request_id {
                    return match r.status {
                        operator_status::OK => Ok(*r),
                        s => Err(OperatorRequestError::Refused(status_text(s))),
                    };
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Err(OperatorRequestError::Timeout(timeout))
    }
}
