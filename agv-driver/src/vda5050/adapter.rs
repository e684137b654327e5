//! `agv-sim vda5050-adapter`: the VDA 5050 adapter, a vehicle-driver
//! process. Towards the controller it is driver `--driver` of the
//! iceoryx2 link like any other ([`shm_types::link`]); towards its AGVs it
//! is VDA 5050 master control over MQTT ([`vda5050`]).
//!
//! # Commands become orders
//! Per AGV there is one order (`orderId` `<serial>-<session>-<n>`, or the
//! vehicle's current one after a restart; a new one only after a
//! `cancelOrder`), extended by updates (next `orderUpdateId`, first node = the last base
//! node). For the command of step t the adapter computes where the
//! commanded velocity mode comes to rest if every later decision is
//! "stop" ([`vda5050::motion::base_end_of_command`]); when that grid lies
//! beyond the released base, the grids up to it are released, their edges
//! capped at the mode's top speed. An update goes out only when the base
//! grows. No horizon is sent: the macro route is not on the wire (an
//! `AgvCommand` carries only its claim).
//!
//! # Safety argument
//! A VDA 5050 vehicle never drives past its last released base node. The
//! adapter releases a grid only when it lies inside the controller's claim
//! (`advance_limit_node`) for that step, so a vehicle stays inside grids
//! the controller had claimed for it. The claim stays held as long as the
//! vehicle may still drive there, because the state the controller sees
//! either (a) carries a velocity mode whose stopping point is exactly the
//! base end ([`vda5050::motion::infer_motion`]), or (b) is flagged
//! `FAULT`, which makes the AGV held and freezes its grants, until it is
//! at rest again. Offline vehicles, fatal errors, e-stops, manual mode,
//! refused factsheets and reports of never-released nodes are held too.
//!
//! # States become frames
//! The frame for step t is published once every online vehicle reported
//! after the commands of t went out, or at 90% of the HR-step, whichever
//! comes first; each AGV's element is its newest state. An AGV with no
//! new state since the last frame is sent as its last known state flagged
//! `STALE` and `FAULT`: held, and not taken as an observation of motion by
//! a monitor. Every incoming
//! message is checked ([`vda5050::inbox`]): a refused one is counted by
//! kind and logged with the serial, the AGV keeps its last state.
//!
//! # Restarts
//! The broker: the MQTT link reconnects, renews its subscriptions and the
//! adapter resends each AGV's last order (the vehicle ignores an update it
//! has). The adapter: states and connections are retained on the broker,
//! so a new adapter knows at once where every vehicle is and which order
//! it runs, and continues that order.

use super::{VdaArgs, next_header};
use crate::vehicle::rest_state;
use hdrhistogram::Histogram;
use hr_model::fleet_args::FleetArgs;
use hr_model::map::{CoarseMap, Dir, GridId};
use hr_model::velocity_modes::VelocityMode;
use iceoryx2::prelude::*;
use shm_types::link::operator::OperatorWatch;
use shm_types::link::{DriverPorts, END_OF_RUN, LinkArgs, check_header};
use shm_types::{AgvCommand, AgvState, NONE_ID, heading, operating_mode, state_flags};
use shm_types::{OperatorReply, operator_op, operator_status};
use std::collections::VecDeque;
use std::ops::Range;
use std::time::{Duration, Instant};
use vda5050::inbox::{HeaderIds, Rejection, Rejections};
use vda5050::messages::{
    Connection, ConnectionState, EStop, Edge, ErrorLevel, Factsheet, InstantActions, Node,
    OperatingMode, Order, State, simple_action, timestamp_us,
};
use vda5050::motion::{
    base_end_of_command, cells_to, edge_cap, grids_to, infer_motion, lane_position,
};
use vda5050::mqtt::{Incoming, LinkOptions, MqttLink};
use vda5050::site::Site;
use vda5050::topics::{Topic, every_vehicle, parse, topic};

/// Frames with an unconfirmed release before it is released again.
const REPAIR_AFTER: u32 = 3;

