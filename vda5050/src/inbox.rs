//! Checks of every message that reaches master control from a vehicle:
//! each refusal is a [`Rejection`] that names the serial and what is
//! wrong, counted by kind, and only that message is dropped: the rest of
//! the fleet is unaffected.

use crate::messages::Header;
use crate::topics::Topic;
use std::collections::HashMap;

/// Why a vehicle's message was refused (or, for
/// [`Rejection::NeverReleased`], why its AGV is held).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejection {
    /// Not JSON, or not the topic's message.
    #[error("{topic}: malformed {kind}: {reason}")]
    Malformed {
        /// The MQTT topic.
        topic: String,
        /// The message kind.
        kind: Topic,
        /// The parser's words (they name the field).
        reason: String,
    },
    /// A topic outside `uagv/v2/<manufacturer>/<serial>/<topic>`.
    #[error("message on unexpected topic {topic:?}")]
    Topic {
        /// The MQTT topic.
        topic: String,
    },
    /// The header's version is not 2.x.
    #[error("serial {serial}: {kind} version {got:?} is not 2.x")]
    Version {
        /// The vehicle.
        serial: String,
        /// The message kind.
        kind: Topic,
        /// What it said.
        got: String,
    },
    /// The header names another vehicle than the topic.
    #[error("serial {serial}: {kind} header is from {manufacturer}/{header_serial}")]
    HeaderMismatch {
        /// The vehicle of the topic.
        serial: String,
        /// The message kind.
        kind: Topic,
        /// The header's manufacturer.
        manufacturer: String,
        /// The header's serial.
        header_serial: String,
    },
    /// The headerId is not above the last one of this topic.
    #[error("serial {serial}: {kind} headerId went backwards ({got} after {last})")]
    HeaderWentBack {
        /// The vehicle.
        serial: String,
        /// The message kind.
        kind: Topic,
        /// This message's.
        got: u32,
        /// The last accepted one.
        last: u32,
    },
    /// No AGV of this adapter has this serial.
    #[error("serial {serial}: unknown serial ({kind})")]
    UnknownSerial {
        /// The vehicle.
        serial: String,
        /// The message kind.
        kind: Topic,
    },
    /// `lastNodeId` is not a grid of the map.
    #[error("serial {serial}: lastNodeId {node:?} is off the map")]
    NodeOffMap {
        /// The vehicle.
        serial: String,
        /// What it said.
        node: String,
    },
    /// `agvPosition` is missing, not initialized, garbled or off the lanes.
    #[error("serial {serial}: agvPosition {reason}")]
    Position {
        /// The vehicle.
        serial: String,
        /// What is wrong.
        reason: String,
    },
    /// Safety fault: the vehicle reports a node it was never released to.
    #[error(
        "serial {serial}: SAFETY: reports node {node} it was never released to (last node {last}); AGV held"
    )]
    NeverReleased {
        /// The vehicle.
        serial: String,
        /// The node it reports.
        node: u32,
        /// The last node it reported before.
        last: u32,
    },
    /// A factsheet whose braking the HR model cannot cover.
    #[error("serial {serial}: factsheet refused: {reason}; AGV held")]
    Kinematics {
        /// The vehicle.
        serial: String,
        /// Why.
        reason: String,
    },
}

impl Rejection {
    /// Names of the kinds, for counters (index = [`Rejection::kind`]).
    pub const KINDS: [&'static str; 10] = [
        "malformed",
        "topic",
        "version",
        "header_mismatch",
        "header_went_back",
        "unknown_serial",
        "node_off_map",
        "position",
        "never_released",
        "kinematics",
    ];

    /// Index of this rejection's kind in [`Rejection::KINDS`].
    pub fn kind(&self) -> usize {
        match self {
            Rejection::Malformed { .. } => 0,
            Rejection::Topic { .. } => 1,
            Rejection::Version { .. } => 2,
            Rejection::HeaderMismatch { .. } => 3,
            Rejection::HeaderWentBack { .. } => 4,
            Rejection::UnknownSerial { .. } => 5,
            Rejection::NodeOffMap { .. } => 6,
            Rejection::Position { .. } => 7,
            Rejection::NeverReleased { .. } => 8,
            Rejection::Kinematics { .. } => 9,
        }
    }
}

/// Rejections counted by kind.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Rejections([u64; Rejection::KINDS.len()]);

