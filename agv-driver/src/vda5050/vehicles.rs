//! `agv-sim vda5050-vehicles`: simulated VDA 5050 vehicles. Each vehicle
//! has its own MQTT connection (client id = its serial) with a retained
//! `connection` last will (`CONNECTIONBROKEN`), announces itself ONLINE
//! with a retained `factsheet` declaring the HR model's kinematics, and
//! every HR-step (its own clock) advances by
//! [`crate::vehicle::integrate`], the integrator and watchdog of every
//! simulated vehicle, under a command it makes itself from its order:
//! - heading: towards the next base node (a turn only at rest on a node);
//! - `advance_limit_node`: the last base node on the straight run ahead,
//!   so it never drives past the last released node;
//! - target speed: the `maxSpeed` of the edge it is on.
//!
//! It publishes its `state` (retained: a restarted adapter reads it at
//! once) every `--state-every` HR-steps and whenever it reaches a node.
//!
//! Orders follow VDA 5050 2.x: an update (same `orderId`, higher
//! `orderUpdateId`) must start at the last base node; a new `orderId`
//! is taken only when the current order's base is done and it starts
//! where the vehicle stands. Anything else is refused and counted, and
//! the vehicle goes on with what it has.
//!
//! The clock locks to the orders: the vehicles step a quarter of an
//! HR-step after the first order of the controller's tick arrived, so that
//! the orders of tick t are applied in their step t and its states reach
//! the adapter before tick t + 1.
//!
//! `--kill SERIAL@STEP` drops that vehicle's connection without a
//! DISCONNECT at that step (the broker publishes its last will) and
//! freezes it, as a vehicle that lost power would be.

use super::{VdaArgs, next_header};
use crate::vehicle::{integrate, rest_state};
use hr_model::fleet_args::FleetArgs;
use hr_model::map::{CoarseMap, Dir, GridId};
use shm_types::{AgvCommand, AgvState, NONE_ID, command_flags, heading, velocity_mode};
use std::collections::VecDeque;
use std::time::{Duration, Instant};
use vda5050::messages::{
    AgvPosition, Connection, ConnectionState, EStop, EdgeState, Factsheet, InstantActions,
    NodeState, OperatingMode, Order, SafetyState, State, Velocity,
};
use vda5050::mqtt::{Incoming, LinkOptions, MqttLink};
use vda5050::site::Site;
use vda5050::topics::{Topic, topic};

/// Where in the HR-step a vehicle steps, after the first order of the
/// controller's tick: late enough that the tick's orders are in, early
/// enough that its state reaches the adapter before the next tick.
const PHASE: f64 = 0.25;

/// Options of `agv-sim vda5050-vehicles`.
#[derive(clap::Args, Debug, Clone)]
pub struct VehiclesArgs {
    /// Map, scenario, fleet and seed (the controller's).
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// Broker, names and scale.
    #[command(flatten)]
    pub vda: VdaArgs,
    /// First AGV id simulated here.
    #[arg(long, default_value_t = 0)]
    pub first: u32,
    /// How many (default: the rest of the fleet).
    #[arg(long)]
    pub count: Option<u32>,
    /// Publish `state` every this many HR-steps (and at every node).
    #[arg(long, default_value_t = 1)]
    pub state_every: u64,
    /// Drop AGV's connection without DISCONNECT at its HR-step STEP
    /// (AGV@STEP): its last will fires.
    #[arg(long, value_parser = parse_kill)]
    pub kill: Vec<(u32, u64)>,
    /// Exit after this many seconds without any order or instant action.
    #[arg(long, default_value_t = 30.0)]
    pub idle_exit: f64,
    /// Print a JSON summary on stdout at the end.
    #[arg(long)]
    pub json: bool,
}

fn parse_kill(s: &str) -> Result<(u32, u64), String> {
    let (a, t) = s
        .split_once('@')
        .ok_or_else(|| format!("--kill {s:?}: expected AGV@STEP"))?;
    Ok((
        a.parse()
            .map_err(|_| format!("--kill {s:?}: AGV {a:?} is not a number"))?,
        t.parse()
            .map_err(|_| format!("--kill {s:?}: STEP {t:?} is not a number"))?,
    ))
}