/// Options of `agv-sim vda5050-adapter`.
#[derive(clap::Args, Debug, Clone)]
pub struct AdapterArgs {
    /// Prefix and drivers of the run (the controller's).
    #[command(flatten)]
    pub link: LinkArgs,
    /// Map, scenario, fleet and seed (the controller's).
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// Broker, names and scale.
    #[command(flatten)]
    pub vda: VdaArgs,
    /// This driver's id (0..drivers).
    #[arg(long, default_value_t = 0)]
    pub driver: u32,
    /// Exit after this many seconds without a command frame.
    #[arg(long, default_value_t = 10.0)]
    pub idle_exit: f64,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Errors of the adapter.
#[derive(Debug, thiserror::Error)]
pub enum AdapterError {
    /// Bad options.
    #[error("vda5050-adapter: {0}")]
    Options(String),
    /// Link configuration.
    #[error("vda5050-adapter: {0}")]
    Config(#[from] shm_types::link::LinkConfigError),
    /// The scenario.
    #[error("vda5050-adapter: {0}")]
    Scenario(#[from] hr_model::placement::PlacementError),
    /// Ports.
    #[error("vda5050-adapter: {0}")]
    Open(#[from] shm_types::link::OpenError),
    /// Publishing a frame.
    #[error("vda5050-adapter: {0}")]
    Send(#[from] shm_types::link::SendFrameError),
    /// WaitSet or MQTT runtime.
    #[error("vda5050-adapter: {0}")]
    Io(String),
}

/// What draining the command subscriber found.
enum Drained {
    Nothing,
    /// At least one new command frame, applied.
    Commands,
    /// The end-of-run frame.
    EndOfRun,
}

/// The order released to one AGV so far.
#[derive(Debug, Clone, Default)]
struct Released {
    order_id: String,
    update_id: u32,
    /// Last base node and its sequence id.
    end: GridId,
    end_seq: u32,
    /// Grids released and not yet reported reached.
    ahead: VecDeque<GridId>,
    /// The last update sent (resent after a broker restart).
    last: Option<Vec<u8>>,
}

/// What the adapter knows of one AGV.
struct Book {
    serial: String,
    online: bool,
    /// A state was accepted this session.
    seen: bool,
    /// A state was accepted since the last frame.
    fresh: bool,
    /// The vehicle came ONLINE since its last state: a state of another
    /// order than ours is a restarted vehicle, taken as it is.
    new_session: bool,
    /// Refused factsheet, or a never-released node: held for good.
    barred: bool,
    /// None until the factsheet is checked.
    kinematics_ok: Option<bool>,
    state: AgvState,
    /// The base end of its latest state, and its sequence id.
    reported_end: GridId,
    reported_end_seq: u32,
    /// Frames in a row with a release it has not confirmed.
    unconfirmed_frames: u32,
    /// headerId of its next order and instant actions.
    order_header: u32,
    instant_header: u32,
    /// Orders this adapter started for it (the next order id's suffix).
    orders_made: u32,
    /// When the factsheet was last asked for (`factsheetRequest`).
    factsheet_asked: Option<Instant>,
    /// Out of service: `cancelOrder` went out; its base is what it
    /// reports, nothing more is released until it is back.
    cancelled: bool,
    state_ts_us: u64,
    released: Released,
    hint: Option<VelocityMode>,
}

impl Book {
    /// A release the vehicle's latest state does not show yet.
    fn unconfirmed(&self) -> bool {
        self.seen && self.reported_end != self.released.end
    }

    /// The element of the next frame.
    fn element(&self) -> AgvState {
        let mut s = self.state;
        // A release the vehicle has not confirmed yet (a late order) is
        // claimed only by the controller's grant log, which ages: hold the
        // AGV, which freezes that log, until its state shows the base.
        let unconfirmed = self.unconfirmed();
        if !self.online
            || self.barred
            || self.kinematics_ok != Some(true)
            || !self.seen
            || unconfirmed
        {
            s.flags |= state_flags::FAULT;
        }
        s
    }
}

/// Summary of an adapter run.
#[derive(Debug, Default, Clone, serde::Serialize)]
pub struct AdapterReport {
    /// Command frames applied.
    pub frames: u64,
    /// State frames published.
    pub published: u64,
    /// New orders sent.
    pub orders_sent: u64,
    /// Order updates sent.
    pub order_updates_sent: u64,
    /// Orders resent after a reconnect.
    pub orders_resent: u64,
    /// Updates sent again from the base end a vehicle reports, after its
    /// release stayed unconfirmed for a few frames.
    pub orders_repaired: u64,
    /// VDA 5050 states accepted.
    pub states_received: u64,
    /// Retained states delivered again after a reconnect, already taken.
    pub retained_duplicates: u64,
    /// States consistent with no HR motion (the AGV was held for them).
    pub inconsistent_states: u64,
    /// Commands whose stopping grid lay behind the released base.
    pub base_kept: u64,
    /// Connection losses (OFFLINE or CONNECTIONBROKEN).
    pub vehicles_lost: u64,
    /// MQTT reconnects of the adapter.
    pub reconnects: u64,
    /// Publishes that failed (full queue).
    pub publish_failures: u64,
    /// Frame elements of online vehicles with no new state since the last
    /// frame (a vehicle step that missed its frame), sent flagged `STALE`
    /// and held.
    pub stale_elements: u64,
    /// Instant actions sent for the operator (pause, resume, out of
    /// service).
    pub instant_actions_sent: u64,
    /// `factsheetRequest`s sent to vehicles whose factsheet had not come.
    pub factsheet_requests: u64,
    /// Rejected messages by kind.
    pub rejected: serde_json::Value,
    /// Vehicle to adapter through the broker, µs (p50, p99, max).
    pub state_hop_us: [u64; 3],
    /// A state's publication to the order it led to, µs (p50, p99, max).
    pub state_to_order_us: [u64; 3],
    /// How the run ended.
    pub end: String,
}

struct Adapter<'a> {
    a: &'a AdapterArgs,
    map: CoarseMap,
    site: Site,
    range: Range<usize>,
    books: Vec<Book>,
    ids: HeaderIds,
    rejections: Rejections,
    report: AdapterReport,
    mqtt: MqttLink,
    session: u64,
    out: Vec<AgvState>,
    out_step: u64,
    hop: Histogram<u64>,
    to_order: Histogram<u64>,
    /// When the orders of the newest command frame went out (µs since 1970).
    commands_us: u64,
}

/// Runs the adapter until the end of the run.
pub fn run_adapter(a: &AdapterArgs) -> Result<AdapterReport, AdapterError> {
    let (host, port) = a.vda.broker_addr().map_err(AdapterError::Options)?;
    let cfg = a.link.config(a.fleet.agents)?;
    let placed = a.fleet.place()?;
    let starts = placed.starts();
    let map = placed.map;
    let range = cfg.range(a.driver);
    let rt = vda5050::mqtt::runtime(1).map_err(|e| AdapterError::Io(e.to_string()))?;
    let m = &a.vda.manufacturer;
    let mqtt = MqttLink::connect(
        rt.handle(),
        LinkOptions {
            host,
            port,
            client_id: format!("hirad-adapter-{}-{}", a.driver, std::process::id()),
            last_will: None,
            subscriptions: [Topic::State, Topic::Connection, Topic::Factsheet]
                .into_iter()
                .map(|t| every_vehicle(m, t))
                .collect(),
            keep_alive: Duration::from_secs(5),
            queue: 4 * range.len().max(64),
        },
    );
    let books = range
        .clone()
        .map(|i| Book {
            serial: a.vda.serial_of(i as u32),
            online: false,
            seen: false,
            fresh: false,
            new_session: false,
            barred: false,
            kinematics_ok: None,
            state: rest_state(&map, i as u32, starts[i], heading::UP, 0),
            reported_end: starts[i],
            reported_end_seq: 0,
            unconfirmed_frames: 0,
            order_header: 0,
            instant_header: 0,
            factsheet_asked: None,
            orders_made: 0,
            cancelled: false,
            state_ts_us: 0,
            released: Released {
                end: starts[i],
                ..Released::default()
            },
            hint: None,
        })
        .collect::<Vec<_>>();
    let hist = || Histogram::<u64>::new_with_bounds(1, 60_000_000, 2).expect("static bounds");
    let mut ad = Adapter {
        a,
        site: a.vda.site(&map),
        map,
        out: books.iter().map(Book::element).collect(),
        range,
        books,
        ids: HeaderIds::default(),
        rejections: Rejections::default(),
        report: AdapterReport::default(),
        mqtt,
        session: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs()),
        out_step: 0,
        hop: hist(),
        to_order: hist(),
        commands_us: 0,
    };
    let ports = DriverPorts::open(&cfg, a.driver)?;
    let io = |e: &dyn std::fmt::Debug| AdapterError::Io(format!("{e:?}"));
    let ws = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| io(&e))?;
    let _guard = ws
        .attach_notification(&ports.commands.listener)
        .map_err(|e| io(&e))?;
    // Take in the retained states before saying hello.
    let settle = Instant::now();
    while settle.elapsed() < Duration::from_millis(300) {
        ad.drain_mqtt();
        std::thread::sleep(Duration::from_millis(5));
    }
    ad.publish(&ports)?;
    // The controller's operator service exists once it runs; a driver may
    // start first, so this is retried.
    let mut watch: Option<OperatorWatch> = None;
    let mut watch_tried = Instant::now() - Duration::from_secs(1);
    let period = a.vda.step();
    let mut pending: Option<Instant> = None;
    // A command frame came since the last state frame's window opened.
    let mut fresh = false;
    let (mut last_any, mut last_pub) = (Instant::now(), Instant::now());
    let end = loop {
        let r = ws
            .wait_and_process_once_with_timeout(
                |_| {
                    let _ = ports.commands.listener.try_wait(|_| {});
                    CallbackProgression::Continue
                },
                Duration::from_millis(2),
            )
            .map_err(|e| io(&e))?;
        if matches!(
            r,
            WaitSetRunResult::Interrupt | WaitSetRunResult::TerminationRequest
        ) {
            break "signal";
        }
        ad.drain_mqtt();
        ad.ask_factsheets();
        if watch.is_none() && watch_tried.elapsed() >= Duration::from_secs(1) {
            watch_tried = Instant::now();
            watch = OperatorWatch::open(&ports.node, &a.link.prefix).ok();
        }
        if let Some(w) = &watch {
            w.drain(|r| ad.on_operator(r));
        }
        match ad.drain_commands(&ports) {
            Drained::Commands => fresh = true,
            Drained::EndOfRun => break "end_of_run",
            Drained::Nothing => {}
        }
        if fresh && ad.out_step > 0 && pending.is_none() {
            pending = Some(Instant::now());
            ad.commands_us = now_us();
            fresh = false;
            last_any = Instant::now();
        }
        if let Some(t) = pending
            && (ad.all_reported_since() || t.elapsed() >= period * 9 / 10)
        {
            ad.publish(&ports)?;
            pending = None;
            last_pub = Instant::now();
        }
        if pending.is_none() && last_pub.elapsed() >= crate::driver::HEARTBEAT {
            ad.publish(&ports)?;
            last_pub = Instant::now();
        }
        if last_any.elapsed().as_secs_f64() > a.idle_exit {
            break "idle";
        }
    };
    Ok(ad.finish(end))
}

use iceoryx2::waitset::WaitSetRunResult;

impl Adapter<'_> {
    /// The book index of AGV `agv`, if this adapter owns it.
    fn index_of(&self, agv: u32) -> Option<usize> {
        let agv = agv as usize;
        self.range.contains(&agv).then(|| agv - self.range.start)
    }

