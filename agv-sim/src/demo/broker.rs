//! An embedded MQTT broker ([`rumqttd`]) for the demo, so that its VDA 5050
//! vehicles and the adapter (MQTT clients) can talk on a fresh clone with
//! nothing installed.
//!
//! [`EmbeddedBroker::start`] runs one MQTT 3.1.1 (v4) listener on plain TCP,
//! bound to `127.0.0.1` only: no TLS, no websocket, no auth, no console or
//! metrics listener. It supports QoS 0 and 1 publish/subscribe, retained
//! messages and last wills (published as soon as a client's TCP connection
//! closes without an MQTT DISCONNECT; a silent peer only after 1.5 × its
//! keep-alive). Several brokers can run in one process on different ports.
//!
//! Limits:
//! - A broker cannot be stopped: its threads live until the process exits.
//! - Clients must use a keep-alive > 0 (rumqttd refuses 0) and MQTT 3.1.1.
//! - Sessions are in memory only; nothing survives the process.
//! - rumqttd delivers at the subscription's QoS, even above the publish's.
//!   Its outgoing QoS 1 in-flight window is fixed at 100 per client.
//! - rumqttd keeps a bounded log per subscription filter (sizes in `config`):
//!   a subscriber that lags behind it skips messages (logged as a warn).
//!   Subscribe to high-rate topics with wildcards, not one filter per vehicle.
//! - A client connecting with the client id of a still-open connection takes
//!   it over, and rumqttd then publishes the *new* connection's will at once
//!   (and none when that one drops). Reconnect only after the old socket closed.
//! - In rumqttd topics starting with `$` match no filter, not even `#`:
//!   publishing to one gets the publisher disconnected.
//! - 2,000 connections need the process's open-file limit (`ulimit -n`) above
//!   that; the broker does not raise it.

use rumqttd::{Broker, Config, ConnectionSettings, RouterConfig, SegmentConfig, ServerSettings};
use std::collections::HashMap;
use std::io::{self, Read, Write};
use std::net::{Ipv4Addr, SocketAddr, TcpListener, TcpStream};
use std::sync::{Mutex, PoisonError};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

/// Largest PUBLISH accepted (VDA 5050 orders and factsheets can be big).
const MAX_PAYLOAD: usize = 1024 * 1024;
/// Time [`EmbeddedBroker::start`] waits for the listener to answer.
const READY_TIMEOUT: Duration = Duration::from_secs(10);
/// Attempts with a fresh port when port 0 was asked for and another process
/// took the chosen port before rumqttd bound it.
const PORT_ATTEMPTS: usize = 3;

/// Serialises start-ups in this process: a port picked for one broker is
/// free until rumqttd binds it, and must not be picked for another meanwhile.
static STARTING: Mutex<()> = Mutex::new(());

/// A running broker. Dropping it does not stop it (see the module doc).
#[derive(Debug)]
pub struct EmbeddedBroker {
    addr: SocketAddr,
}

/// Why [`EmbeddedBroker::start`] failed.
#[derive(Debug, thiserror::Error)]
pub enum BrokerError {
    /// The address cannot be bound (in use, or no free port).
    #[error("MQTT broker: cannot bind {addr}: {source}")]
    Bind {
        /// `127.0.0.1:port` as asked for.
        addr: SocketAddr,
        /// The OS's error.
        source: io::Error,
    },
    /// The broker's thread cannot be spawned.
    #[error("MQTT broker on {addr}: cannot spawn its thread: {source}")]
    Spawn {
        /// The address the broker was to listen on.
        addr: SocketAddr,
        /// The OS's error.
        source: io::Error,
    },
    /// rumqttd stopped before answering (its listener failed to bind).
    #[error("MQTT broker on {addr} stopped while starting: {cause}")]
    Exited {
        /// The address the broker was to listen on.
        addr: SocketAddr,
        /// rumqttd's error, or what is known (details are in its log).
        cause: String,
    },
    /// The listener did not answer an MQTT CONNECT in time.
    #[error("MQTT broker on {addr} did not answer an MQTT CONNECT within {timeout:?}: {last}")]
    NotReady {
        /// The address the broker listens on.
        addr: SocketAddr,
        /// How long start-up waited.
        timeout: Duration,
        /// The last probe's error.
        last: io::Error,
    },
}