/// Errors of the vehicles process.
#[derive(Debug, thiserror::Error)]
pub enum VehiclesError {
    /// Bad options.
    #[error("vda5050-vehicles: {0}")]
    Options(String),
    /// The scenario cannot be placed.
    #[error("vda5050-vehicles: {0}")]
    Scenario(#[from] hr_model::placement::PlacementError),
    /// No tokio runtime.
    #[error("vda5050-vehicles: MQTT runtime: {0}")]
    Runtime(#[from] std::io::Error),
}

/// A base node still ahead: its grid, sequence id and the `maxSpeed` (in
/// cells per HR-step) of the edge that leads to it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct BaseNode {
    grid: GridId,
    seq: u32,
    cap: u8,
}

/// One simulated vehicle.
struct Vehicle {
    serial: String,
    link: Option<MqttLink>,
    s: AgvState,
    order_id: String,
    update_id: u32,
    /// Sequence id of the last node reached.
    last_seq: u32,
    /// Base nodes not yet reached, in order.
    base: VecDeque<BaseNode>,
    paused: bool,
    /// An order cancelled by `cancelOrder`: its updates are refused.
    cancelled: Option<String>,
    headers: [u32; 3],
    state_due: bool,
    /// A `factsheetRequest` came: publish it again.
    factsheet_due: bool,
}

/// Counters of the run.
#[derive(Debug, Default, Clone, serde::Serialize)]
struct Report {
    steps: u64,
    orders: u64,
    updates: u64,
    resent_orders: u64,
    refused_orders: u64,
    malformed: u64,
    instant_actions: u64,
    states: u64,
    publish_failures: u64,
    reconnects: u64,
    killed: u64,
    moved_cells: u64,
}

/// Runs the vehicles until SIGTERM/SIGINT or `--idle-exit`.
pub fn run_vehicles(a: &VehiclesArgs) -> Result<(), VehiclesError> {
    let (host, port) = a.vda.broker_addr().map_err(VehiclesError::Options)?;
    let placed = a.fleet.place()?;
    let map = placed.map.clone();
    let starts = placed.starts();
    let first = a.first as usize;
    let count = a
        .count
        .map_or(starts.len().saturating_sub(first), |c| c as usize);
    if first + count > starts.len() || count == 0 {
        return Err(VehiclesError::Options(format!(
            "--first {} --count {count}: outside the fleet of {}",
            a.first,
            starts.len()
        )));
    }
    let site = a.vda.site(&map);
    let rt = vda5050::mqtt::runtime(1)?;
    let mut fleet: Vec<Vehicle> = (first..first + count)
        .map(|i| {
            let serial = a.vda.serial_of(i as u32);
            let link = MqttLink::connect(
                rt.handle(),
                LinkOptions {
                    host: host.clone(),
                    port,
                    client_id: serial.clone(),
                    last_will: Some((
                        topic(&a.vda.manufacturer, &serial, Topic::Connection),
                        connection_json(&a.vda, &serial, 0, ConnectionState::Connectionbroken),
                    )),
                    subscriptions: vec![
                        topic(&a.vda.manufacturer, &serial, Topic::Order),
                        topic(&a.vda.manufacturer, &serial, Topic::InstantActions),
                    ],
                    keep_alive: Duration::from_secs(5),
                    queue: 64,
                },
            );
            Vehicle {
                serial,
                link: Some(link),
                s: rest_state(&map, i as u32, starts[i], heading::UP, 0),
                order_id: String::new(),
                update_id: 0,
                last_seq: 0,
                base: VecDeque::new(),
                paused: false,
                cancelled: None,
                headers: [0; 3],
                state_due: true,
                factsheet_due: false,
            }
        })
        .collect();
    let stop = signal_flag();
    let period = a.vda.step();
    let mut report = Report::default();
    let mut clock = OrderClock::new(period);
    let mut step = 0u64;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        for v in fleet.iter_mut() {
            if let Some(t) = v.receive(&a.vda, &site, &map, &mut report) {
                clock.order_at(t);
            }
        }
        let now = Instant::now();
        if now < clock.next {
            std::thread::sleep((clock.next - now).min(Duration::from_millis(2)));
            continue;
        }
        step += 1;
        for v in fleet.iter_mut() {
            if a.kill.contains(&(v.s.agv_id, step)) && v.link.is_some() {
                if let Some(l) = v.link.take() {
                    l.abort();
                }
                report.killed += 1;
            }
            if v.link.is_none() {
                continue;
            }
            if std::mem::take(&mut v.factsheet_due) {
                v.publish_factsheet(&a.vda, &site, &mut report);
            }
            v.step(&map, step, &mut report);
            if v.state_due || step.is_multiple_of(a.state_every.max(1)) {
                v.publish_state(&a.vda, &site, &mut report);
            }
        }
        report.steps = step;
        clock.stepped(now);
        if clock.last_order.elapsed().as_secs_f64() > a.idle_exit {
            tracing::warn!(
                "vda5050-vehicles: no order for {:.0} s, exiting",
                a.idle_exit
            );
            break;
        }
    }
    for v in fleet.iter_mut() {
        if let Some(l) = v.link.take() {
            let off = connection_json(&a.vda, &v.serial, v.headers[1], ConnectionState::Offline);
            let _ = l.publish(
                &topic(&a.vda.manufacturer, &v.serial, Topic::Connection),
                off,
                true,
            );
            l.disconnect();
        }
    }
    // Let the event loops send OFFLINE and DISCONNECT.
    std::thread::sleep(Duration::from_millis(300));
    tracing::info!(?report, "vda5050-vehicles: done");
    if a.json {
        println!("{}", serde_json::to_string(&report).unwrap_or_default());
    }
    Ok(())
}