    /// The book index of a serial number.
    fn idx(&self, serial: &str) -> Option<usize> {
        self.index_of(self.a.vda.agv_of(serial)?)
    }

    fn reject(&mut self, r: Rejection) {
        self.rejections.count(&r);
        tracing::warn!("vda5050-adapter: {r}");
    }

    fn drain_mqtt(&mut self) {
        while let Some(m) = self.mqtt.try_recv() {
            match m {
                Incoming::Connected { n } => {
                    if n > 1 {
                        self.report.reconnects += 1;
                        self.resend_orders();
                    }
                }
                Incoming::Disconnected { reason } => {
                    tracing::debug!("vda5050-adapter: MQTT: {reason}");
                }
                Incoming::Message {
                    topic: t,
                    payload,
                    retained,
                } => {
                    if let Err(r) = self.on_message(&t, &payload, retained) {
                        self.reject(r);
                    }
                }
            }
        }
    }

    /// One message; `retained`: the broker's stored copy, delivered on
    /// subscribing (it may be old, so its age is no latency).
    fn on_message(&mut self, t: &str, payload: &[u8], retained: bool) -> Result<(), Rejection> {
        let Some((m, serial, kind)) = parse(t) else {
            return Err(Rejection::Topic { topic: t.into() });
        };
        let (m, serial) = (m.to_string(), serial.to_string());
        let Some(i) = self.idx(&serial) else {
            return Err(Rejection::UnknownSerial { serial, kind });
        };
        let malformed = |e: serde_json::Error| Rejection::Malformed {
            topic: t.into(),
            kind,
            reason: e.to_string(),
        };
        match kind {
            Topic::State => {
                let s: State = serde_json::from_slice(payload).map_err(malformed)?;
                match self.ids.check(&m, &serial, kind, &s.header) {
                    // The broker's retained copy of a state already taken
                    // (delivered again on every subscribe): a duplicate.
                    Err(Rejection::HeaderWentBack { .. }) if retained => {
                        self.report.retained_duplicates += 1;
                        return Ok(());
                    }
                    r => r?,
                }
                self.on_state(i, &s, retained)?;
                self.ids.record(&serial, kind, &s.header);
                Ok(())
            }
            Topic::Connection => {
                let c: Connection = serde_json::from_slice(payload).map_err(malformed)?;
                // ONLINE starts a new session of the vehicle: its header
                // ids count from 0 again. The last will was written at
                // connect time: its headerId is old by design.
                match c.connection_state {
                    ConnectionState::Online => {
                        self.ids.forget(&serial);
                        self.ids.check(&m, &serial, kind, &c.header)?;
                        self.ids.record(&serial, kind, &c.header);
                        self.books[i].new_session = true;
                    }
                    ConnectionState::Offline => {
                        self.ids.check(&m, &serial, kind, &c.header)?;
                        self.ids.record(&serial, kind, &c.header);
                    }
                    ConnectionState::Connectionbroken => {}
                }
                let b = &mut self.books[i];
                let online = c.connection_state == ConnectionState::Online;
                if b.online && !online {
                    self.report.vehicles_lost += 1;
                    tracing::warn!(
                        "vda5050-adapter: serial {serial}: connection {:?}: AGV held",
                        c.connection_state
                    );
                }
                b.online = online;
                Ok(())
            }
            Topic::Factsheet => {
                let f: Factsheet = serde_json::from_slice(payload).map_err(malformed)?;
                self.ids.check(&m, &serial, kind, &f.header)?;
                self.ids.record(&serial, kind, &f.header);
                let ok = self.site.check_kinematics(&f.physical_parameters);
                self.books[i].kinematics_ok = Some(ok.is_ok());
                ok.map_err(|e| {
                    self.books[i].barred = true;
                    Rejection::Kinematics {
                        serial,
                        reason: e.to_string(),
                    }
                })
            }
            _ => Err(Rejection::Topic { topic: t.into() }),
        }
    }

