//! VDA 5050 2.x messages (VDA 5050 "Interface for the communication
//! between automated guided vehicles and a master control", version 2.0,
//! section 6): serde types whose JSON field names are exactly the
//! specification's (`headerId`, `orderUpdateId`, `nodeStates`, ...).
//!
//! Only what the HiRAD adapter reads or writes is typed; optional parts it
//! never reads (`loads`, `information`, `trajectory`, most of the
//! factsheet) are kept as raw JSON so that a vehicle's message is never
//! refused for carrying them. Unknown fields are ignored (vendors add
//! their own), missing required ones are an error that names the field.

use serde::{Deserialize, Serialize};
use serde_json::Value;

/// Protocol version this crate writes (major 2 is accepted on input).
pub const VERSION: &str = "2.0.0";

/// The header every message starts with (section 6.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Header {
    /// Per topic and sender, incremented by 1 with each message.
    pub header_id: u32,
    /// ISO 8601 UTC, e.g. `2026-12-18T04:00:00.000Z`.
    pub timestamp: String,
    /// Protocol version `major.minor.patch`.
    pub version: String,
    /// Vehicle manufacturer.
    pub manufacturer: String,
    /// Vehicle serial number.
    pub serial_number: String,
}

/// `order` (master control to vehicle, section 6.6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Order {
    /// The header.
    #[serde(flatten)]
    pub header: Header,
    /// Order identification; the same for all updates of one order.
    pub order_id: String,
    /// Incremented with each update of the order.
    pub order_update_id: u32,
    /// Zone set the vehicle must use (unused here).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zone_set_id: Option<String>,
    /// Base and horizon nodes, in driving order (even sequence ids).
    pub nodes: Vec<Node>,
    /// Edges between consecutive nodes (odd sequence ids).
    pub edges: Vec<Edge>,
}

/// A node of an order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Node {
    /// Node identification (here: the grid id `row * width + col`).
    pub node_id: String,
    /// Position in the order: 0, 2, 4, ...
    pub sequence_id: u32,
    /// `true`: base (the vehicle may drive there); `false`: horizon.
    pub released: bool,
    /// Where the node is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub node_position: Option<NodePosition>,
    /// Actions at the node.
    #[serde(default)]
    pub actions: Vec<Action>,
}

/// Position of a node in the map's frame (section 6.6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct NodePosition {
    /// x in metres.
    pub x: f64,
    /// y in metres.
    pub y: f64,
    /// Orientation at the node in radians (−π..π), if prescribed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta: Option<f64>,
    /// How far the vehicle may be from the node and still count as on it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub allowed_deviation_x_y: Option<f64>,
    /// The map.
    pub map_id: String,
}

/// An edge of an order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Edge {
    /// Edge identification.
    pub edge_id: String,
    /// Position in the order: 1, 3, 5, ...
    pub sequence_id: u32,
    /// `true`: base; `false`: horizon.
    pub released: bool,
    /// The node the edge starts at.
    pub start_node_id: String,
    /// The node the edge ends at.
    pub end_node_id: String,
    /// Highest speed on the edge in m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_speed: Option<f64>,
    /// Actions on the edge.
    #[serde(default)]
    pub actions: Vec<Action>,
}

/// An action (section 6.7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Action {
    /// e.g. `startPause`, `stopPause`, `cancelOrder`.
    pub action_type: String,
    /// Unique id of this action.
    pub action_id: String,
    /// `NONE`, `SOFT` or `HARD`.
    pub blocking_type: BlockingType,
    /// Parameters.
    #[serde(default)]
    pub action_parameters: Vec<ActionParameter>,
}

/// How an action blocks driving.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum BlockingType {
    /// Runs while driving.
    None,
    /// Other actions may run, driving stops.
    Soft,
    /// Nothing else runs.
    Hard,
}

/// One key/value parameter of an action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct ActionParameter {
    /// The key.
    pub key: String,
    /// The value (any JSON).
    pub value: Value,
}

/// `instantActions` (section 6.8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct InstantActions {
    /// The header.
    #[serde(flatten)]
    pub header: Header,
    /// The actions, executed at once.
    pub actions: Vec<Action>,
}

/// `state` (vehicle to master control, section 6.10).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct State {
    /// The header.
    #[serde(flatten)]
    pub header: Header,
    /// The order being executed (empty: none).
    pub order_id: String,
    /// Its last accepted update.
    pub order_update_id: u32,
    /// Last node reached (empty: none yet).
    pub last_node_id: String,
    /// Its sequence id (0 when no order).
    pub last_node_sequence_id: u32,
    /// The vehicle is moving or rotating.
    pub driving: bool,
    /// Paused by `startPause` or a hardware button.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paused: Option<bool>,
    /// `AUTOMATIC`, `SEMIAUTOMATIC`, `MANUAL`, `SERVICE` or `TEACHIN`.
    pub operating_mode: OperatingMode,
    /// Nodes of the order still to be traversed.
    pub node_states: Vec<NodeState>,
    /// Edges of the order still to be traversed.
    pub edge_states: Vec<EdgeState>,
    /// Where the vehicle is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agv_position: Option<AgvPosition>,
    /// How fast it moves.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<Velocity>,
    /// Loads (not read here).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loads: Option<Value>,
    /// Actions of the order and instant actions.
    #[serde(default)]
    pub action_states: Vec<ActionState>,
    /// Battery (not read here).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub battery_state: Option<Value>,
    /// Errors; a `FATAL` one stops the vehicle.
    #[serde(default)]
    pub errors: Vec<VehicleError>,
    /// Emergency stop and protective field.
    pub safety_state: SafetyState,
}