/// The vehicles' HR-step clock, locked to the controller's ticks as seen
/// in the orders: a step PHASE of an HR-step after the first order of a
/// tick, correcting half the phase error each step, so that jitter and a
/// late tick move it little.
struct OrderClock {
    period: Duration,
    /// When the next step is due.
    next: Instant,
    /// The first order of the latest tick since the last step.
    tick: Option<Instant>,
    /// The last step, and the last order or instant action.
    last_step: Instant,
    last_order: Instant,
}

impl OrderClock {
    fn new(period: Duration) -> OrderClock {
        let now = Instant::now();
        OrderClock {
            period,
            next: now + period,
            tick: None,
            last_step: now,
            last_order: now,
        }
    }

    /// An order (or instant action) arrived at `t`.
    fn order_at(&mut self, t: Instant) {
        let p = self.period;
        // A tick's orders come in a burst: its start is an order after a
        // third of a period without any.
        let gap = t.duration_since(self.last_order);
        if gap > p * 2 {
            // The first orders after a silence: snap to them, but never
            // two steps within one HR-step (that would skip a frame):
            // then they run one step later.
            self.next = t + p.mul_f64(PHASE);
            if self.next < self.last_step + p * 3 / 4 {
                self.next += p;
            }
            self.tick = None;
        } else if gap > p / 3 {
            self.tick = Some(t);
        }
        self.last_order = t;
    }

    /// A step ran at `now`: schedules the next one.
    fn stepped(&mut self, now: Instant) {
        self.last_step = now;
        self.next = now + self.period;
        if let Some(t) = self.tick.take() {
            let p = self.period.as_secs_f64();
            let since = now.duration_since(t).as_secs_f64();
            // From the nominal next step to the ideal one (t + PHASE p +
            // k p), wrapped to (-p/2, p/2].
            let err = (PHASE * p - since).rem_euclid(p);
            let wrapped = if err > p / 2.0 { err - p } else { err };
            let shift = Duration::from_secs_f64(wrapped.abs() / 2.0);
            self.next = if wrapped >= 0.0 {
                self.next + shift
            } else {
                self.next - shift
            };
        }
    }
}

impl Vehicle {
    /// Takes in what the connection delivered; the arrival time of the
    /// last order or instant action, if any.
    fn receive(
        &mut self,
        vda: &VdaArgs,
        site: &Site,
        map: &CoarseMap,
        r: &mut Report,
    ) -> Option<Instant> {
        let mut got = None;
        while let Some(m) = self.link.as_ref()?.try_recv() {
            match m {
                Incoming::Connected { n } => {
                    if n > 1 {
                        r.reconnects += 1;
                    }
                    self.announce(vda, site, r);
                }
                Incoming::Disconnected { .. } => {}
                Incoming::Message {
                    topic: t, payload, ..
                } => {
                    got = Some(Instant::now());
                    if t.ends_with("/order") {
                        match serde_json::from_slice::<Order>(&payload) {
                            Ok(o) => self.take_order(o, site, map, r),
                            Err(_) => r.malformed += 1,
                        }
                    } else {
                        match serde_json::from_slice::<InstantActions>(&payload) {
                            Ok(ia) => self.instant(&ia, map, r),
                            Err(_) => r.malformed += 1,
                        }
                    }
                }
            }
        }
        got
    }

    /// ONLINE, factsheet and state, all retained.
    fn announce(&mut self, vda: &VdaArgs, site: &Site, r: &mut Report) {
        let Some(l) = self.link.as_ref() else { return };
        let on = connection_json(vda, &self.serial, self.headers[1], ConnectionState::Online);
        self.headers[1] += 1;
        let t = topic(&vda.manufacturer, &self.serial, Topic::Connection);
        if l.publish(&t, on, true).is_err() {
            r.publish_failures += 1;
        }
        self.publish_factsheet(vda, site, r);
        self.state_due = true;
    }