    /// A vehicle's state becomes its frame element.
    fn on_state(&mut self, i: usize, s: &State, retained: bool) -> Result<(), Rejection> {
        let serial = self.books[i].serial.clone();
        let off_map = |node: &str| Rejection::NodeOffMap {
            serial: serial.clone(),
            node: node.into(),
        };
        let g = self
            .site
            .grid_of(&s.last_node_id)
            .filter(|&g| !self.map.is_blocked(g))
            .ok_or_else(|| off_map(&s.last_node_id))?;
        let pos_err = |reason: &str| Rejection::Position {
            serial: serial.clone(),
            reason: reason.into(),
        };
        let p = s.agv_position.as_ref().ok_or_else(|| pos_err("missing"))?;
        let (x, y) = self
            .site
            .cells_of_position(p.x, p.y)
            .ok_or_else(|| pos_err("is not a number"))?;
        let dir = self.site.dir_of(p.theta);
        let (rear, offset) =
            lane_position(&self.map, x, y, dir).ok_or_else(|| pos_err("is off the lanes"))?;
        let vx = s.velocity.and_then(|v| v.vx).unwrap_or(0.0);
        let v = self
            .site
            .cells_per_step(vx)
            .ok_or_else(|| pos_err("velocity is not a number"))?;
        let end = match s.node_states.iter().rev().find(|n| n.released) {
            Some(n) => self
                .site
                .grid_of(&n.node_id)
                .ok_or_else(|| off_map(&n.node_id))?,
            None => g,
        };
        let b = &mut self.books[i];
        if std::mem::take(&mut b.new_session) && s.order_id != b.released.order_id {
            b.seen = false;
            b.released.order_id.clear();
        }
        // The node it reports must be one it was released to.
        if b.seen && g != b.state.last_node_id {
            match b.released.ahead.iter().position(|&r| r == g) {
                Some(k) => {
                    b.released.ahead.drain(..=k);
                }
                None => {
                    let last = b.state.last_node_id;
                    b.barred = true;
                    return Err(Rejection::NeverReleased {
                        serial,
                        node: g,
                        last,
                    });
                }
            }
        }
        // Not on an empty order id: after a cancelOrder that is ours, and
        // the vehicle's cancelled order must not be taken up again.
        let first_sight = !b.seen;
        if first_sight {
            // First sight this session: continue the vehicle's order.
            b.released.order_id = s.order_id.clone();
            b.released.update_id = s.order_update_id;
        }
        if first_sight || b.cancelled {
            // Its base is what it reports (after a cancelOrder: cut at the
            // first node it can stop at).
            b.released.end = end;
            (b.released.end_seq, b.released.ahead) = base_of(&self.site, s);
        }
        let motion = cells_to(&self.map, rear, offset, dir, end)
            .and_then(|to_end| infer_motion(offset, v, to_end, b.hint));
        let mut flags = 0;
        if p.position_initialized {
            flags |= state_flags::LOCALIZED;
        }
        if s.driving {
            flags |= state_flags::DRIVING;
        }
        if s.paused == Some(true) {
            flags |= state_flags::PAUSED;
        }
        if s.errors.iter().any(|e| e.error_level == ErrorLevel::Fatal) {
            flags |= state_flags::FAULT;
        }
        if s.safety_state.e_stop != EStop::None {
            flags |= state_flags::E_STOP;
        }
        let (mode, phase) = motion.unwrap_or_else(|| {
            flags |= state_flags::FAULT;
            (VelocityMode::Brake, 0)
        });
        if motion.is_none() {
            self.report.inconsistent_states += 1;
        }
        b.state = AgvState {
            step: self.out_step,
            agv_id: b.state.agv_id,
            x_cells: x,
            y_cells: y,
            last_node_id: g,
            task_id: NONE_ID,
            flags,
            heading: dir.code(),
            velocity: v,
            velocity_mode: mode.code(),
            mode_phase: phase,
            operating_mode: match s.operating_mode {
                OperatingMode::Automatic => operating_mode::AUTOMATIC,
                OperatingMode::Semiautomatic => operating_mode::SEMIAUTOMATIC,
                OperatingMode::Manual | OperatingMode::Teachin => operating_mode::MANUAL,
                OperatingMode::Service => operating_mode::SERVICE,
            },
            reserved: [0; 5],
        };
        // States flowing again after a lost connection: it is back (a
        // stale last will, e.g. from a session the broker closed on a
        // reconnect, can arrive after the new ONLINE).
        if !b.online && !retained {
            b.online = true;
            tracing::info!("vda5050-adapter: serial {serial}: reporting again: online");
        }
        b.seen = true;
        b.fresh = true;
        b.reported_end = end;
        b.reported_end_seq = base_of(&self.site, s).0;
        b.state_ts_us = timestamp_us(&s.header.timestamp).unwrap_or(0);
        self.report.states_received += 1;
        if b.state_ts_us > 0 && !retained {
            let _ = self
                .hop
                .record(now_us().saturating_sub(b.state_ts_us).max(1));
        }
        Ok(())
    }

