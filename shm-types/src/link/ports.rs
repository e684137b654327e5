//! iceoryx2 ports of both ends of the loop, opened with the same service
//! limits: per driver a `[AgvState]` and an `[AgvCommand]` slice service
//! with a [`FrameHeader`] user header, each paired with an event service of
//! the same name to wake the receiver's WaitSet.
//!
//! Ports of `ipc::Service` are not `Send`: each process (or thread) opens
//! its own node and ports.

use super::config::{LinkConfig, ServiceLimits};
use super::node::{OpenError, open_node, port_err, service_name};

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
        .map_err(|e| OpenError::Service {
            service: name.into(),
            reason: format!("{e:?}"),
        })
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
        .map_err(|e| OpenError::Service {
            service: name.into(),
            reason: format!("{e:?}"),
        })
}

/// Sends one slice frame and raises the paired event.
fn send_frame<T: Debug + ZeroCopySend + Copy + 'static>(
    publisher: &Publisher<ipc::Service, [T], FrameHeader>,
    notifier: &Notifier<ipc::Service>,
    driver: u32,
    step: u64,
    items: &[T],
) -> Result<(), SendFrameError> {
    publish_frame(publisher, driver, step, items)?;
    notifier
        .notify()
        .map_err(|_| SendFrameError::Notify { driver })?;
    Ok(())
}

/// Sends one slice frame without raising the event.
fn publish_frame<T: Debug + ZeroCopySend + Copy + 'static>(
    publisher: &Publisher<ipc::Service, [T], FrameHeader>,
    driver: u32,
    step: u64,
    items: &[T],
) -> Result<(), SendFrameError> {
    let mut sample =
        publisher
            .loan_slice_uninit(items.len())
            .map_err(|_| SendFrameError::Loan {
                driver,
                len: items.len(),
            })?;
    *sample.user_header_mut() = FrameHeader {
        protocol_version: PROTOCOL_VERSION,
        driver_id: driver,
        step,
        count: items.len() as u32,
        reserved: 0,
    };
    let sample = sample.write_from_slice(items);
    sample.send().map_err(|_| SendFrameError::Send { driver })?;
    Ok(())
}

/// The controller's ports towards one driver.
pub struct DriverLink {
    /// Driver id.
    pub driver: u32,
    /// State frames from the driver.
    pub states: Subscriber<ipc::Service, [AgvState], FrameHeader>,
    /// Wakes the controller when the driver sent.
    pub states_listener: Listener<ipc::Service>,
    /// Command frames to the driver.
    pub commands: Publisher<ipc::Service, [AgvCommand], FrameHeader>,
    /// Wakes the driver.
    pub commands_notifier: Notifier<ipc::Service>,
}

impl DriverLink {
    /// Publishes the commands for HR-step `step` (one per AGV of the driver).
    pub fn send_commands(&self, step: u64, cmds: &[AgvCommand]) -> Result<(), SendFrameError> {
        send_frame(
            &self.commands,
            &self.commands_notifier,
            self.driver,
            step,
            cmds,
        )
    }
    /// Publishes the commands for `step` without waking the driver: the
    /// loop publishes every driver's frame first and then calls
    /// [`DriverLink::wake`] on each, so that woken drivers do not preempt
    /// the controller halfway through publishing.
    pub fn publish_commands(&self, step: u64, cmds: &[AgvCommand]) -> Result<(), SendFrameError> {
        publish_frame(&self.commands, self.driver, step, cmds)
    }
    /// Raises the driver's command event.
    pub fn wake(&self) -> Result<(), SendFrameError> {
        self.commands_notifier
            .notify()
            .map(|_| ())
            .map_err(|_| SendFrameError::Notify {
                driver: self.driver,
            })
    }
    /// Sends the end-of-run frame.
    pub fn send_end(&self) -> Result<(), SendFrameError> {
        send_frame(
            &self.commands,
            &self.commands_notifier,
            self.driver,
            END_OF_RUN,
            &[],
        )
    }
}