    /// The factsheet (retained): the HR model's kinematics.
    fn publish_factsheet(&mut self, vda: &VdaArgs, site: &Site, r: &mut Report) {
        let Some(l) = self.link.as_ref() else { return };
        let fs = Factsheet {
            header: next_header(vda, &self.serial, &mut self.headers[2]),
            type_specification: None,
            physical_parameters: site.hr_parameters(),
        };
        let t = topic(&vda.manufacturer, &self.serial, Topic::Factsheet);
        if l.publish(&t, serde_json::to_vec(&fs).unwrap_or_default(), true)
            .is_err()
        {
            r.publish_failures += 1;
        }
    }

    /// Applies an order or an update (VDA 5050 section 6.6.3).
    fn take_order(&mut self, o: Order, site: &Site, map: &CoarseMap, r: &mut Report) {
        let grids: Option<Vec<(GridId, u32)>> = o
            .nodes
            .iter()
            .filter(|n| n.released)
            .map(|n| site.grid_of(&n.node_id).map(|g| (g, n.sequence_id)))
            .collect();
        let Some(grids) = grids.filter(|g| !g.is_empty()) else {
            r.refused_orders += 1;
            return;
        };
        let (end, end_seq) = self
            .base
            .back()
            .map_or((self.s.last_node_id, self.last_seq), |b| (b.grid, b.seq));
        let same = o.order_id == self.order_id;
        if self.cancelled.as_deref() == Some(o.order_id.as_str()) {
            r.refused_orders += 1;
            return;
        }
        if same && o.order_update_id <= self.update_id {
            r.resent_orders += 1;
            return;
        }
        let stitched = grids[0] == (end, end_seq);
        let fresh_ok = !same
            && self.base.is_empty()
            && self.s.velocity == 0
            && grids[0].0 == self.s.last_node_id;
        if !(fresh_ok || same && stitched) {
            r.refused_orders += 1;
            tracing::warn!(
                serial = %self.serial,
                order = %o.order_id,
                update = o.order_update_id,
                "order refused: does not start at the last base node"
            );
            return;
        }
        // Every released step must go to a neighbour on the map.
        let ok = grids.windows(2).all(|w| {
            Dir::ALL
                .iter()
                .any(|&d| map.grid_ahead(w[0].0, d, 1) == Some(w[1].0))
        });
        if !ok {
            r.refused_orders += 1;
            return;
        }
        let cap_of = |a: GridId, b: GridId| {
            o.edges
                .iter()
                .find(|e| {
                    e.released
                        && site.grid_of(&e.start_node_id) == Some(a)
                        && site.grid_of(&e.end_node_id) == Some(b)
                })
                .and_then(|e| e.max_speed)
                .and_then(|s| site.cells_per_step(s))
                .unwrap_or(shm_types::MAX_VELOCITY)
                .max(1)
        };
        if same {
            r.updates += 1;
        } else {
            r.orders += 1;
            self.order_id = o.order_id.clone();
            self.last_seq = grids[0].1;
        }
        self.update_id = o.order_update_id;
        for w in grids.windows(2) {
            self.base.push_back(BaseNode {
                grid: w[1].0,
                seq: w[1].1,
                cap: cap_of(w[0].0, w[1].0),
            });
        }
        self.state_due = true;
    }

    fn instant(&mut self, ia: &InstantActions, map: &CoarseMap, r: &mut Report) {
        for act in &ia.actions {
            r.instant_actions += 1;
            match act.action_type.as_str() {
                "startPause" => self.paused = true,
                "stopPause" => self.paused = false,
                // Stop at the first node it can stop at: the base is cut
                // there (never extended, so still inside the claim).
                "factsheetRequest" => self.factsheet_due = true,
                "cancelOrder" => {
                    self.cancel(map);
                    self.cancelled = Some(self.order_id.clone());
                }
                _ => {}
            }
        }
        self.state_due = true;
    }

    fn cancel(&mut self, map: &CoarseMap) {
        let need = hr_model::velocity_modes::min_stop_distance(self.s.velocity);
        let dir = Dir::from_code(self.s.heading).unwrap_or(Dir::Up);
        let offset = vda5050::motion::lane_position(map, self.s.x_cells, self.s.y_cells, dir)
            .map_or(0, |(_, o)| o);
        let keep = (1..=self.base.len())
            .find(|&k| k as u32 * 10 >= need + offset)
            .unwrap_or(self.base.len());
        self.base.truncate(keep);
    }