    /// Applies the queued command frames.
    fn drain_commands(&mut self, ports: &DriverPorts) -> Drained {
        let mut any = Drained::Nothing;
        loop {
            let sample = match ports.commands.subscriber.receive() {
                Ok(Some(s)) => s,
                _ => return any,
            };
            let h = *sample.user_header();
            if h.step == END_OF_RUN {
                return Drained::EndOfRun;
            }
            let cmds: &[AgvCommand] = sample.payload();
            if let Err(fault) = check_header(&h, cmds.len(), self.a.driver, &self.range) {
                tracing::warn!(
                    "vda5050-adapter: command frame {} rejected: {fault}",
                    h.step
                );
                continue;
            }
            if h.step <= self.out_step && self.report.frames > 0 {
                continue;
            }
            for (i, c) in cmds.iter().enumerate() {
                self.command(i, c);
            }
            drop(sample);
            self.out_step = h.step;
            self.report.frames += 1;
            any = Drained::Commands;
        }
    }

    /// Releases the base the command of one AGV asks for.
    fn command(&mut self, i: usize, c: &AgvCommand) {
        let seen = self.out[i];
        let b = &mut self.books[i];
        b.hint = VelocityMode::from_code(c.velocity_mode);
        if !b.online || !b.seen || b.barred || b.cancelled {
            return;
        }
        let Some(end) = base_end_of_command(&self.map, &seen, c) else {
            return;
        };
        let r = &mut b.released;
        if end == r.end {
            return;
        }
        let Some(dir) = Dir::from_code(c.heading) else {
            return;
        };
        let Some(k) = grids_to(&self.map, r.end, dir, end, 8).filter(|&k| k > 0) else {
            self.report.base_kept += 1;
            return;
        };
        // Beyond a turn only from rest on the base end.
        let at_end = seen.velocity == 0 && seen.last_node_id == r.end && seen.at_grid_center();
        let straight =
            r.ahead.is_empty() || grids_to(&self.map, seen.last_node_id, dir, r.end, 8).is_some();
        if !(at_end || straight) {
            self.report.base_kept += 1;
            return;
        }
        let new = r.order_id.is_empty();
        if new {
            // A new id per order: a vehicle refuses every update of an
            // order it cancelled, so the order after a cancelOrder must be
            // another one.
            r.order_id = format!("{}-{}-{}", b.serial, self.session, b.orders_made);
            b.orders_made += 1;
            r.update_id = 0;
            r.end_seq = 0;
        } else {
            r.update_id += 1;
        }
        let (from, from_seq) = (r.end, r.end_seq);
        for j in 1..=k {
            if let Some(g) = self.map.grid_ahead(from, dir, j) {
                r.ahead.push_back(g);
            }
        }
        r.end = end;
        r.end_seq += 2 * k;
        self.send_update(i, from, from_seq, dir, k);
        if new {
            self.report.orders_sent += 1;
        } else {
            self.report.order_updates_sent += 1;
        }
        let b = &self.books[i];
        if b.state_ts_us > 0 {
            let _ = self
                .to_order
                .record(now_us().saturating_sub(b.state_ts_us).max(1));
        }
    }

