//! iceoryx2 ports of both ends of the loop, opened with the same service
//! limits: per driver a `[AgvState]` and an `[AgvCommand]` slice service
//! with a [`FrameHeader`] user header, each paired with an event service of
//! the same name to wake the receiver's WaitSet.
//!
//! Ports of `ipc::Service` are not `Send`: each process (or thread) opens
//! its own node and ports.

use super::config::{LinkConfig, ServiceLimits};
use super::node::{OpenError, open_node, port_err, service_err, service_name};

use super::{CONTROLLER_NODE, END_OF_RUN, driver_node_name};
use crate::{AgvCommand, AgvState, FrameHeader, PROTOCOL_VERSION, service_names};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use std::fmt::Debug;

/// Event id a notifier's death raises on the paired event service.
pub const DEAD_NOTIFIER_EVENT: usize = 3;

/// Errors sending one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SendFrameError {
    /// No shared-memory sample could be loaned.
    #[error("driver {driver}: loan of {len} elements failed")]
    Loan {
        /// Driver of the service.
        driver: u32,
        /// Elements.
        len: usize,
    },
    /// The sample could not be delivered.
    #[error("driver {driver}: send failed")]
    Send {
        /// Driver of the service.
        driver: u32,
    },
    /// The wake-up event could not be raised.
    #[error("driver {driver}: notify failed")]
    Notify {
        /// Driver of the service.
        driver: u32,
    },
}

fn pubsub<T: Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    limits: &ServiceLimits,
) -> Result<PubSubFactory<ipc::Service, [T], FrameHeader>, OpenError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<[T]>()
        .user_header::<FrameHeader>()
        .max_publishers(limits.max_publishers)
        .max_subscribers(limits.max_subscribers)
        .max_nodes(limits.max_nodes)
        .subscriber_max_buffer_size(limits.subscriber_buffer)
        .history_size(limits.history)
        .open_or_create()
        .map_err(|e| service_err(name, e))
}

fn event(
    node: &Node<ipc::Service>,
    name: &str,
    limits: &ServiceLimits,
) -> Result<EventFactory<ipc::Service>, OpenError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(limits.max_event_ports)
        .max_listeners(limits.max_event_ports)
        .max_nodes(limits.max_nodes)
        .notifier_dead_event(EventId::new(DEAD_NOTIFIER_EVENT))
        .open_or_create()
        .map_err(|e| service_err(name, e))
}

/// The sending end of one direction of a driver's link: slice frames and
/// the notifier of the paired event service, which wakes the receiver.
pub struct FrameSender<T: Debug + ZeroCopySend + Copy + 'static> {
    driver: u32,
    publisher: Publisher<ipc::Service, [T], FrameHeader>,
    notifier: Notifier<ipc::Service>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> FrameSender<T> {
    /// Publishes the frame of HR-step `step` and wakes the receiver.
    pub fn send(&self, step: u64, items: &[T]) -> Result<(), SendFrameError> {
        self.send_with(step, items, 0)
    }

    /// [`FrameSender::send`] with the header's `peer_ns` (see
    /// [`FrameHeader::peer_ns`]).
    pub fn send_with(&self, step: u64, items: &[T], peer_ns: u64) -> Result<(), SendFrameError> {
        self.publish_with(step, items, peer_ns)?;
        self.wake()
    }

    /// Publishes the frame of `step` without waking the receiver: the
    /// controller publishes every driver's frame first and then wakes each,
    /// so that woken drivers do not preempt it halfway through publishing.
    pub fn publish(&self, step: u64, items: &[T]) -> Result<(), SendFrameError> {
        self.publish_with(step, items, 0)
    }

    /// [`FrameSender::publish`] with the header's `peer_ns`; `sent_ns` is
    /// stamped here.
    pub fn publish_with(&self, step: u64, items: &[T], peer_ns: u64) -> Result<(), SendFrameError> {
        let header = FrameHeader {
            protocol_version: PROTOCOL_VERSION,
            driver_id: self.driver,
            step,
            count: items.len() as u32,
            reserved: 0,
            sent_ns: crate::monotonic_ns(),
            peer_ns,
        };
        self.publish_frame(header, items)
    }

    /// Publishes `items` under a header given as is, unchecked: for
    /// fault-injection tools that must send what a faulty peer would (the
    /// hostile-driver test). Peers use [`FrameSender::publish`].
    pub fn publish_frame(&self, header: FrameHeader, items: &[T]) -> Result<(), SendFrameError> {
        let driver = self.driver;
        let mut sample =
            self.publisher
                .loan_slice_uninit(items.len())
                .map_err(|_| SendFrameError::Loan {
                    driver,
                    len: items.len(),
                })?;
        *sample.user_header_mut() = header;
        let sample = sample.write_from_slice(items);
        sample.send().map_err(|_| SendFrameError::Send { driver })?;
        Ok(())
    }

    /// Raises the paired event.
    pub fn wake(&self) -> Result<(), SendFrameError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|_| SendFrameError::Notify {
                driver: self.driver,
            })
    }
}

/// The receiving end of one direction of a driver's link.
pub struct FrameReceiver<T: Debug + ZeroCopySend + 'static> {
    /// Slice frames.
    pub subscriber: Subscriber<ipc::Service, [T], FrameHeader>,
    /// Raised by the sender after each frame (attach it to a WaitSet).
    pub listener: Listener<ipc::Service>,
}

/// The controller's ports towards one driver.
pub struct DriverLink {
    /// Driver id.
    pub driver: u32,
    /// State frames from the driver.
    pub states: FrameReceiver<AgvState>,
    /// Command frames to the driver.
    pub commands: FrameSender<AgvCommand>,
}

