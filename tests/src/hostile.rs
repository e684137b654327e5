//! A hostile vehicle driver for the hardening tests: it owns a driver's AGV
//! range like `agv-driver`, keeps its vehicles parked on their start grids
//! (it never moves them, whatever the commands say, so every state it sends
//! honestly is true), behaves for `honest_steps` HR-steps and then, for
//! `hostile_steps`, answers each command frame with adversarial frames:
//! random or out-of-range fields, huge and backwards steps, wrong counts
//! and sizes, foreign and duplicate ids, floods faster than the HR-step,
//! and silence followed by bursts. It counts what it sent by the field the
//! controller must name ([`Sent`]), so a test can check every rejection
//! was counted.
//!
//! # Paced and unpaced frames
//! A *paced* batch is at most [`PACED_MAX`] frames, fewer than the state
//! service's subscriber buffer, and ends with the true parked frame of the
//! step: in lockstep the controller cannot finish the step before it took
//! that frame, so it has received every frame of the batch. Floods and
//! bursts overrun the buffer: iceoryx2 overwrites the oldest samples,
//! which the controller never sees, so those are counted apart.

use agv_driver::vehicle::rest_state;
use hr_model::fleet_args::FleetArgs;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::link::{DriverPorts, END_OF_RUN, LinkArgs, MAX_STEP};
use shm_types::{AgvState, FrameHeader, PROTOCOL_VERSION, heading};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Largest paced batch, the true frame included (the subscriber buffer
/// holds 8).
pub const PACED_MAX: usize = 6;

/// Options of `hostile-driver`.
#[derive(clap::Parser, Debug, Clone)]
pub struct HostileArgs {
    /// Prefix and drivers of the run.
    #[command(flatten)]
    pub link: LinkArgs,
    /// Map, scenario, fleet, seed (as the other processes).
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// The driver id this process takes.
    #[arg(long)]
    pub driver: u32,
    /// HR-steps of honest behaviour before the attack.
    #[arg(long, default_value_t = 30)]
    pub honest_steps: u64,
    /// Commands answered in attack; honest (parked) afterwards.
    #[arg(long, default_value_t = 2_000)]
    pub hostile_steps: u64,
    /// Silences during the attack, evenly spread.
    #[arg(long, default_value_t = 3)]
    pub silences: u64,
    /// Seconds of each silence (the driver timeout is 2 s: it gets lost).
    #[arg(long, default_value_t = 2.5)]
    pub silence: f64,
    /// Seed of the attack.
    #[arg(long, default_value_t = 9)]
    pub attack_seed: u64,
}

/// What was sent, by the field the controller must name.
#[derive(Debug, Default, Clone)]
pub struct Sent {
    /// Rejections the controller must have received: field -> count.
    pub paced: BTreeMap<&'static str, u64>,
    /// Sent in floods and bursts (partly overwritten before receipt).
    pub unpaced: BTreeMap<&'static str, u64>,
    /// True frames sent.
    pub true_frames: u64,
    /// Silences.
    pub silences: u64,
    /// Command frames seen.
    pub commands: u64,
}

impl Sent {
    /// One JSON object.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "paced": self.paced,
            "unpaced": self.unpaced,
            "true_frames": self.true_frames,
            "silences": self.silences,
            "commands": self.commands,
        })
    }
}