impl EmbeddedBroker {
    /// Starts a broker on `127.0.0.1:port` in background threads (port 0: a
    /// free port is chosen) and returns once it answers an MQTT CONNECT, or
    /// an error if it does not within 10 s.
    pub fn start(port: u16) -> Result<EmbeddedBroker, BrokerError> {
        let _guard = STARTING.lock().unwrap_or_else(PoisonError::into_inner);
        let mut attempt = 1;
        loop {
            match start_on(free_addr(port)?) {
                Err(BrokerError::Exited { .. }) if port == 0 && attempt < PORT_ATTEMPTS => {
                    attempt += 1;
                }
                result => return result,
            }
        }
    }

    /// The address clients connect to.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }
}

/// rumqttd binds the listener itself and does not report the port it got,
/// so the port is chosen (or checked free, with the OS's error) here.
fn free_addr(port: u16) -> Result<SocketAddr, BrokerError> {
    let addr = SocketAddr::from((Ipv4Addr::LOCALHOST, port));
    TcpListener::bind(addr)
        .and_then(|listener| listener.local_addr())
        .map_err(|source| BrokerError::Bind { addr, source })
}

fn start_on(addr: SocketAddr) -> Result<EmbeddedBroker, BrokerError> {
    let mut broker = Broker::new(config(addr));
    // `Broker::start` blocks for the broker's lifetime (it joins its listener).
    let thread = thread::Builder::new()
        .name(format!("mqtt-broker-{}", addr.port()))
        .spawn(move || broker.start().map_err(|e| e.to_string()))
        .map_err(|source| BrokerError::Spawn { addr, source })?;
    let deadline = Instant::now() + READY_TIMEOUT;
    loop {
        let probed = probe(addr);
        // A listener thread that exited failed to bind: whatever answered is
        // not this broker.
        if thread.is_finished() {
            return Err(BrokerError::Exited {
                addr,
                cause: exit_cause(thread),
            });
        }
        match probed {
            Ok(()) => return Ok(EmbeddedBroker { addr }),
            Err(last) if Instant::now() >= deadline => {
                return Err(BrokerError::NotReady {
                    addr,
                    timeout: READY_TIMEOUT,
                    last,
                });
            }
            Err(_) => thread::sleep(Duration::from_millis(10)),
        }
    }
}

fn exit_cause(thread: JoinHandle<Result<(), String>>) -> String {
    match thread.join() {
        Ok(Ok(())) => "its listener exited (port taken by another process? see the log)".into(),
        Ok(Err(e)) => e,
        Err(_) => "its thread panicked".into(),
    }
}

/// One MQTT 3.1.1 CONNECT / CONNACK round trip: proves the listener is up
/// and speaks MQTT (rumqttd logs a bare TCP connect as a failed client, and a
/// DISCONNECT as an error: "no-connection id .. is already gone").
fn probe(addr: SocketAddr) -> io::Result<()> {
    const CLIENT_ID: &[u8] = b"embedded-broker-readiness-probe";
    let mut connect = vec![0x10, (12 + CLIENT_ID.len()) as u8];
    // Protocol "MQTT", level 4, clean session, keep-alive 10 s.
    connect.extend_from_slice(&[0, 4, b'M', b'Q', b'T', b'T', 4, 0x02, 0, 10]);
    connect.extend_from_slice(&[0, CLIENT_ID.len() as u8]);
    connect.extend_from_slice(CLIENT_ID);

    let mut stream = TcpStream::connect_timeout(&addr, Duration::from_millis(500))?;
    stream.set_read_timeout(Some(Duration::from_secs(2)))?;
    stream.write_all(&connect)?;
    let mut connack = [0; 4];
    stream.read_exact(&mut connack)?;
    if connack != [0x20, 2, 0, 0] {
        return Err(io::Error::other(format!(
            "unexpected CONNACK {connack:02x?}"
        )));
    }
    Ok(())
}