    /// Publishes the update of AGV `i` that releases `k` grids from `from`
    /// (sequence id `from_seq`) along `dir`, under the current order and
    /// update ids.
    fn send_update(&mut self, i: usize, from: GridId, from_seq: u32, dir: Dir, k: u32) {
        let b = &mut self.books[i];
        let cap = self
            .site
            .speed_of(edge_cap(b.hint.unwrap_or(VelocityMode::Mvv)));
        let mut nodes = vec![node(&self.site, from, from_seq)];
        let mut edges = Vec::new();
        let mut prev = from;
        for j in 1..=k {
            let Some(g) = self.map.grid_ahead(from, dir, j) else {
                break;
            };
            let seq = from_seq + 2 * j;
            edges.push(Edge {
                edge_id: self.site.edge_id(prev, g),
                sequence_id: seq - 1,
                released: true,
                start_node_id: self.site.node_id(prev),
                end_node_id: self.site.node_id(g),
                max_speed: Some(cap),
                actions: Vec::new(),
            });
            nodes.push(node(&self.site, g, seq));
            prev = g;
        }
        let order = Order {
            header: next_header(&self.a.vda, &b.serial, &mut b.order_header),
            order_id: b.released.order_id.clone(),
            order_update_id: b.released.update_id,
            zone_set_id: None,
            nodes,
            edges,
        };
        let payload = serde_json::to_vec(&order).unwrap_or_default();
        let t = topic(&self.a.vda.manufacturer, &b.serial, Topic::Order);
        if self.mqtt.publish(&t, payload.clone(), false).is_err() {
            self.report.publish_failures += 1;
        }
        b.released.last = Some(payload);
    }

