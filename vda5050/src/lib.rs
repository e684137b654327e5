//! VDA 5050 for HiRAD: real vehicles through an MQTT broker.
//!
//! Vehicles talk to master control through VDA 5050 2.x: JSON messages
//! over MQTT under `uagv/v2/<manufacturer>/<serialNumber>/<topic>`:
//!
//! | topic | direction | here |
//! |---|---|---|
//! | `order` | controller → vehicle | the claimed path as the released base |
//! | `instantActions` | controller → vehicle | `startPause`, `stopPause`, `cancelOrder` |
//! | `state` | vehicle → controller | position, velocity, base left, errors, e-stop |
//! | `visualization` | vehicle → controller | not needed (state carries the pose) |
//! | `connection` | vehicle (and its last will) → controller | ONLINE / OFFLINE / CONNECTIONBROKEN |
//! | `factsheet` | vehicle → controller | `physicalParameters`, checked against the HR model |
//!
//! - [`messages`]: the serde types, field names as the specification.
//! - [`topics`]: topic names.
//! - [`site`]: grids as nodes, cells as metres, HR-steps as seconds.
//! - [`motion`]: the HR velocity modes as base ends and edge speeds, and
//!   back from a vehicle's motion to a mode (the safety argument).
//! - [`inbox`]: checks of incoming messages, named and counted rejections.
//! - [`mqtt`]: the MQTT connection both ends use.
//!
//! The adapter process and the simulated vehicles live in `agv-driver`;
//! this crate links the wire and the HR model, never the decision core.
#![warn(missing_docs)]

pub mod inbox;
pub mod messages;
pub mod motion;
pub mod mqtt;
pub mod site;
pub mod topics;
