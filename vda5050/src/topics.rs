//! MQTT topics of VDA 5050 2.x (section 6.1): every message of a vehicle
//! lives under `uagv/v2/<manufacturer>/<serialNumber>/<topic>`.

use std::fmt;

/// First topic level.
pub const INTERFACE: &str = "uagv";
/// Second topic level: the protocol's major version.
pub const MAJOR: &str = "v2";

/// The six topics of a vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// Master control to vehicle: the route.
    Order,
    /// Master control to vehicle: pause, resume, cancel.
    InstantActions,
    /// Vehicle to master control: where it is and what it does.
    State,
    /// Vehicle to master control: position at a higher rate.
    Visualization,
    /// Vehicle (and its last will) to master control: online or not.
    Connection,
    /// Vehicle to master control: its kinematics.
    Factsheet,
}

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; 6] = [
        Topic::Order,
        Topic::InstantActions,
        Topic::State,
        Topic::Visualization,
        Topic::Connection,
        Topic::Factsheet,
    ];

    /// The last topic level, as the specification spells it.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Order => "order",
            Topic::InstantActions => "instantActions",
            Topic::State => "state",
            Topic::Visualization => "visualization",
            Topic::Connection => "connection",
            Topic::Factsheet => "factsheet",
        }
    }
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The topic of `serial`'s `t`.
pub fn topic(manufacturer: &str, serial: &str, t: Topic) -> String {
    format!("{INTERFACE}/{MAJOR}/{manufacturer}/{serial}/{}", t.name())
}

/// The subscription for `t` of every vehicle of `manufacturer`.
pub fn every_vehicle(manufacturer: &str, t: Topic) -> String {
    format!("{INTERFACE}/{MAJOR}/{manufacturer}/+/{}", t.name())
}

/// `(manufacturer, serial, topic)` of a topic string; None when it is not
/// a VDA 5050 v2 vehicle topic.
pub fn parse(topic: &str) -> Option<(&str, &str, Topic)> {
    let mut it = topic.split('/');
    let (i, v, m, s, t) = (it.next()?, it.next()?, it.next()?, it.next()?, it.next()?);
    if it.next().is_some() || i != INTERFACE || v != MAJOR || m.is_empty() || s.is_empty() {
        return None;
    }
    let t = Topic::ALL.into_iter().find(|x| x.name() == t)?;
    Some((m, s, t))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_round_trip() {
        for t in Topic::ALL {
            let s = topic("acme", "agv-7", t);
            assert_eq!(parse(&s), Some(("acme", "agv-7", t)));
        }
        assert_eq!(
            topic("m", "s", Topic::InstantActions),
            "uagv/v2/m/s/instantActions"
        );
        assert_eq!(every_vehicle("m", Topic::State), "uagv/v2/m/+/state");
        for bad in [
            "uagv/v1/m/s/state",
            "uagv/v2/m/s/nope",
            "uagv/v2/m/s/state/x",
            "uagv/v2//s/state",
        ] {
            assert_eq!(parse(bad), None, "{bad}");
        }
    }
}