/// A node still to be traversed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct NodeState {
    /// Node id.
    pub node_id: String,
    /// Its sequence id.
    pub sequence_id: u32,
    /// Base (`true`) or horizon.
    pub released: bool,
    /// Where it is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub node_position: Option<NodePosition>,
}

/// An edge still to be traversed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct EdgeState {
    /// Edge id.
    pub edge_id: String,
    /// Its sequence id.
    pub sequence_id: u32,
    /// Base (`true`) or horizon.
    pub released: bool,
}

/// The vehicle's pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct AgvPosition {
    /// x in metres.
    pub x: f64,
    /// y in metres.
    pub y: f64,
    /// Orientation in radians (−π..π, counter-clockwise from x).
    pub theta: f64,
    /// The map.
    pub map_id: String,
    /// The vehicle knows where it is.
    pub position_initialized: bool,
}

/// The vehicle's velocity in its own frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Velocity {
    /// Forward, m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vx: Option<f64>,
    /// Sideways, m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vy: Option<f64>,
    /// Turning rate, rad/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub omega: Option<f64>,
}

/// State of one action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct ActionState {
    /// The action's id.
    pub action_id: String,
    /// Its type.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_type: Option<String>,
    /// `WAITING`, `INITIALIZING`, `RUNNING`, `PAUSED`, `FINISHED`, `FAILED`.
    pub action_status: String,
}

/// An error the vehicle reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct VehicleError {
    /// Type of the error.
    pub error_type: String,
    /// What it refers to (not read here).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_references: Option<Value>,
    /// Free text.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_description: Option<String>,
    /// `WARNING` or `FATAL`.
    pub error_level: ErrorLevel,
}

/// Severity of a [`VehicleError`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum ErrorLevel {
    /// The vehicle goes on.
    Warning,
    /// The vehicle needs help: it does not move.
    Fatal,
}

/// The vehicle's operating mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum OperatingMode {
    /// Master control drives it.
    Automatic,
    /// Master control drives it, speed set by hand.
    Semiautomatic,
    /// Driven by hand.
    Manual,
    /// Under service.
    Service,
    /// Being taught.
    Teachin,
}

/// Emergency stop and protective field (section 6.10.9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct SafetyState {
    /// Which emergency stop is active.
    pub e_stop: EStop,
    /// A protective field is violated.
    pub field_violation: bool,
}

/// Emergency-stop kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum EStop {
    /// Acknowledged automatically.
    Autoack,
    /// Needs acknowledgement on the vehicle.
    Manual,
    /// Needs acknowledgement by master control.
    Remote,
    /// No emergency stop.
    None,
}

/// `connection` (section 6.14), retained; the vehicle's MQTT last will
/// carries `CONNECTIONBROKEN`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Connection {
    /// The header.
    #[serde(flatten)]
    pub header: Header,
    /// `ONLINE`, `OFFLINE` or `CONNECTIONBROKEN`.
    pub connection_state: ConnectionState,
}

/// Connection states.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum ConnectionState {
    /// Connected.
    Online,
    /// Disconnected on purpose.
    Offline,
    /// Connection lost (the last will).
    Connectionbroken,
}

/// `factsheet` (section 6.15): what the adapter reads of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Factsheet {
    /// The header.
    #[serde(flatten)]
    pub header: Header,
    /// Series, kinematics, class (not read here).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub type_specification: Option<Value>,
    /// Speeds and accelerations.
    pub physical_parameters: PhysicalParameters,
}

/// The vehicle's declared kinematics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct PhysicalParameters {
    /// Lowest controlled speed, m/s.
    pub speed_min: f64,
    /// Highest speed, m/s.
    pub speed_max: f64,
    /// Highest acceleration, m/s².
    pub acceleration_max: f64,
    /// Highest (service) deceleration, m/s².
    pub deceleration_max: f64,
    /// Lowest height, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_min: Option<f64>,
    /// Highest height, m.
    pub height_max: f64,
    /// Width, m.
    pub width: f64,
    /// Length, m.
    pub length: f64,
}

/// `visualization` (section 6.13): position at a higher rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Visualization {
    /// The header.
    #[serde(flatten)]
    pub header: Header,
    /// Where the vehicle is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agv_position: Option<AgvPosition>,
    /// How fast.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<Velocity>,
}