/// Runs the driver until the end-of-run frame (or 10 s without commands).
pub fn run(a: &HostileArgs) -> Result<Sent, String> {
    let cfg = a.link.config(a.fleet.agents).map_err(|e| e.to_string())?;
    let placed = a.fleet.place().map_err(|e| e.to_string())?;
    let starts = placed.starts();
    let range = cfg.range(a.driver);
    let parked: Vec<AgvState> = range
        .clone()
        .map(|i| rest_state(&placed.map, i as u32, starts[i], heading::UP, 0))
        .collect();
    let ports = DriverPorts::open(&cfg, a.driver).map_err(|e| e.to_string())?;
    let mut h = Hostile {
        ports: &ports,
        driver: a.driver,
        agents: a.fleet.agents as u32,
        first: range.start as u32,
        parked,
        rng: ChaCha8Rng::seed_from_u64(a.attack_seed),
        sent: Sent::default(),
        answered: None,
        ended: false,
    };
    let silence_every = (a.hostile_steps / (a.silences + 1)).max(1);
    h.true_frame(0)?;
    let mut last: Option<u64> = None;
    let mut heard = Instant::now();
    let mut beat = Instant::now();
    let mut attacked = 0u64;
    loop {
        let mut newest = None;
        while let Ok(Some(s)) = ports.commands.subscriber.receive() {
            let step = s.user_header().step;
            if step == END_OF_RUN {
                return Ok(h.sent);
            }
            newest = Some(newest.map_or(step, |n: u64| n.max(step)));
        }
        match newest.filter(|&s| last.is_none_or(|l| s > l)) {
            Some(t) => {
                h.sent.commands += 1;
                heard = Instant::now();
                beat = heard;
                last = Some(t);
                // The attack counts answered commands, not steps: while
                // it is lost the fleet runs on without it.
                let k = if t > a.honest_steps { attacked + 1 } else { 0 };
                if k > 0 && k <= a.hostile_steps {
                    attacked += 1;
                }
                if k == 0 || k > a.hostile_steps {
                    h.true_frame(t)?;
                } else if k % silence_every == 0 && h.sent.silences < a.silences {
                    last = Some(h.silence(t, a.silence)?);
                } else {
                    h.attack(t)?;
                }
                h.answered = last;
                if h.ended {
                    return Ok(h.sent);
                }
            }
            None => {
                if heard.elapsed() > Duration::from_secs(10) {
                    return Ok(h.sent);
                }
                // Heartbeat, as `agv-driver`: the controller may have
                // missed the last frame.
                if beat.elapsed() > Duration::from_millis(200) {
                    h.true_frame(last.unwrap_or(0))?;
                    beat = Instant::now();
                }
                std::thread::sleep(Duration::from_micros(300));
            }
        }
    }
}

struct Hostile<'a> {
    ports: &'a DriverPorts,
    driver: u32,
    agents: u32,
    first: u32,
    parked: Vec<AgvState>,
    rng: ChaCha8Rng,
    sent: Sent,
    /// The command step answered before the current one.
    answered: Option<u64>,
    /// The end-of-run frame came during a silence.
    ended: bool,
}

/// Header-level faults: the whole frame is rejected.
const FRAME_FAULTS: [&str; 6] = [
    "protocol_version",
    "driver_id",
    "count",
    "step_out_of_range",
    "step_unexpected",
    "step_unexpected",
];