    /// Releases again, under a new update id, the grids from the base end
    /// the vehicle reports to the one released: an update lost on the way
    /// (broker restart, full queue) would otherwise leave the vehicle
    /// refusing every later one, which stitches at a node it never got.
    /// Those grids are still claimed: the AGV is held while its release
    /// is unconfirmed. A late copy of the lost update has a lower id and
    /// is ignored.
    fn repair(&mut self, i: usize) {
        let b = &mut self.books[i];
        if b.cancelled {
            return;
        }
        let (from, to) = (b.reported_end, b.released.end);
        let Some((dir, k)) = Dir::ALL.into_iter().find_map(|d| {
            grids_to(&self.map, from, d, to, 8)
                .filter(|&k| k > 0)
                .map(|k| (d, k))
        }) else {
            return;
        };
        b.released.update_id += 1;
        let from_seq = b.reported_end_seq;
        self.send_update(i, from, from_seq, dir, k);
        self.report.orders_repaired += 1;
    }

    /// Tells the vehicles what the operator decided: pause and resume as
    /// `startPause` / `stopPause`, out of service as `cancelOrder` (the
    /// vehicle stops at the first node it can; a new order follows once
    /// it is back in service and at rest).
    fn on_operator(&mut self, r: &OperatorReply) {
        if r.status != operator_status::OK {
            return;
        }
        let all = 0..self.books.len();
        let (targets, action) = match r.op {
            operator_op::PAUSE => (self.one(r.target), "startPause"),
            operator_op::RESUME => (self.one(r.target), "stopPause"),
            operator_op::PAUSE_ALL => (all, "startPause"),
            operator_op::RESUME_ALL => (all, "stopPause"),
            operator_op::OUT_OF_SERVICE => (self.one(r.target), "cancelOrder"),
            operator_op::IN_SERVICE => {
                for i in self.one(r.target) {
                    self.books[i].cancelled = false;
                }
                return;
            }
            _ => return,
        };
        for i in targets {
            let b = &mut self.books[i];
            if action == "cancelOrder" {
                b.cancelled = true;
                b.released.order_id.clear();
            }
            let id = format!("hirad-{}-{}-{}", self.session, r.request_id, b.serial);
            if self.send_instant(i, action, id) {
                self.report.instant_actions_sent += 1;
            }
        }
    }

    /// Asks every reporting vehicle whose factsheet has not come (it is
    /// held until then) for it, once a second: a retained factsheet can be
    /// missing (a broker without persistence restarted, or a vehicle that
    /// publishes it only on request, as VDA 5050 2.0 allows).
    fn ask_factsheets(&mut self) {
        for i in 0..self.books.len() {
            let b = &mut self.books[i];
            let due = b
                .factsheet_asked
                .is_none_or(|t| t.elapsed() >= Duration::from_secs(1));
            if !(b.seen && b.online && b.kinematics_ok.is_none() && due) {
                continue;
            }
            if b.factsheet_asked.is_none() {
                tracing::info!(
                    "vda5050-adapter: serial {}: no factsheet yet: held, asking for it",
                    b.serial
                );
            }
            b.factsheet_asked = Some(Instant::now());
            let id = format!("hirad-{}-factsheet-{}", self.session, b.serial);
            if self.send_instant(i, "factsheetRequest", id) {
                self.report.factsheet_requests += 1;
            }
        }
    }