/// An instant action without parameters (`startPause`, `stopPause`,
/// `cancelOrder`).
pub fn simple_action(action_type: &str, action_id: String) -> Action {
    Action {
        action_type: action_type.to_string(),
        action_id,
        blocking_type: BlockingType::Hard,
        action_parameters: Vec::new(),
    }
}

/// ISO 8601 UTC of the system clock, microsecond precision (the adapter
/// measures the broker's latency from it; both ends share a clock only
/// on one host).
pub fn timestamp_now() -> String {
    let d = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let secs = d.as_secs() as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let (y, m, dd) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{dd:02}T{:02}:{:02}:{:02}.{:06}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60,
        d.subsec_micros()
    )
}

/// Microseconds since 1970 of a `YYYY-MM-DDTHH:MM:SS[.f]Z` timestamp;
/// None for any other form.
pub fn timestamp_us(t: &str) -> Option<u64> {
    let b = t.as_bytes();
    if b.len() < 20 || b[4] != b'-' || b[7] != b'-' || b[10] != b'T' || *b.last()? != b'Z' {
        return None;
    }
    let num = |r: std::ops::Range<usize>| t.get(r)?.parse::<i64>().ok();
    let (y, mo, d) = (num(0..4)?, num(5..7)?, num(8..10)?);
    let (h, mi, s) = (num(11..13)?, num(14..16)?, num(17..19)?);
    let frac = t.get(19..t.len() - 1)?;
    let micros = match frac.strip_prefix('.') {
        None if frac.is_empty() => 0,
        Some(f) if !f.is_empty() && f.bytes().all(|c| c.is_ascii_digit()) => {
            let f6: String = f.chars().chain(std::iter::repeat('0')).take(6).collect();
            f6.parse::<i64>().ok()?
        }
        _ => return None,
    };
    let days = days_from_civil(y, mo, d);
    let secs = days * 86_400 + h * 3600 + mi * 60 + s;
    u64::try_from(secs * 1_000_000 + micros).ok()
}

/// (year, month, day) to days since 1970-01-01.
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// Days since 1970-01-01 to (year, month, day) (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_state_from_the_specification_parses_with_its_field_names() {
        let text = r#"{
          "headerId": 7, "timestamp": "2026-12-18T04:00:00.000Z", "version": "2.0.0",
          "manufacturer": "acme", "serialNumber": "agv-3",
          "orderId": "o1", "orderUpdateId": 2, "lastNodeId": "17", "lastNodeSequenceId": 4,
          "driving": true, "paused": false, "operatingMode": "AUTOMATIC",
          "nodeStates": [{"nodeId": "18", "sequenceId": 6, "released": true}],
          "edgeStates": [{"edgeId": "17-18", "sequenceId": 5, "released": true}],
          "agvPosition": {"x": 1.5, "y": -2.5, "theta": 0.0, "mapId": "m", "positionInitialized": true},
          "velocity": {"vx": 0.3},
          "batteryState": {"batteryCharge": 80.0, "charging": false},
          "errors": [{"errorType": "x", "errorLevel": "WARNING"}],
          "actionStates": [], "information": [],
          "safetyState": {"eStop": "NONE", "fieldViolation": false}
        }"#;
        let s: State = serde_json::from_str(text).unwrap();
        assert_eq!(s.header.serial_number, "agv-3");
        assert_eq!(s.node_states[0].node_id, "18");
        assert_eq!(s.errors[0].error_level, ErrorLevel::Warning);
        let back = serde_json::to_value(&s).unwrap();
        for key in [
            "headerId",
            "orderUpdateId",
            "lastNodeSequenceId",
            "nodeStates",
            "agvPosition",
        ] {
            assert!(
                back.get(key).is_some(),
                "{key} written as the spec spells it"
            );
        }
        assert_eq!(back["safetyState"]["eStop"], "NONE");
    }

    #[test]
    fn a_missing_required_field_is_named() {
        let e = serde_json::from_str::<Connection>(
            r#"{"headerId":1,"timestamp":"t","version":"2.0.0","manufacturer":"m","serialNumber":"s"}"#,
        )
        .unwrap_err();
        assert!(e.to_string().contains("connectionState"), "{e}");
    }

    #[test]
    fn timestamps_are_iso_8601_utc() {
        let t = timestamp_now();
        assert_eq!(t.len(), 27, "{t}");
        let now = timestamp_us(&t).unwrap();
        assert_eq!(timestamp_us("1970-01-01T00:00:01.5Z"), Some(1_500_000));
        assert_eq!(
            timestamp_us("2026-12-18T00:00:00Z"),
            Some(20_805 * 86_400 * 1_000_000)
        );
        assert!(now > 20_805 * 86_400 * 1_000_000);
        assert_eq!(timestamp_us("yesterday"), None);
        assert!(
            t.starts_with("20") && t.ends_with('Z') && &t[10..11] == "T",
            "{t}"
        );
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(20_805), (2026, 12, 18));
    }
}