/// Driver `d`'s four services, opened alike by both ends of the link.
struct DriverServices {
    len: usize,
    states_name: String,
    commands_name: String,
    states: PubSubFactory<ipc::Service, [AgvState], FrameHeader>,
    states_event: EventFactory<ipc::Service>,
    commands: PubSubFactory<ipc::Service, [AgvCommand], FrameHeader>,
    commands_event: EventFactory<ipc::Service>,
}

impl DriverServices {
    fn open(node: &Node<ipc::Service>, cfg: &LinkConfig, d: u32) -> Result<Self, OpenError> {
        let states_name = service_names::states(&cfg.prefix, d);
        let commands_name = service_names::commands(&cfg.prefix, d);
        Ok(DriverServices {
            len: cfg.range(d).len(),
            states: pubsub(node, &states_name, &cfg.limits)?,
            states_event: event(node, &states_name, &cfg.limits)?,
            commands: pubsub(node, &commands_name, &cfg.limits)?,
            commands_event: event(node, &commands_name, &cfg.limits)?,
            states_name,
            commands_name,
        })
    }
}

/// A slice publisher sized for `len` elements.
fn publisher<T: Debug + ZeroCopySend + 'static>(
    svc: &PubSubFactory<ipc::Service, [T], FrameHeader>,
    name: &str,
    len: usize,
) -> Result<Publisher<ipc::Service, [T], FrameHeader>, OpenError> {
    svc.publisher_builder()
        .initial_max_slice_len(len.max(1))
        .create()
        .map_err(|e| port_err("publisher", name, e))
}

fn subscriber<T: Debug + ZeroCopySend + 'static>(
    svc: &PubSubFactory<ipc::Service, [T], FrameHeader>,
    name: &str,
) -> Result<Subscriber<ipc::Service, [T], FrameHeader>, OpenError> {
    svc.subscriber_builder()
        .create()
        .map_err(|e| port_err("subscriber", name, e))
}

fn notifier(
    ev: &EventFactory<ipc::Service>,
    name: &str,
) -> Result<Notifier<ipc::Service>, OpenError> {
    ev.notifier_builder()
        .create()
        .map_err(|e| port_err("notifier", name, e))
}

fn listener(
    ev: &EventFactory<ipc::Service>,
    name: &str,
) -> Result<Listener<ipc::Service>, OpenError> {
    ev.listener_builder()
        .create()
        .map_err(|e| port_err("listener", name, e))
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
                states: subscriber(&s.states, &s.states_name)?,
                states_listener: listener(&s.states_event, &s.states_name)?,
                commands: publisher(&s.commands, &s.commands_name, s.len)?,
                commands_notifier: notifier(&s.commands_event, &s.commands_name)?,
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
    /// State frames to the controller.
    pub states: Publisher<ipc::Service, [AgvState], FrameHeader>,
    /// Wakes the controller.
    pub states_notifier: Notifier<ipc::Service>,
    /// Command frames from the controller.
    pub commands: Subscriber<ipc::Service, [AgvCommand], FrameHeader>,
    /// Wakes the driver.
    pub commands_listener: Listener<ipc::Service>,
}

impl DriverPorts {
    /// Opens (or creates) driver `d`'s services with the run's limits.
    pub fn open(cfg: &LinkConfig, d: u32) -> Result<DriverPorts, OpenError> {
        let node = open_node(cfg, &driver_node_name(d))?;
        let s = DriverServices::open(&node, cfg, d)?;
        Ok(DriverPorts {
            states: publisher(&s.states, &s.states_name, s.len)?,
            states_notifier: notifier(&s.states_event, &s.states_name)?,
            commands: subscriber(&s.commands, &s.commands_name)?,
            commands_listener: listener(&s.commands_event, &s.commands_name)?,
            node,
            driver: d,
        })
    }

    /// Publishes the states of HR-step `step` (all of this driver's AGVs).
    pub fn send_states(&self, step: u64, states: &[AgvState]) -> Result<(), SendFrameError> {
        send_frame(
            &self.states,
            &self.states_notifier,
            self.driver,
            step,
            states,
        )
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