/// The broker's configuration, built in code (rumqttd has no file here).
fn config(listen: SocketAddr) -> Config {
    let connections = ConnectionSettings {
        connection_timeout_ms: 10_000,
        max_payload_size: MAX_PAYLOAD,
        // Packets read from one socket per batch before handing to the router.
        max_inflight_count: 500,
        auth: None,
        external_auth: None,
        // A filter per published topic would keep a log per vehicle topic;
        // the `#` filter below already accepts every topic.
        dynamic_filters: false,
    };
    let server = ServerSettings {
        name: format!("mqtt-v4-{}", listen.port()),
        listen,
        tls: None,
        next_connection_delay_ms: 0,
        connections,
    };
    // Each filter keeps a log of up to count × size bytes. 4 × 4 MiB holds
    // ~1.6 s of 500 vehicles × 2 KB × 10 Hz for a fleet-wide wildcard reader.
    // Per-vehicle command filters are low-rate but many: keep theirs small.
    let small = SegmentConfig {
        max_segment_size: 64 * 1024,
        max_segment_count: 2,
    };
    let custom_segment = ["+/+/+/+/order", "+/+/+/+/instantActions"]
        .map(|filter| (filter.to_owned(), small.clone()));
    let router = RouterConfig {
        max_connections: 4096,
        max_outgoing_packet_count: 500,
        max_segment_size: 4 * 1024 * 1024,
        max_segment_count: 4,
        custom_segment: Some(HashMap::from(custom_segment)),
        // rumqttd disconnects a client publishing to a topic no filter
        // matches: `#` matches all, so vehicles may publish before anyone
        // subscribes (and a retained message or will is always accepted).
        initialized_filters: Some(vec!["#".to_owned()]),
        shared_subscriptions_strategy: Default::default(),
    };
    Config {
        id: 0,
        router,
        v4: Some(HashMap::from([("embedded".to_owned(), server)])),
        ..Config::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rumqttc::{Client, Connection, Event, LastWill, MqttOptions, Packet, Publish, QoS};
    use std::sync::mpsc::{self, Receiver};

    const WAIT: Duration = Duration::from_secs(5);

    fn options(broker: &EmbeddedBroker, id: &str) -> MqttOptions {
        let addr = broker.addr();
        let mut options = MqttOptions::new(id, addr.ip().to_string(), addr.port());
        options.set_keep_alive(Duration::from_secs(60));
        options.set_max_packet_size(MAX_PAYLOAD + 1024, MAX_PAYLOAD + 1024);
        options
    }

    /// A client whose event loop runs in a thread forwarding every incoming
    /// packet; the thread ends when the connection fails or closes.
    fn spawn_client(options: MqttOptions) -> (Client, Receiver<Packet>, JoinHandle<()>) {
        let (client, mut connection) = Client::new(options, 64);
        let (tx, rx) = mpsc::channel();
        let thread = thread::spawn(move || {
            for event in connection.iter() {
                match event {
                    Ok(Event::Incoming(packet)) => {
                        if tx.send(packet).is_err() {
                            break;
                        }
                    }
                    Ok(Event::Outgoing(_)) => {}
                    Err(_) => break,
                }
            }
        });
        (client, rx, thread)
    }

    fn wait_for(rx: &Receiver<Packet>, what: &str, pred: impl Fn(&Packet) -> bool) -> Packet {
        let deadline = Instant::now() + WAIT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match rx.recv_timeout(left) {
                Ok(packet) if pred(&packet) => return packet,
                Ok(_) => {}
                Err(e) => panic!("no {what} within {WAIT:?}: {e}"),
            }
        }
    }

    fn subscribed(client: &Client, rx: &Receiver<Packet>, filter: &str, qos: QoS) {
        client.subscribe(filter, qos).unwrap();
        wait_for(rx, "SUBACK", |p| matches!(p, Packet::SubAck(_)));
    }

    fn publish_on(rx: &Receiver<Packet>, topic: &str) -> Publish {
        match wait_for(
            rx,
            topic,
            |p| matches!(p, Packet::Publish(p) if p.topic == topic),
        ) {
            Packet::Publish(publish) => publish,
            _ => unreachable!(),
        }
    }

    #[test]
    fn pubsub_qos0_and_qos1() {
        let broker = EmbeddedBroker::start(0).unwrap();
        let (sub, sub_rx, _) = spawn_client(options(&broker, "sub"));
        // rumqttd delivers at the subscription's QoS (even above the publish's).
        subscribed(&sub, &sub_rx, "t/qos0", QoS::AtMostOnce);
        subscribed(&sub, &sub_rx, "t/qos1", QoS::AtLeastOnce);
        let (publisher, pub_rx, _) = spawn_client(options(&broker, "pub"));

        publisher
            .publish("t/qos0", QoS::AtMostOnce, false, "zero")
            .unwrap();
        let got = publish_on(&sub_rx, "t/qos0");
        assert_eq!((got.qos, &got.payload[..]), (QoS::AtMostOnce, &b"zero"[..]));

        // QoS 1 with a payload at the size the demo must carry.
        let big = vec![b'x'; 256 * 1024];
        publisher
            .publish("t/qos1", QoS::AtLeastOnce, false, big.clone())
            .unwrap();
        wait_for(&pub_rx, "PUBACK", |p| matches!(p, Packet::PubAck(_)));
        let got = publish_on(&sub_rx, "t/qos1");
        assert_eq!(got.qos, QoS::AtLeastOnce);
        assert!(got.payload == big, "QoS 1 payload differs");
    }

    #[test]
    fn retained_message_reaches_a_later_subscriber() {
        let broker = EmbeddedBroker::start(0).unwrap();
        let (publisher, pub_rx, _) = spawn_client(options(&broker, "vehicle"));
        // Nobody subscribes yet: rumqttd must keep the publisher connected.
        publisher
            .publish("r/connection", QoS::AtLeastOnce, true, "ONLINE")
            .unwrap();
        wait_for(&pub_rx, "PUBACK", |p| matches!(p, Packet::PubAck(_)));

        let (sub, sub_rx, _) = spawn_client(options(&broker, "late"));
        sub.subscribe("r/#", QoS::AtLeastOnce).unwrap();
        let got = publish_on(&sub_rx, "r/connection");
        assert!(
            got.retain,
            "a retained message is delivered with retain set"
        );
        assert_eq!(&got.payload[..], b"ONLINE");
    }

    #[test]
    fn last_will_on_dropped_connection_not_on_disconnect() {
        let broker = EmbeddedBroker::start(0).unwrap();
        let (sub, sub_rx, _) = spawn_client(options(&broker, "watcher"));
        subscribed(&sub, &sub_rx, "w/+", QoS::AtLeastOnce);
        let with_will = |id: &str, topic: &str| {
            let mut o = options(&broker, id);
            o.set_last_will(LastWill::new(
                topic,
                "CONNECTIONBROKEN",
                QoS::AtLeastOnce,
                false,
            ));
            o
        };

        // A clean DISCONNECT discards the will; the thread ends once the
        // broker closes the connection.
        let (graceful, graceful_rx, thread) = spawn_client(with_will("graceful", "w/graceful"));
        wait_for(&graceful_rx, "CONNACK", |p| matches!(p, Packet::ConnAck(_)));
        graceful.disconnect().unwrap();
        thread.join().unwrap();

        // Drop the connection (closing its socket) without a DISCONNECT.
        // Keep-alive is 60 s, so a will within seconds comes from the close.
        let (_abrupt, mut connection) = Client::new(with_will("abrupt", "w/abrupt"), 8);
        connack(&mut connection);
        let dropped = Instant::now();
        drop(connection);
        // Router events are ordered: a wrongly fired graceful will would come first.
        let got = wait_for(&sub_rx, "will", |p| matches!(p, Packet::Publish(_)));
        let Packet::Publish(will) = got else {
            unreachable!()
        };
        assert_eq!(will.topic, "w/abrupt");
        assert_eq!(&will.payload[..], b"CONNECTIONBROKEN");
        let elapsed = dropped.elapsed();
        eprintln!("last will arrived {elapsed:?} after the connection was dropped");
        assert!(elapsed < Duration::from_secs(2), "will took {elapsed:?}");
    }

    fn connack(connection: &mut Connection) {
        loop {
            match connection.recv_timeout(WAIT) {
                Ok(Ok(Event::Incoming(Packet::ConnAck(_)))) => return,
                Ok(Ok(_)) => {}
                other => panic!("no CONNACK: {other:?}"),
            }
        }
    }

    #[test]
    fn two_brokers_in_one_process_are_independent() {
        let (a, b) = (
            EmbeddedBroker::start(0).unwrap(),
            EmbeddedBroker::start(0).unwrap(),
        );
        assert_ne!(a.addr(), b.addr());
        let (sub_a, rx_a, _) = spawn_client(options(&a, "sub"));
        let (sub_b, rx_b, _) = spawn_client(options(&b, "sub"));
        subscribed(&sub_a, &rx_a, "x", QoS::AtLeastOnce);
        subscribed(&sub_b, &rx_b, "x", QoS::AtLeastOnce);
        // Keep the receivers: a client thread stops once its receiver is gone.
        let (pub_a, _pub_a_rx, _) = spawn_client(options(&a, "pub"));
        let (pub_b, _pub_b_rx, _) = spawn_client(options(&b, "pub"));
        pub_a.publish("x", QoS::AtLeastOnce, false, "a").unwrap();
        pub_b.publish("x", QoS::AtLeastOnce, false, "b").unwrap();
        assert_eq!(&publish_on(&rx_a, "x").payload[..], b"a");
        assert_eq!(&publish_on(&rx_b, "x").payload[..], b"b");
        assert!(
            rx_a.recv_timeout(Duration::from_millis(300)).is_err(),
            "b leaked into a"
        );
    }

    #[test]
    fn port_in_use_is_a_bind_error() {
        let taken = TcpListener::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
        let port = taken.local_addr().unwrap().port();
        let err = EmbeddedBroker::start(port).unwrap_err();
        assert!(matches!(err, BrokerError::Bind { .. }), "{err}");
        assert!(err.to_string().contains(&port.to_string()), "{err}");
    }
}