impl Hostile<'_> {
    fn header(&self, step: u64, count: u32) -> FrameHeader {
        FrameHeader {
            protocol_version: PROTOCOL_VERSION,
            driver_id: self.driver,
            step,
            count,
            reserved: 0,
            sent_ns: 0,
            peer_ns: 0,
        }
    }

    fn states_at(&self, t: u64) -> Vec<AgvState> {
        self.parked
            .iter()
            .map(|s| AgvState { step: t, ..*s })
            .collect()
    }

    fn publish(&self, h: FrameHeader, items: &[AgvState]) -> Result<(), String> {
        self.ports
            .states
            .publish_frame(h, items)
            .and_then(|()| self.ports.states.wake())
            .map_err(|e| e.to_string())
    }

    fn true_frame(&mut self, t: u64) -> Result<(), String> {
        let s = self.states_at(t);
        self.publish(self.header(t, s.len() as u32), &s)?;
        self.sent.true_frames += 1;
        Ok(())
    }

    /// A frame whose header is wrong in the way `kind` names.
    fn frame_fault(&mut self, t: u64, kind: usize, paced: bool) -> Result<(), String> {
        let s = self.states_at(t);
        let n = s.len() as u32;
        let mut h = self.header(t, n);
        let mut items: &[AgvState] = &s;
        let name = match kind {
            0 => {
                h.protocol_version = PROTOCOL_VERSION + self.rng.random_range(1..1000);
                "protocol_version"
            }
            1 => {
                h.driver_id = self.driver + self.rng.random_range(1..100);
                "driver_id"
            }
            2 => {
                if n > 1 && self.rng.random_bool(0.5) {
                    items = &s[..s.len() - 1];
                    h.count = n - 1;
                } else {
                    h.count = n + self.rng.random_range(1..50);
                }
                "count"
            }
            3 => {
                h.step = self.rng.random_range(MAX_STEP + 1..=u64::MAX - 1);
                "step_out_of_range"
            }
            4 => {
                // Ahead of the step being collected.
                h.step = t + self.rng.random_range(1..10_000);
                "step_unexpected"
            }
            _ => {
                // Behind the last accepted frame, t - 1 when the previous
                // command was answered: neither a repeat nor catch-up.
                if t < 3 || self.answered != Some(t - 1) {
                    return Ok(());
                }
                h.step = self.rng.random_range(0..t - 2);
                "step_unexpected"
            }
        };
        let h = FrameHeader {
            count: if kind == 2 {
                h.count
            } else {
                items.len() as u32
            },
            ..h
        };
        // A header step that disagrees with the elements' would be an
        // element fault first for steps the loop accepts; keep them equal.
        let items: Vec<AgvState> = items
            .iter()
            .map(|e| AgvState { step: h.step, ..*e })
            .collect();
        self.publish(h, &items)?;
        self.count(name, paced);
        Ok(())
    }

    /// The step's frame with a few corrupted elements: accepted as the
    /// step's frame, each bad element rejected (and its AGV held).
    fn element_faults(&mut self, t: u64) -> Result<(), String> {
        let mut s = self.states_at(t);
        let n = s.len();
        let bad = self.rng.random_range(1..=n.min(4));
        let mut names = Vec::new();
        for k in rand::seq::index::sample(&mut self.rng, n, bad) {
            let e = &mut s[k];
            names.push(match self.rng.random_range(0..6) {
                0 => {
                    // Foreign: another driver's AGV.
                    let own = self.first..self.first + n as u32;
                    let mut id = self.rng.random_range(0..self.agents);
                    while own.contains(&id) {
                        id = self.rng.random_range(0..self.agents);
                    }
                    e.agv_id = id;
                    "agv_id"
                }
                1 => {
                    // Duplicate: a neighbour's id.
                    e.agv_id = self.first + ((k + 1) % n) as u32;
                    if n == 1 {
                        e.agv_id = u32::MAX;
                    }
                    "agv_id"
                }
                2 => {
                    e.step = t.wrapping_add(self.rng.random_range(1..u64::MAX / 2));
                    "element_step"
                }
                3 => {
                    e.heading = self.rng.random_range(4..=u8::MAX);
                    "state.heading"
                }
                4 => {
                    e.velocity_mode = self.rng.random_range(16..=u8::MAX);
                    "state.velocity_mode"
                }
                _ => {
                    e.x_cells = -self.rng.random_range(20..i32::MAX);
                    "state.position"
                }
            });
        }
        self.publish(self.header(t, n as u32), &s)?;
        for name in names {
            self.count(name, true);
        }
        Ok(())
    }

    fn count(&mut self, name: &'static str, paced: bool) {
        let m = if paced {
            &mut self.sent.paced
        } else {
            &mut self.sent.unpaced
        };
        *m.entry(name).or_default() += 1;
    }

    /// The answer to the command frame of step `t` during the attack.
    fn attack(&mut self, t: u64) -> Result<(), String> {
        let roll = self.rng.random_range(0..100);
        if roll < 75 {
            // Paced: header faults, maybe one element-fault frame, then
            // the true frame (a repeat if the element frame was taken).
            let k = self.rng.random_range(0..PACED_MAX);
            let elements = k > 0 && self.rng.random_bool(0.4);
            for _ in 0..k - usize::from(elements) {
                let kind = self.rng.random_range(0..FRAME_FAULTS.len());
                self.frame_fault(t, kind, true)?;
            }
            if elements {
                self.element_faults(t)?;
            }
            self.true_frame(t)
        } else if roll < 90 {
            // Flood: far more frames than the buffer holds.
            for _ in 0..self.rng.random_range(20..80) {
                let kind = self.rng.random_range(0..FRAME_FAULTS.len());
                self.frame_fault(t, kind, false)?;
            }
            self.true_frame(t)
        } else {
            self.true_frame(t)
        }
    }

    /// Silence past the driver timeout instead of answering `t`, then a
    /// burst; the true frame of the newest command makes it rejoin.
    /// Returns that command's step.
    fn silence(&mut self, t: u64, seconds: f64) -> Result<u64, String> {
        self.sent.silences += 1;
        std::thread::sleep(Duration::from_secs_f64(seconds));
        let mut newest = t;
        while let Ok(Some(s)) = self.ports.commands.subscriber.receive() {
            match s.user_header().step {
                END_OF_RUN => self.ended = true,
                step => newest = newest.max(step),
            }
        }
        self.answered = None;
        for _ in 0..self.rng.random_range(10..40) {
            let kind = self.rng.random_range(0..FRAME_FAULTS.len());
            self.frame_fault(newest, kind, false)?;
        }
        self.true_frame(newest)?;
        Ok(newest)
    }
}