    /// One HR-step under its own command.
    fn step(&mut self, map: &CoarseMap, step: u64, r: &mut Report) {
        let cmd = self.own_command(map, step);
        let before = self.s.last_node_id;
        self.s = integrate(map, &self.s, Some(&cmd), step);
        r.moved_cells += u64::from(self.s.velocity);
        if self.s.at_grid_center() {
            let g = self.s.last_node_id;
            while let Some(b) = self.base.front().copied() {
                self.base.pop_front();
                self.last_seq = b.seq;
                if b.grid == g {
                    break;
                }
            }
        }
        if self.s.last_node_id != before {
            self.state_due = true;
        }
    }

    /// The command this vehicle gives itself from its base.
    fn own_command(&self, map: &CoarseMap, step: u64) -> AgvCommand {
        let here = self.s.last_node_id;
        let cur = Dir::from_code(self.s.heading).unwrap_or(Dir::Up);
        let at_rest = self.s.velocity == 0 && self.s.at_grid_center();
        let dir = match self.base.front() {
            Some(b) if at_rest => Dir::ALL
                .into_iter()
                .find(|&d| map.grid_ahead(here, d, 1) == Some(b.grid))
                .unwrap_or(cur),
            _ => cur,
        };
        // The last base node on the straight run ahead.
        let mut limit = here;
        let mut cap = 1;
        for b in &self.base {
            if map.grid_ahead(limit, dir, 1) != Some(b.grid) {
                break;
            }
            if limit == here {
                cap = b.cap;
            }
            limit = b.grid;
        }
        if !at_rest && let Some(b) = self.base.front() {
            cap = b.cap;
        }
        AgvCommand {
            step,
            agv_id: self.s.agv_id,
            advance_limit_node: limit,
            heading: dir.code(),
            target_velocity: cap,
            velocity_mode: velocity_mode::BRAKE,
            mode_phase: 0,
            flags: if self.paused { command_flags::PAUSE } else { 0 },
            reserved: [0; 3],
        }
    }

    fn publish_state(&mut self, vda: &VdaArgs, site: &Site, r: &mut Report) {
        let Some(l) = self.link.as_ref() else { return };
        let (x, y) = site.position_of_cells(self.s.x_cells, self.s.y_cells);
        let dir = Dir::from_code(self.s.heading).unwrap_or(Dir::Up);
        let mut node_states = Vec::with_capacity(self.base.len());
        let mut edge_states = Vec::with_capacity(self.base.len());
        let mut prev = self.s.last_node_id;
        for b in &self.base {
            edge_states.push(EdgeState {
                edge_id: site.edge_id(prev, b.grid),
                sequence_id: b.seq - 1,
                released: true,
            });
            node_states.push(NodeState {
                node_id: site.node_id(b.grid),
                sequence_id: b.seq,
                released: true,
                node_position: None,
            });
            prev = b.grid;
        }
        let st = State {
            header: next_header(vda, &self.serial, &mut self.headers[0]),
            order_id: self.order_id.clone(),
            order_update_id: self.update_id,
            last_node_id: if self.s.last_node_id == NONE_ID {
                String::new()
            } else {
                site.node_id(self.s.last_node_id)
            },
            last_node_sequence_id: self.last_seq,
            driving: self.s.velocity > 0,
            paused: Some(self.paused),
            operating_mode: OperatingMode::Automatic,
            node_states,
            edge_states,
            agv_position: Some(AgvPosition {
                x,
                y,
                theta: site.theta_of(dir),
                map_id: site.map_id.clone(),
                position_initialized: true,
            }),
            velocity: Some(Velocity {
                vx: Some(site.speed_of(self.s.velocity)),
                vy: Some(0.0),
                omega: Some(0.0),
            }),
            loads: None,
            action_states: Vec::new(),
            battery_state: None,
            errors: Vec::new(),
            safety_state: SafetyState {
                e_stop: EStop::None,
                field_violation: false,
            },
        };
        let t = topic(&vda.manufacturer, &self.serial, Topic::State);
        match serde_json::to_vec(&st).map(|p| l.publish(&t, p, true)) {
            Ok(Ok(())) => {
                r.states += 1;
                self.state_due = false;
            }
            _ => r.publish_failures += 1,
        }
    }
}

/// A `connection` message.
pub fn connection_json(vda: &VdaArgs, serial: &str, id: u32, state: ConnectionState) -> Vec<u8> {
    let mut n = id;
    let c = Connection {
        header: next_header(vda, serial, &mut n),
        connection_state: state,
    };
    serde_json::to_vec(&c).unwrap_or_default()
}

/// Set on SIGINT/SIGTERM.
fn signal_flag() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, flag.clone());
    }
    flag
}
