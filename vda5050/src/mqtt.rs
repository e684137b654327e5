//! An MQTT connection for the adapter and the simulated vehicles
//! (rumqttc's event loop on a shared tokio runtime). Incoming messages and
//! connection changes arrive on a channel that the caller drains without
//! blocking; publishing never blocks either (a full request queue is an
//! error the caller counts). The event loop reconnects by itself, and the
//! subscriptions are renewed on every connect (a clean session), so a
//! broker restart costs a reconnect, never the process.

use rumqttc::{AsyncClient, Event, LastWill, MqttOptions, Packet, QoS};
use std::sync::mpsc;
use std::time::Duration;

/// What the connection reports.
#[derive(Debug, Clone, PartialEq)]
pub enum Incoming {
    /// Connected (again): the subscriptions are renewed. `n` counts
    /// connects from 1.
    Connected {
        /// 1 for the first connect.
        n: u64,
    },
    /// The connection failed or broke; it is retried.
    Disconnected {
        /// Why.
        reason: String,
    },
    /// A message on a subscribed topic.
    Message {
        /// The topic.
        topic: String,
        /// The payload.
        payload: Vec<u8>,
        /// A retained message delivered on subscribing (it may be old).
        retained: bool,
    },
}

/// How to connect.
#[derive(Debug, Clone)]
pub struct LinkOptions {
    /// Broker host.
    pub host: String,
    /// Broker port.
    pub port: u16,
    /// MQTT client id.
    pub client_id: String,
    /// Published by the broker when the connection breaks (retained).
    pub last_will: Option<(String, Vec<u8>)>,
    /// Topics (filters) subscribed at every connect, QoS 1.
    pub subscriptions: Vec<String>,
    /// MQTT keep-alive: how soon the broker notices a silent client.
    pub keep_alive: Duration,
    /// Requests queued towards the event loop before publishing fails.
    pub queue: usize,
}

/// Publishing failed: the request queue is full or the loop ended.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("MQTT {client_id}: publish to {topic} failed: {reason}")]
pub struct PublishError {
    /// The client.
    pub client_id: String,
    /// The topic.
    pub topic: String,
    /// rumqttc's words.
    pub reason: String,
}

/// One MQTT connection.
pub struct MqttLink {
    client: AsyncClient,
    client_id: String,
    rx: mpsc::Receiver<Incoming>,
    task: tokio::task::JoinHandle<()>,
}

impl MqttLink {
    /// Starts connecting on `rt`; returns at once (the first
    /// [`Incoming::Connected`] says when it is up).
    pub fn connect(rt: &tokio::runtime::Handle, o: LinkOptions) -> MqttLink {
        let mut opts = MqttOptions::new(&o.client_id, &o.host, o.port);
        opts.set_keep_alive(o.keep_alive)
            .set_clean_session(true)
            .set_max_packet_size(1 << 20, 1 << 20);
        if let Some((topic, payload)) = &o.last_will {
            opts.set_last_will(LastWill::new(
                topic,
                payload.clone(),
                QoS::AtLeastOnce,
                true,
            ));
        }
        let (client, mut events) = AsyncClient::new(opts, o.queue);
        let (tx, rx) = mpsc::channel();
        let sub = client.clone();
        let subscriptions = o.subscriptions.clone();
        let task = rt.spawn(async move {
            let mut connects = 0;
            loop {
                let msg = match events.poll().await {
                    Ok(Event::Incoming(Packet::ConnAck(_))) => {
                        connects += 1;
                        for s in &subscriptions {
                            let _ = sub.try_subscribe(s, QoS::AtLeastOnce);
                        }
                        Incoming::Connected { n: connects }
                    }
                    Ok(Event::Incoming(Packet::Publish(p))) => Incoming::Message {
                        retained: p.retain,
                        topic: p.topic,
                        payload: p.payload.to_vec(),
                    },
                    Ok(_) => continue,
                    Err(e) => {
                        let reason = e.to_string();
                        if tx.send(Incoming::Disconnected { reason }).is_err() {
                            return;
                        }
                        tokio::time::sleep(Duration::from_millis(200)).await;
                        continue;
                    }
                };
                if tx.send(msg).is_err() {
                    return;
                }
            }
        });
        MqttLink {
            client,
            client_id: o.client_id,
            rx,
            task,
        }
    }

    /// Queues a QoS 1 publish.
    pub fn publish(&self, topic: &str, payload: Vec<u8>, retain: bool) -> Result<(), PublishError> {
        self.client
            .try_publish(topic, QoS::AtLeastOnce, retain, payload)
            .map_err(|e| PublishError {
                client_id: self.client_id.clone(),
                topic: topic.to_string(),
                reason: e.to_string(),
            })
    }

    /// The next report, if one is there.
    pub fn try_recv(&self) -> Option<Incoming> {
        self.rx.try_recv().ok()
    }

    /// Asks for an MQTT DISCONNECT (no last will): the event loop sends
    /// it after what is queued. Give it a moment before the runtime goes.
    pub fn disconnect(&self) {
        let _ = self.client.try_disconnect();
    }

    /// Drops the connection without a DISCONNECT, as a crashed vehicle
    /// would: the broker publishes the last will.
    pub fn abort(self) {
        self.task.abort();
    }
}

/// A tokio runtime for MQTT connections (`threads` workers).
pub fn runtime(threads: usize) -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(threads.max(1))
        .thread_name("mqtt")
        .enable_all()
        .build()
}