impl DriverLink {
    /// Sends the end-of-run frame.
    pub fn send_end(&self) -> Result<(), SendFrameError> {
        self.commands.send(END_OF_RUN, &[])
    }
}

/// One direction's services of a driver: slice frames plus the paired event
/// service of the same name, opened alike by both ends of the link.
struct Direction<T: Debug + ZeroCopySend + Copy + 'static> {
    name: String,
    frames: PubSubFactory<ipc::Service, [T], FrameHeader>,
    event: EventFactory<ipc::Service>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Direction<T> {
    fn open(node: &Node<ipc::Service>, name: String, cfg: &LinkConfig) -> Result<Self, OpenError> {
        Ok(Direction {
            frames: pubsub(node, &name, &cfg.limits)?,
            event: event(node, &name, &cfg.limits)?,
            name,
        })
    }

    /// The sending end of driver `driver`, frames of up to `len` elements.
    fn sender(&self, driver: u32, len: usize) -> Result<FrameSender<T>, OpenError> {
        Ok(FrameSender {
            driver,
            publisher: self
                .frames
                .publisher_builder()
                .initial_max_slice_len(len.max(1))
                .create()
                .map_err(|e| port_err("publisher", &self.name, e))?,
            notifier: self
                .event
                .notifier_builder()
                .create()
                .map_err(|e| port_err("notifier", &self.name, e))?,
        })
    }

    fn receiver(&self) -> Result<FrameReceiver<T>, OpenError> {
        Ok(FrameReceiver {
            subscriber: subscriber(&self.frames, &self.name)?,
            listener: self
                .event
                .listener_builder()
                .create()
                .map_err(|e| port_err("listener", &self.name, e))?,
        })
    }
}

/// Driver `d`'s services: its AGVs' states and commands.
struct DriverServices {
    len: usize,
    states: Direction<AgvState>,
    commands: Direction<AgvCommand>,
}

impl DriverServices {
    fn open(node: &Node<ipc::Service>, cfg: &LinkConfig, d: u32) -> Result<Self, OpenError> {
        Ok(DriverServices {
            len: cfg.range(d).len(),
            states: Direction::open(node, service_names::states(&cfg.prefix, d), cfg)?,
            commands: Direction::open(node, service_names::commands(&cfg.prefix, d), cfg)?,
        })
    }
}

fn subscriber<T: Debug + ZeroCopySend + 'static>(
    svc: &PubSubFactory<ipc::Service, [T], FrameHeader>,
    name: &str,
) -> Result<Subscriber<ipc::Service, [T], FrameHeader>, OpenError> {
    svc.subscriber_builder()
        .create()
        .map_err(|e| port_err("subscriber", name, e))
}

/// All ports of the controller process.
pub struct ControllerPorts {
    /// The controller's node.
    pub node: Node<ipc::Service>,
    /// One link per driver, index = driver id.
    pub links: Vec<DriverLink>,
    /// Operator requests and replies.
    pub operator: super::operator::OperatorPorts,
}

impl ControllerPorts {
    /// Opens (or creates) every driver's services with the run's limits.
    pub fn open(cfg: &LinkConfig) -> Result<ControllerPorts, OpenError> {
        let node = open_node(cfg, CONTROLLER_NODE)?;
        let mut links = Vec::with_capacity(cfg.drivers as usize);
        for d in 0..cfg.drivers {
            let s = DriverServices::open(&node, cfg, d)?;
            links.push(DriverLink {
                driver: d,
                states: s.states.receiver()?,
                commands: s.commands.sender(d, s.len)?,
            });
        }
        let operator = super::operator::OperatorPorts::open(&node, &cfg.prefix)?;
        Ok(ControllerPorts {
            node,
            links,
            operator,
        })
    }
}

/// All ports of one driver process.
pub struct DriverPorts {
    /// The driver's node.
    pub node: Node<ipc::Service>,
    /// Driver id.
    pub driver: u32,
    /// State frames to the controller (all of this driver's AGVs).
    pub states: FrameSender<AgvState>,
    /// Command frames from the controller.
    pub commands: FrameReceiver<AgvCommand>,
}

impl DriverPorts {
    /// Opens (or creates) driver `d`'s services with the run's limits.
    pub fn open(cfg: &LinkConfig, d: u32) -> Result<DriverPorts, OpenError> {
        let node = open_node(cfg, &driver_node_name(d))?;
        let s = DriverServices::open(&node, cfg, d)?;
        Ok(DriverPorts {
            states: s.states.sender(d, s.len)?,
            commands: s.commands.receiver()?,
            node,
            driver: d,
        })
    }
}

/// A diagnostic tool's view of a run: a subscriber on every driver's state
/// service (the services allow a few subscribers besides the controller).
pub struct ObserverPorts {
    /// The tool's node.
    pub node: Node<ipc::Service>,
    /// State frames of driver d at index d.
    pub states: Vec<Subscriber<ipc::Service, [AgvState], FrameHeader>>,
}

impl ObserverPorts {
    /// Opens subscribers on the state services of the run `cfg`.
    pub fn open(cfg: &LinkConfig, name: &str) -> Result<ObserverPorts, OpenError> {
        let node = open_node(cfg, name)?;
        let mut states = Vec::with_capacity(cfg.drivers as usize);
        for d in 0..cfg.drivers {
            let sname = service_names::states(&cfg.prefix, d);
            let svc = pubsub::<AgvState>(&node, &sname, &cfg.limits)?;
            states.push(subscriber(&svc, &sname)?);
        }
        Ok(ObserverPorts { node, states })
    }
}