    /// Publishes one instant action to AGV `i`; false when it failed.
    fn send_instant(&mut self, i: usize, action: &str, id: String) -> bool {
        let b = &mut self.books[i];
        let ia = InstantActions {
            header: next_header(&self.a.vda, &b.serial, &mut b.instant_header),
            actions: vec![simple_action(action, id)],
        };
        let t = topic(&self.a.vda.manufacturer, &b.serial, Topic::InstantActions);
        let payload = serde_json::to_vec(&ia).unwrap_or_default();
        let sent = self.mqtt.publish(&t, payload, false).is_ok();
        if !sent {
            self.report.publish_failures += 1;
        }
        sent
    }

    /// The book index of AGV `agv`, as a range of at most one.
    fn one(&self, agv: u32) -> Range<usize> {
        self.index_of(agv).map_or(0..0, |i| i..i + 1)
    }

    fn resend_orders(&mut self) {
        for b in &self.books {
            if let Some(p) = &b.released.last {
                let t = topic(&self.a.vda.manufacturer, &b.serial, Topic::Order);
                if self.mqtt.publish(&t, p.clone(), false).is_ok() {
                    self.report.orders_resent += 1;
                }
            }
        }
    }

    /// Every online vehicle published a state after this step's orders
    /// went out (by its header timestamp: the state of the step that
    /// executed them, not one that crossed them).
    fn all_reported_since(&self) -> bool {
        self.books
            .iter()
            .all(|b| !b.online || b.state_ts_us > self.commands_us)
    }

    fn publish(&mut self, ports: &DriverPorts) -> Result<(), AdapterError> {
        for i in 0..self.books.len() {
            let b = &mut self.books[i];
            b.unconfirmed_frames = if b.unconfirmed() {
                b.unconfirmed_frames + 1
            } else {
                0
            };
            if b.online
                && b.unconfirmed_frames > 0
                && b.unconfirmed_frames.is_multiple_of(REPAIR_AFTER)
            {
                self.repair(i);
            }
        }
        for (o, b) in self.out.iter_mut().zip(self.books.iter_mut()) {
            *o = b.element();
            o.step = self.out_step;
            // A state that missed this frame is a step old, or older: hold
            // the AGV (its grants freeze) rather than plan on it.
            if b.seen && !std::mem::take(&mut b.fresh) {
                o.flags |= state_flags::STALE | state_flags::FAULT;
                if b.online {
                    self.report.stale_elements += 1;
                }
            }
        }
        ports.states.send(self.out_step, &self.out)?;
        self.report.published += 1;
        Ok(())
    }

    fn finish(mut self, end: &str) -> AdapterReport {
        let q = |h: &Histogram<u64>| {
            if h.is_empty() {
                [0; 3]
            } else {
                [h.value_at_quantile(0.5), h.value_at_quantile(0.99), h.max()]
            }
        };
        self.report.state_hop_us = q(&self.hop);
        self.report.state_to_order_us = q(&self.to_order);
        self.report.rejected = self.rejections.json();
        self.report.end = end.to_string();
        self.mqtt.disconnect();
        std::thread::sleep(Duration::from_millis(100));
        self.report
    }
}

/// The sequence id of a state's base end, and the base nodes it has left.
fn base_of(site: &Site, s: &State) -> (u32, VecDeque<GridId>) {
    let end_seq = s
        .node_states
        .iter()
        .rev()
        .find(|n| n.released)
        .map_or(s.last_node_sequence_id, |n| n.sequence_id);
    let ahead = s
        .node_states
        .iter()
        .filter(|n| n.released)
        .filter_map(|n| site.grid_of(&n.node_id))
        .collect();
    (end_seq, ahead)
}

fn node(site: &Site, g: GridId, seq: u32) -> Node {
    Node {
        node_id: site.node_id(g),
        sequence_id: seq,
        released: true,
        node_position: Some(site.node_position(g)),
        actions: Vec::new(),
    }
}

fn now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// `agv-sim vda5050-adapter` entry: runs and prints the summary.
pub fn adapter_main(a: &AdapterArgs) -> Result<std::process::ExitCode, AdapterError> {
    let r = run_adapter(a)?;
    tracing::info!(
        "vda5050-adapter {}: {} frames, {} orders, {} updates, {} states, {} rejected, {} inconsistent",
        a.driver,
        r.frames,
        r.orders_sent,
        r.order_updates_sent,
        r.states_received,
        r.rejected
            .as_object()
            .map_or(0, |m| m.values().filter_map(|v| v.as_u64()).sum::<u64>()),
        r.inconsistent_states
    );
    if a.json {
        println!("{}", serde_json::to_string(&r).unwrap_or_default());
    }
    Ok(std::process::ExitCode::SUCCESS)
}