impl Rejections {
    /// Counts `r`.
    pub fn count(&mut self, r: &Rejection) {
        self.0[r.kind()] += 1;
    }
    /// How many of kind `name` ([`Rejection::KINDS`]).
    pub fn of(&self, name: &str) -> u64 {
        Rejection::KINDS
            .iter()
            .position(|k| *k == name)
            .map_or(0, |i| self.0[i])
    }
    /// All of them.
    pub fn total(&self) -> u64 {
        self.0.iter().sum()
    }
    /// `{kind: count}`.
    pub fn json(&self) -> serde_json::Value {
        let m: serde_json::Map<String, serde_json::Value> = Rejection::KINDS
            .iter()
            .zip(self.0)
            .map(|(k, n)| (k.to_string(), n.into()))
            .collect();
        serde_json::Value::Object(m)
    }
}

/// The last accepted headerId per vehicle and topic.
#[derive(Debug, Default)]
pub struct HeaderIds {
    last: HashMap<(String, Topic), u32>,
}

impl HeaderIds {
    /// Checks `h` of a `kind` message on `serial`'s topic: version 2.x,
    /// the topic's vehicle, and a headerId above the last recorded one.
    /// A vehicle that restarts counts from 0 again: its `connection`
    /// ONLINE message resets the count ([`HeaderIds::forget`]).
    pub fn check(
        &mut self,
        manufacturer: &str,
        serial: &str,
        kind: Topic,
        h: &Header,
    ) -> Result<(), Rejection> {
        if h.version.split('.').next() != Some("2") {
            return Err(Rejection::Version {
                serial: serial.into(),
                kind,
                got: h.version.clone(),
            });
        }
        if h.serial_number != serial || h.manufacturer != manufacturer {
            return Err(Rejection::HeaderMismatch {
                serial: serial.into(),
                kind,
                manufacturer: h.manufacturer.clone(),
                header_serial: h.serial_number.clone(),
            });
        }
        if let Some(&last) = self.last.get(&(serial.to_string(), kind))
            && h.header_id <= last
        {
            return Err(Rejection::HeaderWentBack {
                serial: serial.into(),
                kind,
                got: h.header_id,
                last,
            });
        }
        Ok(())
    }

    /// Records the headerId of a message that was accepted as a whole (a
    /// refused one, e.g. off the map, does not move the count: a forged
    /// high id in it cannot silence the vehicle).
    pub fn record(&mut self, serial: &str, kind: Topic, h: &Header) {
        self.last.insert((serial.to_string(), kind), h.header_id);
    }

    /// Forgets `serial`'s counts (it reconnected: a new session).
    pub fn forget(&mut self, serial: &str) {
        self.last.retain(|(s, _), _| s != serial);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(id: u32, version: &str) -> Header {
        Header {
            header_id: id,
            timestamp: String::new(),
            version: version.into(),
            manufacturer: "m".into(),
            serial_number: "s".into(),
        }
    }

    #[test]
    fn header_ids_must_go_up_per_topic() {
        let mut ids = HeaderIds::default();
        let take = |ids: &mut HeaderIds, t: Topic, id: u32, v: &str| {
            ids.check("m", "s", t, &h(id, v))?;
            ids.record("s", t, &h(id, v));
            Ok::<(), Rejection>(())
        };
        take(&mut ids, Topic::State, 3, "2.0.0").unwrap();
        take(&mut ids, Topic::Connection, 1, "2.0.0").unwrap();
        let e = take(&mut ids, Topic::State, 3, "2.0.0").unwrap_err();
        assert_eq!(
            e.to_string(),
            "serial s: state headerId went backwards (3 after 3)"
        );
        // Checked but refused later: the count does not move.
        ids.check("m", "s", Topic::State, &h(1_000, "2.0.0"))
            .unwrap();
        take(&mut ids, Topic::State, 4, "2.1.0").unwrap();
        ids.forget("s");
        take(&mut ids, Topic::State, 0, "2.0.0").unwrap();
    }

    #[test]
    fn wrong_versions_and_vehicles_are_named() {
        let mut ids = HeaderIds::default();
        let e = ids.check("m", "s", Topic::State, &h(1, "1.1")).unwrap_err();
        assert!(e.to_string().contains("version \"1.1\""), "{e}");
        let e = ids
            .check("m", "t", Topic::State, &h(1, "2.0.0"))
            .unwrap_err();
        assert!(matches!(e, Rejection::HeaderMismatch { .. }), "{e}");
        let mut n = Rejections::default();
        n.count(&e);
        assert_eq!((n.of("header_mismatch"), n.total()), (1, 1));
    }
}
